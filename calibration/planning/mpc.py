"""The uncertainty-aware MPC of the paper (Eq. 6, Table I), convexified for cvxpy + Clarabel.

Sequential convex programming (``docs/planning.md``): each control step linearises around the
nonlinear rollout of a seed control sequence, so the linearisation point is always
dynamically feasible, and solves up to ``scp_iterations`` convex subproblems with a trust
region (on θ and v):

- unicycle dynamics, Euler-discretised (``x += dt v cos θ``, ``y += dt v sin θ``,
  ``θ += dt ω``), linear time-varying about (θ̄, v̄), v̄ floored at ``v_floor`` in the heading
  Jacobian; exact box bounds on v and ω;
- Du Toit & Burdick's chance constraint ``d_MD ≥ κ`` and the Euclidean one ``d_ED ≥ R`` as
  tangent half-spaces at p̄ (inner approximations: never looser than the true constraints);
  one slack per horizon step, shared by that step's constraints, under an ℓ1 penalty, so
  every subproblem is feasible (one slack per constraint is exact too, and slower);
- the cost ``Q_MD / d_MD`` majorised by ``Q_MD · inv_pos(ℓ)`` (ℓ ≤ d_MD, equal at p̄), or,
  with ``md_cost="linearise"``, its first-order expansion at p̄ (a QP, ~1.4× faster a step);
- a step is kept only if the true merit (cost + penalty × violation, after a nonlinear
  rollout) decreased, otherwise the trust region shrinks; the loop stops early once an
  accepted step gains less than ``scp_tol`` (relative).

Beyond that convexification (both config, both on by default, both measured on eth):
- seeds: besides the shifted previous plan and a pure-pursuit rollout, two ±ω_max arcs and a
  brake (``turn_seeds``). Linearised about a path straight through a pedestrian, the
  half-space normals point along the path and no lateral move helps, so the SCP alone drives
  into a pedestrian standing on the line; an arc seed gives it the detour.
- the Euclidean constraint also at ``ed_substeps - 1`` points between consecutive steps,
  pedestrians interpolated linearly from their current position (``ed_substeps=1`` is Eq. 6).
  Robot and pedestrian can close 2 m or more in one 0.4 s step, so two plans that keep
  0.8 m at every frame can still pass through each other between frames.

The problem is built once for a fixed number of pedestrian slots, with cvxpy Parameters
(DPP), so later solves skip canonicalisation. Unused slots get zero normals and a constant
offset (``neutral_offset``), which leaves cost and constraints inert.

Conventions: the robot state is ``[x, y, θ]``; controls ``[H, 2]`` are ``(v, ω)``; prediction
k = 1..H of a pedestrian is aligned with the robot's planned position p_k, so the
Mahalanobis cost and both collision constraints apply at p_1..p_H (p_0 is fixed). The goal
terms are normalised by ``‖p_0 − g‖`` at the current state (floored at
``goal_distance_floor``); the problem works in goal-centred coordinates.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import NamedTuple

import cvxpy as cp
import numpy as np

from calibration.planning.config import PlannerConfig
from calibration.planning.geometry import (
    du_toit_kappa,
    euclidean_halfspace,
    mahalanobis_halfspace,
    rollout,
    substep_matrix,
)

_SOLVED = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)


@dataclass(frozen=True)
class Plan:
    """One control step's result.

    ``controls [H, 2]`` (execute row 0), ``states [H + 1, 3]``; ``fallback``: no convex solve
    succeeded, so the shifted previous plan or a brake was kept; ``kappa_zero`` of
    ``kappa_total`` (pedestrian, step) pairs had κ = 0; ``kappa_mean``: their mean κ;
    ``active``: (pedestrian, step) pairs whose Mahalanobis or Euclidean constraint binds or is
    violated at the plan (margin ≤ ``ACTIVE_TOL``).
    """

    controls: np.ndarray
    states: np.ndarray
    merit: float
    violation: float
    solves: int
    failed_solves: int
    fallback: bool
    plan_ms: float
    kappa_zero: int
    kappa_total: int
    kappa_mean: float = 0.0
    active: int = 0

    @property
    def feasible(self) -> bool:
        """Whether the plan meets its own collision constraints (no slack, a convex solve)."""
        return not self.fallback and self.violation <= 0

    @property
    def status(self) -> str:
        """``solved`` (constraints met), ``slack`` (violated: no safe plan) or ``fallback``."""
        return "fallback" if self.fallback else "slack" if self.violation > 0 else "solved"


#: Margin (d_MD − κ, or distance − R, in their units) under which a constraint counts as active.
ACTIVE_TOL = 1e-3


class _Call(NamedTuple):
    """What one plan call plans against: goal, goal weight 1/‖p₀ − g‖², predictions [N, H, ...]."""

    goal: np.ndarray
    inv_d0sq: float
    mean: np.ndarray
    cov_inv: np.ndarray
    kappa: np.ndarray
    samples: np.ndarray  # [N, H · S, 2] pedestrian means at the Euclidean sample times


class _Candidate(NamedTuple):
    """A control sequence ``[H, 2]``, its rollout ``[H + 1, 3]`` and true merit."""

    merit: float
    violation: float
    states: np.ndarray
    controls: np.ndarray


_STEP_ROWS = ("av_x", "av_y", "ath_x", "ath_y", "off_x", "off_y", "th_bar", "v_bar", "gx", "gy")
_SCALARS = ("z0x", "z0y", "th0", "rho_th", "rho_v")
_MD_ROWS = ("wx", "wy", "wb", "kappa")
_ED_ROWS = ("ex", "ey", "eb")


class MPC:
    """The convexified MPC for up to ``n_slots`` pedestrians, built once (DPP)."""

    def __init__(self, cfg: PlannerConfig, n_slots: int) -> None:
        if n_slots < 1:
            raise ValueError(f"the MPC needs at least one pedestrian slot, got {n_slots}.")
        self.cfg, self.n_slots = cfg, n_slots
        H, N, S, dt = cfg.horizon, n_slots, cfg.ed_substeps, cfg.dt
        self._substeps = substep_matrix(H, S)
        px, py, th = cp.Variable(H + 1), cp.Variable(H + 1), cp.Variable(H + 1)
        v, om = cp.Variable(H), cp.Variable(H)
        self._v, self._om = v, om
        slack = cp.Variable((H, 1), nonneg=True)  # one per step, shared by its constraints
        # Few packed Parameters (each assignment is validated by cvxpy), addressed by name.
        self._packed = {
            "steps": cp.Parameter((len(_STEP_ROWS), H), name="steps"),
            "scalars": cp.Parameter(len(_SCALARS), name="scalars"),
            "md": cp.Parameter((len(_MD_ROWS) * H, N), name="md"),
            "ed": cp.Parameter((len(_ED_ROWS) * H * S, N), name="ed"),
        }
        inv_d0sq = cp.Parameter(nonneg=True, name="inv_d0sq")
        self._inv_d0sq = inv_d0sq
        par = {name: self._packed["steps"][i] for i, name in enumerate(_STEP_ROWS)}
        par |= {name: self._packed["scalars"][i] for i, name in enumerate(_SCALARS)}
        par |= {name: self._packed["md"][i * H : (i + 1) * H] for i, name in enumerate(_MD_ROWS)}
        HS = H * S
        par |= {name: self._packed["ed"][i * HS : (i + 1) * HS] for i, name in enumerate(_ED_ROWS)}
        PX, PY = px[1:][:, None], py[1:][:, None]
        ell = cp.multiply(par["wx"], PX) + cp.multiply(par["wy"], PY) - par["wb"]
        SX, SY = (self._substeps @ px)[:, None], (self._substeps @ py)[:, None]
        ell_ed = cp.multiply(par["ex"], SX) + cp.multiply(par["ey"], SY) - par["eb"]
        step_x = cp.multiply(par["av_x"], v) + cp.multiply(par["ath_x"], th[:-1]) + par["off_x"]
        step_y = cp.multiply(par["av_y"], v) + cp.multiply(par["ath_y"], th[:-1]) + par["off_y"]
        constraints = [
            px[0] == par["z0x"],
            py[0] == par["z0y"],
            th[0] == par["th0"],
            th[1:] == th[:-1] + dt * om,
            px[1:] == px[:-1] + step_x,
            py[1:] == py[:-1] + step_y,
            v >= cfg.v_min,
            v <= cfg.v_max,
            om >= cfg.omega_min,
            om <= cfg.omega_max,
            th[1:] - par["th_bar"] <= par["rho_th"],
            par["th_bar"] - th[1:] <= par["rho_th"],
            v - par["v_bar"] <= par["rho_v"],
            par["v_bar"] - v <= par["rho_v"],
            ell >= par["kappa"] - slack,
            ell_ed >= cfg.safe_radius - np.repeat(np.eye(H), S, axis=0) @ slack,
        ]
        goal = cfg.q_p * (cp.sum_squares(px[1:H]) + cp.sum_squares(py[1:H])) + cfg.q_h * (
            cp.square(px[H]) + cp.square(py[H])
        )
        cost = (
            cfg.q_u[0] * cp.sum_squares(v)
            + cfg.q_u[1] * cp.sum_squares(om)
            + self._md_cost(ell, par, px[1:], py[1:])
            + cp.multiply(inv_d0sq, goal)
            + cfg.slack_penalty * cp.sum(slack)
        )
        self.problem = cp.Problem(cp.Minimize(cost), constraints)
        assert self.problem.is_dcp(dpp=True), "the MPC subproblem must be DPP"

    def _md_cost(self, ell: cp.Expression, par: dict, px: cp.Expression, py: cp.Expression):
        """Σ Q_MD / d_MD over slots and steps: majorised by ``Q_MD · inv_pos(ℓ)`` (tight at p̄),
        or its first-order expansion at p̄ (``md_cost="linearise"``: no cones, a QP)."""
        if self.cfg.md_cost == "majorise":
            return self.cfg.q_md * cp.sum(cp.inv_pos(ell))
        return par["gx"] @ px + par["gy"] @ py

    # -- public -------------------------------------------------------------------------

    def plan(
        self,
        state: np.ndarray,
        goal: np.ndarray,
        now: np.ndarray,
        mean: np.ndarray,
        cov: np.ndarray,
        previous: np.ndarray,
    ) -> Plan:
        """Plan from ``state [3]`` to ``goal [2]`` among pedestrians now at ``now [N, 2]``,
        predicted as ``mean [N, H, 2]``, ``cov [N, H, 2, 2]``.

        ``previous [H, 2]`` is the last plan's controls (the warm start, shifted by one step).
        """
        started = time.perf_counter()
        cfg = self.cfg
        state, goal = np.asarray(state, np.float64), np.asarray(goal, np.float64)
        if len(mean) > self.n_slots:
            raise ValueError(f"{len(mean)} pedestrians for an MPC with {self.n_slots} slots.")
        a_col = np.pi * cfg.collision_radius**2
        call = _Call(
            goal,
            1.0 / max(np.linalg.norm(state[:2] - goal), cfg.goal_distance_floor) ** 2,
            mean,
            np.linalg.inv(cov),
            du_toit_kappa(cov, cfg.p_col, a_col),
            np.einsum("sk,nkd->nsd", self._substeps, np.concatenate([now[:, None], mean], axis=1)),
        )
        shifted = np.vstack([previous[1:], previous[-1:]])
        seeds = [shifted, self._pursuit(state, goal)]
        if cfg.turn_seeds:
            seeds += [self._arc(cfg.omega_min), self._arc(cfg.omega_max), np.zeros_like(shifted)]
        best = min((self._evaluate(state, u, call) for u in seeds), key=lambda c: c.merit)
        rho = np.array([cfg.trust_theta, cfg.trust_v])
        solves = failed = 0
        for _ in range(cfg.scp_iterations):
            self._load(state, best, call, rho)
            solves += 1
            controls = self._solve()
            if controls is None:
                failed += 1
                rho = rho * cfg.trust_shrink
                continue
            candidate = self._evaluate(state, controls, call)
            if candidate.merit < best.merit:
                improvement = (best.merit - candidate.merit) / max(abs(best.merit), 1e-12)
                best = candidate
                if improvement < cfg.scp_tol:
                    break
            else:
                rho = rho * cfg.trust_shrink
        fallback = failed == solves
        if fallback:
            brake = np.zeros_like(shifted)
            best = min(
                (self._evaluate(state, u, call) for u in (shifted, brake)), key=lambda c: c.merit
            )
        return Plan(
            controls=best.controls,
            states=best.states,
            merit=best.merit,
            violation=best.violation,
            solves=solves,
            failed_solves=failed,
            fallback=fallback,
            plan_ms=1e3 * (time.perf_counter() - started),
            kappa_zero=int(np.count_nonzero(call.kappa == 0)),
            kappa_total=int(call.kappa.size),
            kappa_mean=float(call.kappa.mean()) if call.kappa.size else 0.0,
            active=self._active(best.states, call),
        )

    # -- internals ----------------------------------------------------------------------

    def _pursuit(self, state: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Controls ``[H, 2]`` of a pure-pursuit rollout: turn at the goal, approach at v_max."""
        cfg = self.cfg
        x, controls = state.copy(), np.empty((cfg.horizon, 2))
        for t in range(cfg.horizon):
            dx = goal - x[:2]
            alpha = math.remainder(math.atan2(dx[1], dx[0]) - x[2], math.tau)
            omega = float(np.clip(alpha / cfg.dt, cfg.omega_min, cfg.omega_max))
            speed = min(cfg.v_max, np.linalg.norm(dx) / cfg.dt) * max(math.cos(alpha), 0.0)
            controls[t] = float(np.clip(speed, cfg.v_min, cfg.v_max)), omega
            x = rollout(x, controls[t : t + 1], cfg.dt)[1]
        return controls

    def _arc(self, omega: float) -> np.ndarray:
        """Controls ``[H, 2]`` of a constant turn at the start speed (a detour seed)."""
        speed = float(np.clip(self.cfg.v_start, self.cfg.v_min, self.cfg.v_max))
        return np.tile([speed, omega], (self.cfg.horizon, 1))

    def _evaluate(self, state: np.ndarray, controls: np.ndarray, call: _Call) -> _Candidate:
        """Rollout of ``controls [H, 2]`` and its true merit: cost + penalty × violation."""
        cfg = self.cfg
        states = rollout(state, controls, cfg.dt)
        z = states[1:, :2] - call.goal  # [H, 2]
        cost = cfg.q_u[0] * np.sum(controls[:, 0] ** 2) + cfg.q_u[1] * np.sum(controls[:, 1] ** 2)
        cost += call.inv_d0sq * (cfg.q_p * np.sum(z[:-1] ** 2) + cfg.q_h * np.sum(z[-1] ** 2))
        violation = 0.0
        if len(call.mean):
            cost += cfg.q_md * np.sum(1.0 / np.maximum(self._d_md(states, call), 1e-9))
            # Per step, the largest violation of any of its constraints (as the slack sees it).
            worst = self._shortfall(states, call).max(axis=0)
            violation = float(np.sum(np.maximum(0.0, worst)))
        return _Candidate(float(cost + cfg.slack_penalty * violation), violation, states, controls)

    @staticmethod
    def _d_md(states: np.ndarray, call: _Call) -> np.ndarray:
        """Mahalanobis distance ``[N, H]`` of the rollout ``states [H + 1, 3]`` to each mean."""
        delta = states[None, 1:, :2] - call.mean  # [N, H, 2]
        return np.sqrt(np.einsum("nhi,nhij,nhj->nh", delta, call.cov_inv, delta))

    def _active(self, states: np.ndarray, call: _Call) -> int:
        """Pedestrian-step pairs whose constraint binds or is violated (margin ≤ ACTIVE_TOL)."""
        if not len(call.mean):
            return 0
        return int(np.count_nonzero(self._shortfall(states, call) >= -ACTIVE_TOL))

    def _shortfall(self, states: np.ndarray, call: _Call) -> np.ndarray:
        """``[N, H]``: per pedestrian and step, the larger of κ − d_MD and R − distance (the
        latter's worst substep); > 0 violates a constraint, 0 binds."""
        d_ed = np.linalg.norm(self._substeps @ states[:, :2] - call.samples, axis=-1)
        ed_worst = (self.cfg.safe_radius - d_ed).reshape(len(d_ed), self.cfg.horizon, -1)
        return np.maximum(call.kappa - self._d_md(states, call), ed_worst.max(axis=2))

    def _load(self, state: np.ndarray, about: _Candidate, call: _Call, rho: np.ndarray) -> None:
        """Set every Parameter for the linearisation about the rollout ``about``."""
        cfg, dt = self.cfg, self.cfg.dt
        states, goal = about.states, call.goal
        theta, v_bar = states[:-1, 2], about.controls[:, 0]
        cos, sin = np.cos(theta), np.sin(theta)
        v_jac = dt * np.maximum(v_bar, cfg.v_floor)
        steps = {
            "av_x": dt * cos,
            "av_y": dt * sin,
            "ath_x": -v_jac * sin,
            "ath_y": v_jac * cos,
            "off_x": v_jac * sin * theta,
            "off_y": -v_jac * cos * theta,
            "th_bar": states[1:, 2],
            "v_bar": v_bar,
            "gx": np.zeros(len(theta)),
            "gy": np.zeros(len(theta)),
        }
        z0 = state[:2] - goal
        scalars = {"z0x": z0[0], "z0y": z0[1], "th0": state[2], "rho_th": rho[0], "rho_v": rho[1]}
        # Pedestrian slots; unused ones stay inert: zero normals, ℓ = neutral offset, κ = 0.
        H, N, n = cfg.horizon, self.n_slots, len(call.mean)
        md = np.zeros((len(_MD_ROWS), H, N))
        ed = np.zeros((len(_ED_ROWS), len(self._substeps), N))
        md[_MD_ROWS.index("wb")] = ed[_ED_ROWS.index("eb")] = -cfg.neutral_offset
        if n:
            p_bar = states[None, 1:, :2] - goal  # goal-centred [1, H, 2]
            mu = call.mean - goal  # [N, H, 2]
            w = mahalanobis_halfspace(p_bar, mu, call.cov_inv)
            # gradient of Σ_i Q_MD / d_MD at p̄ (for the linearised cost): -Q_MD w / d̄²
            d_bar = np.maximum(np.sum(w * (p_bar - mu), axis=-1), 1e-9)  # [N, H]
            grad = -cfg.q_md * np.sum(w / d_bar[..., None] ** 2, axis=0)  # [H, 2]
            steps["gx"], steps["gy"] = grad[:, 0], grad[:, 1]
            md[:, :, :n] = np.stack(
                [w[..., 0], w[..., 1], np.sum(w * mu, axis=-1), call.kappa], axis=0
            ).transpose(0, 2, 1)
            s_bar = (self._substeps @ states[:, :2])[None] - goal  # [1, H · S, 2]
            s_mu = call.samples - goal  # [N, H · S, 2]
            e = euclidean_halfspace(s_bar, s_mu)
            ed[:, :, :n] = np.stack(
                [e[..., 0], e[..., 1], np.sum(e * s_mu, axis=-1)], axis=0
            ).transpose(0, 2, 1)
        self._packed["steps"].value = np.stack([steps[name] for name in _STEP_ROWS])
        self._packed["scalars"].value = np.array([scalars[name] for name in _SCALARS])
        self._packed["md"].value = md.reshape(-1, N)
        self._packed["ed"].value = ed.reshape(-1, N)
        self._inv_d0sq.value = call.inv_d0sq

    def _solve(self) -> np.ndarray | None:
        """One convex solve → clipped controls ``[H, 2]``, or ``None`` when Clarabel failed."""
        cfg = self.cfg
        try:
            with warnings.catch_warnings():  # "inaccurate" is judged by the merit test instead
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=cp.CLARABEL)
        except cp.SolverError:
            return None
        if self.problem.status not in _SOLVED or self._v.value is None:
            return None
        return np.stack(
            [
                np.clip(self._v.value, cfg.v_min, cfg.v_max),
                np.clip(self._om.value, cfg.omega_min, cfg.omega_max),
            ],
            axis=1,
        )
