"""Where and how ΔESV is scored: a :class:`ScoringReading` (``evaluate score.*``).

- ``space``: ``position`` (the study's: the displacement Gaussians cumulated from the last
  observed position, covariances summed over the steps, at the true positions),
  ``displacement`` (each step's displacement Gaussian at the true displacement),
  ``position_step`` (the position means with each step's own displacement covariance, not
  summed, at the true positions: as Golchoubian's VLSTM / SLSTM test code scores, reverting
  only the means to positions), or ``sampled`` (as the original Social-STGCNN and DSTIGCN
  sample: a bivariate normal drawn per step from the displacement Gaussians and
  cumulative-summed from the last observed position, ``samples`` trajectories; their
  empirical mean and covariance (``n − 1``) at the true positions).
- ``correlation``: ``keep`` or ``drop`` (ρ of the predicted displacement Gaussians set to 0
  before anything else; in position and displacement space the same as zeroing the scored
  covariance's off-diagonal, the diagonal of a sum being the sum of the diagonals).
- ``pooling``: ``pooled`` over every (pedestrian, step) or ``per_step`` (each predicted step
  over its pedestrians, then the mean of the steps;
  :class:`~calibration.metrics.esv.StepDeltaESV`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from calibration.core.gaussian import Gaussian2D
from calibration.metrics.esv import POOLINGS, StepDeltaESV

SPACES = ("position", "displacement", "position_step", "sampled")
CORRELATIONS = ("keep", "drop")


@dataclass(frozen=True)
class ScoringReading:
    """One way of scoring ΔESV (see module); the defaults are the study's."""

    space: str = "position"
    correlation: str = "keep"
    pooling: str = "pooled"
    samples: int = 20  # trajectories of space=sampled

    def __post_init__(self) -> None:
        for name, choices in (("space", SPACES), ("correlation", CORRELATIONS)):
            if getattr(self, name) not in choices:
                raise ValueError(
                    f"score.{name}={getattr(self, name)} is not one of {', '.join(choices)}."
                )
        if self.pooling not in POOLINGS:
            raise ValueError(f"score.pooling={self.pooling} is not one of {', '.join(POOLINGS)}.")
        if self.space == "sampled" and self.samples < 2:
            raise ValueError(
                f"score.space=sampled needs at least 2 trajectories for a covariance; got "
                f"samples={self.samples}."
            )

    def differs(self) -> dict[str, str]:
        """``score.<option>`` → value of each option other than the study's."""
        default = ScoringReading()
        return {
            f"score.{k}": getattr(self, k)
            for k in ("space", "correlation", "pooling")
            if getattr(self, k) != getattr(default, k)
        }

    def gaussians(
        self,
        disp: Gaussian2D,
        origin: Tensor,
        fut: Tensor,
        generator: torch.Generator | None = None,
    ) -> tuple[Gaussian2D, Tensor]:
        """The scored Gaussians ``[..., T]`` and their targets ``[..., T, 2]``.

        Args:
            disp: predicted displacement Gaussians, time on the last leading axis ``[..., T]``.
            origin: last observed positions ``[..., 2]``.
            fut: true future positions ``[..., T, 2]``.
            generator: random source of ``space=sampled``.
        """
        if self.correlation == "drop":
            eye = torch.eye(2, dtype=disp.cov.dtype, device=disp.cov.device)
            disp = Gaussian2D(disp.mean, disp.cov * eye)
        if self.space == "displacement":
            return disp, torch.cat((origin[..., None, :], fut), dim=-2).diff(dim=-2)
        if self.space == "position":
            return disp.cumulate(origin, dim=-1), fut
        if self.space == "position_step":
            return Gaussian2D(disp.cumulate(origin, dim=-1).mean, disp.cov), fut
        paths = origin[..., None, :] + disp.sample(self.samples, generator).cumsum(-2)
        mean = paths.mean(0)
        centred = paths - mean
        cov = torch.einsum("s...i,s...j->...ij", centred, centred) / (self.samples - 1)
        return Gaussian2D(mean, cov), fut


def reading_esv(
    reading: ScoringReading,
    disp: Gaussian2D,
    origin: Tensor,
    fut: Tensor,
    mask: Tensor | None = None,
    generator: torch.Generator | None = None,
) -> dict[str, float]:
    """ΔESV_1..3 and mean |ΔESV| of displacement Gaussians ``[..., T]`` under ``reading``
    (``origin [..., 2]``, ``fut [..., T, 2]``, ``mask [..., T]`` as in
    :meth:`ScoringReading.gaussians`)."""
    gauss, target = reading.gaussians(disp, origin, fut, generator)
    metric = StepDeltaESV(gauss.shape[-1], reading.pooling)
    metric.update(gauss.mean, gauss.cov, target, mask)
    return {k: float(v) for k, v in metric.compute().items()}
