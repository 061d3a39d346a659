"""The paper's calibration loss: KDE estimate of the CDF of squared Mahalanobis distances vs χ²₂.

Why we read the paper this way, in prose: ``docs/cdf_loss.md``.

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
dense computation, which it matches to ~1e-17 relative. The windows' weights are one autograd
node (:class:`KernelDensity`) whose backward is the softmax's gradient in closed form: the
loss's [distances, 2W + 1] arrays are read about a third as often as autograd's chain would.

Only bins inside some window carry density, so only those are materialised: the windows of
all steps, laid on one flat axis (the per-step grids end to end), are merged into disjoint
segments, and F̂ on a segment is the mass of the windows below it (their count / N, as each
window has unit mass) plus the cumulated weights inside it. Between segments F̂ is a constant
c0, and with r = exp(−bin_step / 2) the gap's error sum Σ_j |r^j − (1 − c0)| has a closed
form: two geometric sums split where r^j crosses 1 − c0. Gaps carry no gradient (their level
is a count), which is exact. Time and memory are O(distances · W), whatever max D is (one
over-confident outlier at D = 10⁸ means 10¹⁰ bins but no extra work); no loop over steps,
pedestrians or bins. Everything is float64, and bin indices must stay exact in it: a grid
beyond 2⁵³ bins (D ≳ 9e13 at bin_step 0.01) is refused.

Level grid (``grid="level"``, beyond the paper)
-----------------------------------------------
The paper's bins are even in d² up to max D, so with heavy-tailed residuals most of them lie
in the tail. The level grid compares instead the smooth empirical CDF of the confidence levels
u_i = 1 − exp(−D_i / 2) (uniform on [0, 1] when calibrated) with the identity on L even
levels p_j = (j − ½) / L::

    F̂(p_j) = mean_i σ((p_j − u_i) / level_width),   L_CDF,t = mean_j |F̂(p_j) − p_j|

For L = 100 these are the levels of mean |ΔESV|, which the loss tends to as level_width → 0.
Cost O(distances · L), whatever max D is; no max-D dependence at all.

Pooling
-------
``pooling="batch"`` (default) pools the pedestrians of all scenes of the batch per step, as
above. ``pooling="scene"`` computes one L_CDF and one mean term per scene and step, averages
them over that scene's steps and then over the batch's scenes: the original implementations'
loop of one scene per forward pass, with the losses of a batch's scenes averaged.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor, nn

from calibration.losses.nll import valid_entries

TAIL_LOGIT = 40.0
MAX_GRID_BINS = 2**53
MEAN_TERMS = ("l2", "mse")
GRIDS = ("paper", "level")
POOLINGS = ("batch", "scene")


def window_half_width(bin_step: float, temperature: float) -> int:
    """Bins W kept on each side of a distance's nearest bin.

    The nearest dropped bin lies at least (W + ½) · bin_step from the distance, so its logit is
    at most −((W + ½) · bin_step)² / temperature ≤ −TAIL_LOGIT.
    """
    return max(0, math.ceil(math.sqrt(TAIL_LOGIT * temperature) / bin_step - 0.5))


def raise_non_finite() -> None:
    raise ValueError(
        "a squared Mahalanobis distance is NaN or infinite: check the predicted covariances."
    )


def grid_bins(d2: Tensor, group: Tensor, n_groups: int, bin_step: float) -> Tensor:
    """Bins k_s = ⌊max D / bin_step⌋ + 1 of each group's grid ``[n_groups]`` (int64)."""
    dmax = d2.new_zeros(n_groups).scatter_reduce(0, group, d2.detach(), "amax", include_self=False)
    dmax_host = dmax.tolist()
    if not all(math.isfinite(v) for v in dmax_host):
        raise_non_finite()
    bins = [math.floor(max(v, 0.0) / bin_step) + 1 for v in dmax_host]
    if max(bins) > MAX_GRID_BINS:
        raise ValueError(
            f"a squared Mahalanobis distance of {max(dmax_host):.4g} needs {max(bins):.4g} bins "
            f"at bin_step {bin_step}, beyond 2**53 where float64 bin indices stop being exact: "
            "check the predicted covariances."
        )
    return torch.tensor(bins, device=d2.device)


