"""Losses against independent references: torch.distributions, a dense O(N × k) CDF loss."""

from __future__ import annotations

import math

import pytest
import torch

from calibration.core.gaussian import Gaussian2D
from calibration.losses import CDFLoss, MHDLoss, NLLLoss, build_loss, estimated_cdf
from calibration.losses.cdf import (
    TAIL_LOGIT,
    KernelDensity,
    cdf_error,
    window_half_width,
)


def make_inputs(B=3, N=5, T=4, seed=0, dtype=torch.float64, p_valid=0.7):
    """Random PD Gaussians, targets near them and a mask with at least one valid entry."""
    gen = torch.Generator().manual_seed(seed)
    raw = torch.randn(B, N, T, 5, generator=gen, dtype=dtype) * 0.5
    g = Gaussian2D.from_raw(raw)
    target = g.mean + torch.randn(B, N, T, 2, generator=gen, dtype=dtype)
    mask = torch.rand(B, N, T, generator=gen) < p_valid
    mask[0, 0, 0] = True
    return g.mean.clone(), g.cov.clone(), target, mask


def leaf(*tensors):
    return [t.detach().clone().requires_grad_(True) for t in tensors]


def squared_mahalanobis(mean, cov, x):
    """``[M]`` via a linear solve, independent of Gaussian2D."""
    e = (x - mean).unsqueeze(-1)
    return (e.transpose(-1, -2) @ torch.linalg.solve(cov, e)).squeeze(-1).squeeze(-1)


def steps(mean, cov, target, mask):
    """Per step with a pedestrian: its ``(mean [M, 2], target [M, 2], d² [M])``."""
    for t in range(mean.shape[2]):
        m = mask[:, :, t]
        if m.any():
            mu, x = mean[:, :, t][m], target[:, :, t][m]
            yield mu, x, squared_mahalanobis(mu, cov[:, :, t][m], x)


def dense_cdf_loss(mean, cov, target, mask, beta, bin_step=0.01, temperature=0.005, l2=True):
    """Obvious reference: per step, a full [N, k] softmax over every bin."""
    per_step = []
    for mu, x, d2 in steps(mean, cov, target, mask):
        k = math.floor(d2.max().item() / bin_step) + 1
        c = torch.arange(k, dtype=d2.dtype) * bin_step
        w = torch.softmax(-((c[None, :] - d2[:, None]) ** 2) / temperature, dim=1)
        cdf = w.mean(0).cumsum(0)
        l_cdf = (cdf - (1 - torch.exp(-c / 2))).abs().mean()
        err = x - mu
        mean_term = err.norm(dim=-1).mean() if l2 else (err**2).sum(-1).mean()
        per_step.append(beta * l_cdf + mean_term)
    return torch.stack(per_step).mean()


def symmetric(grad_cov):
    """Covariance gradient as seen by a symmetric parametrisation."""
    return (grad_cov + grad_cov.transpose(-1, -2)) / 2


def assert_same_value_and_grad(loss_fn, ref_fn, inputs, tol=1e-6):
    a = leaf(*inputs[:3])
    b = leaf(*inputs[:3])
    va = loss_fn(*a, inputs[3])
    vb = ref_fn(*b, inputs[3])
    va.backward()
    vb.backward()
    assert abs(va.item() - vb.item()) < tol
    grads_a = (a[0].grad, symmetric(a[1].grad))
    for ga, gb in zip(grads_a, (b[0].grad, symmetric(b[1].grad)), strict=True):
        assert torch.isfinite(ga).all()
        assert (ga - gb).abs().max().item() < tol


# --- NLL and MHD -------------------------------------------------------------------------


def test_nll_matches_torch_distributions():
    mean, cov, target, mask = make_inputs()
    ref = torch.distributions.MultivariateNormal(mean[mask], covariance_matrix=cov[mask])
    expected = -ref.log_prob(target[mask]).mean()
    assert torch.allclose(NLLLoss()(mean, cov, target, mask), expected, atol=1e-12)


def test_mhd_is_nll_plus_ten_mean_distance():
    mean, cov, target, mask = make_inputs(seed=1)
    nll = NLLLoss()(mean, cov, target, mask)
    d = squared_mahalanobis(mean[mask], cov[mask], target[mask]).sqrt()
    assert torch.allclose(MHDLoss()(mean, cov, target, mask), nll + 10 * d.mean(), atol=1e-12)
    assert torch.allclose(MHDLoss(weight=3.0)(mean, cov, target, mask), nll + 3 * d.mean())


