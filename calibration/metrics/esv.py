"""ΔESV: calibration of bivariate Gaussian predictions by their squared Mahalanobis distances.

For ground-truth points ``y`` under predicted Gaussians ``N(μ, Σ)`` the squared Mahalanobis
distance ``d² = (y − μ)ᵀ Σ⁻¹ (y − μ)`` is χ²₂-distributed when the predictions are calibrated,
so ``P(d² ≤ c) = 1 − exp(−c/2)``.

- ``desv_k`` (k = 1, 2, 3): share of points with ``d² ≤ k²`` minus ``1 − exp(−k²/2)``
  (0.3935, 0.8647, 0.9889). Negative = over-confident, positive = under-confident.
- ``mean_abs_desv``: over the levels ``p_j = (j − 0.5)/100``, j = 1..100, the mean of
  ``|share(1 − exp(−d²/2) ≤ p_j) − p_j|``.

All points are pooled (:class:`StepDeltaESV`: per predicted step, then averaged). The state is
integer counts (3 sigma counts, 100 level counts, a total), so accumulation over batches and
processes is exact.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torchmetrics import Metric

from calibration.core.gaussian import Gaussian2D

SIGMA_LEVELS = (1, 2, 3)
NUM_CONFIDENCE_LEVELS = 100


def confidence_levels(dtype: torch.dtype = torch.float64) -> Tensor:
    """The 100 confidence levels ``p_j = (j − 0.5)/100``: ``[100]``."""
    return (torch.arange(NUM_CONFIDENCE_LEVELS, dtype=dtype) + 0.5) / NUM_CONFIDENCE_LEVELS


def ideal_sigma_shares(dtype: torch.dtype = torch.float64) -> Tensor:
    """χ²₂ probabilities ``1 − exp(−k²/2)`` of the sigma levels: ``[3]``."""
    return torch.tensor([-math.expm1(-(k**2) / 2) for k in SIGMA_LEVELS], dtype=dtype)


def _count_at_most(values: Tensor, thresholds: Tensor) -> Tensor:
    """Counts ``#{values ≤ thresholds[j]}`` for sorted ``thresholds [L]`` in O(M + L): ``[L]``."""
    index = torch.bucketize(values, thresholds)  # values ≤ thresholds[j]  ⇔  index ≤ j
    return torch.bincount(index, minlength=len(thresholds) + 1)[:-1].cumsum(0)


def _check_shapes(mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor | None) -> None:
    lead = mean.shape[:-1]
    if mean.shape[-1:] != (2,) or cov.shape != (*lead, 2, 2) or target.shape != mean.shape:
        raise ValueError(
            "ΔESV needs mean [..., 2], cov [..., 2, 2] and target [..., 2] with one leading "
            f"shape; got mean {tuple(mean.shape)}, cov {tuple(cov.shape)}, "
            f"target {tuple(target.shape)}."
        )
    if mask is not None and (mask.dtype != torch.bool or mask.shape != lead):
        raise ValueError(
            f"ΔESV mask must be a bool tensor of the leading shape {tuple(lead)}; got "
            f"{mask.dtype} {tuple(mask.shape)}."
        )


def _delta_esv_update(
    mean: Tensor,
    cov: Tensor,
    target: Tensor,
    mask: Tensor | None = None,
    validate_args: bool = True,
) -> tuple[Tensor, Tensor, Tensor]:
    """Counts of one batch.

    Args:
        mean: predicted means ``[..., 2]``.
        cov: predicted covariances ``[..., 2, 2]``.
        target: ground-truth points ``[..., 2]``.
        mask: bool ``[...]``, True = valid; None = all valid. Invalid entries are dropped
            before any arithmetic, so they may hold anything (NaN included).
        validate_args: raise if a valid point has a non-finite distance (costs a sync).

    Returns:
        sigma_counts ``[3]`` (#d² ≤ k²), level_counts ``[100]`` (#1 − exp(−d²/2) ≤ p_j),
        total ``[]`` — all int64.
    """
    _check_shapes(mean, cov, target, mask)
    if mask is None:
        mean, cov, target = mean.reshape(-1, 2), cov.reshape(-1, 2, 2), target.reshape(-1, 2)
    else:
        mean, cov, target = mean[mask], cov[mask], target[mask]
    d2 = Gaussian2D(mean, cov).mahalanobis_sq(target)  # [M]
    if validate_args and not torch.isfinite(d2).all():
        raise ValueError(
            "ΔESV got a non-finite Mahalanobis distance at a valid point: make the inputs "
            "finite and the covariances positive definite there, or mask the point out."
        )
    sigma_thresholds = torch.tensor([k**2 for k in SIGMA_LEVELS], dtype=d2.dtype, device=d2.device)
    # 1 − exp(−d²/2) ≤ p  ⇔  d² ≤ −2 log(1 − p); compared in d² to avoid saturating near 1.
    level_thresholds = (-2 * torch.log1p(-confidence_levels())).to(d2.device, d2.dtype)
    total = torch.tensor(d2.numel(), dtype=torch.long, device=d2.device)
    return _count_at_most(d2, sigma_thresholds), _count_at_most(d2, level_thresholds), total


