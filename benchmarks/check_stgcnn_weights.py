"""Score the published Social-STGCNN weights on the five leave-one-out test splits.

Builds the test windows itself, as the original loader does: per scene file, windows of
8 observed + 12 predicted frames over the sorted unique frames, stride one frame; a pedestrian
counts if present in all 20 frames; a window needs at least 2 of them; pedestrians in
ascending id order. Runs :class:`SocialSTGCNN` scene by scene in eval mode, draws 20 i.i.d.
samples of each step's displacement Gaussian per pedestrian, cumulates them from the last
observed position, and averages over pedestrians the per-pedestrian minimum ADE and,
separately, minimum FDE. Prints our figures beside what the original code gives with the
same weights (the README beside the published weights).

Usage: ``CALIBRATION_DATA=<folder holding all_data/> python benchmarks/check_stgcnn_weights.py
--weights <folder of eth.pth … zara2.pth> [--seeds 3]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from calibration import OBS_LEN, PRED_LEN
from calibration.core.gaussian import Gaussian2D
from calibration.data.tracks import read_tracks
from calibration.models.social_stgcnn import SocialSTGCNN
from calibration.models.weights import load_published_weights

SPLITS = {
    "eth": ("biwi_eth",),
    "hotel": ("biwi_hotel",),
    "univ": ("students001", "students003"),
    "zara1": ("crowds_zara01",),
    "zara2": ("crowds_zara02",),
}
#: The original code's figures with these weights here (ADE range, FDE range).
ORIGINAL = {
    "eth": ("0.725–0.737", "1.205–1.231"),
    "hotel": ("0.407", "0.664"),
    "univ": ("0.489", "0.911"),
    "zara1": ("0.331–0.335", "0.519–0.521"),
    "zara2": ("0.304", "0.483"),
}
SEQ_LEN = OBS_LEN + PRED_LEN


def scene_windows(tracks: np.ndarray, min_peds: int = 2) -> list[np.ndarray]:
    """Windows ``[n, 20, 2]`` of one scene's tracks ``[M, 4]`` (frame, ped, x, y)."""
    frames, frame_idx = np.unique(tracks[:, 0], return_inverse=True)
    peds, ped_idx = np.unique(tracks[:, 1], return_inverse=True)
    grid = np.full((len(frames), len(peds), 2), np.nan)
    grid[frame_idx, ped_idx] = tracks[:, 2:4]
    present = ~np.isnan(grid[..., 0])
    windows = []
    for start in range(len(frames) - SEQ_LEN + 1):
        full = present[start : start + SEQ_LEN].all(0)
        if full.sum() >= min_peds:
            windows.append(grid[start : start + SEQ_LEN, full].transpose(1, 0, 2))
    return windows


@torch.no_grad()
def predict(model: SocialSTGCNN, windows: list[np.ndarray]) -> list[tuple[Tensor, ...]]:
    """Per window: last observed positions ``[n, 2]``, future ``[n, 12, 2]``, raw ``[n, 12, 5]``."""
    out = []
    for window in windows:
        seq = torch.as_tensor(window, dtype=torch.float32)[None]  # [1, n, 20, 2]
        raw = model(seq[:, :, :OBS_LEN], torch.ones(seq.shape[:2], dtype=torch.bool))[0]
        out.append((seq[0, :, OBS_LEN - 1], seq[0, :, OBS_LEN:], raw))
    return out


def best_of_20(
    predictions: list[tuple[Tensor, ...]], generator: torch.Generator
) -> tuple[float, float, int]:
    """Mean over pedestrians of min-over-20-samples ADE and FDE; and the pedestrian count."""
    ades, fdes = [], []
    for last, future, raw in predictions:
        steps = Gaussian2D.from_raw(raw).sample(20, generator=generator)  # [20, n, 12, 2]
        paths = last[None, :, None] + steps.cumsum(2)
        err = torch.linalg.vector_norm(paths - future, dim=-1)  # [20, n, 12]
        ades.append(err.mean(-1).min(0).values)
        fdes.append(err[..., -1].min(0).values)
    ade, fde = torch.cat(ades), torch.cat(fdes)
    return ade.mean().item(), fde.mean().item(), len(ade)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--weights", type=Path, required=True, help="folder of the published {split}.pth files"
    )
    parser.add_argument("--seeds", type=int, default=3, help="sampling seeds to report")
    args = parser.parse_args()
    data = os.environ.get("CALIBRATION_DATA")
    if not data:
        sys.exit(
            "CALIBRATION_DATA is not set; point it at the ETH/UCY folder that holds all_data/ "
            "(e.g. CALIBRATION_DATA=/path/to/eth_ucy)."
        )
    print(
        f"{'split':6} {'windows':>7} {'peds':>6}  {'ADE / FDE (ours, per seed)':34}  original code"
    )
    for split, scenes in SPLITS.items():
        start = time.perf_counter()
        windows = [
            w
            for s in scenes
            for w in scene_windows(read_tracks(Path(data) / "all_data" / f"{s}.txt"))
        ]
        model = load_published_weights(SocialSTGCNN(), args.weights / f"{split}.pth").eval()
        predictions = predict(model, windows)
        scores = []
        for seed in range(args.seeds):
            ade, fde, peds = best_of_20(predictions, torch.Generator().manual_seed(seed))
            scores.append(f"{ade:.3f}/{fde:.3f}")
        ours = "  ".join(scores)
        ref = "/".join(ORIGINAL[split])
        print(
            f"{split:6} {len(windows):7d} {peds:6d}  {ours:34}  {ref}"
            f"   ({time.perf_counter() - start:.1f} s)"
        )


if __name__ == "__main__":
    main()
