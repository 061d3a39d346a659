"""Geometry of the planner: Du Toit's κ, the tangent half-spaces, the unicycle rollout, the
Euclidean sub-step interpolation and the closest approach of two linear motions."""

from __future__ import annotations

import numpy as np


def du_toit_kappa(cov: np.ndarray, p_col: float, a_col: float) -> np.ndarray:
    """κ [...] with κ² = max(0, −2 ln(√det(2πΣ) p_col / A_col)) for ``cov [..., 2, 2]``."""
    sqrt_det = 2 * np.pi * np.sqrt(np.maximum(np.linalg.det(cov), 1e-300))
    return np.sqrt(np.maximum(0.0, -2.0 * np.log(sqrt_det * p_col / a_col)))


def _unit_or_x(delta: np.ndarray) -> np.ndarray:
    """``delta [..., 2]`` with (near-)zero rows replaced by the x axis (any direction works)."""
    small = np.linalg.norm(delta, axis=-1, keepdims=True) < 1e-9
    return np.where(small, np.array([1.0, 0.0]), delta)


def mahalanobis_halfspace(p_bar: np.ndarray, mu: np.ndarray, cov_inv: np.ndarray) -> np.ndarray:
    """Normal ``w [..., 2]`` with ℓ(p) = wᵀ(p − μ) ≤ d_MD(p) everywhere, equal at ``p_bar``.

    w = Σ⁻¹(p̄ − μ) / ‖Σ^{-½}(p̄ − μ)‖ (Cauchy–Schwarz), so ℓ(p) ≥ κ implies d_MD(p) ≥ κ.
    """
    delta = _unit_or_x(p_bar - mu)
    g = np.einsum("...ij,...j->...i", cov_inv, delta)
    return g / np.sqrt(np.einsum("...i,...i->...", delta, g))[..., None]


def euclidean_halfspace(p_bar: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Unit normal ``e [..., 2]`` with eᵀ(p − μ) ≤ ‖p − μ‖, equal at ``p_bar``."""
    delta = _unit_or_x(p_bar - mu)
    return delta / np.linalg.norm(delta, axis=-1, keepdims=True)


def rollout(state: np.ndarray, controls: np.ndarray, dt: float) -> np.ndarray:
    """Euler unicycle rollout: ``state [3]``, ``controls [H, 2]`` → ``states [H + 1, 3]``."""
    states = np.empty((len(controls) + 1, 3))
    states[0] = state
    theta = state[2] + dt * np.concatenate([[0.0], np.cumsum(controls[:, 1])])
    states[:, 2] = theta
    step = dt * controls[:, :1] * np.stack([np.cos(theta[:-1]), np.sin(theta[:-1])], axis=1)
    states[1:, :2] = state[:2] + np.cumsum(step, axis=0)
    return states


def substep_matrix(horizon: int, substeps: int) -> np.ndarray:
    """``[horizon · substeps, horizon + 1]``: row (t, j) interpolates times t and t + 1 at
    (j + 1) / substeps, so the last row of each step is step t + 1 itself."""
    rows = np.zeros((horizon * substeps, horizon + 1))
    for t in range(horizon):
        for j in range(substeps):
            f = (j + 1) / substeps
            rows[t * substeps + j, t : t + 2] = 1.0 - f, f
    return rows


def closest_approach(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Minimum distance ``[P]`` between a point moving a0 → a1 and points ``b0 → b1 [P, 2]``.

    Both move linearly over the same interval. A NaN end (pedestrian absent at that frame)
    reduces the check to the other end; NaN at both gives NaN.
    """
    b0 = np.where(np.isnan(b0), b1, b0)
    b1 = np.where(np.isnan(b1), b0, b1)
    r0, dr = a0 - b0, (a1 - a0) - (b1 - b0)
    denom = np.einsum("pi,pi->p", dr, dr)
    tau = np.clip(-np.einsum("pi,pi->p", r0, dr) / np.where(denom > 0, denom, 1.0), 0.0, 1.0)
    return np.linalg.norm(r0 + tau[:, None] * dr, axis=1)


def segment_point_distance(a0: np.ndarray, a1: np.ndarray, g: np.ndarray) -> float:
    """Distance from point ``g [2]`` to the segment a0 → a1."""
    return float(closest_approach(a0, a1, g[None], g[None])[0])
