"""Time best-of-20 scoring + ΔESV of a UNIV-test-sized set (synthetic) against the spec anchor.

Run: ``.venv/bin/python benchmarks/bench_metrics.py [--device cpu|cuda] [--repeats 3]``.
The data are 24,334 pedestrian-sequences × 12 steps, padded into windows of up to 8
pedestrians and fed in batches of 64 windows, as a test loop would.
"""

from __future__ import annotations

import argparse
import time

import torch

from calibration.core.gaussian import Gaussian2D
from calibration.metrics import BestOfN, DeltaESV

SEQUENCES = 24_334
PRED_LEN = 12
MAX_PEDS = 8
BATCH_WINDOWS = 64
ANCHOR_S = 213.0  # original Social-STGCNN code, UNIV test split, best-of-20, 2 cores
TARGET_S = 10.0


def synthetic_batches(device: torch.device, seed: int = 0) -> list[tuple[torch.Tensor, ...]]:
    """Batches ``(disp_mean, disp_cov, origin, target, mask)`` holding SEQUENCES pedestrians."""
    g = torch.Generator().manual_seed(seed)
    counts = torch.randint(2, MAX_PEDS + 1, (SEQUENCES,), generator=g)
    counts = counts[: int((counts.cumsum(0) < SEQUENCES).sum()) + 1]
    counts[-1] -= int(counts.sum()) - SEQUENCES
    windows = len(counts)
    mask = torch.arange(MAX_PEDS) < counts[:, None]  # [W, N]
    shape = (windows, MAX_PEDS, PRED_LEN)
    raw = torch.randn((*shape, 5), generator=g) * torch.tensor([0.3, 0.3, 0.5, 0.5, 0.5])
    raw[..., 2:4] -= 2.5
    disp = Gaussian2D.from_raw(raw)
    origin = torch.randn((windows, MAX_PEDS, 2), generator=g) * 5
    target = disp.cumulate(origin, dim=-1).mean + torch.randn((*shape, 2), generator=g) * 0.3
    tensors = [t.to(device) for t in (disp.mean, disp.cov, origin, target, mask)]
    return [
        tuple(t[i : i + BATCH_WINDOWS] for t in tensors) for i in range(0, windows, BATCH_WINDOWS)
    ]


def score(batches: list[tuple[torch.Tensor, ...]], device: torch.device) -> tuple[float, dict]:
    """Seconds to score all batches with best-of-20 and position-space ΔESV, and the results."""
    bon = BestOfN(n=20, generator=0).to(device)
    esv = DeltaESV().to(device)
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for disp_mean, disp_cov, origin, target, mask in batches:
        bon.update(disp_mean, disp_cov, origin, target, mask)
        pos = Gaussian2D(disp_mean, disp_cov).cumulate(origin, dim=-1)
        esv.update(pos.mean, pos.cov, target, mask[..., None].expand(-1, -1, PRED_LEN))
    results = {k: float(v) for k, v in {**bon.compute(), **esv.compute()}.items()}
    return time.perf_counter() - start, results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    device = torch.device(args.device)
    batches = synthetic_batches(device)
    score(batches[:2], device)  # warm-up
    times = []
    for _ in range(args.repeats):
        seconds, results = score(batches, device)
        times.append(seconds)
    best = min(times)
    print(
        f"best-of-20 + ΔESV, {SEQUENCES:,} pedestrian-sequences × {PRED_LEN} steps "
        f"({len(batches)} batches, {device}, {torch.get_num_threads()} threads): "
        f"{best:.2f} s (best of {args.repeats}; all: {', '.join(f'{t:.2f}' for t in times)})"
    )
    print(
        f"  anchor: original code {ANCHOR_S:.0f} s for the UNIV test split; target ≤ "
        f"{TARGET_S:.0f} s → {'met' if best <= TARGET_S else 'MISSED'}, "
        f"{ANCHOR_S / best:.0f}× the anchor"
    )
    print("  values: " + ", ".join(f"{k}={v:.4f}" for k, v in results.items()))


if __name__ == "__main__":
    main()