class KernelWindows(NamedTuple):
    """Each distance's kernel window on its group's grid: the window's slots k = 0 … 2W cover
    bins ``nearest − W + k``; ``first`` and ``last [M]`` are the window's first and last bin
    inside the grid (slots beyond the grid carry weight 0); ``resid [M]`` = D − c_nearest,
    float64, carrying the gradient."""

    nearest: Tensor
    first: Tensor
    last: Tensor
    resid: Tensor


def kernel_windows(
    d2: Tensor, group: Tensor, bins: Tensor, bin_step: float, temperature: float
) -> KernelWindows:
    """The windows of distances ``d2 [M]`` of groups ``group [M]`` (``bins [S]`` per group)."""
    half = window_half_width(bin_step, temperature)
    d2 = d2.double()
    top = bins[group] - 1  # [M] the grid's last bin
    nearest = torch.minimum(torch.round(d2.detach() / bin_step).long().clamp_min(0), top)
    first = (nearest - half).clamp_min(0)
    last = torch.minimum(nearest + half, top)
    return KernelWindows(nearest, first, last, d2 - nearest.double() * bin_step)


class KernelDensity(torch.autograd.Function):
    """Every distance's kernel weights ``w_ik = softmax_k(−(o_k · bin_step − r_i)² / T)`` over
    the slots o_k = −W … W of its window that lie on its grid, summed into bins.

    Inputs: ``resid [M]`` (r_i, float64), ``lo`` and ``hi [M]`` (the first and last slot on the
    grid), ``base [M]`` (the output bin of slot 0; slots off the grid add their weight 0 to a
    clamped bin), ``n_bins``, ``bin_step``, ``temperature``. Returns float64 ``[n_bins]``.

    Its backward is the softmax's in closed form, with Σ_k w_ik = 1:
    ∂L/∂r_i = (2 / T) · (Σ_k w_ik g_ik o_k·bin_step − (Σ_k w_ik g_ik)(Σ_k w_ik o_k·bin_step)),
    g_ik the output gradient at slot k's bin: three passes over the [M, 2W+1] weights where
    autograd's chain of the same expression takes about ten.
    """

    @staticmethod
    def forward(ctx, resid, lo, hi, base, n_bins, bin_step, temperature):
        half = window_half_width(bin_step, temperature)
        slots = torch.arange(2 * half + 1, device=resid.device)
        offsets = (slots - half).double() * bin_step  # [2W+1]
        logits = (offsets[None] - resid[:, None]).square_().div_(-temperature)  # [M, 2W+1]
        logits.masked_fill_((slots < lo[:, None]) | (slots > hi[:, None]), -math.inf)
        weights = torch.softmax(logits, dim=1)
        bin_of = (base[:, None] + slots).clamp_(0, n_bins - 1)
        density = weights.new_zeros(n_bins).index_add_(0, bin_of.flatten(), weights.flatten())
        ctx.save_for_backward(weights, bin_of, offsets)
        ctx.temperature = temperature
        return density

    @staticmethod
    def backward(ctx, grad):
        weights, bin_of, offsets = ctx.saved_tensors
        wg = grad[bin_of].mul_(weights)  # [M, 2W+1]
        moments = wg @ torch.stack([torch.ones_like(offsets), offsets], dim=1)  # [M, 2]
        spread = weights @ offsets  # [M]
        d_resid = (moments[:, 1] - moments[:, 0] * spread) * (2 / ctx.temperature)
        return d_resid, None, None, None, None, None, None


def window_density(
    windows: KernelWindows, base: Tensor, n_bins: int, bin_step: float, temperature: float
) -> Tensor:
    """:class:`KernelDensity` of ``windows``, slot 0 of window i landing in bin ``base[i]``."""
    shift = window_half_width(bin_step, temperature) - windows.nearest  # bin → slot
    lo, hi = windows.first + shift, windows.last + shift
    return KernelDensity.apply(windows.resid, lo, hi, base, n_bins, bin_step, temperature)


