"""Adaptive conformal inference (Gibbs & Candès, 2021) inside the planner's loop.

The planner keeps away from each pedestrian's (1 − p_col) ellipse. With ``gamma > 0`` the
level moves online: at control step ``s`` the robot has observed window frames 0..s, so every
earlier prediction whose target frame is ``s`` (made at step s − k for its k-th predicted step,
k = 1..H) is checked. ``err`` is the share of those pedestrians whose observed position fell
outside the region that prediction was planned with, and

    α ← α + γ (p_col − err)

(one update per frame, over the checks that matured there; Gibbs & Candès update once per
check, which with 20 pedestrians × 12 steps per frame would move α 240γ a frame). The planner's
covariance scale follows α: c(α) = ln α / ln p_col, which makes the (1 − p_col) ellipse of
c Σ the (1 − α) ellipse of Σ. α starts at p_col (c = 1: the model as trained, or as a post-hoc
recalibration scaled it) and stays unclipped for the update; the planner uses α clipped to
[``ALPHA_MIN``, ``ALPHA_MAX``] (α ≤ 0 would ask for an infinite region), and each check is
judged against the region that was actually used.

With ``gamma = 0`` nothing adapts and the same bookkeeping measures the running coverage of the
fixed region, so every episode reports it. A pedestrian absent at the target frame (NaN) is
skipped and counted. Only frames up to the current step are ever read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

ALPHA_MIN, ALPHA_MAX = 1e-3, 0.999


@dataclass
class AdaptiveConformal:
    """The online level of one episode (see module); ``gamma = 0``: coverage only.

    The predictions of the last ``horizon`` steps wait in a ring of ``horizon`` slots (the one
    made at step s in slot s mod H): ``index [H, cap]`` (−1: an unused row) and ``terms [H, H,
    cap, 5]`` (slot, predicted step, pedestrian: the mean and the precision terms of the
    covariance planned with), so a frame's checks are one gather, whatever the number of
    pedestrians.
    """

    p_col: float
    gamma: float = 0.0
    horizon: int = 12
    alpha: float = field(init=False)
    checks: int = 0
    misses: int = 0
    skipped: int = 0
    alphas: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not 0 < self.p_col < 1:
            raise ValueError(f"planning.planner.p_col={self.p_col} must be in (0, 1).")
        if not 0 <= self.gamma < 1:
            raise ValueError(f"planning.sim.aci_gamma={self.gamma} must be in (0, 1).")
        self.alpha = self.p_col
        self.radius_sq = -2.0 * math.log(self.p_col)  # the planned (1 − p_col) ellipse, in d²
        self._steps = np.full(self.horizon, -(self.horizon + 1))  # no prediction yet
        self._index = np.full((self.horizon, 0), -1)
        self._terms = np.ones((self.horizon, self.horizon, 0, 5))
        self._grow(8)

    def _grow(self, cap: int) -> None:
        H, n = self.horizon, self._index.shape[1]
        index, terms = np.full((H, cap), -1), np.ones((H, H, cap, 5))
        index[:, :n], terms[:, :, :n] = self._index, self._terms
        self._index, self._terms = index, terms

    @property
    def used_alpha(self) -> float:
        return min(max(self.alpha, ALPHA_MIN), ALPHA_MAX)

    def scale(self) -> float:
        """The covariance factor c(α) the planner applies now (exactly 1 at α = p_col)."""
        if self.used_alpha == self.p_col:
            return 1.0
        return math.log(self.used_alpha) / math.log(self.p_col)

    def observe(self, step: int, positions: np.ndarray) -> None:
        """Window frame ``step``'s observed ``positions [P, 2]`` (NaN: absent): check the
        predictions that targeted it, then update α once."""
        ages = step - self._steps
        slots = np.flatnonzero((ages >= 1) & (ages <= self.horizon))
        if len(slots) and len(positions):  # an empty scene has nothing to check
            index = self._index[slots]  # [m, cap]
            used = index >= 0
            seen = positions[np.where(used, index, 0)]  # [m, cap, 2]
            ok = used & ~np.isnan(seen[..., 0])
            self.skipped += np.count_nonzero(used) - np.count_nonzero(ok)
            terms = self._terms[slots, ages[slots] - 1][ok]  # [M, 5]: the step due now
            dx, dy = (seen[ok] - terms[:, :2]).T
            d2 = terms[:, 2] * dx * dx + 2 * terms[:, 3] * dx * dy + terms[:, 4] * dy * dy
            if len(d2):
                misses = np.count_nonzero(d2 > self.radius_sq)
                self.checks += len(d2)
                self.misses += misses
                self.alpha += self.gamma * (self.p_col - misses / len(d2))
        self.alphas.append(self.alpha)

    def planned(self, step: int, index: np.ndarray, mean: np.ndarray, cov: np.ndarray):
        """Scale the covariances ``cov [N, H, 2, 2]`` of the predictions made at ``step`` by
        :meth:`scale` and keep them for the checks of the next ``horizon`` frames; returns
        the scaled covariances."""
        c = self.scale()
        planned = cov if c == 1.0 else cov * c
        n, steps = mean.shape[:2]
        if steps != self.horizon:
            raise ValueError(f"ACI keeps {self.horizon}-step predictions, got {steps} steps.")
        if n > self._index.shape[1]:
            self._grow(max(n, 2 * self._index.shape[1]))
        slot = step % self.horizon
        self._steps[slot] = step
        self._index[slot] = -1
        self._index[slot, :n] = index
        terms = self._terms[slot, :, :n]  # [H, n, 5]
        terms[..., :2] = mean.swapaxes(0, 1)
        a, b, d = (planned[:, :, i, j].T for i, j in ((0, 0), (0, 1), (1, 1)))
        det = a * d - b * b
        terms[..., 2], terms[..., 3], terms[..., 4] = d / det, -b / det, a / det
        return planned

    @property
    def coverage(self) -> float:
        """The share of checked positions inside their planned region (NaN: none checked)."""
        return 1 - self.misses / self.checks if self.checks else math.nan
