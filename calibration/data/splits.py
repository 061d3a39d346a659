"""Splits: temporal cuts (in-distribution) and leave-one-out, as scene windows.

The in-distribution cut has three readings (``split.unit``), each per scene file, train =
the first ``cut`` share of its unit (the last ``val_share`` of those: validation), test = the
rest:

- ``frames`` (default): the file's frames are cut (:func:`temporal_parts`); windows are built
  within each part, so the windows that would cross a cut are lost.
- ``windows``: the windows of the whole file, in time order (by first frame), are cut; a
  test window that shares a frame with a training or validation window (a straddler) is
  dropped, so test shares no frame with them. Validation windows are kept as cut: they may
  share frames with training windows (validation only picks the epoch).
- ``pedestrians``: the pedestrians counted in some window of the whole file, in order of
  first appearance (first frame, then id), are cut; a window belongs to the latest part of
  its pedestrians (train < val < test), and one mixing test with training or validation
  pedestrians is dropped, so no test pedestrian is in a training or validation window.
  Validation windows may hold training pedestrians too (validation only picks the epoch).

A ``windows`` / ``pedestrians`` reading is refused when it leaves fewer than
``MIN_TRAIN_WINDOWS`` training or ``MIN_VAL_WINDOWS`` validation windows.

``validation`` (the config's ``train.validation``) says what the validation part is for:
``best`` (default) keeps it apart, to choose the epoch; ``none`` gives its windows to training
(:func:`without_validation`), so the cut, the test part and the windows stay those of
``best``, and only their role changes (``val_share=0`` would instead rebuild the windows
that cross the former train / validation cut, and make another split).
"""

from __future__ import annotations

import math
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
from calibration.data.windows import SEQ_LEN, SceneSet, build_windows

UNITS = ("frames", "windows", "pedestrians")
PARTS = ("train", "val", "test")
VALIDATIONS = ("best", "none")
MIN_TRAIN_WINDOWS = 10
#: ⌈1 / p_col⌉ at the planner's p_col = 0.2 (``planning.config.PlannerConfig``): split
#: conformal's fewest calibration windows (``forecasting.posthoc.conformal_rank``)
MIN_VAL_WINDOWS = math.ceil(1 / 0.2)


def cut_points(n: int, cut: float, val_share: float) -> tuple[int, int]:
    """``(first validation, first test)`` index of ``n`` ordered units cut at ``cut``."""
    if not 0.0 < cut < 1.0 or not 0.0 <= val_share < 1.0:
        raise ValueError(f"split cut={cut} must lie in (0, 1) and val_share={val_share} in [0, 1).")
    n_test_start = int(round(cut * n))
    return int(round((1.0 - val_share) * n_test_start)), n_test_start


def temporal_parts(
    tracks: np.ndarray, cut: float = 0.7, val_share: float = 0.1
) -> dict[str, np.ndarray]:
    """Cut one scene's tracks ``[M, 4]`` by frame into train / val / test parts.

    The sorted unique frames are cut at ``cut``: test = the last ``1 - cut``; of the first
    part, the last ``val_share`` is validation and the rest training. Windows are built
    within each part, so no window crosses a cut.
    """
    frames = np.unique(tracks[:, 0])
    n_val_start, n_test_start = cut_points(len(frames), cut, val_share)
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


def window_parts(
    tracks: np.ndarray, source: str, cut: float = 0.7, val_share: float = 0.1, min_peds: int = 2
) -> dict[str, SceneSet]:
    """The ``windows`` reading of one scene's tracks ``[M, 4]`` (see the module docstring)."""
    scenes = build_windows(tracks, source, min_peds=min_peds)
    frames = np.unique(tracks[:, 0])
    last = frames[np.searchsorted(frames, scenes.start_frames) + SEQ_LEN - 1]  # [S]
    n_val, n_test = cut_points(len(scenes), cut, val_share)
    part = np.searchsorted([n_val, n_test], np.arange(len(scenes)), side="right")  # [S]
    before = last[:n_test].max() if n_test else -np.inf  # the training share's last frame
    keep = (part < 2) | (scenes.start_frames > before)
    return {name: scenes.select(keep & (part == i)) for i, name in enumerate(PARTS)}


def pedestrian_parts(
    tracks: np.ndarray, source: str, cut: float = 0.7, val_share: float = 0.1, min_peds: int = 2
) -> dict[str, SceneSet]:
    """The ``pedestrians`` reading of one scene's tracks ``[M, 4]`` (see the module
    docstring)."""
    scenes = build_windows(tracks, source, min_peds=min_peds)
    counted = np.unique(scenes.ped_ids)
    first = np.array([tracks[tracks[:, 1] == p, 0].min() for p in counted])
    order = counted[np.lexsort((counted, first))]
    n_val, n_test = cut_points(len(order), cut, val_share)
    ped_part = np.searchsorted([n_val, n_test], np.arange(len(order)), side="right")
    row_part = ped_part[np.argsort(order)][np.searchsorted(counted, scenes.ped_ids)]  # [P]
    lo = np.minimum.reduceat(row_part, scenes.ptr[:-1]) if len(scenes) else row_part
    part = np.maximum.reduceat(row_part, scenes.ptr[:-1]) if len(scenes) else row_part
    keep = (part < 2) | (lo == 2)  # a window mixing test and training pedestrians: dropped
    return {name: scenes.select(keep & (part == i)) for i, name in enumerate(PARTS)}


