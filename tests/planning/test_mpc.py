"""The convexified MPC: inner approximations, κ, DPP, compile-once, fallbacks."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from cvxpy.reductions.solvers.solving_chain import SolvingChain
from planning_helpers import scenario_of

from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.geometry import (
    du_toit_kappa,
    euclidean_halfspace,
    mahalanobis_halfspace,
    rollout,
    substep_matrix,
)
from calibration.planning.mpc import MPC
from calibration.planning.predictors import ConstantVelocityPredictor
from calibration.planning.simulator import mpc_for, simulate


def _random_cov(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, 2, 2)) * rng.uniform(0.05, 1.0, size=(n, 1, 1))
    return a @ a.transpose(0, 2, 1) + 1e-3 * np.eye(2)


def test_halfspaces_are_inner_approximations():
    rng = np.random.default_rng(0)
    n = 2000
    cov = _random_cov(rng, n)
    mu, p_bar = rng.normal(size=(n, 2)) * 3, rng.normal(size=(n, 2)) * 3
    p = rng.normal(size=(n, 2)) * 3
    cov_inv = np.linalg.inv(cov)
    d_md = lambda q: np.sqrt(np.einsum("ni,nij,nj->n", q - mu, cov_inv, q - mu))  # noqa: E731
    w = mahalanobis_halfspace(p_bar, mu, cov_inv)
    ell = lambda q: np.einsum("ni,ni->n", w, q - mu)  # noqa: E731
    np.testing.assert_allclose(ell(p_bar), d_md(p_bar), rtol=1e-9)  # tight at p̄
    kappa = rng.uniform(0, 3, size=n)
    inside = ell(p) >= kappa
    assert inside.sum() > 100
    assert np.all(d_md(p)[inside] >= kappa[inside] - 1e-12)  # half-space ⇒ true constraint
    assert np.all(ell(p) <= d_md(p) + 1e-12)
    e = euclidean_halfspace(p_bar, mu)
    radius = 0.8
    half = np.einsum("ni,ni->n", e, p - mu) >= radius
    assert half.sum() > 100
    assert np.all(np.linalg.norm(p - mu, axis=1)[half] >= radius - 1e-12)


def test_halfspace_at_the_mean_is_still_valid():
    w = mahalanobis_halfspace(np.zeros((1, 2)), np.zeros((1, 2)), np.eye(2)[None] * 4)
    assert np.all(np.isfinite(w)) and np.isclose(np.linalg.norm(w) / 2, 1.0)


def test_du_toit_kappa_isotropic():
    a_col, p_col = np.pi * 0.4**2, 0.2
    sigma = np.array([0.05, 0.2, 0.5, np.sqrt(0.4), 0.7, 2.0])
    cov = sigma[:, None, None] ** 2 * np.eye(2)
    expected = np.sqrt(np.maximum(0, -2 * np.log(2 * np.pi * sigma**2 * p_col / a_col)))
    np.testing.assert_allclose(du_toit_kappa(cov, p_col, a_col), expected)
    assert np.all(du_toit_kappa(cov, p_col, a_col)[sigma >= np.sqrt(0.4)] == 0)


def test_substep_matrix_interpolates_between_steps():
    m = substep_matrix(3, 2)
    assert m.shape == (6, 4)
    assert np.allclose(m @ np.arange(4.0), [0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    assert np.array_equal(substep_matrix(3, 1), np.eye(4)[1:])


def test_rollout_is_euler_unicycle():
    states = rollout(np.array([1.0, 2.0, 0.5]), np.array([[2.0, 0.1], [1.0, -0.2]]), 0.4)
    assert np.allclose(states[1], [1 + 0.8 * np.cos(0.5), 2 + 0.8 * np.sin(0.5), 0.54])
    assert np.allclose(states[2, :2], states[1, :2] + 0.4 * np.array([np.cos(0.54), np.sin(0.54)]))


def test_problem_is_dpp_and_config_is_table_one():
    cfg = PlannerConfig()
    assert MPC(cfg, 3).problem.is_dcp(dpp=True)
    quadratic = MPC(PlannerConfig(md_cost="linearise"), 3).problem
    assert quadratic.is_dcp(dpp=True) and quadratic.is_qp()
    with pytest.raises(ValueError, match="v_min <= v_max"):
        PlannerConfig(v_min=2.0, v_max=1.0)
    assert (cfg.q_u, cfg.q_h, cfg.q_p, cfg.q_md) == ((1.0, 1.0), 1e3, 1e3, 1e3)
    assert (cfg.r_rob, cfg.r_ped, cfg.d_safe, cfg.p_col, cfg.horizon) == (0.2, 0.2, 0.4, 0.2, 12)
    assert (cfg.v_min, cfg.v_max, cfg.omega_min, cfg.omega_max) == (0.0, 3.0, -0.2, 0.2)


def test_problem_compiles_once_per_episode(monkeypatch):
    calls = []
    original = SolvingChain.apply
    monkeypatch.setattr(
        SolvingChain, "apply", lambda self, *a, **k: calls.append(1) or original(self, *a, **k)
    )
    mpc_for.cache_clear()
    walker = np.stack([np.linspace(4, 6, 12), np.full(12, 1.5)], axis=1)[:, None, :]
    episode = simulate(
        scenario_of(walker),
        np.zeros(2),
        np.array([10.0, 0.0]),
        ConstantVelocityPredictor(),
        PlannerConfig(),
        SimConfig(),
    )
    assert episode.solves > 5
    assert len(calls) == 1
    mpc_for.cache_clear()


def test_unavoidable_constraints_use_slack_not_exceptions():
    cfg = PlannerConfig()
    mpc = MPC(cfg, 16)
    angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ring = 0.7 * np.stack([np.cos(angles), np.sin(angles)], axis=1)  # no escape in one step
    mean = np.repeat(ring[:, None, :], cfg.horizon, axis=1)
    cov = np.tile(0.01 * np.eye(2), (16, cfg.horizon, 1, 1))
    plan = mpc.plan(np.zeros(3), np.array([5.0, 0.0]), ring, mean, cov, np.zeros((cfg.horizon, 2)))
    assert plan.violation > 0 and not plan.fallback
    assert np.all(plan.controls[:, 0] >= cfg.v_min) and np.all(plan.controls[:, 0] <= cfg.v_max)
    assert np.all(np.abs(plan.controls[:, 1]) <= cfg.omega_max + 1e-12)


@pytest.mark.parametrize("failure", ["status", "exception"])
def test_solver_failure_falls_back(monkeypatch, failure):
    cfg = PlannerConfig()
    mpc = MPC(cfg, 1)

    def broken(*args, **kwargs):
        if failure == "exception":
            raise cp.SolverError("boom")
        mpc.problem._status = cp.INFEASIBLE

    monkeypatch.setattr(mpc.problem, "solve", broken)
    previous = np.tile([1.0, 0.05], (cfg.horizon, 1))
    mean = np.tile([1.5, 0.0], (1, cfg.horizon, 1))  # straight ahead, too close to keep going
    cov = np.tile(0.01 * np.eye(2), (1, cfg.horizon, 1, 1))
    plan = mpc.plan(np.zeros(3), np.array([5.0, 0.0]), mean[:, 0], mean, cov, previous)
    assert plan.fallback and plan.failed_solves == plan.solves == cfg.scp_iterations
    shifted_or_brake = [np.vstack([previous[1:], previous[-1:]]), np.zeros_like(previous)]
    assert any(np.array_equal(plan.controls, u) for u in shifted_or_brake)
