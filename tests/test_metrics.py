"""Metric oracles: ΔESV against a slow reference and closed forms; ADE / FDE / best-of-N."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.stats import chi2

from calibration.core.gaussian import Gaussian2D
from calibration.metrics import ADE, FDE, BestOfN, DeltaESV, ade, best_of_n, delta_esv, fde

KEYS = ("desv_1", "desv_2", "desv_3", "mean_abs_desv")
LEVELS = (np.arange(100) + 0.5) / 100
NO_COMPUTE_WARNING = pytest.mark.filterwarnings("ignore:The ``compute`` method")


def random_gaussians(shape: tuple[int, ...], g: torch.Generator, dtype=torch.float64) -> Gaussian2D:
    """Random means ``[*shape, 2]`` and well-conditioned covariances ``[*shape, 2, 2]``."""
    raw = torch.randn((*shape, 5), generator=g, dtype=dtype)
    raw[..., 2:4] *= 0.5
    return Gaussian2D.from_raw(raw)


def scaled_targets(pred: Gaussian2D, scale: float, g: torch.Generator) -> torch.Tensor:
    """One draw per Gaussian from N(μ, scale² Σ): ``[..., 2]``."""
    return Gaussian2D(pred.mean, scale**2 * pred.cov).sample(1, g)[0]


def reference_delta_esv(mean, cov, target, mask) -> dict[str, float]:
    """Point-by-point numpy loops; ideal shares from scipy's χ²₂."""
    d2 = []
    for m, c, y, valid in zip(mean, cov, target, mask, strict=True):
        if valid:
            r = y - m
            d2.append(float(r @ np.linalg.solve(c, r)))
    out = {}
    for k in (1, 2, 3):
        share = sum(d <= k * k for d in d2) / len(d2)
        out[f"desv_{k}"] = share - chi2.cdf(k * k, df=2)
    gaps = []
    for p in LEVELS:
        share = sum(1 - math.exp(-d / 2) <= p for d in d2) / len(d2)
        gaps.append(abs(share - p))
    out["mean_abs_desv"] = sum(gaps) / len(gaps)
    return out


def test_delta_esv_matches_slow_reference():
    g = torch.Generator().manual_seed(0)
    pred = random_gaussians((3000,), g)
    target = scaled_targets(pred, 1.4, g)
    mask = torch.rand(3000, generator=g) < 0.8
    got = delta_esv(pred.mean, pred.cov, target, mask)
    ref = reference_delta_esv(pred.mean.numpy(), pred.cov.numpy(), target.numpy(), mask.numpy())
    for key in KEYS:
        assert float(got[key]) == pytest.approx(ref[key], abs=1e-6), key


@pytest.mark.parametrize("scale", [0.5, 1.0, 2.0])
def test_delta_esv_analytic_under_scaled_covariance(scale):
    # Targets from N(μ, s²Σ), prediction Σ: P(d² ≤ c) = 1 − exp(−c / (2 s²)).
    g = torch.Generator().manual_seed(1)
    pred = random_gaussians((400, 500), g, dtype=torch.float32)
    target = scaled_targets(pred, scale, g)
    got = delta_esv(pred.mean, pred.cov, target)
    tol = 5e-3  # > 4 standard errors of a share of 200k points
    for k in (1, 2, 3):
        expected = math.exp(-(k**2) / 2) - math.exp(-(k**2) / (2 * scale**2))
        assert float(got[f"desv_{k}"]) == pytest.approx(expected, abs=tol)
        if scale > 1:
            assert float(got[f"desv_{k}"]) < 0  # over-confident
        elif scale < 1:
            assert float(got[f"desv_{k}"]) > 0  # under-confident
    expected_mean_abs = np.mean(np.abs(1 - (1 - LEVELS) ** (1 / scale**2) - LEVELS))
    assert float(got["mean_abs_desv"]) == pytest.approx(expected_mean_abs, abs=tol)
    if scale == 1.0:
        assert all(abs(float(got[key])) < tol for key in KEYS)


def test_delta_esv_batches_equal_one_shot_and_states_are_fixed_size():
    g = torch.Generator().manual_seed(2)
    pred = random_gaussians((600, 12), g)
    target = scaled_targets(pred, 0.8, g)
    mask = torch.rand(600, 12, generator=g) < 0.7
    whole = delta_esv(pred.mean, pred.cov, target, mask)
    metric = DeltaESV()
    for part in (slice(0, 7), slice(7, 300), slice(300, 600)):
        metric.update(pred.mean[part], pred.cov[part], target[part], mask[part])
    assert metric.level_counts.shape == (100,) and metric.sigma_counts.shape == (3,)
    batched = metric.compute()
    for key in KEYS:
        assert torch.equal(batched[key], whole[key]), key
    # Summing two metrics' states (what distributed sync does) also gives the whole.
    left, right = DeltaESV(), DeltaESV()
    left.update(pred.mean[:250], pred.cov[:250], target[:250], mask[:250])
    right.update(pred.mean[250:], pred.cov[250:], target[250:], mask[250:])
    left.merge_state(right)
    assert all(torch.equal(left.compute()[key], whole[key]) for key in KEYS)


def test_delta_esv_mask_drops_garbage():
    g = torch.Generator().manual_seed(3)
    pred = random_gaussians((50, 4), g)
    target = scaled_targets(pred, 1.2, g)
    mask = torch.rand(50, 4, generator=g) < 0.5
    mean, cov, tgt = pred.mean.clone(), pred.cov.clone(), target.clone()
    mean[~mask] = float("nan")
    cov[~mask] = 0.0  # singular: NaN / inf distances if touched
    tgt[~mask] = float("inf")
    got = delta_esv(mean, cov, tgt, mask)
    clean = delta_esv(pred.mean[mask], pred.cov[mask], target[mask])
    assert all(torch.equal(got[key], clean[key]) for key in KEYS)
    with pytest.raises(ValueError, match="non-finite"):
        delta_esv(mean, cov, tgt)


