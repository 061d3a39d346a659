"""Training throughput per architecture and split-building time, beside the spec's anchors,
and the projected training time of the paper profile.

``python benchmarks/bench_training.py [--seconds 8] [--dataset zara] [--project-batches 6]``;
reads CALIBRATION_DATA (or data/eth_ucy). Throughput = pedestrian-sequences (and scenes) per
second of forward + NLL (position space) + backward + Adam step, on batches of whole training
scenes. DSTIGCN is also timed as it trains: 128 scenes per optimiser step, in micro-batches of
32 with gradient accumulation (configs/model/dstigcn.yaml). The projection times micro-batches
at each model's configured batch size on every training set of the paper's cells, spread over
a size-bucketed epoch, and scales them with
:func:`calibration.experiments.stages.cell_training_seconds`.
"""

from __future__ import annotations

import argparse
import os
import time

import torch

from calibration.core.config import compose_config
from calibration.core.gaussian import Gaussian2D
from calibration.data.datamodule import scene_loader
from calibration.data.splits import build_split
from calibration.experiments.stages import cell_training_seconds, paper_cells
from calibration.losses import NLLLoss
from calibration.models import ARCHITECTURES, build_model

ANCHORS = {
    "social_stgcnn": "original loop 6,100–6,500 seq/s (600 graphs/s); target ≥ 65,000 seq/s",
}
#: DSTIGCN as trained on ZARA before the fused interaction layers (commit 349c58d), 1 thread,
#: CPU seconds, measured interleaved with the new code: (seq/s, s per optimiser step).
DSTIGCN_BEFORE = (1123.0, 0.501)
PAPER_TARGET_H = 12.0  # job-hours per seed of the paper profile (issue 8)
#: VLSTM / SLSTM / Social-STGCNN as trained (the paper's scenes per step), before the LSTMs'
#: fused recurrence (commit 349c58d; for Social-STGCNN also before its ST-GCN block's convs
#: became products), two interleaved runs of this table on ZARA, 1 thread, CPU seconds, shared
#: 2-core machine: (seq/s low, high), (ms per optimiser step low, high), goal (× or seq/s).
AS_TRAINED_BEFORE = {
    "vlstm": ((3400, 3790), (12.8, 14.2), "≥ 2×"),
    "slstm": ((1070, 1100), (46.0, 48.0), "≥ 3×"),
    "social_stgcnn": ((26000, 32800), (17.0, 22.0), "≥ 65,000 seq/s"),
}


def nll_step(model, batch, nll: NLLLoss) -> torch.Tensor:
    """NLL (position space) of one batch, the loss the throughput figures train with."""
    disp = Gaussian2D.from_raw(model(batch.obs, batch.mask))
    pos = disp.cumulate(batch.obs[:, :, -1], dim=2)
    return nll(pos.mean, pos.cov, batch.fut, batch.step_mask)


def trained(name: str) -> tuple[torch.nn.Module, torch.optim.Optimizer]:
    """A fresh model in training mode and its Adam optimiser."""
    torch.manual_seed(0)
    model = build_model(name).train()
    return model, torch.optim.Adam(model.parameters(), lr=1e-3)


def run_micro_batches(model, optimizer, batches: list, accumulate: int) -> float:
    """CPU seconds of this process (robust to a shared machine, with one thread) of forward +
    NLL + backward over ``batches``, an Adam step every ``accumulate`` micro-batches and after
    the last."""
    nll = NLLLoss()
    start = time.process_time()
    for i, batch in enumerate(batches, 1):
        nll_step(model, batch, nll).backward()
        if i % accumulate == 0 or i == len(batches):
            optimizer.step()
            optimizer.zero_grad()
    return time.process_time() - start


def micro_batch_seconds(name: str, batches: list, accumulate: int) -> float:
    """Mean seconds per micro-batch (after one warm-up micro-batch)."""
    model, optimizer = trained(name)
    run_micro_batches(model, optimizer, batches[:1], 1)
    return run_micro_batches(model, optimizer, batches, accumulate) / len(batches)


def train_loader(name: str, scenes) -> tuple[list, int]:
    """The model's shuffled training micro-batches (its NLL regime's batch size and size
    buckets) and micro-batches per optimiser step."""
    optim = compose_config("train", [f"model={name}"]).model.train.nll
    pool = optim.get("bucket_pool", 20)
    batches = list(scene_loader(scenes, optim.batch_size, shuffle=True, seed=0, pool=pool))
    return batches, int(optim.get("accumulate", 1))