# --- masking, gradients, registry --------------------------------------------------------

ALL_LOSSES = [
    NLLLoss(),
    MHDLoss(),
    CDFLoss(beta=2.0),
    CDFLoss(beta=1.0, mean_term="mse"),
    CDFLoss(beta=2.0, grid="level"),
    CDFLoss(beta=2.0, pooling="scene"),
    CDFLoss(beta=2.0, grid="level", pooling="scene"),
]


@pytest.mark.parametrize("loss", ALL_LOSSES, ids=lambda m: repr(m))
def test_masked_entries_change_nothing(loss):
    mean, cov, target, mask = make_inputs(seed=2)
    clean = loss(mean, cov, target, mask)
    bad_mean, bad_cov, bad_target = leaf(mean, cov, target)
    with torch.no_grad():
        bad_mean[~mask] = float("nan")
        bad_cov[~mask] = torch.tensor([[-1.0, 5.0], [5.0, float("nan")]], dtype=cov.dtype)
        bad_target[~mask] = float("inf")
    value = loss(bad_mean, bad_cov, bad_target, mask)
    value.backward()
    assert value.item() == clean.item()
    for grad in (bad_mean.grad, bad_cov.grad, bad_target.grad):
        assert torch.isfinite(grad).all()
        assert (grad[~mask] == 0).all()
    assert bad_mean.grad[mask].abs().sum() > 0


@pytest.mark.parametrize("loss", ALL_LOSSES, ids=lambda m: repr(m))
def test_gradients_finite_even_at_zero_error(loss):
    mean, cov, target, mask = make_inputs(seed=3, dtype=torch.float32)
    target[0, 0, 0] = mean[0, 0, 0]  # zero error: ‖μ − X‖ and d are not smooth there
    mean, cov, target = leaf(mean, cov, target)
    loss(mean, cov, target, mask).backward()
    for grad in (mean.grad, cov.grad, target.grad):
        assert torch.isfinite(grad).all()


def test_build_loss_by_name_and_errors():
    assert isinstance(build_loss("nll"), NLLLoss)
    assert build_loss("mhd", weight=5.0).weight == 5.0
    cdf = build_loss("cdf", beta=4.0, mean_term="mse")
    assert isinstance(cdf, CDFLoss) and cdf.beta == 4.0 and cdf.mean_term == "mse"
    assert build_loss("cdf_level", beta=1.0, grid="level").grid == "level"
    unknown = r"unknown loss 'huber'; choose one of \[.nll., .mhd., .cdf., .cdf_level.\] \(loss"
    with pytest.raises(ValueError, match=unknown):
        build_loss("huber")
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['betta'\]"):
        build_loss("cdf", betta=2.0)
    with pytest.raises(ValueError, match=r"missing required option\(s\) \['beta'\]"):
        build_loss("cdf")
    with pytest.raises(ValueError, match="mean_term"):
        build_loss("cdf", beta=1.0, mean_term="l1")
    for option in ("grid", "pooling"):
        with pytest.raises(ValueError, match=rf"unknown {option} 'x'.*loss\.{option}=<name>"):
            build_loss("cdf", beta=1.0, **{option: "x"})


def test_shape_and_empty_mask_errors():
    mean, cov, target, mask = make_inputs()
    with pytest.raises(ValueError, match="disagree"):
        NLLLoss()(mean, cov, target[:, :, :2], mask)
    with pytest.raises(ValueError, match="no .* entry"):
        CDFLoss(beta=1.0)(mean, cov, target, torch.zeros_like(mask))


# --- CDF estimator -----------------------------------------------------------------------


def test_window_drops_only_logits_below_tail():
    for bin_step, temperature in [(0.01, 0.005), (0.01, 0.05), (0.1, 0.005)]:
        w = window_half_width(bin_step, temperature)
        assert ((w + 0.5) * bin_step) ** 2 / temperature >= TAIL_LOGIT
        if w > 0:
            assert ((w - 0.5) * bin_step) ** 2 / temperature < TAIL_LOGIT
    assert window_half_width(0.01, 0.005) == 45