def in_distribution_parts(
    data_dir: str | Path,
    dataset: str,
    unit: str = "frames",
    cut: float = 0.7,
    val_share: float = 0.1,
    min_peds: int = 2,
) -> dict[str, SceneSet]:
    """Train / val / test windows of ``dataset``'s files cut under ``unit`` (no refusal)."""
    parts: dict[str, list[SceneSet]] = {part: [] for part in PARTS}
    for scene in scenes_of(dataset):
        tracks = read_tracks(scene_file(Path(data_dir), scene))
        if unit == "frames":
            cut_up = {
                part: build_windows(rows, scene, min_peds=min_peds)
                for part, rows in temporal_parts(tracks, cut, val_share).items()
            }
        else:
            reading = window_parts if unit == "windows" else pedestrian_parts
            cut_up = reading(tracks, scene, cut, val_share, min_peds)
        for part, scenes in cut_up.items():
            parts[part].append(scenes)
    return {part: SceneSet.concat(sets) for part, sets in parts.items()}


def reading_problem(
    parts: dict[str, SceneSet], dataset: str, unit: str, validation: str = "best"
) -> str | None:
    """Why the ``unit`` reading's ``parts`` of ``dataset`` cannot be trained (None: they can).
    Under ``validation=none`` the validation windows train: only the training floor applies,
    to both parts together."""
    train, val = len(parts["train"]), len(parts["val"])
    if validation == "none":
        train, floors = train + val, f"{train + val} training windows (train.validation=none)"
    else:
        floors = f"{train} training and {val} validation windows"
    if unit == "frames" or (
        train >= MIN_TRAIN_WINDOWS and (validation == "none" or val >= MIN_VAL_WINDOWS)
    ):
        return None
    return (
        f"split.unit={unit} leaves {dataset} {floors}; a reading needs at least "
        f"{MIN_TRAIN_WINDOWS} and {MIN_VAL_WINDOWS} (⌈1/p_col⌉): "
        "use split.unit=frames or another dataset."
    )


def without_validation(parts: dict[str, SceneSet]) -> dict[str, SceneSet]:
    """``train.validation=none``: the validation windows appended to the training ones, the
    validation part left empty, test as it was."""
    val = parts["val"]
    return {
        "train": SceneSet.concat([parts["train"], val]),
        "val": val.select(np.zeros(len(val), dtype=bool)),
        "test": parts["test"],
    }


def split_args(split) -> dict:
    """``build_split`` options of a split config node: the temporal cut only where the split
    has one, the unit only when not ``frames`` (so today's cells keep their keys)."""
    args = {k: split[k] for k in ("cut", "val_share") if k in split}
    unit = split.get("unit", "frames")
    return dict(split=split.name, **args, **({"unit": unit} if unit != "frames" else {}))


SPLITS = ("in_distribution", "leave_one_out")


def build_split(
    data_dir: str | Path,
    dataset: str,
    split: str = "in_distribution",
    cut: float = 0.7,
    val_share: float = 0.1,
    min_peds: int = 2,
    use_extras: bool = False,
    unit: str = "frames",
    validation: str = "best",
) -> dict[str, SceneSet]:
    """Train / val / test scene windows of ``dataset`` under ``split``; ``validation=none``
    moves the validation windows to training (:func:`without_validation`).

    - ``in_distribution``: every scene file of the dataset is cut in time, by ``unit`` (see
      the module docstring); ``use_extras`` is ignored (the extras belong to no dataset).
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
    if unit not in UNITS:
        raise ValueError(f"unknown split.unit {unit!r}; choose one of {list(UNITS)}.")
    if unit != "frames" and split != "in_distribution":
        raise ValueError(f"split.unit={unit} applies to split=in_distribution only; drop it.")
    if validation not in VALIDATIONS:
        raise ValueError(
            f"unknown train.validation {validation!r}; choose one of {list(VALIDATIONS)}."
        )
    parts = _parts(data_dir, dataset, split, cut, val_share, min_peds, use_extras, unit)
    refuse = reading_problem(parts, dataset, unit, validation)
    if refuse:
        raise ValueError(refuse)
    return without_validation(parts) if validation == "none" else parts


def _parts(
    data_dir: Path,
    dataset: str,
    split: str,
    cut: float,
    val_share: float,
    min_peds: int,
    use_extras: bool,
    unit: str,
) -> dict[str, SceneSet]:
    """:func:`build_split`'s parts as cut, before any refusal or ``validation``."""
    held_out = scenes_of(dataset)
    if split == "in_distribution":
        return in_distribution_parts(data_dir, dataset, unit, cut, val_share, min_peds)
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
