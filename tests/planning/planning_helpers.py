"""Synthetic scenes for the planning tests: tracks and scenarios built in the test."""

from __future__ import annotations

import numpy as np

from calibration.planning.scenarios import Scenario, build_scenario


def tracks_from(positions: np.ndarray, first_frame: int = 0) -> np.ndarray:
    """``positions [F, P, 2]`` (NaN = absent) → tracks ``[M, 4]`` with frames stepping by 10."""
    frames, peds = np.nonzero(~np.isnan(positions[..., 0]))
    xy = positions[frames, peds]
    return np.column_stack([first_frame + 10.0 * frames, peds.astype(float), xy])


def scenario_of(positions: np.ndarray, name: str = "synthetic") -> Scenario:
    """A scenario whose window is all of ``positions [F, P, 2]`` (no history)."""
    positions = np.asarray(positions, dtype=np.float64)
    return build_scenario(tracks_from(positions), 0, len(positions), name, history=0)


def empty_scenario(frames: int = 40) -> Scenario:
    """A window with no pedestrians at all."""
    return Scenario(
        "empty",
        10.0 * np.arange(frames),
        np.zeros((frames, 0, 2)),
        np.zeros(0),
        0,
        np.array([0.0, 0.0, 1.0, 1.0]),
        frames,
    )
