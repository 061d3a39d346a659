"""Losses against independent references: torch.distributions, a dense O(N × k) CDF loss."""

from __future__ import annotations

import math

import pytest
import torch

from calibration.gaussian import Gaussian2D
from calibration.losses import CDFLoss, MHDLoss, NLLLoss, build_loss, estimated_cdf
from calibration.losses.cdf import TAIL_LOGIT, window_half_width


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


def dense_cdf_loss(mean, cov, target, mask, beta, bin_step=0.01, temperature=0.005, l2=True):
    """Obvious reference: per step, a full [N, k] softmax over every bin."""
    per_step = []
    for t in range(mean.shape[2]):
        m = mask[:, :, t]
        if not m.any():
            continue
        mu, x = mean[:, :, t][m], target[:, :, t][m]
        d2 = squared_mahalanobis(mu, cov[:, :, t][m], x)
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

ALL_LOSSES = [NLLLoss(), MHDLoss(), CDFLoss(beta=2.0), CDFLoss(beta=1.0, mean_term="mse")]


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
    unknown = r"unknown loss 'huber'; choose one of \['nll', 'mhd', 'cdf'\] \(loss=<name>\)\."
    with pytest.raises(ValueError, match=unknown):
        build_loss("huber")
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['betta'\]"):
        build_loss("cdf", betta=2.0)
    with pytest.raises(ValueError, match=r"missing required option\(s\) \['beta'\]"):
        build_loss("cdf")
    with pytest.raises(ValueError, match="mean_term"):
        build_loss("cdf", beta=1.0, mean_term="l1")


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


def test_cdf_term_small_when_calibrated_large_when_not():
    loss = CDFLoss(beta=1.0)
    _, calibrated, _ = loss.terms(*calibrated_inputs(4000, 1.0, seed=6))
    _, wide, _ = loss.terms(*calibrated_inputs(4000, 4.0, seed=6))
    _, narrow, _ = loss.terms(*calibrated_inputs(4000, 0.25, seed=6))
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


def test_steps_without_pedestrians_are_skipped():
    mean, cov, target, mask = make_inputs(B=2, N=4, T=3, seed=9)
    mask[:, :, 1] = False
    keep = [0, 2]
    loss = CDFLoss(beta=2.0)
    steps, _, _ = loss.terms(mean, cov, target, mask)
    assert steps.tolist() == keep
    full = loss(mean, cov, target, mask)
    part = loss(mean[:, :, keep], cov[:, :, keep], target[:, :, keep], mask[:, :, keep])
    assert torch.allclose(full, part, atol=1e-14)


def test_cdf_loss_guards_grid_size_and_non_finite_distances():
    mean, cov, target, mask = make_inputs(seed=10)
    with pytest.raises(ValueError, match="max_bins"):
        CDFLoss(beta=1.0, max_bins=10)(mean, cov, target, mask)
    cov[0, 0, 0] = 0.0  # valid entry with a singular covariance
    with pytest.raises(ValueError, match="NaN or infinite"):
        CDFLoss(beta=1.0)(mean, cov, target, mask)
