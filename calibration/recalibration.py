"""Post-hoc recalibration: covariance scales fitted to a predictor's validation errors.

Every recalibrator maps position Gaussians ``[..., T]`` (T predicted steps, last axis of the
leading shape) to Σ'_t = s_t · Σ_t, means untouched. Under Σ' = s Σ a squared Mahalanobis
distance becomes d² / s, so a fit needs only the validation distances ``d² [P, T]``.

- ``scale``: one s for all steps, minimising validation mean |ΔESV| (a grid in log s over
  [1/SCALE_BOUND, SCALE_BOUND], refined around its best point);
- ``scale_per_step``: the same, one s_t per step;
- ``isotonic`` (Kuleshov et al., 2018): per step, the monotone map R_t of the confidence level
  u = 1 − exp(−d²/2) onto its empirical validation CDF (the isotonic regression of the
  empirical CDF on u, which is already monotone), kept as quantile knots. The planner needs a
  Gaussian, so the map becomes the per-step scale that matches it at the planner's collision
  probability p_col: the ellipse of confidence 1 − p_col of N(μ, s_t Σ) is the region R_t
  gives confidence 1 − p_col, i.e. s_t = q_t / (−2 ln p_col) with q_t the (1 − p_col)
  quantile of step t's validation d². Its ``transform`` applies these scales.
- ``conformal``: split conformal prediction (:class:`ConformalRecalibrator`): the same per-step
  scales, with the finite-sample order statistic ⌈(n + 1)(1 − p_col)⌉ of the n validation
  distances in place of the empirical quantile, which makes the planner's (1 − p_col) ellipse
  cover with probability ≥ 1 − p_col for exchangeable windows.

Fitted recalibrators are saved as plain JSON (:meth:`Recalibrator.save`, :func:`load`).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from calibration.gaussian import Gaussian2D
from calibration.metrics.esv import confidence_levels

SCALE_BOUND = 1e3
COARSE_POINTS, FINE_POINTS = 1201, 401


def mean_abs_desv_of_scales(d2: Tensor, scales: Tensor) -> Tensor:
    """Mean |ΔESV| of distances ``d2 [n]`` after Σ' = s Σ, for each of ``scales [G]``: ``[G]``.

    d²/s ≤ q_j ⇔ d² ≤ s q_j, so each scale costs one sorted search of 100 thresholds.
    """
    p = confidence_levels()
    q = -2 * torch.log1p(-p)  # [100] thresholds of the levels in d²
    counts = torch.searchsorted(d2.double().sort().values, scales[:, None] * q, right=True)
    return (counts.double() / d2.numel() - p).abs().mean(1)


def fit_scale(d2: Tensor) -> tuple[float, bool]:
    """The s minimising :func:`mean_abs_desv_of_scales` on ``d2 [n]``, and whether it lies at
    the search bound. Ties (the objective is piecewise constant) go to the smallest s."""
    bound = math.log(SCALE_BOUND)
    coarse = torch.linspace(-bound, bound, COARSE_POINTS, dtype=torch.float64)
    best = int(mean_abs_desv_of_scales(d2, coarse.exp()).argmin())
    step = coarse[1] - coarse[0]
    fine = torch.linspace(
        float(coarse[best] - step), float(coarse[best] + step), FINE_POINTS, dtype=torch.float64
    ).clamp(-bound, bound)
    log_s = fine[int(mean_abs_desv_of_scales(d2, fine.exp()).argmin())]
    return float(log_s.exp()), bool(abs(log_s) >= bound - step)


def warn_at_bound(method: str, scales: list[float], at_bound: list[bool]) -> None:
    hit = [i for i, flag in enumerate(at_bound) if flag]
    if hit:
        warnings.warn(
            f"recalibration {method!r}: the fitted scale {[scales[i] for i in hit]} (step(s) "
            f"{hit}) lies at the search bound [{1 / SCALE_BOUND:g}, {SCALE_BOUND:g}]; the "
            "predictor's covariances are far off and the scale is not a minimum.",
            stacklevel=3,
        )


@dataclass
class Recalibrator:
    """Σ'_t = s_t · Σ_t with ``scales`` (one value, or one per step); ``fit_info`` says where
    and how it was fitted (split, points, validation mean |ΔESV| before and after)."""

    scales: list[float] = field(default_factory=list)
    fit_info: dict = field(default_factory=dict)
    method = ""

    def fit(self, gauss: Gaussian2D, target: Tensor) -> Recalibrator:
        """Fit on validation Gaussians ``[P, T]`` and targets ``[P, T, 2]``; returns self."""
        d2 = gauss.mahalanobis_sq(target).double()  # [P, T]
        if d2.dim() != 2 or d2.numel() == 0:
            raise ValueError(f"fitting needs Gaussians [P, T] with P > 0, got {tuple(d2.shape)}")
        if not torch.isfinite(d2).all():
            raise ValueError("a validation squared Mahalanobis distance is NaN or infinite.")
        self._fit(d2)
        after = self.step_scales(d2.shape[1], d2.dtype)
        self.fit_info |= {
            "points": int(d2.numel()),
            "mean_abs_desv_before": float(mean_abs_desv_of_scales(d2.flatten(), d2.new_ones(1))),
            "mean_abs_desv_after": float(
                mean_abs_desv_of_scales((d2 / after).flatten(), d2.new_ones(1))
            ),
        }
        return self

    def _fit(self, d2: Tensor) -> None:
        raise NotImplementedError

    def step_scales(self, steps: int, dtype: torch.dtype) -> Tensor:
        """The scale of each of ``steps`` steps: ``[steps]``."""
        scales = torch.tensor(self.scales, dtype=dtype)
        if scales.numel() not in (1, steps):
            raise ValueError(
                f"recalibration {self.method!r} has {scales.numel()} scales for {steps} steps."
            )
        return scales.expand(steps)

    def transform(self, gauss: Gaussian2D) -> Gaussian2D:
        """Gaussians ``[..., T]`` → the same means, covariances scaled per step."""
        scales = self.step_scales(gauss.shape[-1], gauss.cov.dtype).to(gauss.cov.device)
        return Gaussian2D(gauss.mean, gauss.cov * scales[:, None, None])

    @property
    def label(self) -> str:
        """The method and its options, as they name params and files."""
        return self.method

    def params(self) -> dict[str, str]:
        """MLflow params: the scales, under ``recal/<label>/<fit split>[-dropout]/``."""
        split = self.fit_info.get("split", "?") + (
            "-dropout" * bool(self.fit_info.get("eval_dropout"))
        )
        return {f"recal/{self.label}/{split}/scales": ",".join(f"{s:.6g}" for s in self.scales)}

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"method": self.method, **asdict(self)}, indent=2) + "\n")
        return path


@dataclass
class ScaleRecalibrator(Recalibrator):
    method = "scale"

    def _fit(self, d2: Tensor) -> None:
        scale, at_bound = fit_scale(d2.flatten())
        self.scales = [scale]
        warn_at_bound(self.method, self.scales, [at_bound])


@dataclass
class PerStepScaleRecalibrator(Recalibrator):
    method = "scale_per_step"

    def _fit(self, d2: Tensor) -> None:
        fits = [fit_scale(column) for column in d2.T]
        self.scales = [s for s, _ in fits]
        warn_at_bound(self.method, self.scales, [b for _, b in fits])


@dataclass
class IsotonicRecalibrator(Recalibrator):
    """``knots [T][K + 1]``: step t's levels u at empirical CDF k / K (the map R_t); ``p_col``:
    the planner's collision probability at which the scales match R_t."""

    p_col: float = 0.2
    knots: list[list[float]] = field(default_factory=list)
    method = "isotonic"
    KNOTS = 100

    def _fit(self, d2: Tensor) -> None:
        if not 0 < self.p_col < 1:
            raise ValueError(f"isotonic recalibration needs 0 < p_col < 1, got {self.p_col}.")
        grid = torch.linspace(0, 1, self.KNOTS + 1, dtype=d2.dtype)
        u = -torch.expm1(-d2 / 2)
        self.knots = torch.quantile(u, grid, dim=0).T.tolist()  # [T, K + 1]
        q = torch.quantile(d2, 1 - self.p_col, dim=0)  # [T]
        scales = (q / (-2 * math.log(self.p_col))).clamp(1 / SCALE_BOUND, SCALE_BOUND)
        self.scales = scales.tolist()
        at_bound = [s in (1 / SCALE_BOUND, SCALE_BOUND) for s in self.scales]
        warn_at_bound(self.method, self.scales, at_bound)

    def calibrated_level(self, u: np.ndarray) -> np.ndarray:
        """R_t(u) for confidence levels ``u [..., T]``: ``[..., T]``."""
        grid = np.linspace(0, 1, len(self.knots[0]))
        return np.stack(
            [np.interp(u[..., t], knots, grid) for t, knots in enumerate(self.knots)], -1
        )

    @property
    def label(self) -> str:
        return f"isotonic-p{self.p_col:g}"