@NO_COMPUTE_WARNING
def test_delta_esv_errors():
    with pytest.raises(RuntimeError, match="no valid points"):
        DeltaESV().compute()
    z = torch.zeros(4, 2)
    eye = torch.eye(2).expand(4, 2, 2)
    with pytest.raises(RuntimeError, match="no valid points"):
        delta_esv(z, eye, z, torch.zeros(4, dtype=torch.bool))
    with pytest.raises(ValueError, match="cov"):
        delta_esv(z, eye[:3], z)
    with pytest.raises(ValueError, match="mask"):
        delta_esv(z, eye, z, torch.ones(4))


@NO_COMPUTE_WARNING
def test_ade_fde_hand_made():
    pred = torch.zeros(1, 3, 2, 2)
    target = torch.zeros(1, 3, 2, 2)
    target[0, 0, 0] = torch.tensor([3.0, 4.0])  # errors 5, 0
    target[0, 1, 1] = torch.tensor([0.0, 2.0])  # errors 0, 2
    pred[0, 2] = float("nan")  # masked out
    mask = torch.tensor([[True, True, False]])
    assert float(ade(pred, target, mask)) == pytest.approx((2.5 + 1.0) / 2)
    assert float(fde(pred, target, mask)) == pytest.approx((0.0 + 2.0) / 2)
    metric_ade, metric_fde = ADE(), FDE()
    for i in range(2):  # one pedestrian per batch
        metric_ade.update(pred[:, i : i + 1], target[:, i : i + 1], mask[:, i : i + 1])
        metric_fde.update(pred[:, i : i + 1], target[:, i : i + 1], mask[:, i : i + 1])
    assert float(metric_ade.compute()) == pytest.approx(1.75)
    assert float(metric_fde.compute()) == pytest.approx(1.0)
    with pytest.raises(RuntimeError, match="no valid pedestrians"):
        FDE().compute()
    with pytest.raises(ValueError, match="one shape"):
        ade(pred, target[..., :1, :])


def trajectory_batch(g: torch.Generator, b: int = 6, n: int = 5, t: int = 12, spread: float = 0.3):
    """Displacement Gaussians ``[b, n, t]``, origins ``[b, n, 2]``, and a mask ``[b, n]``."""
    mean = torch.randn(b, n, t, 2, generator=g) * 0.4
    cov = spread**2 * torch.eye(2).expand(b, n, t, 2, 2).clone()
    origin = torch.randn(b, n, 2, generator=g) * 3
    mask = torch.rand(b, n, generator=g) < 0.8
    mask[0, 0] = True
    return Gaussian2D(mean, cov), origin, mask


def test_best_of_n_with_zero_spread_is_ade_fde_of_mean():
    # Gaussian2D.cholesky divides by σx, so "zero" covariance is taken as 1e-12 · I (σ = 1e-6).
    g = torch.Generator().manual_seed(4)
    disp, origin, mask = trajectory_batch(g, spread=1e-6)
    pos_mean = disp.cumulate(origin, dim=-1).mean
    target = pos_mean + torch.randn(pos_mean.shape, generator=g)
    disp.mean[~mask] = float("nan")
    got = best_of_n(disp.mean, disp.cov, origin, target, mask, n=20, chunk_size=7)
    assert float(got["bon_ade"]) == pytest.approx(float(ade(pos_mean, target, mask)), abs=1e-4)
    assert float(got["bon_fde"]) == pytest.approx(float(fde(pos_mean, target, mask)), abs=1e-4)


def test_best_of_n_beats_mean_for_calibrated_spread():
    g = torch.Generator().manual_seed(5)
    disp, origin, mask = trajectory_batch(g, b=40, n=10)
    target = origin[..., None, :] + disp.sample(1, g)[0].cumsum(-2)  # one calibrated draw
    pos_mean = disp.cumulate(origin, dim=-1).mean
    metric = BestOfN(n=20, generator=0)
    metric.update(disp.mean, disp.cov, origin, target, mask)
    got = metric.compute()
    assert float(got["bon_ade"]) < 0.8 * float(ade(pos_mean, target, mask))
    assert float(got["bon_fde"]) < 0.8 * float(fde(pos_mean, target, mask))


@NO_COMPUTE_WARNING
def test_best_of_n_reproducible_with_seed():
    g = torch.Generator().manual_seed(6)
    disp, origin, mask = trajectory_batch(g)
    target = disp.cumulate(origin, dim=-1).mean + 0.5
    args = (disp.mean, disp.cov, origin, target, mask)

    def run(generator):
        metric = BestOfN(n=20, generator=generator)
        metric.update(*args)
        return metric.compute()

    first, again, other = run(7), run(7), run(8)
    assert all(torch.equal(first[k], again[k]) for k in first)
    assert not torch.equal(first["bon_ade"], other["bon_ade"])
    from_generator = run(torch.Generator().manual_seed(7))
    assert all(torch.equal(first[k], from_generator[k]) for k in first)
    with pytest.raises(RuntimeError, match="no valid pedestrians"):
        BestOfN().compute()
    with pytest.raises(ValueError, match="origin"):
        best_of_n(disp.mean, disp.cov, origin[..., :1], target, mask)
