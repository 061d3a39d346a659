"""A small deterministic ETH/UCY tree, so the fast tier runs every code path without the data.

Same layout and file names as the real copy (``all_data/<scene>.txt`` whole,
``train/<scene>_train.txt`` / ``val/<scene>_val.txt`` a temporal cut at 80 % of the frames),
every scene of :data:`calibration.data.datasets.DATASETS` and the extras. Each scene has
``FRAMES`` annotated frames 10 apart; pedestrians enter at a rate that swells and ebbs (so
windows hold from 2 to about 10 of them) and each walks 25–60 frames along a gently curving
line across a 12 m × 8 m area: enough for the in-distribution parts (train / val / test,
20-frame windows), leave-one-out, size-bucketed batches and the planner's 40-frame scenarios.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from calibration.data.datasets import DATASETS, EXTRA_SCENES

FRAMES = 300  # 0.7 · 0.1 · 300 = 21 validation frames ≥ one 20-frame window
TRAIN_SHARE = 0.8  # the conventional train/ · val/ cut of each scene

SCENES: tuple[str, ...] = tuple(dict.fromkeys(s for v in DATASETS.values() for s in v)) + tuple(
    EXTRA_SCENES
)


def scene_tracks(index: int) -> np.ndarray:
    """Tracks ``[M, 4]`` (frame, pedestrian, x, y) of synthetic scene ``index``, sorted."""
    rng = np.random.default_rng(index)
    rows = []
    first, ped = -30, 0
    while first < FRAMES:
        ped += 1
        first += int(rng.integers(2, 6) if np.sin(first / 25.0) > 0 else rng.integers(8, 16))
        lifetime = int(rng.integers(25, 61))
        start = rng.uniform([0.0, 0.0], [2.0, 8.0])
        if ped % 2:  # every other pedestrian walks right to left
            start[0] = 12.0 - start[0]
        speed = rng.uniform(0.3, 0.5) * (-1 if ped % 2 else 1)  # metres per frame (0.4 s)
        heading = rng.uniform(-0.3, 0.3)
        curve = rng.uniform(-0.01, 0.01)
        for age in range(lifetime):
            frame = first + age
            if not 0 <= frame < FRAMES:
                continue
            angle = heading + curve * age
            x = start[0] + speed * age * np.cos(angle) + rng.normal(0, 0.02)
            y = start[1] + abs(speed) * age * np.sin(angle) + rng.normal(0, 0.02)
            rows.append((10.0 * frame, float(ped), round(x, 2), round(y, 2)))
    tracks = np.array(rows)
    return tracks[np.lexsort((tracks[:, 1], tracks[:, 0]))]


def _write(path: Path, tracks: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = (f"{f:g}\t{p:.1f}\t{x:.2f}\t{y:.2f}" for f, p, x, y in tracks)
    path.write_text("\n".join(lines) + "\n")


def write_tree(root: Path) -> Path:
    """Write the synthetic tree under ``root`` (a data root for ``paths.data_dir``)."""
    for index, scene in enumerate(SCENES):
        tracks = scene_tracks(index)
        cut = 10.0 * round(TRAIN_SHARE * FRAMES)
        _write(root / "all_data" / f"{scene}.txt", tracks)
        _write(root / "train" / f"{scene}_train.txt", tracks[tracks[:, 0] < cut])
        _write(root / "val" / f"{scene}_val.txt", tracks[tracks[:, 0] >= cut])
    return root


def run_row(loss: str, seed: str, dataset: str = "eth", **columns) -> dict:
    """A usable in-distribution VLSTM row of the report's runs frame (``load_runs``), with
    ``columns`` (its planner folders, predictions, ...) added."""
    return {
        "run_id": f"{loss}-{dataset}-{seed}",
        "arch": "vlstm",
        "loss": loss,
        "dataset": dataset,
        "split": "in_distribution",
        "seed": seed,
        **columns,
    }


def run_module(module: str, args: list[str], env: dict, cwd: Path) -> subprocess.CompletedProcess:
    """``python -m <module> <args>`` in ``cwd`` with ``env``, its output captured as text."""
    command = [sys.executable, "-m", module, *args]
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True)
