"""Splits: temporal cuts (in-distribution) and leave-one-out, as scene windows."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calibration.data.datasets import (
    EXTRA_SCENES,
    FIVE_SPLITS,
    PAPER_DATASETS,
    scene_file,
    scenes_of,
)
from calibration.data.tracks import DataFileError, read_tracks
from calibration.data.windows import SceneSet, build_windows


def temporal_parts(
    tracks: np.ndarray, cut: float = 0.7, val_share: float = 0.1
) -> dict[str, np.ndarray]:
    """Cut one scene's tracks ``[M, 4]`` by frame into train / val / test parts.

    The sorted unique frames are cut at ``cut``: test = the last ``1 - cut``; of the first
    part, the last ``val_share`` is validation and the rest training. Windows are built
    within each part, so no window crosses a cut.
    """
    if not 0.0 < cut < 1.0 or not 0.0 <= val_share < 1.0:
        raise ValueError(f"split cut={cut} must lie in (0, 1) and val_share={val_share} in [0, 1).")
    frames = np.unique(tracks[:, 0])
    n_test_start = int(round(cut * len(frames)))
    n_val_start = int(round((1.0 - val_share) * n_test_start))
    edges = {
        "train": (frames[0], frames[n_val_start - 1] if n_val_start else frames[0] - 1),
        "val": (
            frames[n_val_start] if n_val_start < n_test_start else np.inf,
            frames[n_test_start - 1],
        ),
        "test": (frames[n_test_start], frames[-1]),
    }
    return {
        part: tracks[(tracks[:, 0] >= lo) & (tracks[:, 0] <= hi)]
        for part, (lo, hi) in edges.items()
    }


SPLITS = ("in_distribution", "leave_one_out")


def build_split(
    data_dir: str | Path,
    dataset: str,
    split: str = "in_distribution",
    cut: float = 0.7,
    val_share: float = 0.1,
    min_peds: int = 2,
    use_extras: bool = False,
) -> dict[str, SceneSet]:
    """Train / val / test scene windows of ``dataset`` under ``split``.

    - ``in_distribution``: every scene file of the dataset is cut in time
      (:func:`temporal_parts`); ``use_extras`` is ignored (the extras belong to no dataset).
    - ``leave_one_out``: test = the dataset's whole files; train / val = the ``train/`` and
      ``val/`` parts of every other scene of the protocol (the paper's four datasets, or the
      conventional five splits when ``dataset`` is ``zara1`` / ``zara2``), plus the extra
      scenes when ``use_extras``.
    """
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise DataFileError(
            f"data folder {data_dir} does not exist; run `make data`, or set CALIBRATION_DATA "
            "(or paths.data_dir=...) to a folder holding all_data/, train/ and val/."
        )
    held_out = scenes_of(dataset)
    if split == "in_distribution":
        parts: dict[str, list[SceneSet]] = {"train": [], "val": [], "test": []}
        for scene in held_out:
            tracks = read_tracks(scene_file(data_dir, scene))
            for part, rows in temporal_parts(tracks, cut, val_share).items():
                parts[part].append(build_windows(rows, scene, min_peds=min_peds))
        return {part: SceneSet.concat(sets) for part, sets in parts.items()}
    if split == "leave_one_out":
        universe = FIVE_SPLITS if dataset in ("zara1", "zara2") else PAPER_DATASETS
        others = [s for d in universe for s in scenes_of(d) if s not in held_out]
        others += list(EXTRA_SCENES) if use_extras else []
        out = {
            part: SceneSet.concat(
                [
                    build_windows(read_tracks(scene_file(data_dir, s, part)), s, min_peds=min_peds)
                    for s in others
                ]
            )
            for part in ("train", "val")
        }
        out["test"] = SceneSet.concat(
            [
                build_windows(read_tracks(scene_file(data_dir, s)), s, min_peds=min_peds)
                for s in held_out
            ]
        )
        return out
    raise ValueError(f"unknown split {split!r}; choose one of {list(SPLITS)} (split=<name>).")