def gap_error_sum(first: Tensor, last: Tensor, level: Tensor, bin_step: float) -> Tensor:
    """Σ_{j=first}^{last} |level − (1 − exp(−j · bin_step / 2))| in closed form, elementwise.

    Float64 in and out; ``last = first − 1`` gives 0. With r = exp(−bin_step / 2) and
    x = 1 − level the terms are r^j − x up to the crossing ⌊−2 ln x / bin_step⌋ (never
    crossed for x = 0) and x − r^j after it.
    """
    h = bin_step / 2

    def geometric(a: Tensor, b: Tensor) -> Tensor:  # Σ_{j=a}^{b} r^j
        return torch.exp(-a * h) * torch.expm1(-(b - a + 1) * h) / math.expm1(-h)

    x = 1 - level
    cross = torch.floor(-2 * torch.log(x) / bin_step)
    mid = torch.minimum(torch.maximum(cross, first - 1), last)  # last index with r^j ≥ x
    upper = geometric(first, mid) - (mid - first + 1) * x
    return upper + (last - mid) * x - geometric(mid + 1, last)


def cdf_error(
    d2: Tensor, group: Tensor, count: Tensor, bin_step: float, temperature: float
) -> Tensor:
    """L_CDF of S groups of squared distances: mean over each grid of |F̂ − (1 − e^{−c/2})|.

    ``d2 [M]`` distances; ``group [M]`` each distance's group in [0, S); ``count [S]`` the
    group sizes (all > 0). Returns float64 ``[S]``; only the bins under some kernel window are
    materialised (see the module docstring).
    """
    n_groups, device = count.numel(), d2.device
    bins = grid_bins(d2, group, n_groups, bin_step)
    win = kernel_windows(d2, group, bins, bin_step, temperature)
    start = bins.cumsum(0) - bins  # group s owns the flat bins start[s] … start[s] + k_s − 1

    # Merge the windows, sorted along the flat axis, into segments (never across groups).
    lo, hi = start[group] + win.first, start[group] + win.last
    order = torch.argsort(lo)
    lo, hi, grp = lo[order], hi[order], group[order]
    reach = torch.cummax(hi, 0).values
    opens = torch.ones_like(grp, dtype=torch.bool)
    opens[1:] = (lo[1:] > reach[:-1] + 1) | (grp[1:] != grp[:-1])
    closes = torch.ones_like(opens)
    closes[:-1] = opens[1:]
    seg = torch.empty_like(grp).scatter_(0, order, opens.cumsum(0) - 1)  # per distance
    seg_lo, seg_hi, seg_grp = lo[opens], reach[closes], grp[opens]
    n_seg = seg_lo.numel()
    length = seg_hi - seg_lo + 1
    offset = length.cumsum(0) - length  # compact index of each segment's first bin
    n_compact = int(length.sum())

    # F̂ below each segment and right after it: windows of the group wholly below / N.
    group_first = torch.zeros(n_groups, dtype=torch.long, device=device).scatter_reduce(
        0, seg_grp, torch.arange(n_seg, device=device), "amin", include_self=False
    )
    windows = torch.bincount(seg, minlength=n_seg)
    below = windows.cumsum(0) - windows
    below = below - below[group_first][seg_grp]
    level_below = below.double() / count[seg_grp]
    level_above = (below + windows).double() / count[seg_grp]

    # Materialised bins: the kernel weights summed per bin, cumulated within each segment.
    seg_c = torch.repeat_interleave(
        torch.arange(n_seg, device=device), length, output_size=n_compact
    )
    grp_c = seg_grp[seg_c]
    half = window_half_width(bin_step, temperature)
    base = offset[seg] + start[group] + win.nearest - half - seg_lo[seg]  # slot 0's bin
    density = window_density(win, base, n_compact, bin_step, temperature) / count[grp_c]
    running = density.cumsum(0)
    cdf = level_below[seg_c] + running - (running - density)[offset][seg_c]
    local = seg_lo[seg_c] - start[grp_c] + torch.arange(n_compact, device=device) - offset[seg_c]
    err = (cdf + torch.expm1(-local.double() * bin_step / 2)).abs()  # |F̂ − (1 − e^{−c/2})|
    total = err.new_zeros(n_groups).index_add(0, grp_c, err)

    # Gaps: after each segment up to the next one of its group (or the grid's end), and
    # below each group's first segment at level 0.
    upto = start[seg_grp] + bins[seg_grp]
    upto[:-1] = torch.where(seg_grp[1:] == seg_grp[:-1], seg_lo[1:], upto[:-1])
    gap_first = torch.cat([seg_hi + 1 - start[seg_grp], torch.zeros_like(start)])
    gap_last = torch.cat([upto - 1 - start[seg_grp], seg_lo[group_first] - 1 - start])
    gap_level = torch.cat([level_above, level_above.new_zeros(n_groups)])
    gaps = gap_error_sum(gap_first.double(), gap_last.double(), gap_level, bin_step)
    gap_grp = torch.cat([seg_grp, torch.arange(n_groups, device=device)])
    return (total + gaps.new_zeros(n_groups).index_add(0, gap_grp, gaps)) / bins


