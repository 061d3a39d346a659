"""Online calibration of the planner's regions inside its loop (``planning.sim.calibration``).

The planner keeps away from each pedestrian's (1 − p_col) ellipse of c_τ Σ_τ (τ = 1..H the
predicted step). At control step ``s`` the robot has observed window frames 0..s, so every
earlier prediction whose target frame is ``s`` (made at step s − τ for its τ-th step) is
checked: a *miss* when the observed position fell outside the region planned with. The
methods differ in how the misses move the covariance scales c_τ:

- ``aci`` (:class:`AdaptiveConformal`, Gibbs & Candès 2021): one level α for all steps,
  α ← α + γ (p_col − err) once per frame, err the share of the frame's checks that missed
  (Gibbs & Candès update once per check, which with 20 pedestrians × 12 steps per frame would
  move α 240γ a frame);
- ``aci_horizon`` (:class:`HorizonACI`, Dixit et al. 2023): one α_τ per step, updated once
  per frame from the checks of step-τ predictions only (lagged: a step-τ prediction is judged
  τ frames after it was made);
- ``quantile`` (:class:`QuantileTracker`, Angelopoulos, Candès & Tibshirani 2023): per step,
  the score r = Mahalanobis radius of the observed position under the predicted Gaussian and
  its tracked (1 − p_col) quantile q_τ, q_τ ← q_τ + η q_τ (err_τ − p_col) (the step scaled to
  the score's size by q_τ itself, which keeps q_τ > 0 and makes the tracking scale-free) plus
  the integrator of conformal PID, K q⁰_τ tan(E_τ ln(t+1) / (C (t+1))) with E_τ the summed
  err_τ − p_col of its t updates and q⁰_τ the starting quantile.

ACI's scale is c(α) = ln α / ln p_col, which makes the (1 − p_col) ellipse of c Σ the
(1 − α) ellipse of Σ; the tracker's is c = q² / (−2 ln p_col), which makes it {r ≤ q}. Both
start at c = 1 (the model as trained, or as a post-hoc recalibration scaled it) unless warm
started (:meth:`OnlineCalibrator.start_from`); the level is updated unclipped, the planner uses
c clipped to [c(``ALPHA_MAX``), ``scale_max``] (an infinite region cannot be planned around;
``planning.sim.online_scale_max`` for the per-horizon methods, default ``SCALE_MAX``), and each
check is judged against the region actually used. With ``by_history``
(``planning.sim.online_by_history``) a per-horizon method keeps one level per step and history,
full (all ``obs_len`` frames seen) or padded, each updated from its own checks only: the
padded pedestrians' errors are larger, and one level per step widens everyone's region for
them (docs/conformal.md).

With ``calibration=none`` nothing adapts and the same bookkeeping measures the running
coverage of the fixed region, so every episode reports it. A pedestrian absent at the target
frame (NaN) is skipped and counted. Only frames up to the current step are ever read. With
``replay`` (memory across episodes, ``calibration/planning/memory.py``) the level of each
step is read from the deployed calibrator's pass over the dataset instead of updated here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

ALPHA_MIN, ALPHA_MAX = 1e-3, 0.999
#: The columns of :meth:`OnlineCalibrator.kept` before the caller's tags.
KEPT_COLUMNS = ("step", "tau", "pedestrian", "d2", "missed")
#: The largest covariance scale of the per-horizon methods (regions up to 5× the model's σ).
SCALE_MAX = 25.0


@dataclass
class OnlineCalibrator:
    """Checks and bookkeeping of one episode's online calibration (see module).

    ``level [L]``: the method's state (L = 1, ``horizon`` or, by history, 2 ``horizon``: full
    histories' steps, then padded ones'); ``scales()`` maps it to the covariance scales,
    recomputed only when the level moves. The predictions of the last ``horizon`` steps wait
    in a ring of H slots (the one made at step m in slot m mod H): ``made [H]`` (its step),
    ``index [H, cap]`` (−1: an unused entry), ``padded [H, cap]`` (its history, by history
    only) and ``terms [H, 5, H, cap]`` (slot; the mean and the precision terms p₀₀, 2 p₀₁, p₁₁
    of the covariance planned with; predicted step; pedestrian), so a frame's checks are one
    gather of the ring, whatever the number of pedestrians. ``checks_by_step`` /
    ``misses_by_step [H]`` count per predicted step; ``alphas``: after each frame, the mean
    over levels of the α each scale is the (1 − α) ellipse of, α = p_col^c.
    """

    p_col: float
    horizon: int = 12
    replay: np.ndarray | None = None  # [steps, L] levels to take instead of updating
    checks: int = 0
    misses: int = 0
    skipped: int = 0
    alphas: list[float] = field(default_factory=list)
    scale_max: float = SCALE_MAX  # the largest covariance scale (``aci``: c(ALPHA_MIN))
    by_history: bool = False  # per-horizon methods: a level per step and history (module)
    levels: int = field(default=1, init=False)  # L

    def __post_init__(self) -> None:
        if not 0 < self.p_col < 1:
            raise ValueError(f"planning.planner.p_col={self.p_col} must be in (0, 1).")
        H = self.horizon
        if self.by_history and self.levels == 1:
            raise ValueError(
                "planning.sim.online_by_history=true needs a level per step: "
                "planning.sim.calibration=aci_horizon or quantile."
            )
        self.groups = 2 if self.by_history else 1  # histories with their own levels
        self.radius_sq = -2.0 * math.log(self.p_col)  # the planned (1 − p_col) ellipse, in d²
        self.scale_min = math.log(ALPHA_MAX) / math.log(self.p_col)
        self.level = np.full(self.levels, self._level_of(np.ones(self.levels)))
        self._stale = True  # the level moved since the scales were computed
        self.checks_by_step = np.zeros(H, dtype=np.int64)
        self.misses_by_step = np.zeros(H, dtype=np.int64)
        self._tau = np.arange(H)  # τ − 1
        self._lag = self._tau + 1  # τ
        self._due = [(k - self._lag) % H for k in range(H)]  # at step ≡ k: slot of each τ
        self._made = np.full(H, -(H + 1))  # no prediction yet
        self._kept: list[np.ndarray] | None = None  # the checks' rows (keep_checks)
        self._tags = np.zeros((H, 0, 0))
        self._index = np.full((H, 0), -1)
        self._padded = np.zeros((H, 0), bool)
        self._terms = np.ones((H, 5, H, 0))
        self._grow(8)

    # the method: level ↔ scale and the update (a subclass overrides these)
    def _level_of(self, scales: np.ndarray) -> np.ndarray:
        """The level ``[L]`` whose scales are ``scales [L]``."""
        return np.ones_like(scales)

    def _scales_of(self, level: np.ndarray) -> np.ndarray:
        """The unclipped scales ``[L]`` of ``level [L]``."""
        return np.ones_like(level)

    def _update(self, checked: np.ndarray, missed: np.ndarray, total: int, n_missed: int) -> bool:
        """One frame's update from its ``checked`` / ``missed [L]`` counts per level (a
        miss: the score passed the level's region) and their sums; returns whether the level
        moved."""
        return False

    def _alpha(self, scales: np.ndarray) -> float:
        """The mean over steps of the α whose (1 − α) ellipse each scale ``[L]`` is: p_col^c."""
        return float((self.p_col**scales).sum()) / len(scales)

    def _refresh(self) -> None:
        """The clipped scales of the level: ``_scale`` ([L]; a float for one level),
        ``_factor`` (what :meth:`planned` multiplies ``cov`` by), ``_unit`` (whether it may
        skip that: never with a scale per step, where checking costs more than the product)
        and the level's α."""
        c = np.minimum(np.maximum(self._scales_of(self.level), self.scale_min), self.scale_max)
        self._scale, self._factor, self._unit = c, c[:, None, None], False
        if self.groups > 1:
            self._factor = c.reshape(self.groups, -1, 1, 1)  # [2, H, 1, 1]: full, padded
        self._alpha_now = self._alpha(c)
        self._stale = False

    def start_from(self, scales: np.ndarray) -> None:
        """Warm start at the per-step covariance scales ``scales [H]`` (e.g. split conformal's;
        a single level takes their median, each history the same ones)."""
        scales = np.asarray(scales, np.float64)
        self._stale = True
        self.level = self._level_of(
            np.tile(scales, self.groups) if self.levels > 1 else np.median(scales)[None]
        )

    def drop_pending(self) -> None:
        """Forget the predictions still waiting for their frame (a new scene file), keep the
        level."""
        self._made[:] = -(self.horizon + 1)

    def _grow(self, cap: int) -> None:
        H, n = self.horizon, self._index.shape[1]
        index, terms = np.full((H, cap), -1), np.ones((H, 5, H, cap))
        index[..., :n], terms[..., :n] = self._index, self._terms
        self._padded = np.pad(self._padded, ((0, 0), (0, cap - n)))
        tags = np.zeros((H, cap, self._tags.shape[2]))
        tags[:, :n] = self._tags
        self._index, self._terms, self._tags = index, terms, tags
        self._masks = np.zeros((2, H, cap), bool)  # a frame's checked / missed entries

    def keep_checks(self, tags: int) -> None:
        """From now on keep one row per check (:meth:`kept`): :data:`KEPT_COLUMNS` (the
        prediction's step and τ, the pedestrian, its score d², 1 if it missed), then the
        ``tags`` values :meth:`planned` was given with the prediction."""
        self._kept = []
        self._tags = np.zeros((self.horizon, self._index.shape[1], tags))

    def kept(self) -> np.ndarray:
        """The checks kept since :meth:`keep_checks`, ``[checks, 5 + tags]``, frame by frame."""
        width = len(KEPT_COLUMNS) + self._tags.shape[2]
        return np.concatenate(self._kept) if self._kept else np.zeros((0, width))

    def scales(self) -> np.ndarray:
        """The covariance factors ``[H]`` the planner applies now (``[2, H]`` with
        ``by_history``: full, padded; exactly 1 at the start; computed once per move of the
        level)."""
        if self._stale:
            self._refresh()
        if self.groups > 1:
            return self._scale.reshape(self.groups, self.horizon)
        return np.full(self.horizon, self._scale)

    def observe(self, step: int, positions: np.ndarray) -> None:
        """Window frame ``step``'s observed ``positions [P, 2]`` (NaN: absent): check the
        predictions that targeted it, then update the level once."""
        slots = self._due[step % self.horizon]  # [H]: where the step-τ predictions wait
        due = self._made[slots] + self._lag == step  # made at step − τ
        moved = False
        if len(positions):  # an empty scene has nothing to check
            index = self._index[slots]  # [H, cap]
            used = index >= 0
            if np.count_nonzero(due) < self.horizon:  # not in steady state
                used &= due[:, None]
            px, py = positions.T
            x, y = px[index], py[index]  # [H, cap] each; −1 reads a real row, not used
            ok, miss = self._masks
            np.logical_and(used, x == x, out=ok)  # present (not NaN)
            total = np.count_nonzero(ok)
            self.skipped += np.count_nonzero(used) - total
            if total:
                terms = self._terms[slots, :, self._tau]  # [H, 5, cap]: the step due now
                dx, dy = x - terms[:, 0], y - terms[:, 1]
                d2 = terms[:, 2] * dx * dx + terms[:, 3] * dx * dy + terms[:, 4] * dy * dy
                np.logical_and(ok, d2 > self.radius_sq, out=miss)
                n_missed = np.count_nonzero(miss)
                checked, missed = counts = self._masks.sum(2)  # [H] each
                if self.groups > 1:  # [2H] each: full histories' steps, then padded ones'
                    padded = (self._masks & self._padded[slots]).sum(2)
                    counts = np.concatenate([counts - padded, padded], axis=1)
                if self._kept is not None:
                    tau, entry = np.nonzero(ok)
                    self._kept.append(
                        np.column_stack(
                            [step - 1 - tau, tau + 1, index[tau, entry], d2[tau, entry]]
                            + [miss[tau, entry], self._tags[slots[tau], entry]]
                        )
                    )
                self.checks += total
                self.misses += n_missed
                self.checks_by_step += checked
                self.misses_by_step += missed
                if self.replay is None:
                    moved = self._update(*counts, total, n_missed)
        if self.replay is not None:
            self.level, moved = self.replay[step], True
        self._stale |= moved
        if self._stale:
            self._refresh()
        self.alphas.append(self._alpha_now)

    def planned(
        self,
        step: int,
        index: np.ndarray,
        mean: np.ndarray,
        cov: np.ndarray,
        tags: np.ndarray | None = None,
        padded: np.ndarray | None = None,
    ):
        """Scale the covariances ``cov [N, H, 2, 2]`` of the predictions made at ``step`` by
        :meth:`scales` and keep them for the checks of the next ``horizon`` frames; returns
        the scaled covariances. ``tags [N, tags]``: what :meth:`kept` reports with each of
        their checks (with :meth:`keep_checks`); ``padded [N]`` (needed with ``by_history``):
        whether each pedestrian's observed history is padded."""
        if self._stale:
            self._refresh()
        n, steps = mean.shape[:2]
        if self.groups == 1:
            planned = cov if self._unit else cov * self._factor
        elif padded is None or len(padded) != n:
            raise ValueError("a calibrator by history needs each prediction's padded flag.")
        else:
            planned = cov * self._factor[np.asarray(padded, np.int64)]
        if steps != self.horizon:
            raise ValueError(
                f"online calibration keeps {self.horizon}-step predictions, got {steps} steps."
            )
        if n > self._index.shape[1]:
            self._grow(max(n, 2 * self._index.shape[1]))
        slot = step % steps
        self._made[slot] = step
        self._index[slot, :n] = index
        self._index[slot, n:] = -1
        if self.groups > 1:
            self._padded[slot, :n] = padded
        a, b, _, d = planned.reshape(n, steps, 4).T  # [H, N] each
        det = a * d - b * b
        terms = self._terms[slot, :, :, :n]  # [5, H, N]
        terms[:2] = mean.T
        np.divide(d, det, out=terms[2])
        np.divide(-2 * b, det, out=terms[3])
        np.divide(a, det, out=terms[4])
        if self._kept is not None:
            self._tags[slot, :n] = tags
        return planned

    @property
    def coverage(self) -> float:
        """The share of checked positions inside their planned region (NaN: none checked)."""
        return 1 - self.misses / self.checks if self.checks else math.nan