def as_trained(
    scenes, seconds: float, repeats: int = 3, name: str = "dstigcn"
) -> tuple[float, float]:
    """Best of ``repeats`` windows (the machine may be shared): (pedestrian-sequences / s,
    seconds per optimiser step) of model ``name`` at its configured micro-batches."""
    batches, accumulate = train_loader(name, scenes)
    steps = [batches[i : i + accumulate] for i in range(0, len(batches), accumulate)]
    model, optimizer = trained(name)
    run_micro_batches(model, optimizer, steps[0], accumulate)
    best, i = (0.0, float("inf")), 0
    for _ in range(repeats):
        elapsed = n_seq = n_steps = 0
        while elapsed < seconds / repeats:
            step = steps[i % len(steps)]
            elapsed += run_micro_batches(model, optimizer, step, accumulate)
            n_seq += sum(int(b.mask.sum()) for b in step)
            n_steps, i = n_steps + 1, i + 1
        if n_seq / elapsed > best[0]:
            best = (n_seq / elapsed, elapsed / n_steps)
    return best


def projection(parts: dict, per_set: int) -> None:
    """Print the projected training job-hours per seed, per architecture, of the paper profile
    and of the claims profile (its epoch budgets applied,
    :func:`calibration.forecasting.fitting.cell_epochs`)."""
    from calibration.forecasting.fitting import cell_epochs, training_settings

    times = {}  # (model, data, split) -> (s per micro-batch, micro-batches per epoch)
    hours: dict[str, list[float]] = {}
    for name, loss, data, split in paper_cells():
        key = (name, data, split)
        if key not in times:
            batches, accumulate = train_loader(name, parts[data, split]["train"])
            sample = batches[:: max(1, len(batches) // per_set)][:per_set]
            times[key] = (micro_batch_seconds(name, sample, accumulate), len(batches))
        paper_h = cell_training_seconds(name, loss, *times[key]) / 3600
        cell = [f"model={name}", f"loss={loss}", f"data={data}", f"split={split}"]
        claims = compose_config("train", [*cell, "profile=claims"])
        epochs = training_settings(claims)["epochs"]
        budget = cell_epochs(claims, epochs)[0]
        per_arch = hours.setdefault(name, [0.0, 0.0])
        per_arch[0] += paper_h
        per_arch[1] += paper_h * budget / epochs
    print(
        f"\nprojected training job-hours per seed ({len(paper_cells())} cells, 1 thread per "
        f"job, CPU time of {per_set} micro-batches per training set); claims: the paper's "
        "epochs but where configs/profile/claims.yaml budgets them"
    )
    print(f"  {'model':14s} {'paper':>8s} {'claims':>8s}")
    for name, (paper_h, claims_h) in hours.items():
        print(f"  {name:14s} {paper_h:8.1f} {claims_h:8.2f}")
    paper_total, claims_total = (sum(h[i] for h in hours.values()) for i in (0, 1))
    print(
        f"  {'total':14s} {paper_total:8.1f} {claims_total:8.2f}   paper target ≤ "
        f"{PAPER_TARGET_H:.0f} job-hours; claims: {claims_total * 30:.0f} min wall on 2 jobs "
        "before planning (target ≤ 150 min with planning)"
    )


def gate_product_gflops(rows: int = 50, repeats: int = 200) -> tuple[float, float]:
    """(ms, GFLOP/s) of one float32 product of the LSTM gates' shape, ``[rows, 192] × [192,
    512]`` (embedding 64 + hidden 128 → 4 × 128 gates; ~50 pedestrians in 10 scenes), CPU time:
    the floor under the LSTMs' steps that no kernel removes."""
    a, b = torch.randn(rows, 192), torch.randn(192, 512)
    a @ b
    start = time.process_time()
    for _ in range(repeats):
        a @ b
    ms = (time.process_time() - start) / repeats * 1e3
    return ms, 2 * rows * 192 * 512 / ms / 1e6


def throughput(name: str, batches: list, seconds: float) -> tuple[float, float]:
    torch.manual_seed(0)
    model = build_model(name).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    nll = NLLLoss()
    n_seq = n_scenes = 0
    start = time.perf_counter()
    i = 0
    while time.perf_counter() - start < seconds:
        batch = batches[i % len(batches)]
        i += 1
        disp = Gaussian2D.from_raw(model(batch.obs, batch.mask))
        pos = disp.cumulate(batch.obs[:, :, -1], dim=2)
        loss = nll(pos.mean, pos.cov, batch.fut, batch.step_mask)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        n_seq += int(batch.mask.sum())
        n_scenes += batch.obs.shape[0]
    elapsed = time.perf_counter() - start
    return n_seq / elapsed, n_scenes / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--dataset", default="zara")
    parser.add_argument("--batch-size", type=int, default=128, help="scenes per step")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument(
        "--project-batches", type=int, default=6, help="micro-batches timed per training set"
    )
    args = parser.parse_args()
    data_dir = os.environ.get("CALIBRATION_DATA", "data/eth_ucy")
    torch.set_num_threads(args.threads)

    print(
        "split building (all windows of train/val/test; anchor: original 183–201 s for eth "
        "train windows + graphs; target ≤ 5 s)"
    )
    all_parts = {}
    for dataset in ("eth", "hotel", "univ", "zara"):
        for split in ("in_distribution", "leave_one_out"):
            t0 = time.perf_counter()
            parts = all_parts[dataset, split] = build_split(data_dir, dataset, split)
            dt = time.perf_counter() - t0
            sizes = " ".join(f"{k}={v.num_sequences}" for k, v in parts.items())
            print(f"  {dataset:6s} {split:16s} {dt:6.2f} s   {sizes}")

    scenes = build_split(data_dir, args.dataset, "in_distribution")["train"]
    batches = list(scene_loader(scenes, args.batch_size, shuffle=True, seed=0))
    print(
        f"\ntraining throughput on {args.dataset} in-distribution train "
        f"({len(scenes)} scenes, {scenes.num_sequences} sequences, {args.batch_size} scenes "
        f"per step, size-bucketed as in training, {torch.get_num_threads()} threads, "
        f"{args.seconds:.0f} s each)"
    )
    print(f"  {'model':14s} {'seq/s':>10s} {'scenes/s':>10s}   anchor")
    for name in ARCHITECTURES:
        seq_s, scene_s = throughput(name, batches, args.seconds)
        print(f"  {name:14s} {seq_s:10,.0f} {scene_s:10,.0f}   {ANCHORS.get(name, '')}")
    seq_s, step_s = as_trained(scenes, args.seconds)
    print(
        f"\nDSTIGCN as trained on {args.dataset} (128 scenes per optimiser step in micro-batches "
        f"of 32, CPU time): {seq_s:,.0f} seq/s, {step_s:.3f} s per step"
    )
    if args.dataset == "zara":
        before_seq, before_step = DSTIGCN_BEFORE
        print(
            f"  before (349c58d): {before_seq:,.0f} seq/s, {before_step:.3f} s per step → "
            f"{before_step / step_s:.2f}× per step (target ≥ 5×)"
        )
    print(
        f"\nas trained on {args.dataset} (the paper's scenes per optimiser step, CPU time, "
        "best of 3 windows)"
    )
    print(
        f"  {'model':14s} {'seq/s':>10s} {'ms/step':>9s}   before (349c58d): seq/s, ms/step; "
        "speed-up per step against the before range's midpoint; goal"
    )
    for name, ((seq_lo, seq_hi), (ms_lo, ms_hi), goal) in AS_TRAINED_BEFORE.items():
        seq_s, step_s = as_trained(scenes, args.seconds, name=name)
        before = (
            f"{seq_lo:,}–{seq_hi:,}, {ms_lo:g}–{ms_hi:g}; "
            f"{(ms_lo + ms_hi) / 2e3 / step_s:.2f}×; {goal}"
            if args.dataset == "zara"
            else ""
        )
        print(f"  {name:14s} {seq_s:10,.0f} {step_s * 1e3:9.1f}   {before}")
    ms, gflops = gate_product_gflops()
    print(
        f"  LSTM gate product [50, 192] × [192, 512]: {ms:.3f} ms ({gflops:.0f} GFLOP/s); a "
        f"VLSTM step makes 60 (20 steps, forward + backward): {60 * ms:.1f} ms"
    )
    projection(all_parts, args.project_batches)


if __name__ == "__main__":
    main()
