"""The paper's calibration loss: KDE estimate of the CDF of squared Mahalanobis distances vs χ²₂.

Per predicted step t, the squared Mahalanobis distances D_t^i of all valid pedestrians of the
batch (all scenes pooled) are binned on centres c_j = j · bin_step, j = 0 … k_t − 1, with
k_t = ⌊max_i D_t^i / bin_step⌋ + 1 (the grid is a constant: the maximum is detached).

Reading of "a Gaussian kernel followed by a softmax normalisation with temperature T"
------------------------------------------------------------------------------------------
Each distance spreads unit mass over the bins by a softmax over bins of the logits
−(c_j − D_i)² / T::

    w_ij = softmax_j(−(c_j − D_i)² / T),   p̂(c_j) = mean_i w_ij,   F̂(c_j) = Σ_{j' ≤ j} p̂(c_j').

The literal reading, a softmax over bins of the kernel density estimate divided by T, is
wrong for this purpose: with T = 0.005 the densities (order 0.1–1) become logits spread over
tens to hundreds of units, so nearly all mass lands on the densest bin and the "CDF" is a
step at the mode (on 500 χ²₂ draws it misses the empirical CDF by up to 0.83). The per-distance
softmax above is a Gaussian kernel (std √(T/2) ≈ 0.05 for T = 0.005) normalised over the bins
that exist, so each distance carries exactly 1/N of the mass; F̂ is then a smoothed empirical
CDF and agrees with it to about 0.01 (the paper's Fig. 3 claims this agreement).

    L_CDF,t = mean_j |F̂(c_j) − (1 − exp(−c_j / 2))|
    mean_t  = mean_i ‖μ_t^i − X_t^i‖ (``l2``)  or  mean_i ‖μ_t^i − X_t^i‖² (``mse``)
    loss    = mean over steps with a valid pedestrian of (β · L_CDF,t + mean_t)

Cost
----
A kernel weight more than W bins from a distance's nearest bin has logit below −40
(exp(−40) ≈ 4e-18), so each distance's softmax is evaluated on its 2W + 1 nearest bins only
(91 for the defaults), clipped to the grid — the same normalisation over existing bins as the
dense computation, which it matches to ~1e-17 relative. The window weights of every step are
scattered into one flat grid (the per-step grids laid end to end) and cumulated, all in float64.
Time and memory are O(distances · W + bins), with no loop over steps, pedestrians or bins.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from calibration.losses.nll import valid_entries

TAIL_LOGIT = 40.0
MAX_BINS = 10_000_000
MEAN_TERMS = ("l2", "mse")


def window_half_width(bin_step: float, temperature: float) -> int:
    """Bins W kept on each side of a distance's nearest bin.

    The nearest dropped bin lies at least (W + ½) · bin_step from the distance, so its logit is
    at most −((W + ½) · bin_step)² / temperature ≤ −TAIL_LOGIT.
    """
    return max(0, math.ceil(math.sqrt(TAIL_LOGIT * temperature) / bin_step - 0.5))


def grid_cdf(
    d2: Tensor,
    group: Tensor,
    count: Tensor,
    bin_step: float,
    temperature: float,
    max_bins: int = MAX_BINS,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Estimated CDFs of S groups of squared distances, on one flat grid of K = Σ_s k_s bins.

    ``d2 [M]`` distances; ``group [M]`` each distance's group in [0, S); ``count [S]`` the
    group sizes (all > 0). Returns float64 ``centres [K]`` and ``cdf [K]``, each bin's group
    ``bin_group [K]`` and the bins per group ``bins [S]``; group s owns the K-slice
    ``[Σ_{s'<s} k_s', Σ_{s'≤s} k_s')``. Computed in float64: the sums over thousands of
    distances and up to millions of bins must hold 1e-6.
    """
    n_groups = count.numel()
    dmax = d2.new_zeros(n_groups).scatter_reduce(0, group, d2.detach(), "amax", include_self=False)
    dmax_host = dmax.tolist()
    if not all(math.isfinite(v) for v in dmax_host):
        raise ValueError(
            "a squared Mahalanobis distance is NaN or infinite: check the predicted covariances."
        )
    bins_host = [math.floor(max(v, 0.0) / bin_step) + 1 for v in dmax_host]
    total = sum(bins_host)
    if total > max_bins:
        raise ValueError(
            f"the CDF grid needs {total} bins (max squared Mahalanobis distance "
            f"{max(dmax_host):.4g} at bin_step {bin_step}), more than max_bins={max_bins}; "
            "raise max_bins or bin_step."
        )
    d2, device = d2.double(), d2.device
    bins = torch.tensor(bins_host, device=device)
    start = bins.cumsum(0) - bins

    half = window_half_width(bin_step, temperature)
    offsets = torch.arange(-half, half + 1, device=device)  # [2W+1]
    last = (bins[group] - 1)[:, None]  # [M, 1]
    nearest = torch.round(d2.detach() / bin_step).long().clamp_min(0)
    nearest = torch.minimum(nearest, last[:, 0])
    resid = d2 - nearest.double() * bin_step  # D − c_nearest, carries the gradient
    j = nearest[:, None] + offsets  # [M, 2W+1] bin index within the group
    logits = -(((offsets.double() * bin_step)[None] - resid[:, None]) ** 2) / temperature
    logits = logits.masked_fill((j < 0) | (j > last), -math.inf)
    weights = torch.softmax(logits, dim=1) / count[group, None]
    flat = start[group, None] + torch.minimum(j.clamp_min(0), last)  # dropped slots weigh 0
    density = d2.new_zeros(total).index_add(0, flat.flatten(), weights.flatten())

    bin_group = torch.repeat_interleave(
        torch.arange(n_groups, device=device), bins, output_size=total
    )
    running = density.cumsum(0)
    cdf = running - (running - density)[start][bin_group]
    centres = (torch.arange(total, device=device) - start[bin_group]).double() * bin_step
    return centres, cdf, bin_group, bins


