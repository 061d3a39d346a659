"""A whole training under each ``train.loop`` (ours, original) beside the original code's time.

``python benchmarks/bench_loop.py [--cell social_stgcnn:nll:hotel ...] [--epochs 250]``
``[--repeats 1]`` (``--cell vlstm:nll:hotel slstm:nll:hotel --epochs 10``: the LSTMs' loop); reads
CALIBRATION_DATA (or data/eth_ucy). Each repeat trains each cell under ``ours`` then
``original`` (one after the other, so both see the same load of a shared machine) with
``calibration.forecasting.fitting.train`` at the fidelity profile, 1 thread, into a scratch
MLflow store (deleted afterwards): Lightning's fit with validation, logging and checkpoints,
not the process start. Printed: the least wall and CPU seconds (``time.process_time``) over the
repeats, each loop's wall time over ours, and how far ahead of the original code each loop
is. The original code's time is issue 29's: abduallahmohamed/Social-STGCNN at 333d3a5 fed our
windows, Social-STGCNN NLL on HOTEL, 250 epochs, one thread, 141 s wall against our 27 s,
measured one after the other on one machine; the reading must stay at least 4× ahead. A loaded
machine's wall times are not comparable with those figures, so "ahead" is projected side by
side: 141 s ÷ (27 s × this loop's wall time ÷ ours, both measured here).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import tempfile
import time

import torch

from calibration.core.config import compose_config
from calibration.forecasting.fitting import train

#: Wall seconds of (the original code, ours) for (cell, epochs), measured one after the other
#: (issue 29), and the speed-up to keep.
ORIGINAL_CODE_S = {("social_stgcnn:nll:hotel", 250): (141.0, 27.0)}
AHEAD = 4.0


def trained_seconds(cell: str, loop: str, epochs: int) -> tuple[float, float]:
    """(wall, CPU) seconds of ``train`` on ``cell`` under ``loop``."""
    arch, loss, data = cell.split(":")
    with tempfile.TemporaryDirectory() as scratch:
        cfg = compose_config(
            "train",
            [
                f"model={arch}",
                f"loss={loss}",
                f"data={data}",
                "profile=fidelity",
                f"train.loop={loop}",
                f"model.train.nll.epochs={epochs}",
                f"paths.runs_dir={scratch}",
                f"paths.tracking_uri=sqlite:///{scratch}/mlflow.db",
            ],
        )
        with (
            tempfile.TemporaryFile("w+") as log,
            contextlib.redirect_stdout(log),
            contextlib.redirect_stderr(log),
        ):
            wall, cpu = time.perf_counter(), time.process_time()
            train(cfg)
            return time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--cell", nargs="+", default=["social_stgcnn:nll:hotel"], help="arch:nll:dataset ..."
    )
    parser.add_argument("--epochs", type=int, default=250)
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    os.environ.setdefault("CALIBRATION_DATA", "data/eth_ucy")
    torch.set_num_threads(1)
    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.WARNING)
    for cell in args.cell:
        report(cell, args.epochs, args.repeats)


def report(cell: str, epochs: int, repeats: int) -> None:
    """Time ``cell`` under both loops and print its table."""
    trained_seconds(cell, "ours", 1)  # imports, data and the store's schema, once
    times: dict[str, list[tuple[float, float]]] = {"ours": [], "original": []}
    for _ in range(repeats):
        for loop, seen in times.items():
            seen.append(trained_seconds(cell, loop, epochs))
    reference = ORIGINAL_CODE_S.get((cell, epochs))
    print(
        f"{cell}, {epochs} epochs, 1 thread, least of {repeats}; original code "
        + (
            f"{reference[0]:.0f} s wall beside ours' {reference[1]:.0f} s (issue 29; keep "
            f"≥ {AHEAD:g}× ahead)"
            if reference
            else "not measured"
        )
    )
    print(f"  {'train.loop':10s} {'wall s':>7s} {'CPU s':>7s} {'÷ ours':>7s} {'ahead':>7s}")
    ours = min(w for w, _ in times["ours"])
    for loop, seen in times.items():
        wall, cpu = min(w for w, _ in seen), min(c for _, c in seen)
        ahead = f"{reference[0] / (reference[1] * wall / ours):6.1f}×" if reference else "—"
        print(f"  {loop:10s} {wall:7.1f} {cpu:7.1f} {wall / ours:7.2f} {ahead:>7s}")


if __name__ == "__main__":
    main()