def test_kernel_density_backward_is_the_softmax_gradient():
    """The closed-form backward against autograd's numerical Jacobian, windows clipped on
    either side (bin_step 0.1, temperature 0.05: W = 5 slots each side, 11 bins)."""
    gen = torch.Generator().manual_seed(3)
    resid = ((torch.rand(6, generator=gen, dtype=torch.float64) - 0.5) * 0.1).requires_grad_()
    lo = torch.tensor([0, 3, 0, 5, 0, 2])
    hi = torch.tensor([10, 10, 6, 5, 10, 8])
    base = torch.tensor([0, -3, 2, -5, 1, 0])
    weights = torch.rand(11, generator=gen, dtype=torch.float64)  # a loss on the bins

    def loss(r):
        return KernelDensity.apply(r, lo, hi, base, 11, 0.1, 0.05) @ weights

    assert torch.autograd.gradcheck(loss, (resid,))


def test_estimated_cdf_agrees_with_empirical_cdf():
    gen = torch.Generator().manual_seed(4)
    d2 = -2 * torch.log(torch.rand(500, generator=gen, dtype=torch.float64))  # χ²₂ draws
    centres, cdf = estimated_cdf(d2)
    assert centres.shape == cdf.shape == (math.floor(d2.max().item() / 0.01) + 1,)
    empirical = (d2[None, :] <= centres[:, None]).double().mean(1)
    assert (cdf - empirical).abs().max().item() < 0.02
    assert abs(cdf[-1].item() - 1) < 1e-9


def test_estimated_cdf_equals_dense_softmax():
    gen = torch.Generator().manual_seed(5)
    d2 = torch.rand(40, generator=gen, dtype=torch.float64) * 7
    centres, cdf = estimated_cdf(d2)
    w = torch.softmax(-((centres[None, :] - d2[:, None]) ** 2) / 0.005, dim=1)
    assert (cdf - w.mean(0).cumsum(0)).abs().max().item() < 1e-12


def calibrated_inputs(n, scale, seed):
    """Targets drawn from the predicted Gaussians; ``cov`` then scaled by ``scale``."""
    gen = torch.Generator().manual_seed(seed)
    g = Gaussian2D.from_raw(torch.randn(1, n, 2, 5, generator=gen, dtype=torch.float64) * 0.5)
    target = g.sample(1, generator=gen)[0]
    return g.mean, g.cov * scale, target, torch.ones(1, n, 2, dtype=torch.bool)


@pytest.mark.parametrize("grid", ["paper", "level"])
def test_cdf_term_small_when_calibrated_large_when_not(grid):
    loss = CDFLoss(beta=1.0, grid=grid)
    calibrated = loss.terms(*calibrated_inputs(4000, 1.0, seed=6)).cdf
    wide = loss.terms(*calibrated_inputs(4000, 4.0, seed=6)).cdf
    narrow = loss.terms(*calibrated_inputs(4000, 0.25, seed=6)).cdf
    assert (calibrated < 0.02).all()
    assert (wide > 0.1).all() and (narrow > 0.05).all()


# --- truncated vs dense ------------------------------------------------------------------


@pytest.mark.parametrize("l2", [True, False])
def test_truncated_equals_dense_reference(l2):
    inputs = make_inputs(B=2, N=6, T=3, seed=7)
    beta = 2.0
    loss = CDFLoss(beta=beta, mean_term="l2" if l2 else "mse")
    assert_same_value_and_grad(
        loss, lambda m, c, x, k: dense_cdf_loss(m, c, x, k, beta, l2=l2), inputs
    )


def test_truncated_equals_dense_with_a_huge_distance():
    mean, cov, target, mask = make_inputs(B=1, N=5, T=2, seed=8, p_valid=1.0)
    cov[0, 2, 1] = torch.eye(2, dtype=cov.dtype) * 1e-2
    target[0, 2, 1] = mean[0, 2, 1] + torch.tensor([10.03, 0.2], dtype=mean.dtype)  # D ≈ 1e4
    loss = CDFLoss(beta=2.0)
    d2 = squared_mahalanobis(mean[0, :, 1], cov[0, :, 1], target[0, :, 1])
    assert d2.max() > 1e4  # → over 10⁶ bins at step 1
    assert_same_value_and_grad(
        loss, lambda m, c, x, k: dense_cdf_loss(m, c, x, k, 2.0), (mean, cov, target, mask)
    )


@pytest.mark.parametrize("grid", ["paper", "level"])
def test_steps_without_pedestrians_are_skipped(grid):
    mean, cov, target, mask = make_inputs(B=2, N=4, T=3, seed=9)
    mask[:, :, 1] = False
    keep = [0, 2]
    loss = CDFLoss(beta=2.0, grid=grid)
    assert loss.terms(mean, cov, target, mask).step.tolist() == keep
    full = loss(mean, cov, target, mask)
    part = loss(mean[:, :, keep], cov[:, :, keep], target[:, :, keep], mask[:, :, keep])
    assert torch.allclose(full, part, atol=1e-14)


