"""Windows of whole scenes: 8 observed + 12 predicted frames, stride one frame.

A pedestrian counts in a window only if present in all 20 frames; a window needs at least
``min_peds`` such pedestrians (2: the Social-GAN loader convention). Frames are the file's
sorted unique frame numbers, as in that loader: a window may bridge a gap in the frame
numbers (ETH/UCY files have a few); it is kept, as there, and said once per file in the log.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from calibration import OBS_LEN, PRED_LEN

SEQ_LEN = OBS_LEN + PRED_LEN
log = logging.getLogger(__name__)
_GAPS_SAID: set[str] = set()


@dataclass(frozen=True)
class SceneSet:
    """Many scenes stored flat: pedestrian ``k`` of scene ``s`` is row ``ptr[s] + k``.

    positions [P, 20, 2] float32 · ped_ids [P] · ptr [S + 1] · start_frames [S] ·
    sources [S] (the scene file each window was cut from).
    """

    positions: np.ndarray
    ped_ids: np.ndarray
    ptr: np.ndarray
    start_frames: np.ndarray
    sources: np.ndarray

    def __len__(self) -> int:
        return len(self.start_frames)

    @property
    def num_sequences(self) -> int:
        return len(self.positions)

    def scene(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``[n, 20, 2]`` and pedestrian ids ``[n]`` of scene ``s``."""
        lo, hi = self.ptr[s], self.ptr[s + 1]
        return self.positions[lo:hi], self.ped_ids[lo:hi]

    def select(self, keep: np.ndarray) -> SceneSet:
        """The windows where ``keep [S]`` (bool) holds, in their order."""
        window_of_row = np.repeat(np.arange(len(self)), np.diff(self.ptr))
        rows = np.flatnonzero(keep[window_of_row])
        sizes = np.diff(self.ptr)[keep]
        return SceneSet(
            positions=self.positions[rows],
            ped_ids=self.ped_ids[rows],
            ptr=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
            start_frames=self.start_frames[keep],
            sources=self.sources[keep],
        )

    @staticmethod
    def concat(sets: list[SceneSet]) -> SceneSet:
        sets = [s for s in sets if len(s)] or sets[:1]
        offsets = np.cumsum([0] + [s.num_sequences for s in sets[:-1]])
        return SceneSet(
            positions=np.concatenate([s.positions for s in sets]),
            ped_ids=np.concatenate([s.ped_ids for s in sets]),
            ptr=np.concatenate([[0]] + [s.ptr[1:] + o for s, o in zip(sets, offsets, strict=True)]),
            start_frames=np.concatenate([s.start_frames for s in sets]),
            sources=np.concatenate([s.sources for s in sets]),
        )


def build_windows(
    tracks: np.ndarray, source: str, seq_len: int = SEQ_LEN, min_peds: int = 2
) -> SceneSet:
    """Cut one scene part's tracks ``[M, 4]`` into windows (see the module docstring)."""
    frames, frame_idx = np.unique(tracks[:, 0], return_inverse=True)
    peds, ped_idx = np.unique(tracks[:, 1], return_inverse=True)
    present = np.zeros((len(frames), len(peds)), dtype=bool)
    present[frame_idx, ped_idx] = True
    grid = np.zeros((len(frames), len(peds), 2), dtype=np.float32)
    grid[frame_idx, ped_idx] = tracks[:, 2:4]

    n_starts = len(frames) - seq_len + 1
    if n_starts <= 0:
        return _empty(source)
    counts = np.concatenate([np.zeros((1, len(peds)), int), np.cumsum(present, 0)])
    full = (counts[seq_len:] - counts[:n_starts]) == seq_len  # [n_starts, P]
    starts = np.flatnonzero(full.sum(1) >= min_peds)
    if len(starts) == 0:
        return _empty(source)
    _say_bridged_gaps(frames, starts, seq_len, source)
    win, ped = np.nonzero(full[starts])  # row-major: grouped by window, peds ascending
    t = np.arange(seq_len)
    positions = grid[starts[win][:, None] + t, ped[:, None]]  # [P, seq_len, 2]
    ptr = np.concatenate([[0], np.cumsum(np.bincount(win, minlength=len(starts)))])
    return SceneSet(
        positions=positions,
        ped_ids=peds[ped].astype(np.int64),
        ptr=ptr.astype(np.int64),
        start_frames=frames[starts].astype(np.int64),
        sources=np.full(len(starts), source),
    )


def _say_bridged_gaps(frames: np.ndarray, starts: np.ndarray, seq_len: int, source: str) -> None:
    """Log (once per file) how many windows span a gap larger than the usual frame step."""
    steps = np.diff(frames)
    if source in _GAPS_SAID or len(steps) == 0:
        return
    values, counts = np.unique(steps, return_counts=True)
    gap = np.concatenate([[0], np.cumsum(steps != values[counts.argmax()])])
    bridged = int(np.count_nonzero(gap[starts + seq_len - 1] - gap[starts]))
    if bridged:
        _GAPS_SAID.add(source)
        log.info(
            "%s: %d of %d windows bridge a gap in the frame numbers (step %g, largest gap %g); "
            "kept, as in the original loaders",
            source,
            bridged,
            len(starts),
            values[counts.argmax()],
            steps.max(),
        )


def _empty(source: str) -> SceneSet:
    return SceneSet(
        positions=np.zeros((0, SEQ_LEN, 2), np.float32),
        ped_ids=np.zeros(0, np.int64),
        ptr=np.zeros(1, np.int64),
        start_frames=np.zeros(0, np.int64),
        sources=np.array([], dtype=f"<U{max(len(source), 1)}"),
    )
