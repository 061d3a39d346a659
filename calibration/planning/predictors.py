"""Pedestrian predictors as the planner sees them: observed positions in, Gaussians out.

The planner's only link to the training side is an object with ``predict``; trained
checkpoints come through ``calibration.forecasting.forecaster.load_predictor`` (imported lazily, so
that torch stays out of the planning import path).
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from calibration import PRED_LEN


class Predictor(Protocol):
    """Anything that forecasts pedestrians in position space (metres)."""

    def predict(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``obs [N, 8, 2]`` observed positions → ``mean [N, 12, 2]``, ``cov [N, 12, 2, 2]``."""
        ...


@dataclass(frozen=True)
class ConstantVelocityPredictor:
    """Extrapolate the last observed step; isotropic σ_k = sigma0 + k · growth (k = 1..12)."""

    sigma0: float = 0.1
    growth: float = 0.05
    horizon: int = PRED_LEN

    def __post_init__(self) -> None:
        if self.sigma0 <= 0 or self.growth < 0 or self.horizon < 1:
            raise ValueError(
                f"constant-velocity predictor needs sigma0 > 0, growth >= 0 and horizon >= 1; "
                f"got sigma0={self.sigma0}, growth={self.growth}, horizon={self.horizon}."
            )

    def predict(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``obs [N, T, 2]`` (T ≥ 2) → ``mean [N, H, 2]``, ``cov [N, H, 2, 2]``."""
        obs = np.asarray(obs, dtype=np.float64)
        k = np.arange(1, self.horizon + 1, dtype=np.float64)
        velocity = obs[:, -1] - obs[:, -2]  # [N, 2] metres per frame
        mean = obs[:, -1, None, :] + k[None, :, None] * velocity[:, None, :]
        sigma = self.sigma0 + k * self.growth  # [H]
        cov = np.zeros((len(obs), self.horizon, 2, 2))
        cov[:, :, 0, 0] = cov[:, :, 1, 1] = sigma**2
        return mean, cov


@dataclass(frozen=True)
class ScaledPredictor:
    """``base``'s forecasts with covariance k scaled by ``scales[k]`` (means unchanged)."""

    base: Predictor
    scales: tuple[float, ...]

    def predict(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean, cov = self.base.predict(obs)
        return mean, cov * np.asarray(self.scales)[None, :, None, None]


def moment_match(means: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One Gaussian of the equal mixture of ``means [S, ..., 2]``, ``covs [S, ..., 2, 2]``:
    the mixture's mean and covariance (mean of Σ + μμᵀ, minus the mean's outer product)."""
    mean = means.mean(0)
    second = (covs + means[..., :, None] * means[..., None, :]).mean(0)
    return mean, second - mean[..., :, None] * mean[..., None, :]


@dataclass(frozen=True)
class EnsemblePredictor:
    """A deep ensemble: the ``members``' forecasts moment-matched into one Gaussian per
    pedestrian and step (:func:`moment_match`)."""

    members: tuple[Predictor, ...]

    def predict(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        answers = [member.predict(obs) for member in self.members]
        means = np.stack([np.asarray(m, dtype=np.float64) for m, _ in answers])
        return moment_match(means, np.stack([np.asarray(c, dtype=np.float64) for _, c in answers]))


@dataclass(frozen=True)
class PredictorSpec:
    """A picklable recipe for a predictor, built inside each worker process.

    ``kind``: ``constant_velocity`` (``params`` go to :class:`ConstantVelocityPredictor`) or
    ``checkpoint`` (``checkpoint`` is loaded by
    ``calibration.forecasting.forecaster.load_predictor``) or ``ensemble`` (the
    :class:`EnsemblePredictor` of ``checkpoints``, two or more). ``cov_scales``: per-step
    factors of a post-hoc recalibration (``calibration.forecasting.posthoc``) applied to a
    checkpoint's covariances; empty = none.
    """

    kind: str = "constant_velocity"
    checkpoint: str | None = None
    params: dict[str, Any] = field(default_factory=dict)
    cov_scales: tuple[float, ...] = ()
    checkpoints: tuple[str, ...] = ()

    def __call__(self) -> Predictor:
        if self.kind == "constant_velocity":
            names = {f.name for f in dataclasses.fields(ConstantVelocityPredictor)}
            unknown = sorted(set(self.params) - names)
            if unknown:
                raise ValueError(
                    f"unknown constant-velocity predictor option(s) {unknown}; "
                    f"valid options are {sorted(names)}."
                )
            return ConstantVelocityPredictor(**self.params)
        if self.kind == "checkpoint":
            if not self.checkpoint:
                raise ValueError("predictor kind 'checkpoint' needs a checkpoint path.")
            from calibration.forecasting.forecaster import load_predictor

            predictor = load_predictor(self.checkpoint)
            return ScaledPredictor(predictor, self.cov_scales) if self.cov_scales else predictor
        if self.kind == "ensemble":
            if len(self.checkpoints) < 2:
                raise ValueError(
                    f"predictor kind 'ensemble' needs two or more checkpoints; got "
                    f"{list(self.checkpoints)}."
                )
            from calibration.forecasting.forecaster import load_predictor

            return EnsemblePredictor(tuple(load_predictor(c) for c in self.checkpoints))
        raise ValueError(
            f"unknown predictor kind {self.kind!r}; choose 'constant_velocity', 'checkpoint' "
            "or 'ensemble'."
        )


class MemoPredictor:
    """``predictor`` with its last ``size`` answers remembered by their input.

    The predictor sees the recorded pedestrians only, never the robot, so the four start–goal
    pairs of a scenario ask it the same questions frame by frame. Meant for deterministic
    predictors (a checkpoint in eval mode, constant velocity); answers are shared, not copied.
    """

    def __init__(self, predictor: Predictor, size: int = 512) -> None:
        self.predictor, self.size = predictor, size
        self._answers: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()

    def predict(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """As the wrapped predictor's ``predict``."""
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        key = (obs.shape, obs.tobytes())
        if key in self._answers:
            self._answers.move_to_end(key)
            return self._answers[key]
        answer = self.predictor.predict(obs)
        self._answers[key] = answer
        if len(self._answers) > self.size:
            self._answers.popitem(last=False)
        return answer