def level_cdf_error(
    d2: Tensor, group: Tensor, count: Tensor, levels: int, level_width: float
) -> Tensor:
    """L_CDF on the confidence-level grid (module docstring) of S groups of squared distances.

    ``d2 [M]``, ``group [M]`` in [0, S), ``count [S]`` (all > 0) → float64 ``[S]``; the
    weights are ``[M, levels]``.
    """
    if not bool(torch.isfinite(d2.detach()).all()):
        raise_non_finite()
    u = -torch.expm1(-d2.double() / 2)  # [M] confidence level of each distance
    p = (torch.arange(levels, dtype=torch.float64, device=d2.device) + 0.5) / levels  # [L]
    weights = torch.sigmoid((p[None] - u[:, None]) / level_width)  # [M, L]
    cdf = weights.new_zeros(count.numel(), levels).index_add(0, group, weights)
    return (cdf / count[:, None] - p).abs().mean(1)


def estimated_cdf(
    d2: Tensor, bin_step: float = 0.01, temperature: float = 0.005
) -> tuple[Tensor, Tensor]:
    """The loss's CDF estimate for one set of squared distances ``d2 [N]``.

    Returns ``centres [k]`` and ``cdf [k]`` (d2's dtype) on the whole grid [0, max d2]: a
    diagnostic that materialises every bin, which the loss itself never does.
    """
    if d2.dim() != 1 or d2.numel() == 0:
        raise ValueError(f"estimated_cdf needs a non-empty 1-D tensor, got {tuple(d2.shape)}")
    group = torch.zeros(d2.numel(), dtype=torch.long, device=d2.device)
    bins = grid_bins(d2, group, 1, bin_step)
    windows = kernel_windows(d2, group, bins, bin_step, temperature)
    k = int(bins[0])
    base = windows.nearest - window_half_width(bin_step, temperature)
    density = window_density(windows, base, k, bin_step, temperature) / d2.numel()
    centres = torch.arange(k, dtype=torch.float64, device=d2.device) * bin_step
    return centres.to(d2.dtype), density.cumsum(0).to(d2.dtype)


class CDFTerms(NamedTuple):
    """The loss's groups G, one per (scene, step) pool with a valid pedestrian, and their terms
    ``[G]``: ``scene`` (0 for every group under batch pooling: all scenes form one pool),
    ``step`` (index along dim 2), ``cdf`` (L_CDF of the pool) and ``mean`` (its mean term)."""

    scene: Tensor
    step: Tensor
    cdf: Tensor
    mean: Tensor


