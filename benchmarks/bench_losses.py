"""CDF loss forward + backward: the windowed implementation against a dense O(distances × bins) one.

Run: ``python benchmarks/bench_losses.py [--threads 1]`` (1–2 minutes on 2 cores).

Inputs: one predicted step (T = 1), float32, N pedestrians with targets drawn from their
predicted Gaussians and the covariances then shrunk by one common factor, so that the squared
Mahalanobis distances are rescaled χ²₂ draws with max D = (bins − ½) · bin_step: the grid has
exactly ``bins`` bins while the loss value stays O(1). β = 2, mean term l2, bin_step 0.01,
temperature 0.005. The last rows (``10¹⁰ †``) add one over-confident outlier: the distances
span 10³ bins except one at D = 10⁸, so the grid has 10¹⁰ bins. Only the bins under some
distance's kernel window are materialised (the gaps between windows are summed in closed
form), so time and memory follow the number of distances, not max D; dense is out of reach.

The last table times the loss options (``loss.grid`` × ``loss.pooling``) on one
DSTIGCN-sized optimiser step, in this process.

Dense reference: a full softmax over all k bins for every distance (O(N · k) time), evaluated
in chunks of distances under activation checkpointing so that it fits in memory (the chunks'
forward is recomputed during backward, as any memory-bounded dense version must).

Peak memory: each cell runs in a fresh subprocess; the figure is the process's peak resident
set (VmHWM, reset through /proc/self/clear_refs just before the call) minus its resident set
before the call, for its first forward + backward (so no memory freed by an earlier call is
reused unseen). Time: best of the repeated forward + backward calls that follow, on
``--threads`` intra-op threads (default 1: on a 2-core machine shared with other work, two
threads stall at every parallel op's barrier and the timings become noise).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

import torch
from torch.utils.checkpoint import checkpoint

from calibration.core.gaussian import Gaussian2D
from calibration.losses import CDFLoss

BETA, BIN_STEP, TEMPERATURE = 2.0, 0.01, 0.005
DISTANCES = (256, 4096)
BINS = (10**3, 10**4, 10**5, 10**6)
OUTLIER_D, OUTLIER_BASE_BINS = 1e8, 10**3  # the † rows: one distance at D = 10⁸
DENSE_MAX_ELEMS = 1e9  # ≈ 60 s of dense forward + backward on 2 cores (~55 M elements/s)
CHUNK_ELEMS = 2**23  # dense: distances per chunk × bins


def make_inputs(n: int, bins: int, outlier: bool = False) -> tuple[torch.Tensor, ...]:
    """``mean, cov, target [1, n, 1, ...]`` and an all-True mask with a ``bins``-bin grid;
    with ``outlier``, pedestrian 0 is then moved to D = OUTLIER_D."""
    gen = torch.Generator().manual_seed(0)
    mean = torch.randn(1, n, 1, 2, generator=gen)
    sigma = torch.rand(1, n, 1, 2, generator=gen) + 0.5
    z = torch.randn(1, n, 1, 2, generator=gen)
    shrink = (bins - 0.5) * BIN_STEP / z.square().sum(-1).max().item()
    cov = torch.diag_embed(sigma**2) / shrink
    target = mean + sigma * z
    if outlier:  # cov is diagonal: D = Σ_k e_k² / cov_kk
        target[0, 0, 0, 0] = mean[0, 0, 0, 0] + math.sqrt(OUTLIER_D * cov[0, 0, 0, 0, 0].item())
        target[0, 0, 0, 1] = mean[0, 0, 0, 1]
    return mean, cov, target, torch.ones(1, n, 1, dtype=torch.bool)


def _chunk_density(d2: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """Σ_i softmax_j(−(c_j − D_i)² / T) over a chunk of distances ``[n] → [k]``."""
    return torch.softmax(-((centres[None, :] - d2[:, None]) ** 2) / TEMPERATURE, dim=1).sum(0)


def dense_cdf_loss(mean, cov, target, mask):
    """Dense reference of CDFLoss(β=2) for one step and an all-True mask."""
    g = Gaussian2D(mean[mask], cov[mask])
    x = target[mask]
    d2 = g.mahalanobis_sq(x)
    k = math.floor(d2.max().item() / BIN_STEP) + 1
    centres = torch.arange(k, dtype=d2.dtype) * BIN_STEP
    rows = max(1, CHUNK_ELEMS // k)
    density = (
        sum(
            checkpoint(_chunk_density, d2[i : i + rows], centres, use_reentrant=False)
            for i in range(0, d2.numel(), rows)
        )
        / d2.numel()
    )
    l_cdf = (density.cumsum(0) + torch.expm1(-centres / 2)).abs().mean()
    return BETA * l_cdf + torch.linalg.vector_norm(x - g.mean, dim=-1).mean()


def _proc_kib(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"{field} missing from /proc/self/status")


def run_cell(impl: str, n: int, bins: int, outlier: bool, threads: int) -> dict:
    """One forward + backward for memory, then timed repeats; runs inside the subprocess."""
    torch.set_num_threads(threads)
    loss_fn = CDFLoss(beta=BETA, bin_step=BIN_STEP, temperature=TEMPERATURE)
    if impl == "dense":
        loss_fn = dense_cdf_loss
    mean, cov, target, mask = make_inputs(n, bins, outlier)

    def step() -> float:
        m, c = mean.clone().requires_grad_(), cov.clone().requires_grad_()
        value = loss_fn(m, c, target, mask)
        value.backward()
        return value.item()

    before = _proc_kib("VmRSS")
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # reset VmHWM to the current RSS
    t0 = time.perf_counter()
    value = step()
    first = time.perf_counter() - t0
    peak_mib = (_proc_kib("VmHWM") - before) / 1024
    times, spent = [], 0.0
    while len(times) < (1 if first > 2 else 10) and spent < 2.0:
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
        spent += times[-1]
    return {"value": value, "time_s": min(times), "peak_mib": peak_mib}


def measure(impl: str, n: int, bins: int, threads: int, outlier: bool = False) -> dict:
    cell = [impl, str(n), str(bins), str(int(outlier))]
    out = subprocess.run(
        [sys.executable, __file__, "--threads", str(threads), "--cell", *cell],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(threads: int) -> None:
    print(
        f"CDF loss forward + backward, torch {torch.__version__}, {threads} thread(s) of "
        f"{os.cpu_count()} cores, float32, one predicted step (T = 1), β = {BETA}, "
        f"bin_step = {BIN_STEP}, temperature = {TEMPERATURE}"
    )
    print("memory: peak RSS rise (VmHWM) in a fresh subprocess per cell; time: best of repeats")
    header = (
        f"{'distances':>9} {'bins':>9} {'ours ms':>9} {'ours MiB':>9} "
        f"{'dense ms':>10} {'dense MiB':>10} {'speedup':>9} {'|Δ value|':>10}"
    )
    print(header)
    print("-" * len(header))
    results = {}
    for n in DISTANCES:
        for bins in BINS:
            ours = measure("ours", n, bins, threads)
            dense = measure("dense", n, bins, threads) if n * bins <= DENSE_MAX_ELEMS else None
            results[n, bins] = ours, dense
            line = f"{n:>9} {bins:>9} {ours['time_s'] * 1e3:>9.1f} {ours['peak_mib']:>9.1f} "
            if dense is None:
                line += f"{'skipped':>10} {'skipped':>10} {'-':>9} {'-':>10}"
            else:
                speedup = dense["time_s"] / ours["time_s"]
                diff = abs(dense["value"] - ours["value"])
                line += (
                    f"{dense['time_s'] * 1e3:>10.1f} {dense['peak_mib']:>10.1f} "
                    f"{speedup:>8.0f}× {diff:>10.1e}"
                )
            print(line, flush=True)
    for n in DISTANCES:
        ours = measure("ours", n, OUTLIER_BASE_BINS, threads, outlier=True)
        print(
            f"{n:>9} {'10¹⁰ †':>9} {ours['time_s'] * 1e3:>9.1f} {ours['peak_mib']:>9.1f} "
            f"{'skipped':>10} {'skipped':>10} {'-':>9} {'-':>10}",
            flush=True,
        )
    print(
        f"† one distance at D = {OUTLIER_D:.0e}, the others spanning {OUTLIER_BASE_BINS} bins; "
        "only the kernel windows' bins are materialised"
    )

    ours, dense = results[4096, 10**5]
    print("\ntargets (spec.md, 'Speed and memory targets') beside the measured figures:")
    print(
        f"  ≥ 50× dense at 4,096 distances and 10⁵ bins, same value within 1e-6: "
        f"{dense['time_s'] / ours['time_s']:.0f}×, |Δ value| = "
        f"{abs(dense['value'] - ours['value']):.1e}"
    )
    mem = ", ".join(f"{results[n, 10**6][0]['peak_mib']:.0f} MiB at {n}" for n in DISTANCES)
    print(f"  10⁶ bins under 1 GB: {mem} distances")
    options_table()


def options_table(scenes: int = 128, peds: int = 8, steps: int = 12) -> None:
    """``loss.grid`` × ``loss.pooling`` on one DSTIGCN-sized optimiser step (best of 5)."""
    gen = torch.Generator().manual_seed(0)
    gauss = Gaussian2D.from_raw(torch.randn(scenes, peds, steps, 5, generator=gen) * 0.5)
    target = gauss.mean + torch.randn(scenes, peds, steps, 2, generator=gen)
    mask = torch.rand(scenes, peds, steps, generator=gen) < 0.8
    print(
        f"\nloss options, forward + backward of {int(mask.sum())} distances "
        f"({scenes} scenes × ≤ {peds} pedestrians × {steps} steps, float32):"
    )
    for grid in ("paper", "level"):
        for pooling in ("batch", "scene"):
            loss_fn = CDFLoss(beta=BETA, grid=grid, pooling=pooling)
            times = []
            for _ in range(5):
                m, c = gauss.mean.clone().requires_grad_(), gauss.cov.clone().requires_grad_()
                t0 = time.perf_counter()
                loss_fn(m, c, target, mask).backward()
                times.append(time.perf_counter() - t0)
            print(f"  grid={grid:<5} pooling={pooling:<5} {min(times) * 1e3:7.1f} ms")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument(
        "--cell", nargs=4, metavar=("IMPL", "N", "BINS", "OUTLIER"), help=argparse.SUPPRESS
    )
    args = parser.parse_args()
    if args.cell:
        impl, n, bins, outlier = args.cell
        print(json.dumps(run_cell(impl, int(n), int(bins), outlier == "1", args.threads)))
    else:
        main(args.threads)
