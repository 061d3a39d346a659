"""Inference latency per architecture, scene batches against one scene at a time, and the
vectorised social pooling of SLSTM against a per-pedestrian loop, on real scenes.

``python benchmarks/bench_models.py [--dataset zara] [--scenes 100] [--threads 1]``; reads
CALIBRATION_DATA (or data/eth_ucy) and uses the in-distribution test part. Models are freshly
initialised (seed 0) in eval mode under ``torch.no_grad``; inputs are built before timing, so
times are forwards only. Each timing is the best of ``--repeats`` runs, to damp the noise of a
shared machine.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import torch
from torch import Tensor

from calibration.data.datamodule import SceneDataset, collate_scenes
from calibration.data.splits import build_split
from calibration.models import ARCHITECTURES, build_model
from calibration.models.social_lstm import neighbours, occupancy


def best_time(repeats: int, fn, *args) -> float:
    """Best wall time in seconds of ``repeats`` calls of ``fn(*args)``."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best


def forwards(model, batches: list) -> list[Tensor]:
    return [model(b.obs, b.mask) for b in batches]


def social_tensor(
    pos: Tensor, hidden: Tensor, mask: Tensor, grid_size: int = 4, neighborhood: float = 8.0
) -> Tensor:
    """The model's social tensor ``[B, N, G² · H]``: hidden states ``[B, N, H]`` summed by grid
    cell through the occupancy grids of :func:`calibration.models.social_lstm.occupancy`."""
    n = pos.shape[-2]
    grids = occupancy(pos, neighbours(mask), grid_size, neighborhood)
    pooled = torch.einsum("bijc,bjh->bich", grids.unflatten(-1, (n, grid_size**2)), hidden)
    return pooled.flatten(2)


def loop_social_tensor(
    pos: Tensor, hidden: Tensor, mask: Tensor, grid_size: int = 4, neighborhood: float = 8.0
) -> Tensor:
    """``social_tensor`` as a plain loop over scenes, pedestrians and their neighbours."""
    b_size, n, h_size = hidden.shape
    grid = hidden.new_zeros(b_size, n, grid_size * grid_size, h_size)
    coords, real = pos.tolist(), mask.tolist()
    for b in range(b_size):
        for i in range(n):
            if not real[b][i]:
                continue
            xi, yi = coords[b][i]
            for j in range(n):
                if j == i or not real[b][j]:
                    continue
                rx = coords[b][j][0] - xi + neighborhood / 2
                ry = coords[b][j][1] - yi + neighborhood / 2
                if not (0 <= rx < neighborhood and 0 <= ry < neighborhood):
                    continue
                cx = math.floor(rx / neighborhood * grid_size)
                cy = math.floor(ry / neighborhood * grid_size)
                if 0 <= cx < grid_size and 0 <= cy < grid_size:
                    grid[b, i, cx + cy * grid_size] += hidden[b, j]
    return grid.flatten(2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--dataset", default="zara")
    parser.add_argument("--scenes", type=int, default=100, help="first scenes of the test part")
    parser.add_argument("--batch-size", type=int, default=64, help="scenes per padded batch")
    parser.add_argument("--repeats", type=int, default=3, help="timings keep the best of these")
    parser.add_argument("--pool-batches", type=int, default=4, help="batches for the pooling test")
    parser.add_argument("--hidden", type=int, default=128, help="hidden size for the pooling test")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args()
    data_dir = os.environ.get("CALIBRATION_DATA", "data/eth_ucy")
    torch.set_num_threads(args.threads)
    noise = f"{torch.get_num_threads()} threads, best of {args.repeats}; shared machine, noisy"

    test = SceneDataset(build_split(data_dir, args.dataset, "in_distribution")["test"])
    items = [test[s] for s in range(min(args.scenes, len(test)))]
    singles = [collate_scenes([item]) for item in items]
    batches = [
        collate_scenes(items[i : i + args.batch_size])
        for i in range(0, len(items), args.batch_size)
    ]
    sizes = [len(p) for _, p, _ in items]
    print(
        f"{args.dataset} in-distribution test: first {len(items)} scenes, "
        f"{sum(sizes)} pedestrians, {min(sizes)}–{max(sizes)} per scene"
    )

    latency, batching = [], []
    with torch.no_grad():
        for name in ARCHITECTURES:
            torch.manual_seed(0)
            model = build_model(name).eval()
            forwards(model, singles)  # warm-up
            per_scene = [1e3 * best_time(args.repeats, forwards, model, [s]) for s in singles]
            q = statistics.quantiles(per_scene, n=20)
            latency.append((name, statistics.median(per_scene), q[-1]))
            t_single = best_time(args.repeats, forwards, model, singles)
            t_batch = best_time(args.repeats, forwards, model, batches)
            out = forwards(model, batches)
            batched = torch.cat([o[b.mask] for o, b in zip(out, batches, strict=True)])
            one = torch.cat([o[0] for o in forwards(model, singles)])
            diff = (batched - one).abs().max().item()
            batching.append((name, t_single, t_batch, diff))

    print(f"\n1. inference latency of one forward on one scene, eval, no_grad, ms ({noise})")
    print(f"  {'model':14s} {'median':>8s} {'p95':>8s}")
    for name, med, p95 in latency:
        print(f"  {name:14s} {med:8.2f} {p95:8.2f}")

    print(
        f"\n2. all {len(items)} scenes as padded batches of {args.batch_size} against one "
        f"forward per scene, wall s ({noise}); max |Δ| over real pedestrians' raw outputs"
    )
    print(f"  {'model':14s} {'one/scene':>10s} {'batched':>10s} {'speed-up':>9s} {'max |Δ|':>9s}")
    for name, t_single, t_batch, diff in batching:
        print(
            f"  {name:14s} {t_single:10.3f} {t_batch:10.3f} {t_single / t_batch:8.1f}× {diff:9.1e}"
        )

    all_items = [test[s] for s in range(len(test))]
    pool = [
        collate_scenes(all_items[i : i + args.batch_size])
        for i in range(0, len(all_items) - args.batch_size + 1, args.batch_size)
    ][: args.pool_batches]
    print(
        f"\n3. social pooling (4×4 grid, 8 m, hidden {args.hidden}) at the last observed "
        f"positions of batches of {args.batch_size} scenes: social_tensor against a Python "
        f"loop over scenes and pedestrians, ms ({noise})"
    )
    print(
        f"  {'batch':>5s} {'N':>3s} {'peds':>5s} {'social_tensor':>14s} {'loop':>10s} "
        f"{'speed-up':>9s} {'max |Δ|':>9s}"
    )
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for k, batch in enumerate(pool):
            pos, mask = batch.obs[:, :, -1], batch.mask
            hidden = torch.randn(*mask.shape, args.hidden, generator=gen)
            fast, slow = social_tensor(pos, hidden, mask), loop_social_tensor(pos, hidden, mask)
            diff = (fast - slow).abs().max().item()
            assert diff <= 1e-5, f"social_tensor and the loop differ by {diff}"
            t_fast = 1e3 * best_time(5 * args.repeats, social_tensor, pos, hidden, mask)
            t_slow = 1e3 * best_time(args.repeats, loop_social_tensor, pos, hidden, mask)
            print(
                f"  {k:5d} {mask.shape[1]:3d} {int(mask.sum()):5d} {t_fast:14.3f} "
                f"{t_slow:10.1f} {t_slow / t_fast:8.0f}× {diff:9.1e}"
            )


if __name__ == "__main__":
    main()