class CDFLoss(nn.Module):
    """β · L_CDF + mean term, averaged over steps, then scenes (see the module docstring).

    Inputs as in :mod:`calibration.losses.nll`: ``mean [B, N, T, 2]``, ``cov [B, N, T, 2, 2]``,
    ``target [B, N, T, 2]``, ``mask [B, N, T]`` → scalar. ``grid``: ``paper`` (bins in d²,
    ``bin_step``, ``temperature``) or ``level`` (``levels`` confidence levels, sigmoid width
    ``level_width``); ``pooling``: ``batch`` or ``scene``.
    """

    def __init__(
        self,
        beta: float,
        bin_step: float = 0.01,
        temperature: float = 0.005,
        mean_term: str = "l2",
        grid: str = "paper",
        levels: int = 100,
        level_width: float = 0.01,
        pooling: str = "batch",
    ) -> None:
        super().__init__()
        if beta < 0:
            raise ValueError(f"CDF loss beta must be ≥ 0, got {beta}")
        if bin_step <= 0 or temperature <= 0 or level_width <= 0 or levels < 1:
            raise ValueError(
                "CDF loss bin_step, temperature and level_width must be > 0 and levels ≥ 1, got "
                f"{bin_step}, {temperature}, {level_width}, {levels}"
            )
        for option, value, choices in (
            ("mean_term", mean_term, MEAN_TERMS),
            ("grid", grid, GRIDS),
            ("pooling", pooling, POOLINGS),
        ):
            if value not in choices:
                raise ValueError(
                    f"unknown {option} {value!r}; choose one of {list(choices)} "
                    f"(loss.{option}=<name>)."
                )
        self.beta = float(beta)
        self.bin_step = float(bin_step)
        self.temperature = float(temperature)
        self.mean_term = mean_term
        self.grid = grid
        self.levels = int(levels)
        self.level_width = float(level_width)
        self.pooling = pooling

    def terms(self, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> CDFTerms:
        """The per-pool terms of :class:`CDFTerms`, pools sorted by (scene, step)."""
        g, x, step = valid_entries(mean, cov, target, mask)
        n_steps = mean.shape[2]
        scene = torch.zeros_like(step)
        if self.pooling == "scene":
            scene = torch.arange(mean.shape[0], device=mask.device)[:, None, None]
            scene = scene.expand(mask.shape)[mask]
        keys, group = torch.unique(scene * n_steps + step, return_inverse=True)
        count = torch.bincount(group, minlength=keys.numel())
        d2 = g.mahalanobis_sq(x)
        if self.grid == "level":
            cdf_term = level_cdf_error(d2, group, count, self.levels, self.level_width)
        else:
            cdf_term = cdf_error(d2, group, count, self.bin_step, self.temperature)
        diff = x - g.mean
        per = (
            diff.square().sum(-1)
            if self.mean_term == "mse"
            else torch.linalg.vector_norm(diff, dim=-1)
        )
        mean_term = per.new_zeros(keys.numel(), dtype=torch.float64).index_add(
            0, group, per.double()
        )
        return CDFTerms(
            keys // n_steps,
            keys % n_steps,
            cdf_term.to(d2.dtype),
            (mean_term / count).to(d2.dtype),
        )

    def forward(self, mean: Tensor, cov: Tensor, target: Tensor, mask: Tensor) -> Tensor:
        terms = self.terms(mean, cov, target, mask)
        per_pool = self.beta * terms.cdf + terms.mean  # [G]
        _, unit = torch.unique(terms.scene, return_inverse=True)  # scenes with a pool
        steps = torch.bincount(unit).to(per_pool.dtype)
        return (per_pool.new_zeros(steps.numel()).index_add(0, unit, per_pool) / steps).mean()

    def extra_repr(self) -> str:
        grid = (
            f"bin_step={self.bin_step}, temperature={self.temperature}"
            if self.grid == "paper"
            else f"levels={self.levels}, level_width={self.level_width}"
        )
        return (
            f"beta={self.beta}, grid={self.grid!r}, {grid}, mean_term={self.mean_term!r}, "
            f"pooling={self.pooling!r}"
        )