def test_cdf_loss_guards_non_finite_and_inexact_distances():
    mean, cov, target, mask = make_inputs(seed=10)
    cov[0, 0, 0] = 0.0  # valid entry with a singular covariance
    for grid in ("paper", "level"):
        with pytest.raises(ValueError, match="NaN or infinite"):
            CDFLoss(beta=1.0, grid=grid)(mean, cov, target, mask)
    d2 = torch.tensor([1.0, 1e14], dtype=torch.float64)  # 1e16 bins: indices inexact in float64
    with pytest.raises(ValueError, match=r"2\*\*53"):
        cdf_error(d2, torch.zeros(2, dtype=torch.long), torch.tensor([2]), 0.01, 0.005)


def placed_inputs(distances, masked_d2=1e6, seed=12):
    """Inputs whose valid entries have exactly the squared distances ``distances[t]`` at step t.

    Steps are padded to a common length with masked entries at ``masked_d2`` (which would
    stretch the grid if they leaked)."""
    n, steps = max(len(d) for d in distances), len(distances)
    gen = torch.Generator().manual_seed(seed)
    mean = torch.randn(1, n, steps, 2, generator=gen, dtype=torch.float64)
    scale = torch.rand(1, n, steps, 1, 1, generator=gen, dtype=torch.float64) + 0.5
    cov = torch.eye(2, dtype=torch.float64) * scale**2
    angle = torch.rand(1, n, steps, generator=gen, dtype=torch.float64) * 2 * math.pi
    d2 = torch.full((1, n, steps), masked_d2, dtype=torch.float64)
    mask = torch.zeros(1, n, steps, dtype=torch.bool)
    for t, d in enumerate(distances):
        d2[0, : len(d), t] = torch.tensor(d, dtype=torch.float64)
        mask[0, : len(d), t] = True
    offset = torch.stack([angle.cos(), angle.sin()], -1) * (d2.sqrt()[..., None] * scale[..., 0])
    return mean, cov, mean + offset, mask


def test_gapped_overlapping_and_clipped_windows_equal_dense():
    """Windows clipped at 0 (0, 0.004, 0.03) and at the top (max, 39.973), overlapping pairs
    (1.2 and 1.25), gaps of a few to thousands of bins, one window clipped at both ends
    (the lone 0.453), and masked entries, over three steps with different maxima (kept off
    bin edges, where the two implementations' rounding of max D could disagree on k)."""
    distances = [
        [0.0, 0.004, 0.03, 1.2, 1.25, 3.0, 5.503],
        [0.2, 39.973, 40.004],
        [0.453],
    ]
    inputs = placed_inputs(distances)
    d2 = squared_mahalanobis(*(t[inputs[3]] for t in inputs[:3]))
    assert torch.allclose(d2.sort().values, torch.tensor(sorted(sum(distances, []))).double())
    for l2 in (True, False):
        loss = CDFLoss(beta=2.0, mean_term="l2" if l2 else "mse")
        assert_same_value_and_grad(
            loss, lambda m, c, x, k, l2=l2: dense_cdf_loss(m, c, x, k, 2.0, l2=l2), inputs
        )


def test_one_huge_distance_costs_nothing_and_equals_reference():
    """D = 10⁸ (10¹⁰ bins, 80 GB if materialised) among small distances.

    Reference, in float64 by hand: dense softmax of the small distances over the first m
    bins (c < 100, beyond which e^{−c/2} < 2e-22), the outlier's softmax over the last L bins
    (where 1 − e^{−c/2} = 1), and in between F̂ = (N − 1)/N against 1, i.e. 1/N per bin."""
    step, temp, m, top = 0.01, 0.005, 10_000, 200
    small = torch.tensor([0.0, 0.3, 0.31, 1.7, 4.2], dtype=torch.float64)
    d2 = torch.cat([small, torch.tensor([1e8], dtype=torch.float64)])
    n, k = d2.numel(), math.floor(1e8 / step) + 1
    ours_d2, ref_d2 = leaf(d2, d2)

    # materialising the grid would need ~80 GB and fail here; timings belong to make bench
    ours = cdf_error(ours_d2, torch.zeros(n, dtype=torch.long), torch.tensor([n]), step, temp)
    (ours.sum() * k).backward()

    c = torch.arange(m, dtype=torch.float64) * step
    w = torch.softmax(-((c[None] - ref_d2[:-1, None]) ** 2) / temp, dim=1)
    low = (w.sum(0).cumsum(0) / n + torch.expm1(-c / 2)).abs().sum()
    rel = torch.arange(-top + 1, 1, dtype=torch.float64) * step + ((k - 1) * step - ref_d2[-1])
    w_top = torch.softmax(-(rel**2) / temp, dim=0)
    high = (1 - (n - 1 + w_top.cumsum(0)) / n).abs().sum()
    ref = low + (k - m - top) / n + high
    ref.backward()
    assert abs(ours.item() - ref.item() / k) < 1e-12
    assert torch.allclose(ours_d2.grad, ref_d2.grad, rtol=1e-6, atol=1e-9)
    assert ref_d2.grad.abs().min() > 1e-3  # every distance, the outlier too, has a gradient