def _delta_esv_compute(
    sigma_counts: Tensor, level_counts: Tensor, total: Tensor
) -> dict[str, Tensor]:
    """Counts → ``{"desv_1", "desv_2", "desv_3", "mean_abs_desv"}`` (0-dim float tensors)."""
    if int(total) == 0:
        raise RuntimeError(
            "ΔESV has no valid points to score: call update() with at least one unmasked point "
            "before compute()."
        )
    dtype = torch.get_default_dtype()
    device = sigma_counts.device
    n = total.double()
    desv = sigma_counts.double() / n - ideal_sigma_shares().to(device)
    level_gap = level_counts.double() / n - confidence_levels().to(device)
    out = {f"desv_{k}": desv[i].to(dtype) for i, k in enumerate(SIGMA_LEVELS)}
    out["mean_abs_desv"] = level_gap.abs().mean().to(dtype)
    return out


def delta_esv(
    mean: Tensor,
    cov: Tensor,
    target: Tensor,
    mask: Tensor | None = None,
    validate_args: bool = True,
) -> dict[str, Tensor]:
    """ΔESV_1..3 and mean |ΔESV| of Gaussians ``(mean [..., 2], cov [..., 2, 2])`` at
    ``target [..., 2]``, pooled over the valid entries of ``mask [...]`` (None = all)."""
    return _delta_esv_compute(*_delta_esv_update(mean, cov, target, mask, validate_args))


class DeltaESV(Metric):
    """ΔESV_1..3 and mean |ΔESV|, pooled over every valid point seen.

    ``update(mean [..., 2], cov [..., 2, 2], target [..., 2], mask [...] | None)``;
    ``compute()`` → ``{"desv_1", "desv_2", "desv_3", "mean_abs_desv"}``.
    """

    is_differentiable = False
    higher_is_better = None  # ΔESV is best at 0; mean |ΔESV| is lower-is-better
    full_state_update = False

    sigma_counts: Tensor
    level_counts: Tensor
    total: Tensor

    def __init__(self, validate_args: bool = True, **kwargs) -> None:
        super().__init__(**kwargs)
        self.validate_args = validate_args
        self.add_state("sigma_counts", torch.zeros(len(SIGMA_LEVELS), dtype=torch.long), "sum")
        self.add_state("level_counts", torch.zeros(NUM_CONFIDENCE_LEVELS, dtype=torch.long), "sum")
        self.add_state("total", torch.tensor(0, dtype=torch.long), "sum")

    def update(self, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor | None = None) -> None:
        sigma_counts, level_counts, total = _delta_esv_update(
            mean, cov, target, mask, self.validate_args
        )
        self.sigma_counts += sigma_counts
        self.level_counts += level_counts
        self.total += total

    def compute(self) -> dict[str, Tensor]:
        return _delta_esv_compute(self.sigma_counts, self.level_counts, self.total)


POOLINGS = ("pooled", "per_step")


class StepDeltaESV(Metric):
    """ΔESV_1..3 and mean |ΔESV| with the counts kept per predicted step.

    ``update(mean [..., T, 2], cov [..., T, 2, 2], target [..., T, 2], mask [..., T] | None)``
    (time is the last leading axis); ``compute()``: ``pooling="pooled"`` scores every point
    at once (exactly :class:`DeltaESV`), ``"per_step"`` scores each step over its points and
    averages the steps' values (steps without a point left out).
    """

    is_differentiable = False
    higher_is_better = None
    full_state_update = False

    sigma_counts: Tensor
    level_counts: Tensor
    total: Tensor

    def __init__(
        self, steps: int, pooling: str = "pooled", validate_args: bool = True, **kwargs
    ) -> None:
        super().__init__(**kwargs)
        if pooling not in POOLINGS:
            raise ValueError(f"score.pooling={pooling} is not one of {', '.join(POOLINGS)}.")
        self.steps, self.pooling, self.validate_args = steps, pooling, validate_args
        zeros = torch.zeros
        self.add_state("sigma_counts", zeros(steps, len(SIGMA_LEVELS), dtype=torch.long), "sum")
        self.add_state("level_counts", zeros(steps, NUM_CONFIDENCE_LEVELS, dtype=torch.long), "sum")
        self.add_state("total", zeros(steps, dtype=torch.long), "sum")

    def update(self, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor | None = None) -> None:
        _check_shapes(mean, cov, target, mask)
        if mean.ndim < 2 or mean.shape[-2] != self.steps:
            raise ValueError(
                f"StepDeltaESV needs {self.steps} steps on axis -2 of mean; got "
                f"{tuple(mean.shape)}."
            )
        for t in range(self.steps):
            counts = _delta_esv_update(
                mean[..., t, :],
                cov[..., t, :, :],
                target[..., t, :],
                None if mask is None else mask[..., t],
                self.validate_args,
            )
            self.sigma_counts[t] += counts[0]
            self.level_counts[t] += counts[1]
            self.total[t] += counts[2]

    def compute(self) -> dict[str, Tensor]:
        if self.pooling == "pooled":
            return _delta_esv_compute(
                self.sigma_counts.sum(0), self.level_counts.sum(0), self.total.sum()
            )
        scored = [
            _delta_esv_compute(self.sigma_counts[t], self.level_counts[t], self.total[t])
            for t in range(self.steps)
            if int(self.total[t]) > 0
        ]
        if not scored:
            raise RuntimeError("ΔESV has no valid points to score: call update() first.")
        dtype = scored[0]["mean_abs_desv"].dtype
        return {k: torch.stack([s[k].double() for s in scored]).mean().to(dtype) for k in scored[0]}
