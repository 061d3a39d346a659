"""Gaussian identities: positive definiteness, Mahalanobis, log-density, sampling, cumulation."""

from __future__ import annotations

import torch

from calibration.core.gaussian import Gaussian2D


def random_gaussian(shape=(64,), seed=0) -> Gaussian2D:
    gen = torch.Generator().manual_seed(seed)
    return Gaussian2D.from_raw(torch.randn(*shape, 5, generator=gen, dtype=torch.float64))


def test_covariance_positive_definite_for_extreme_raw_values():
    raw = torch.tensor([[0, 0, 80.0, -80.0, 50.0], [1, 1, -1e4, 1e4, -1e4], [0, 0, 0, 0, 0]])
    g = Gaussian2D.from_raw(raw.double())
    eig = torch.linalg.eigvalsh(g.cov)
    assert torch.isfinite(g.cov).all() and (eig > 0).all()


def test_mahalanobis_and_log_prob_match_torch_distributions():
    g = random_gaussian()
    x = torch.randn(64, 2, dtype=torch.float64)
    ref = torch.distributions.MultivariateNormal(g.mean, covariance_matrix=g.cov)
    d = x - g.mean
    d2_ref = torch.einsum("ni,nij,nj->n", d, torch.linalg.inv(g.cov), d)
    torch.testing.assert_close(g.mahalanobis_sq(x), d2_ref)
    torch.testing.assert_close(g.log_prob(x), ref.log_prob(x))
    torch.testing.assert_close(g.precision(), torch.linalg.inv(g.cov))
    torch.testing.assert_close(g.cholesky() @ g.cholesky().mT, g.cov)


def test_samples_have_the_predicted_moments():
    g = random_gaussian(shape=(3,))
    s = g.sample(200_000, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(
        s.mean(0), g.mean, atol=0.03 * g.cov.diagonal(dim1=-2, dim2=-1).sqrt().max(), rtol=0
    )
    centred = s - s.mean(0)
    emp = torch.einsum("nbi,nbj->bij", centred, centred) / len(s)
    torch.testing.assert_close(emp, g.cov, rtol=0.03, atol=1e-3)


def test_cumulate_sums_means_from_origin_and_covariances():
    g = random_gaussian(shape=(2, 5, 12))  # [B, N, T]
    origin = torch.randn(2, 5, 2, dtype=torch.float64)
    pos = g.cumulate(origin, dim=2)
    torch.testing.assert_close(pos.mean[:, :, 0], origin + g.mean[:, :, 0])
    torch.testing.assert_close(pos.mean[:, :, -1], origin + g.mean.sum(2))
    torch.testing.assert_close(pos.cov[:, :, -1], g.cov.sum(2))
    # cumulated samples of displacements have the position covariance
    s = g[0, 0].sample(100_000, generator=torch.Generator().manual_seed(2)).cumsum(1)
    centred = s[:, -1] - s[:, -1].mean(0)
    torch.testing.assert_close(
        centred.T @ centred / len(s), pos.cov[0, 0, -1], rtol=0.05, atol=1e-3
    )