# --- level grid --------------------------------------------------------------------------


def dense_level_loss(mean, cov, target, mask, beta, levels=100, width=0.01):
    """Obvious reference: per step, a loop over the levels of the smoothed empirical CDF."""
    per_step = []
    for mu, x, d2 in steps(mean, cov, target, mask):
        u = 1 - torch.exp(-d2 / 2)
        errors = []
        for j in range(levels):
            p = (j + 0.5) / levels
            errors.append((torch.sigmoid((p - u) / width).mean() - p).abs())
        per_step.append(beta * torch.stack(errors).mean() + (x - mu).norm(dim=-1).mean())
    return torch.stack(per_step).mean()


@pytest.mark.parametrize("levels, width", [(100, 0.01), (7, 0.2)])
def test_level_grid_equals_dense_reference(levels, width):
    inputs = make_inputs(B=2, N=6, T=3, seed=13)
    loss = CDFLoss(beta=2.0, grid="level", levels=levels, level_width=width)
    assert_same_value_and_grad(
        loss, lambda m, c, x, k: dense_level_loss(m, c, x, k, 2.0, levels, width), inputs
    )


def test_level_grid_tends_to_mean_abs_desv_per_step():
    """As the sigmoid narrows, L_CDF,t on 100 levels is step t's mean |ΔESV| (the metric)."""
    from calibration.metrics.esv import delta_esv

    mean, cov, target, mask = make_inputs(B=4, N=50, T=3, seed=14, p_valid=0.8)
    terms = CDFLoss(beta=1.0, grid="level", level_width=1e-9).terms(mean, cov, target, mask)
    for t, value in zip(terms.step.tolist(), terms.cdf.tolist(), strict=True):
        m = mask[:, :, t]
        metric = delta_esv(mean[:, :, t][m], cov[:, :, t][m], target[:, :, t][m])
        assert abs(value - metric["mean_abs_desv"].item()) < 1e-6  # the metric is float32


def test_level_grid_ignores_a_huge_distance_beyond_its_level():
    """No max-D dependence: an outlier at D = 60 (u = 1 − 1e-13) or D = 10⁸ weighs the same."""
    near = placed_inputs([[0.1, 0.7, 1.5, 2.2, 60.0]])
    far = placed_inputs([[0.1, 0.7, 1.5, 2.2, 1e8]])
    loss = CDFLoss(beta=1.0, grid="level")
    assert abs(loss.terms(*near).cdf.item() - loss.terms(*far).cdf.item()) < 1e-10


# --- pooling -----------------------------------------------------------------------------


@pytest.mark.parametrize("grid", ["paper", "level"])
def test_scene_pooling_is_the_mean_of_per_scene_losses(grid):
    mean, cov, target, mask = make_inputs(B=4, N=5, T=3, seed=15)
    mask[2] = False  # a scene without pedestrians does not count
    mask[1, :, 0] = False  # nor does a step without pedestrians within its scene
    pooled = CDFLoss(beta=2.0, grid=grid, pooling="scene")
    single = CDFLoss(beta=2.0, grid=grid)  # one scene at a time: both poolings agree
    a = leaf(mean, cov, target)
    b = leaf(mean, cov, target)
    value = pooled(*a, mask)
    scenes = [s for s in range(4) if mask[s].any()]
    ref = torch.stack([single(*(t[s : s + 1] for t in b), mask[s : s + 1]) for s in scenes])
    ref = ref.mean()
    value.backward()
    ref.backward()
    assert abs(value.item() - ref.item()) < 1e-12
    for ga, gb in zip(a, b, strict=True):
        assert torch.allclose(ga.grad, gb.grad, atol=1e-12)
    assert abs(value.item() - single(mean, cov, target, mask).item()) > 1e-3  # not pooled
