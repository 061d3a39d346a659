"""A real training epoch (``calibration.train.train``: Lightning fit, validation, logging,
checkpoints, MLflow) beside the bare optimiser steps of the same cell.

``python benchmarks/bench_fit.py [--epochs 6] [--cells vlstm:nll:hotel ...]``; reads
CALIBRATION_DATA (or data/eth_ucy); about 30 s. Each cell trains at the paper profile's
settings for ``--epochs`` epochs, 1 thread, into a scratch MLflow store and checkpoint folder
(deleted afterwards). A real epoch is the time from one epoch's start to the next (the last:
to the end of training), so it holds everything an epoch costs; the figure is the median of
the epochs after the first. The bare epoch is the same model, loss and optimiser stepped over
the same epoch's batches, collated beforehand: forward, loss, backward and the optimiser step,
nothing else (what ``bench_training.py`` projects from). CPU time of this process (robust on
a shared machine with one thread) and wall time.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import statistics
import tempfile
import time

import torch
from lightning.pytorch.callbacks import Callback

from calibration.config import compose_config
from calibration.data.datamodule import TrajectoryDataModule
from calibration.forecaster import Forecaster
from calibration.train import data_options, module_options, train, training_settings

CELLS = ("vlstm:nll:hotel", "vlstm:cdf:hotel", "social_stgcnn:nll:zara")
#: Real epoch ÷ bare epoch (CPU time) at the base commit 1342f74, before this benchmark's
#: overhead cuts, measured with this script (1 thread, shared 2-core machine).
REAL_OVER_BARE_BEFORE = {
    "vlstm:nll:hotel": None,
    "vlstm:cdf:hotel": None,
    "social_stgcnn:nll:zara": None,
}


class EpochMarks(Callback):
    """(CPU, wall) clock at each training epoch's start and at the end of training."""

    def __init__(self) -> None:
        self.marks: list[tuple[float, float]] = []

    def _mark(self) -> None:
        self.marks.append((time.process_time(), time.perf_counter()))

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._mark()

    def on_train_end(self, trainer, pl_module) -> None:
        self._mark()

    def epoch_seconds(self) -> tuple[float, float]:
        """Median (CPU, wall) seconds of the epochs after the first."""
        ends = zip(self.marks, self.marks[1:], strict=False)
        spans = [(b[0] - a[0], b[1] - a[1]) for a, b in ends][1:]
        return tuple(statistics.median(s[i] for s in spans) for i in (0, 1))


def cell_config(cell: str, epochs: int, scratch: str):
    arch, loss, data = cell.split(":")
    cfg = compose_config(
        "train",
        [f"model={arch}", f"loss={loss}", f"data={data}", "profile=paper", "trainer.threads=1"],
    )
    regime = cfg.loss.regime
    return compose_config(
        "train",
        [
            f"model={arch}",
            f"loss={loss}",
            f"data={data}",
            "profile=paper",
            "trainer.threads=1",
            f"model.train.{regime}.epochs={epochs}",
            f"paths.runs_dir={scratch}",
            f"paths.tracking_uri=sqlite:///{scratch}/mlflow.db",
        ],
    )


def bare_epoch(cfg) -> tuple[float, float, int]:
    """(CPU, wall) seconds of one epoch of bare optimiser steps, and its micro-batches."""
    torch.manual_seed(cfg.seed)
    options = module_options(cfg)
    module = Forecaster(**options).train()
    optim = configured = module.configure_optimizers()
    if isinstance(configured, dict):
        optim = configured["optimizer"]
    settings = training_settings(cfg)
    data = TrajectoryDataModule(
        data_dir=str(cfg.paths.data_dir),
        **data_options(cfg),
        batch_size=settings["batch_size"],
        bucket_pool=settings.get("bucket_pool", 20),
        seed=cfg.seed,
    )
    batches = list(data.train_dataloader())
    accumulate = settings.get("accumulate", 1)

    def step_over(chunk: list) -> None:
        for i, batch in enumerate(chunk, 1):
            disp, pos, _ = module.distributions(batch)
            gauss, target = module.in_space(batch, disp, pos)
            module.criterion(gauss.mean, gauss.cov, target, batch.step_mask).backward()
            if i % accumulate == 0 or i == len(chunk):
                optim.step()
                optim.zero_grad()

    step_over(batches[:accumulate])  # warm-up
    best = (float("inf"), float("inf"))
    for _ in range(2):
        cpu, wall = time.process_time(), time.perf_counter()
        step_over(batches)
        best = min(best, (time.process_time() - cpu, time.perf_counter() - wall))
    return *best, len(batches)


def real_epoch(cfg) -> tuple[float, float]:
    """Median (CPU, wall) seconds of a real epoch of ``train(cfg)``."""
    marks = EpochMarks()
    for name in ("lightning.pytorch", "lightning.fabric"):  # its notices and model summary
        logging.getLogger(name).setLevel(logging.WARNING)
    with (
        tempfile.TemporaryFile("w+") as log,
        contextlib.redirect_stdout(log),
        contextlib.redirect_stderr(log),
    ):
        train(cfg, callbacks=[marks])
    return marks.epoch_seconds()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--cells", nargs="+", default=list(CELLS), help="arch:loss:dataset")
    args = parser.parse_args()
    os.environ.setdefault("CALIBRATION_DATA", "data/eth_ucy")
    torch.set_num_threads(1)
    print(
        f"a real epoch against its bare optimiser steps (paper settings, 1 thread, median of "
        f"{args.epochs - 1} epochs after the first; ms per epoch, CPU / wall)"
    )
    print(
        f"  {'cell':24s} {'batches':>7s} {'bare CPU':>9s} {'real CPU':>9s} {'real wall':>9s}"
        f" {'real/bare':>9s}   before"
    )
    for cell in args.cells:
        with tempfile.TemporaryDirectory() as scratch:
            cfg = cell_config(cell, args.epochs, scratch)
            bare_cpu, _, n_batches = bare_epoch(cfg)
            real_cpu, real_wall = real_epoch(cfg)
        before = REAL_OVER_BARE_BEFORE.get(cell)
        print(
            f"  {cell:24s} {n_batches:7d} {bare_cpu * 1e3:9.0f} {real_cpu * 1e3:9.0f} "
            f"{real_wall * 1e3:9.0f} {real_cpu / bare_cpu:8.2f}×   "
            + (f"{before:.2f}× (1342f74)" if before else "")
        )


if __name__ == "__main__":
    main()
