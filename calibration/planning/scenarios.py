"""Planning scenarios cut from the test part of each scene file (the paper's Experiments).

A scenario is a window of ``window_frames`` consecutive annotated frames (default 40 = 16 s),
one every ``stride`` frames (20 = 8 s), cut from each scene file's test part separately: the
frames after the checkpoint's temporal cut, or the whole file under leave-one-out. A scenario
may also carry the recording past its window (``length`` frames in all, at most to the file's
end), for the protocol that replays it; its rectangle is the window's. Annotated frames are
the simulator's steps (a gap in the annotation, where nobody was labelled, counts as one
step, as in the Social-GAN loader).
Up to ``OBS_LEN - 1`` frames before the window travel with it as the predictor's history;
they come from the same scene file (for the first window of a test part, the last frames of
the training part: observations only, never scored). Pedestrians are replayed, not reactive.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calibration import OBS_LEN
from calibration.data.datasets import scene_file, scenes_of
from calibration.data.splits import temporal_parts
from calibration.data.tracks import read_tracks
from calibration.planning.config import SHORT_HISTORY

#: The paper's four start–goal pairs on the scenario's rectangle, in its order.
PAIRS: tuple[str, ...] = ("bottom_top", "right_left", "bottomleft_topright", "bottomright_topleft")


@dataclass(frozen=True)
class Scenario:
    """Replayed pedestrians of one window, and of the recording after it.

    ``frames [F]`` frame numbers: ``history`` frames before the window, the ``window`` frames
    of the window, then any frames after it. ``positions [F, P, 2]`` metres, NaN where
    pedestrian ``ped_ids[p]`` is absent. ``rect [4]`` = (x_min, y_min, x_max, y_max) of all
    positions inside the window.
    """

    name: str
    frames: np.ndarray
    positions: np.ndarray
    ped_ids: np.ndarray
    history: int
    rect: np.ndarray
    window: int

    @property
    def n_steps(self) -> int:
        """Control steps the recording allows (its frames from the window's first, minus one)."""
        return len(self.frames) - self.history - 1

    def at(self, step: int) -> np.ndarray:
        """Positions ``[P, 2]`` at window frame ``step`` (NaN where absent)."""
        return self.positions[self.history + step]

    def observation(
        self, step: int, obs_len: int = OBS_LEN, short_history: str = "pad"
    ) -> tuple[np.ndarray, np.ndarray]:
        """The predictor's input at window frame ``step``: ``(index [N], obs [N, obs_len, 2])``.

        Pedestrians present at the frame, with their last ``obs_len`` frames. Missing frames
        are filled with the latest earlier position, or the first one seen (``pad``); with
        ``skip``, a pedestrian missing any of the frames is left out.
        """
        if short_history not in SHORT_HISTORY:
            raise ValueError(f"short_history={short_history!r}; choose one of {SHORT_HISTORY}.")
        now = self.history + step
        index = np.flatnonzero(~np.isnan(self.positions[now, :, 0]))
        window = np.full((obs_len, len(index), 2), np.nan)
        lo = max(0, now - obs_len + 1)
        window[obs_len - (now + 1 - lo) :] = self.positions[lo : now + 1, index]
        valid = ~np.isnan(window[..., 0])  # [T, N]
        if short_history == "skip":
            keep = valid.all(axis=0)
            return index[keep], window[:, keep].transpose(1, 0, 2)
        t = np.arange(obs_len)[:, None]
        latest = np.maximum.accumulate(np.where(valid, t, -1), axis=0)
        source = np.where(latest >= 0, latest, valid.argmax(axis=0)[None, :])
        filled = window[source, np.arange(len(index))[None, :]]
        return index, filled.transpose(1, 0, 2)


def build_scenario(
    tracks: np.ndarray,
    start: int,
    window: int,
    name: str,
    history: int = OBS_LEN - 1,
    length: int | None = None,
) -> Scenario:
    """Scenario from ``tracks [M, 4]``: a ``window`` of annotated frames from frame index
    ``start``, continued to ``length`` frames (default: the window) or the file's end.

    ``start`` indexes the sorted unique frames of ``tracks``; up to ``history`` frames before
    it are kept for the predictor.
    """
    frames_all = np.unique(tracks[:, 0])
    if not 0 <= start < len(frames_all) or window < 2 or start + window > len(frames_all):
        raise ValueError(
            f"window of {window} frames from frame index {start} does not fit the "
            f"{len(frames_all)} annotated frames of {name}."
        )
    history = min(history, start)
    end = min(len(frames_all), start + max(window, length or window))
    frames = frames_all[start - history : end]
    rows = tracks[np.isin(tracks[:, 0], frames)]
    ped_ids, ped = np.unique(rows[:, 1], return_inverse=True)
    positions = np.full((len(frames), len(ped_ids), 2), np.nan)
    positions[np.searchsorted(frames, rows[:, 0]), ped] = rows[:, 2:4]
    inside = positions[history : history + window].reshape(-1, 2)
    inside = inside[~np.isnan(inside[:, 0])]
    rect = np.concatenate([inside.min(axis=0), inside.max(axis=0)])
    return Scenario(name, frames, positions, ped_ids, history, rect, window)


def start_goal(rect: np.ndarray, pair: str) -> tuple[np.ndarray, np.ndarray]:
    """``(start [2], goal [2])`` of pair ``pair`` (:data:`PAIRS`) on ``rect [4]``."""
    x0, y0, x1, y1 = rect
    xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
    corners = {
        "bottom_top": ((xm, y0), (xm, y1)),
        "right_left": ((x1, ym), (x0, ym)),
        "bottomleft_topright": ((x0, y0), (x1, y1)),
        "bottomright_topleft": ((x1, y0), (x0, y1)),
    }
    if pair not in corners:
        raise ValueError(f"unknown start-goal pair {pair!r}; choose one of {PAIRS}.")
    start, goal = corners[pair]
    return np.array(start, dtype=np.float64), np.array(goal, dtype=np.float64)


def scene_scenarios(
    tracks: np.ndarray,
    scene: str,
    window_frames: int = 40,
    stride: int = 20,
    cut: float | None = 0.7,
    length: int | None = None,
) -> list[Scenario]:
    """Every window of one scene file's test part; ``tracks [M, 4]`` is the whole file.

    ``cut``: the temporal cut of the predictor's split (test = the frames after it); ``None``
    when the whole file is test (leave-one-out). ``length``: frames kept from each window's
    start (the recording past the window; default the window only).
    """
    if window_frames < 2 or stride < 1:
        raise ValueError(f"window_frames={window_frames} must be >= 2 and stride={stride} >= 1.")
    frames_all = np.unique(tracks[:, 0])
    first = 0
    if cut is not None:
        test = temporal_parts(tracks, cut=cut)["test"]
        first = int(np.searchsorted(frames_all, test[0, 0]))
    n_test = len(frames_all) - first
    return [
        build_scenario(
            tracks, first + w, window_frames, f"{scene}/{w // stride:03d}", length=length
        )
        for w in range(0, n_test - window_frames + 1, stride)
    ]


def dataset_scenarios(
    dataset: str,
    data_dir: str | Path,
    window_frames: int = 40,
    stride: int = 20,
    cut: float | None = 0.7,
    length: int | None = None,
) -> list[Scenario]:
    """All scenarios of a dataset (``eth``, ``hotel``, ``univ``, ``zara``, ...), scene by scene."""
    return [
        scenario
        for scene in scenes_of(dataset)
        for scenario in scene_scenarios(
            read_tracks(scene_file(data_dir, scene)), scene, window_frames, stride, cut, length
        )
    ]