@dataclass
class AdaptiveConformal(OnlineCalibrator):
    """``aci``: one α for every step, α ← α + γ (p_col − err) per frame; ``gamma = 0``:
    coverage only (``calibration=none``)."""

    gamma: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.gamma < 1:
            raise ValueError(f"planning.sim.aci_gamma={self.gamma} must be in (0, 1).")
        super().__post_init__()
        self.scale_max = math.log(ALPHA_MIN) / math.log(self.p_col)

    @property
    def alpha(self) -> float:
        return float(self.level[0])

    def _alpha(self, scales: np.ndarray) -> float:
        return float(self.level.sum()) / len(self.level)  # unclipped, as it is updated

    def _level_of(self, scales: np.ndarray) -> np.ndarray:
        return self.p_col**scales

    def _scales_of(self, level: np.ndarray) -> np.ndarray:
        used = np.minimum(np.maximum(level, ALPHA_MIN), ALPHA_MAX)
        return np.log(used) / math.log(self.p_col)

    def _update(self, checked: np.ndarray, missed: np.ndarray, total: int, n_missed: int) -> bool:
        if not self.gamma:
            return False
        self.level[0] += self.gamma * (self.p_col - n_missed / total)
        return True

    def _refresh(self) -> None:
        """One level: scalar math (the array version's values)."""
        alpha = float(self.level[0])
        used = min(max(alpha, ALPHA_MIN), ALPHA_MAX)
        c = min(max(math.log(used) / math.log(self.p_col), self.scale_min), self.scale_max)
        self._scale = self._factor = c
        self._unit, self._alpha_now, self._stale = c == 1.0, alpha, False

    def scale(self) -> float:
        """The one covariance factor c(α) of every step."""
        return float(self.scales()[0])