def estimated_cdf(
    d2: Tensor, bin_step: float = 0.01, temperature: float = 0.005, max_bins: int = MAX_BINS
) -> tuple[Tensor, Tensor]:
    """The loss's CDF estimate for one set of squared distances ``d2 [N]``.

    Returns ``centres [k]`` and ``cdf [k]`` (d2's dtype) on the grid [0, max d2].
    """
    if d2.dim() != 1 or d2.numel() == 0:
        raise ValueError(f"estimated_cdf needs a non-empty 1-D tensor, got {tuple(d2.shape)}")
    group = torch.zeros(d2.numel(), dtype=torch.long, device=d2.device)
    count = torch.tensor([d2.numel()], device=d2.device)
    centres, cdf, _, _ = grid_cdf(d2, group, count, bin_step, temperature, max_bins)
    return centres.to(d2.dtype), cdf.to(d2.dtype)


class CDFLoss(nn.Module):
    """β · L_CDF + mean term, averaged over predicted steps (see the module docstring).

    Inputs as in :mod:`calibration.losses.nll`: ``mean [B, N, T, 2]``, ``cov [B, N, T, 2, 2]``,
    ``target [B, N, T, 2]``, ``mask [B, N, T]`` → scalar. ``max_bins`` caps the total grid
    size (all steps together) with a clear error instead of an out-of-memory crash.
    """

    def __init__(
        self,
        beta: float,
        bin_step: float = 0.01,
        temperature: float = 0.005,
        mean_term: str = "l2",
        max_bins: int = MAX_BINS,
    ) -> None:
        super().__init__()
        if beta < 0:
            raise ValueError(f"CDF loss beta must be ≥ 0, got {beta}")
        if bin_step <= 0 or temperature <= 0:
            raise ValueError(
                f"CDF loss bin_step and temperature must be > 0, got {bin_step}, {temperature}"
            )
        if mean_term not in MEAN_TERMS:
            raise ValueError(f"unknown mean_term {mean_term!r}; choose one of {list(MEAN_TERMS)}")
        self.beta = float(beta)
        self.bin_step = float(bin_step)
        self.temperature = float(temperature)
        self.mean_term = mean_term
        self.max_bins = int(max_bins)

    def terms(
        self, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Per step with a valid pedestrian: ``steps [S]`` (indices along dim 2),
        ``cdf_term [S]`` (L_CDF,t) and ``mean_term [S]``."""
        g, x, step = valid_entries(mean, cov, target, mask)
        steps, group = torch.unique(step, return_inverse=True)
        count = torch.bincount(group, minlength=steps.numel())
        d2 = g.mahalanobis_sq(x)
        centres, cdf, bin_group, bins = grid_cdf(
            d2, group, count, self.bin_step, self.temperature, self.max_bins
        )
        err = (cdf + torch.expm1(-centres / 2)).abs()  # |F̂ − (1 − e^{−c/2})|
        cdf_term = err.new_zeros(steps.numel()).index_add(0, bin_group, err) / bins
        diff = x - g.mean
        per = (
            diff.square().sum(-1)
            if self.mean_term == "mse"
            else torch.linalg.vector_norm(diff, dim=-1)
        )
        mean_term = per.new_zeros(steps.numel(), dtype=torch.float64).index_add(
            0, group, per.double()
        )
        return steps, cdf_term.to(d2.dtype), (mean_term / count).to(d2.dtype)

    def forward(self, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> Tensor:
        _, cdf_term, mean_term = self.terms(mean, cov, target, mask)
        return (self.beta * cdf_term + mean_term).mean()

    def extra_repr(self) -> str:
        return (
            f"beta={self.beta}, bin_step={self.bin_step}, temperature={self.temperature}, "
            f"mean_term={self.mean_term!r}, max_bins={self.max_bins}"
        )