def conformal_rank(n: int, p_col: float) -> int:
    """The split-conformal order statistic ⌈(n + 1)(1 − p_col)⌉ of ``n`` calibration scores;
    refuses ``n`` below ⌈1 / p_col⌉ (the rank would pass the largest score)."""
    if not 0 < p_col < 1:
        raise ValueError(f"conformal recalibration needs 0 < p_col < 1, got p_col={p_col}.")
    need = math.ceil(1 / p_col - 1e-12)
    if n < need:
        raise ValueError(
            f"conformal recalibration at p_col={p_col:g} needs at least {need} validation "
            f"windows per step, got {n}; fit on more (fit_split=train) or raise p_col."
        )
    return math.ceil((n + 1) * (1 - p_col) - 1e-9)


@dataclass
class ConformalRecalibrator(Recalibrator):
    """Split conformal prediction of the planner's region (docs/conformal.md): per step t,
    s_t = (the ⌈(n+1)(1 − p_col)⌉-th smallest validation d²) / χ²₂'s (1 − p_col) quantile
    (−2 ln p_col), so the scaled Gaussian's (1 − p_col) ellipse is the conformal region and
    covers a new exchangeable window's position with probability ≥ 1 − p_col."""

    p_col: float = 0.2
    method = "conformal"

    def _fit(self, d2: Tensor) -> None:
        n = d2.shape[0]
        k = conformal_rank(n, self.p_col)
        q = d2.sort(dim=0).values[k - 1]  # [T]
        scales = (q / (-2 * math.log(self.p_col))).clamp(1 / SCALE_BOUND, SCALE_BOUND)
        self.scales = scales.tolist()
        self.fit_info |= {"rank": k, "windows_per_step": n}
        warn_at_bound(
            self.method, self.scales, [s in (1 / SCALE_BOUND, SCALE_BOUND) for s in self.scales]
        )

    @property
    def label(self) -> str:
        return f"conformal-p{self.p_col:g}"


RECALIBRATORS: dict[str, type[Recalibrator]] = {
    cls.method: cls
    for cls in (
        ScaleRecalibrator,
        PerStepScaleRecalibrator,
        IsotonicRecalibrator,
        ConformalRecalibrator,
    )
}
#: The methods that match the planner's collision probability (option ``p_col``).
AT_P_COL = ("isotonic", "conformal")
METHODS = tuple(RECALIBRATORS)


def build(method: str, **options) -> Recalibrator:
    """A fresh recalibrator ``method`` (``scale | scale_per_step | isotonic | conformal``)."""
    if method not in RECALIBRATORS:
        raise ValueError(
            f"unknown recalibration {method!r}; choose one of {list(METHODS)} "
            "(recalibration=<method>; method=<method> for calibration.recalibrate)."
        )
    return RECALIBRATORS[method](**options)


def load(path: str | Path) -> Recalibrator:
    """A recalibrator saved by :meth:`Recalibrator.save`."""
    data = json.loads(Path(path).read_text())
    return build(data.pop("method"), **data)
