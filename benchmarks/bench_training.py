"""Training throughput per architecture and split-building time, beside the spec's anchors.

``python benchmarks/bench_training.py [--seconds 8] [--dataset zara]``; reads CALIBRATION_DATA
(or data/eth_ucy). Throughput = pedestrian-sequences (and scenes) per second of
forward + NLL (position space) + backward + Adam step, on batches of whole training scenes.
"""

from __future__ import annotations

import argparse
import os
import time

import torch

from calibration.data.datamodule import scene_loader
from calibration.data.splits import build_split
from calibration.gaussian import Gaussian2D
from calibration.losses import NLLLoss
from calibration.models import ARCHITECTURES, build_model

ANCHORS = {
    "social_stgcnn": "original loop 6,100–6,500 seq/s (600 graphs/s); target ≥ 65,000 seq/s",
}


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
    args = parser.parse_args()
    data_dir = os.environ.get("CALIBRATION_DATA", "data/eth_ucy")
    torch.set_num_threads(args.threads)

    print(
        "split building (all windows of train/val/test; anchor: original 183–201 s for eth "
        "train windows + graphs; target ≤ 5 s)"
    )
    for dataset in ("eth", "hotel", "univ", "zara"):
        for split in ("in_distribution", "leave_one_out"):
            t0 = time.perf_counter()
            parts = build_split(data_dir, dataset, split)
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


if __name__ == "__main__":
    main()
