"""Bivariate Gaussian negative log-likelihood, and the valid-entry selection all losses share.

Every loss is called as ``loss(mean, cov, target, mask) -> scalar`` with

- ``mean   [B, N, T, 2]``    predicted means of B scenes × N pedestrian slots × T steps,
- ``cov    [B, N, T, 2, 2]`` predicted covariances,
- ``target [B, N, T, 2]``    ground truth,
- ``mask   [B, N, T]``       bool, False for padded slots.

Masked entries are dropped before any arithmetic, so they may hold anything (NaN, non-PD
covariances) without touching the value or receiving gradient.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from calibration.core.gaussian import Gaussian2D


def valid_entries(
    mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor
) -> tuple[Gaussian2D, Tensor, Tensor]:
    """Select the M valid (pedestrian, step) entries.

    Returns the Gaussians ``[M]``, the targets ``[M, 2]`` and each entry's step index
    ``[M]`` (its position along dim 2 of the inputs).
    """
    if mean.dim() != 4 or mean.shape[-1] != 2:
        raise ValueError(f"mean must be [B, N, T, 2], got {tuple(mean.shape)}")
    lead = mean.shape[:-1]
    if cov.shape != (*lead, 2, 2) or target.shape != mean.shape or mask.shape != lead:
        raise ValueError(
            "loss inputs disagree: need mean/target [B, N, T, 2], cov [B, N, T, 2, 2], "
            f"mask [B, N, T]; got mean {tuple(mean.shape)}, cov {tuple(cov.shape)}, "
            f"target {tuple(target.shape)}, mask {tuple(mask.shape)}"
        )
    if mask.dtype != torch.bool:
        raise ValueError(f"mask must be a bool tensor, got {mask.dtype}")
    step = torch.arange(lead[2], device=mask.device).expand(lead)[mask]
    if step.numel() == 0:
        raise ValueError("the mask selects no (pedestrian, step) entry: nothing to score")
    return Gaussian2D(mean[mask], cov[mask]), target[mask], step


class NLLLoss(nn.Module):
    """Mean of −log N(target; mean, cov) over the valid (pedestrian, step) entries."""

    def forward(self, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> Tensor:
        """Inputs as in the module docstring → scalar."""
        g, x, _ = valid_entries(mean, cov, target, mask)
        return -g.log_prob(x).mean()


#: The original code bases' density floor: −log max(density, 1e-20) (``train.loop=original``).
DENSITY_FLOOR = 1e-20


def scene_nll(mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Each scene's mean NLL over its valid (pedestrian, step) entries, with the original code
    bases' density floor (the NLL capped at −log 1e-20 ≈ 46.05, without gradient beyond it, as
    their clamp of the density): inputs as in the module docstring → ``[B]`` (NaN for a scene
    without a valid entry)."""
    g, x, _ = valid_entries(mean, cov, target, mask)
    nll = (-g.log_prob(x)).clamp_max(-math.log(DENSITY_FLOOR))
    b = mean.shape[0]
    scene = torch.arange(b, device=mask.device)[:, None, None].expand(mask.shape)[mask]
    total = nll.new_zeros(b).index_add(0, scene, nll)
    return total / torch.bincount(scene, minlength=b).to(nll.dtype)