@dataclass
class HorizonACI(AdaptiveConformal):
    """``aci_horizon``: α_τ ← α_τ + γ (p_col − err_τ) per frame, for each step τ checked."""

    _refresh = OnlineCalibrator._refresh  # one level per step: the array version

    def __post_init__(self) -> None:
        self.levels, cap = self.horizon * (1 + self.by_history), self.scale_max
        super().__post_init__()
        self.scale_max = cap  # not the single level's c(ALPHA_MIN)

    def _scales_of(self, level: np.ndarray) -> np.ndarray:
        used = np.minimum(np.maximum(level, self.p_col**self.scale_max), ALPHA_MAX)
        return np.log(used) / math.log(self.p_col)

    def _update(self, checked: np.ndarray, missed: np.ndarray, total: int, n_missed: int) -> bool:
        if np.count_nonzero(checked) == self.levels:  # steady state: every level checked
            self.level += self.gamma * (self.p_col - missed / checked)
        else:
            due = checked > 0
            self.level[due] += self.gamma * (self.p_col - missed[due] / checked[due])
        return bool(self.gamma)


@dataclass
class QuantileTracker(OnlineCalibrator):
    """``quantile``: per step, the tracked (1 − p_col) quantile of the Mahalanobis radius
    plus the conformal-PID integrator (module); ``level [H]`` = q_τ."""

    eta: float = 0.05
    ki: float = 1.0
    csat: float = 5.0

    def __post_init__(self) -> None:
        if not 0 < self.eta < 1:
            raise ValueError(f"planning.sim.tracker_eta={self.eta} must be in (0, 1).")
        self.levels = self.horizon * (1 + self.by_history)
        super().__post_init__()
        self._start_from_level()

    def _start_from_level(self) -> None:
        self.proportional = self.level.copy()  # q_τ before the integrator
        self.q0 = self.level.copy()
        self._kq0 = self.ki * self.q0
        self.integral = np.zeros(self.levels)  # E_τ
        self.t_next = np.ones(self.levels)  # t_τ + 1, t_τ the updates of step τ so far

    def start_from(self, scales: np.ndarray) -> None:
        super().start_from(scales)
        self._start_from_level()

    def _level_of(self, scales: np.ndarray) -> np.ndarray:
        return np.sqrt(scales * self.radius_sq)

    def _scales_of(self, level: np.ndarray) -> np.ndarray:
        return np.maximum(level, 0.0) ** 2 / self.radius_sq

    def _update(self, checked: np.ndarray, missed: np.ndarray, total: int, n_missed: int) -> bool:
        if np.count_nonzero(checked) == self.levels:  # steady state: every level checked
            err = missed / checked - self.p_col
            self.proportional += self.eta * self.proportional * err
            self.integral += err
            self.t_next += 1
        else:
            due = checked > 0
            err = missed[due] / checked[due] - self.p_col
            self.proportional[due] += self.eta * self.proportional[due] * err
            self.integral[due] += err
            self.t_next[due] += 1
        t = self.t_next
        arg = np.minimum(np.maximum(self.integral * np.log(t) / (self.csat * t), -1.5707), 1.5707)
        self.level = self.proportional + self._kq0 * np.tan(arg)
        return True


def online_calibrator(planner_cfg, sim_cfg, replay: np.ndarray | None = None) -> OnlineCalibrator:
    """The calibrator ``sim_cfg.calibration`` of one episode (``none``: coverage only), on
    the planner's horizon; ``replay [steps, L]``: the levels of a pass over the dataset."""
    p_col, H, method = planner_cfg.p_col, planner_cfg.horizon, sim_cfg.calibration
    if method == "aci_horizon":
        return HorizonACI(
            p_col,
            H,
            replay,
            scale_max=sim_cfg.online_scale_max,
            by_history=sim_cfg.online_by_history,
            gamma=sim_cfg.aci_gamma,
        )
    if method == "quantile":
        return QuantileTracker(
            p_col,
            H,
            replay,
            scale_max=sim_cfg.online_scale_max,
            by_history=sim_cfg.online_by_history,
            eta=sim_cfg.tracker_eta,
            ki=sim_cfg.tracker_ki,
            csat=sim_cfg.tracker_csat,
        )
    return AdaptiveConformal(p_col, H, replay, gamma=sim_cfg.aci_gamma if method == "aci" else 0.0)
