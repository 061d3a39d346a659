"""A real training epoch (``calibration.forecasting.fitting.train``: Lightning fit, validation,
logging,
checkpoints, MLflow) beside the bare optimiser steps of the same cell.

``python benchmarks/bench_fit.py [--epochs 8] [--cells vlstm:nll:hotel ...]``; reads
CALIBRATION_DATA (or data/eth_ucy); about a minute. Each cell trains at the paper profile's
settings for ``--epochs`` epochs, 1 thread, into a scratch MLflow store and checkpoint folder
(deleted afterwards). A real epoch is the time from one epoch's start to the next (the last:
to the end of training), so it holds everything an epoch costs. The bare epoch is a separate
copy of the same model, loss and optimiser stepped over one epoch's batches, collated
beforehand: forward, loss, backward and the optimiser step, nothing else (what
``bench_training.py`` projects from). One bare epoch runs just before each real one, outside
its span, so that both see the same load of a shared machine; the ratio is the median over
the epochs after the first of real ÷ bare CPU time (``time.process_time``, one thread).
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

from calibration.core.config import compose_config
from calibration.data.datamodule import TrajectoryDataModule
from calibration.forecasting.fitting import data_options, module_options, train, training_settings
from calibration.forecasting.forecaster import Forecaster

CELLS = ("vlstm:nll:hotel", "vlstm:cdf:hotel", "social_stgcnn:nll:zara", "social_stgcnn:cdf:zara")
#: Real epoch ÷ bare epoch (CPU time) at commit 1342f74, before the overhead cuts, measured
#: with this script (``--epochs 5``, Social-STGCNN 3; 1 thread, run beside the new code on the
#: shared 2-core machine).
REAL_OVER_BARE_BEFORE = {
    "vlstm:nll:hotel": 1.51,
    "vlstm:cdf:hotel": 1.43,
    "social_stgcnn:nll:zara": 1.58,
    "social_stgcnn:cdf:zara": 1.11,  # the CDF loss's own cost since cut: see the README
}


def clocks() -> tuple[float, float]:
    return time.process_time(), time.perf_counter()


class Interleaved(Callback):
    """Times each real epoch from its start to the next epoch's start (the last: to the end
    of training), and runs one bare epoch just before each epoch starts, outside the real
    epoch's span and with the random state put back: the two then share the machine's load."""

    def __init__(self, bare) -> None:
        self.bare = bare
        self.real: list[tuple[float, float]] = []
        self.bare_times: list[tuple[float, float]] = []
        self.start: tuple[float, float] | None = None

    def _close(self) -> None:
        if self.start is not None:
            now = clocks()
            self.real.append((now[0] - self.start[0], now[1] - self.start[1]))

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._close()
        state = torch.get_rng_state()
        self.bare_times.append(self.bare())
        torch.set_rng_state(state)
        self.start = clocks()

    def on_train_end(self, trainer, pl_module) -> None:
        self._close()


def cell_config(cell: str, epochs: int, scratch: str):
    arch, loss, data = cell.split(":")
    cell = [f"model={arch}", f"loss={loss}", f"data={data}", "profile=paper", "trainer.threads=1"]
    regime = compose_config("train", cell).loss.regime
    return compose_config(
        "train",
        [
            *cell,
            f"model.train.{regime}.epochs={epochs}",
            f"paths.runs_dir={scratch}",
            f"paths.tracking_uri=sqlite:///{scratch}/mlflow.db",
            "divergence.max_ade_ratio=1e9",  # a few epochs are far from trained
        ],
    )


def bare_stepper(cfg):
    """(a function timing one bare epoch: (CPU, wall) seconds, its micro-batches): a separate
    model and optimiser stepped over one epoch's batches, collated beforehand."""
    torch.manual_seed(cfg.seed)
    module = Forecaster(**module_options(cfg), optimizer_impl=cfg.trainer.optimizer_impl)
    module.train()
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

    def epoch() -> tuple[float, float]:
        start = clocks()
        for i, batch in enumerate(batches, 1):
            disp, pos, _ = module.distributions(batch)
            gauss, target = module.in_space(batch, disp, pos)
            module.criterion(gauss.mean, gauss.cov, target, batch.step_mask).backward()
            if i % accumulate == 0 or i == len(batches):
                optim.step()
                optim.zero_grad()
        now = clocks()
        return now[0] - start[0], now[1] - start[1]

    return epoch, len(batches)


def measure(cfg) -> dict:
    """Real and bare epochs of ``train(cfg)``, interleaved: the least CPU and wall ms of each
    after the first epoch, the median of the epochs' real / bare CPU ratios, micro-batches."""
    bare, n_batches = bare_stepper(cfg)
    timer = Interleaved(bare)
    for name in ("lightning.pytorch", "lightning.fabric"):  # its notices and model summary
        logging.getLogger(name).setLevel(logging.WARNING)
    with (
        tempfile.TemporaryFile("w+") as log,
        contextlib.redirect_stdout(log),
        contextlib.redirect_stderr(log),
    ):
        train(cfg, callbacks=[timer])
    real, bare_times = timer.real[1:], timer.bare_times[1:]
    return {
        "batches": n_batches,
        "bare_cpu": min(b[0] for b in bare_times) * 1e3,
        "real_cpu": min(r[0] for r in real) * 1e3,
        "real_wall": min(r[1] for r in real) * 1e3,
        "ratio": statistics.median(r[0] / b[0] for r, b in zip(real, bare_times, strict=True)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--cells", nargs="+", default=list(CELLS), help="arch:loss:dataset")
    args = parser.parse_args()
    os.environ.setdefault("CALIBRATION_DATA", "data/eth_ucy")
    torch.set_num_threads(1)
    print(
        f"a real epoch against its bare optimiser steps (paper settings, 1 thread; least ms per "
        f"epoch over {args.epochs - 1} epochs after the first; real/bare: median of the epochs' "
        "CPU ratios)"
    )
    print(
        f"  {'cell':24s} {'batches':>7s} {'bare CPU':>9s} {'real CPU':>9s} {'real wall':>9s}"
        f" {'real/bare':>9s}   before"
    )
    for cell in args.cells:
        with tempfile.TemporaryDirectory() as scratch:
            m = measure(cell_config(cell, args.epochs, scratch))
        before = REAL_OVER_BARE_BEFORE.get(cell)
        print(
            f"  {cell:24s} {m['batches']:7d} {m['bare_cpu']:9.0f} {m['real_cpu']:9.0f} "
            f"{m['real_wall']:9.0f} {m['ratio']:8.2f}×   "
            + (f"{before:.2f}× (1342f74)" if before else "")
        )


if __name__ == "__main__":
    main()
