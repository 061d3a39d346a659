"""Checkpoints scored on the test part of each in-distribution reading (``split.unit``).

    python benchmarks/split_reading_scores.py CKPT [CKPT ...] [--dataset eth]

Each checkpoint (its own reading in ``meta.data.unit``, default ``frames``) is scored as its
own evaluation scores it (position space, 20 samples, its seed) on the test windows of every
reading the dataset allows, so a training reading's effect can be told from its test set's.
``shares``: how many of those test windows share a frame with a window of the checkpoint's
own training or validation part (a score there is not held out). Prints CSV. Needs
CALIBRATION_DATA.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch

from calibration.core.config import compose_config
from calibration.data.datasets import scene_file, scenes_of
from calibration.data.splits import UNITS, in_distribution_parts, reading_problem
from calibration.data.tracks import read_tracks
from calibration.data.windows import SEQ_LEN, SceneSet
from calibration.forecasting.forecaster import load_forecaster
from calibration.forecasting.scorecard import PAPER_SAMPLES, scoring_reading
from calibration.forecasting.scoring import score


def frame_spans(scenes: SceneSet, frames: dict[str, np.ndarray]) -> np.ndarray:
    """``[S, 2]`` first and last frame of each window (``frames``: each file's sorted frames)."""
    last = [
        frames[s][np.searchsorted(frames[s], f) + SEQ_LEN - 1]
        for s, f in zip(scenes.sources, scenes.start_frames, strict=True)
    ]
    return np.stack([scenes.start_frames, np.array(last, dtype=np.int64)], axis=1)


def shared(test: SceneSet, seen: SceneSet, frames: dict[str, np.ndarray]) -> int:
    """Test windows sharing a frame of the same file with a window of ``seen``."""
    a, b = frame_spans(test, frames), frame_spans(seen, frames)
    same = test.sources[:, None] == seen.sources[None, :]
    overlap = (a[:, None, 0] <= b[None, :, 1]) & (b[None, :, 0] <= a[:, None, 1])
    return int((same & overlap).any(1).sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--dataset", default="eth")
    args = parser.parse_args()
    torch.set_num_threads(1)
    data_dir = os.environ.get("CALIBRATION_DATA", "data/eth_ucy")
    reading = scoring_reading(compose_config("evaluate", []), PAPER_SAMPLES)
    parts = {u: in_distribution_parts(data_dir, args.dataset, u) for u in UNITS}
    usable = [u for u in UNITS if reading_problem(parts[u], args.dataset, u) is None]
    frames = {
        s: np.unique(read_tracks(scene_file(data_dir, s))[:, 0]) for s in scenes_of(args.dataset)
    }
    print(
        "checkpoint,trained_on,seed,test_on,windows,shares,ade,mean_abs_desv,desv_1,desv_2,desv_3"
    )
    for path in args.checkpoints:
        module = load_forecaster(path)
        meta = module.hparams.meta
        trained = meta["data"].get("unit", "frames")
        seen = SceneSet.concat([parts[trained]["train"], parts[trained]["val"]])
        for unit in usable:
            test = parts[unit]["test"]
            m, _ = score(module, test, reading, 64, PAPER_SAMPLES, meta["seed"])
            print(
                f"{path},{trained},{meta['seed']},{unit},{len(test)},{shared(test, seen, frames)},"
                f"{m['test/ade']:.3f},{m['test/mean_abs_desv']:.3f},{m['test/desv_1']:+.3f},"
                f"{m['test/desv_2']:+.3f},{m['test/desv_3']:+.3f}"
            )


if __name__ == "__main__":
    main()
