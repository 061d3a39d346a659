"""The one bivariate-Gaussian type used by models, losses, metrics and the planner.

Every architecture emits, per pedestrian and predicted step, five raw numbers
``(μx, μy, raw σx, raw σy, raw ρ)`` describing a Gaussian over that step's *displacement*.
:meth:`Gaussian2D.from_raw` turns them into a mean and a positive-definite covariance;
:meth:`Gaussian2D.cumulate` turns per-step displacement Gaussians into position Gaussians
(last observed position + cumulative sum of means, cumulative sum of covariances: the steps
are treated as independent).

All operations use closed-form 2×2 algebra, broadcast over any leading shape ``[...]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

SIGMA_MIN = 1e-3
SIGMA_MAX = 1e2
RHO_MAX = 0.99
LOG_2PI = math.log(2 * math.pi)


@dataclass(frozen=True)
class Gaussian2D:
    """Bivariate Gaussians with mean ``[..., 2]`` and covariance ``[..., 2, 2]``."""

    mean: Tensor
    cov: Tensor

    @classmethod
    def from_raw(
        cls,
        raw: Tensor,
        sigma_min: float = SIGMA_MIN,
        sigma_max: float = SIGMA_MAX,
        rho_max: float = RHO_MAX,
        bounded: bool = True,
    ) -> Gaussian2D:
        """Raw network outputs ``[..., 5]`` → Gaussian.

        σ = exp(raw) clamped to ``[sigma_min, sigma_max]`` and ρ = rho_max · tanh(raw), so the
        covariance is positive definite (det ≥ σx²σy²(1 − rho_max²) > 0) for any finite input.
        ``bounded=False``: σ = exp(raw) and ρ = tanh(raw), unclamped, as the original code
        bases build them (``train.loop=original``); saturated outputs then give a singular or
        non-finite covariance.
        """
        if raw.shape[-1] != 5:
            raise ValueError(
                f"raw Gaussian parameters need 5 values in the last dim, got {raw.shape}"
            )
        mean = raw[..., :2]
        if bounded:
            log_lo, log_hi = math.log(sigma_min), math.log(sigma_max)
            sigma = torch.exp(raw[..., 2:4].clamp(log_lo, log_hi))
            rho = rho_max * torch.tanh(raw[..., 4])
        else:
            sigma, rho = torch.exp(raw[..., 2:4]), torch.tanh(raw[..., 4])
        sx, sy = sigma[..., 0], sigma[..., 1]
        cxy = rho * sx * sy
        cov = torch.stack((torch.stack((sx * sx, cxy), -1), torch.stack((cxy, sy * sy), -1)), -2)
        return cls(mean, cov)

    @property
    def shape(self) -> torch.Size:
        """Leading shape ``[...]`` (without the trailing 2 or 2×2)."""
        return self.mean.shape[:-1]

    def det(self) -> Tensor:
        """Covariance determinants ``[...]``."""
        c = self.cov
        return c[..., 0, 0] * c[..., 1, 1] - c[..., 0, 1] * c[..., 1, 0]

    def precision(self) -> Tensor:
        """Inverse covariances ``[..., 2, 2]``."""
        c = self.cov
        adj = torch.stack(
            (
                torch.stack((c[..., 1, 1], -c[..., 0, 1]), -1),
                torch.stack((-c[..., 1, 0], c[..., 0, 0]), -1),
            ),
            -2,
        )
        return adj / self.det()[..., None, None]

    def mahalanobis_sq(self, x: Tensor) -> Tensor:
        """Squared Mahalanobis distances ``[...]`` of points ``x [..., 2]``."""
        d = x - self.mean
        c = self.cov
        a, b, e = c[..., 0, 0], c[..., 0, 1], c[..., 1, 1]
        num = e * d[..., 0] ** 2 - 2 * b * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2
        return num / self.det()

    def mahalanobis(self, x: Tensor) -> Tensor:
        """Mahalanobis distances ``[...]`` (not squared)."""
        return self.mahalanobis_sq(x).clamp_min(1e-12).sqrt()

    def log_prob(self, x: Tensor) -> Tensor:
        """Log densities ``[...]`` of points ``x [..., 2]``."""
        return -0.5 * (self.mahalanobis_sq(x) + torch.log(self.det()) + 2 * LOG_2PI)

    def cholesky(self) -> Tensor:
        """Lower Cholesky factors ``[..., 2, 2]`` in closed form."""
        c = self.cov
        l11 = c[..., 0, 0].sqrt()
        l21 = c[..., 1, 0] / l11.clamp_min(1e-12)
        l22 = (c[..., 1, 1] - l21 * l21).clamp_min(1e-12).sqrt()
        zero = torch.zeros_like(l11)
        return torch.stack((torch.stack((l11, zero), -1), torch.stack((l21, l22), -1)), -2)

    def sample(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """``n`` i.i.d. draws per Gaussian: ``[n, ..., 2]``."""
        z = torch.randn(
            (n, *self.mean.shape),
            generator=generator,
            device=self.mean.device,
            dtype=self.mean.dtype,
        )
        return self.mean + torch.einsum("...ij,n...j->n...i", self.cholesky(), z)

    def cumulate(self, origin: Tensor, dim: int = -1) -> Gaussian2D:
        """Displacement Gaussians → position Gaussians along time axis ``dim`` of the leading shape.

        ``origin [..., 2]`` (leading shape without the time axis) is the last observed position;
        position mean_t = origin + Σ_{s≤t} mean_s, covariance_t = Σ_{s≤t} cov_s.
        """
        dim = dim % len(self.shape)
        mean = origin.unsqueeze(dim) + self.mean.cumsum(dim)
        return Gaussian2D(mean, self.cov.cumsum(dim))

    def __getitem__(self, index) -> Gaussian2D:
        """Index the leading shape, e.g. ``g[mask]``."""
        return Gaussian2D(self.mean[index], self.cov[index])

    def detach(self) -> Gaussian2D:
        return Gaussian2D(self.mean.detach(), self.cov.detach())
