"""The online calibrators (ring of pending predictions, cached scales, vectorised updates) give
the values of the methods written plainly: one check at a time from a list of pending
predictions, the level updated per frame from the per-step counts (``aci.py``'s docstring), by
history a level per (history, step) from that pair's counts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calibration.planning.aci import AdaptiveConformal, HorizonACI, QuantileTracker

P_COL, H, PEDS = 0.2, 7, 12
GAMMA, ETA, KI, CSAT = 0.05, 0.05, 1.0, 5.0


class Reference:
    """``method`` (``none``, ``aci``, ``aci_horizon``, ``quantile``) without arrays: a list of
    pending (made step, pedestrian, τ, mean, planned covariance, history) and per-level lists
    (level k = history · H + τ − 1, history 1: padded)."""

    def __init__(self, method: str, replay: np.ndarray | None = None, by_history: bool = False):
        self.method, self.replay, self.groups = method, replay, 1 + by_history
        self.radius_sq = -2 * math.log(P_COL)
        self.lo = math.log(0.999) / math.log(P_COL)  # the smallest scale, c(α = 0.999)
        self.pending, self.alphas, self.kept = [], [], []
        self.checks = self.misses = self.skipped = 0
        self.checks_by_step, self.misses_by_step = [0] * H, [0] * H
        self.start_from([1.0] * H)

    def start_from(self, scales) -> None:
        if self.method in ("none", "aci"):
            self.level = [P_COL ** float(np.median(scales))]  # α
        elif self.method == "aci_horizon":
            self.level = [P_COL**s for s in scales] * self.groups  # α_τ
        else:
            self.level = [math.sqrt(s * self.radius_sq) for s in scales] * self.groups  # q_τ
            self.proportional, self.q0 = list(self.level), list(self.level)
            self.integral, self.updates = [0.0] * len(self.level), [0] * len(self.level)

    def scales(self) -> list[float]:
        if self.method in ("none", "aci"):
            alpha = min(max(self.level[0], 1e-3), 0.999)
            c = math.log(alpha) / math.log(P_COL)
            return [min(max(c, self.lo), math.log(1e-3) / math.log(P_COL))] * H
        if self.method == "aci_horizon":
            used = [min(max(a, P_COL**25), 0.999) for a in self.level]
            return [min(max(math.log(a) / math.log(P_COL), self.lo), 25.0) for a in used]
        return [min(max(max(q, 0.0) ** 2 / self.radius_sq, self.lo), 25.0) for q in self.level]

    def alpha(self) -> float:
        if self.method == "quantile":
            return sum(P_COL**c for c in self.scales()) / len(self.level)
        return sum(self.level) / len(self.level)

    def observe(self, step: int, positions: np.ndarray) -> None:
        checked, missed, left = [0] * (H * self.groups), [0] * (H * self.groups), []
        for made, ped, tau, mean, cov, padded in self.pending:
            if made + tau != step:
                left.append((made, ped, tau, mean, cov, padded))
                continue
            if np.isnan(positions[ped, 0]):
                self.skipped += 1
                continue
            error = positions[ped] - mean
            d2 = error @ np.linalg.solve(cov, error)
            k = (padded * H if self.groups > 1 else 0) + tau - 1
            checked[k] += 1
            missed[k] += int(d2 > self.radius_sq)
            self.checks_by_step[tau - 1] += 1
            self.misses_by_step[tau - 1] += int(d2 > self.radius_sq)
            self.kept.append((made, tau, ped, d2, d2 > self.radius_sq))
        self.pending = [p for p in left if p[0] + p[2] > step]
        self.checks, self.misses = self.checks + sum(checked), self.misses + sum(missed)
        if self.replay is not None:
            self.level = list(self.replay[step])
        elif sum(checked) and self.method == "aci":
            self.level[0] += GAMMA * (P_COL - sum(missed) / sum(checked))
        elif sum(checked) and self.method == "aci_horizon":
            for tau in range(len(self.level)):
                if checked[tau]:
                    self.level[tau] += GAMMA * (P_COL - missed[tau] / checked[tau])
        elif sum(checked) and self.method == "quantile":
            for tau in range(len(self.level)):
                if checked[tau]:
                    err = missed[tau] / checked[tau] - P_COL
                    self.proportional[tau] += ETA * self.proportional[tau] * err
                    self.integral[tau] += err
                    self.updates[tau] += 1
                t = self.updates[tau] + 1
                arg = min(max(self.integral[tau] * math.log(t) / (CSAT * t), -1.5707), 1.5707)
                self.level[tau] = self.proportional[tau] + KI * self.q0[tau] * math.tan(arg)
        self.alphas.append(self.alpha())

    def planned(self, step: int, index: np.ndarray, mean: np.ndarray, cov: np.ndarray, padded):
        scales = np.reshape(self.scales(), (self.groups, H))
        group = np.asarray(padded, int) * (self.groups > 1)  # one history: every row level 0
        scaled = cov * scales[group][:, :, None, None]  # each row its history's scales
        for i, ped in enumerate(index):
            for tau in range(1, H + 1):
                entry = (step, ped, tau, mean[i, tau - 1], scaled[i, tau - 1], int(padded[i]))
                self.pending.append(entry)
        return scaled


def optimised(method: str, replay: np.ndarray | None, by_history: bool = False):
    if method == "aci_horizon":
        return HorizonACI(P_COL, H, replay, by_history=by_history, gamma=GAMMA)
    if method == "quantile":
        return QuantileTracker(P_COL, H, replay, by_history=by_history, eta=ETA, ki=KI, csat=CSAT)
    return AdaptiveConformal(P_COL, H, replay, gamma=GAMMA if method == "aci" else 0.0)


def close(a, b) -> bool:
    return np.allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    ("method", "warm", "replayed", "by_history"),
    [
        ("none", False, False, False),
        ("aci", False, False, False),
        ("aci", True, False, False),
        ("aci_horizon", False, False, False),
        ("aci_horizon", True, False, False),
        ("aci_horizon", False, True, False),
        ("aci_horizon", True, False, True),
        ("aci_horizon", False, True, True),
        ("quantile", False, False, False),
        ("quantile", True, False, False),
        ("quantile", True, False, True),
    ],
)
def test_optimised_calibrator_follows_the_plain_reference(method, warm, replayed, by_history):
    """Two scene files (the second after ``drop_pending``, its steps from 0 again), random
    subsets of pedestrians in random order (more than the ring's first capacity), 10 % absent,
    a step in ten without a prediction, a random third of the histories padded; every step:
    the scales, the α, the counts, the planned covariances; at the end, every check kept, with
    the tags it was planned with."""
    rng = np.random.default_rng(7)
    levels = 1 if method in ("none", "aci") else H * (1 + by_history)
    replay = rng.uniform(0.05, 0.6, size=(250, levels)) if replayed else None
    fast, slow = optimised(method, replay, by_history), Reference(method, replay, by_history)
    fast.keep_checks(tags=2)  # tagged with (step, pedestrian) to check the association
    if warm:
        start = rng.uniform(0.5, 3.0, size=H)
        fast.start_from(start)
        slow.start_from(start)
    moved = 0
    for steps in (250, 150):
        fast.drop_pending()
        slow.pending = []
        for step in range(steps):
            positions = rng.normal(scale=2.0, size=(PEDS, 2))
            positions[rng.random(PEDS) < 0.1] = np.nan
            fast.observe(step, positions)
            slow.observe(step, positions)
            assert close(np.ravel(fast.scales()), slow.scales()), (method, step)
            assert close(fast.alphas, slow.alphas)
            assert (fast.checks, fast.misses, fast.skipped) == (
                slow.checks,
                slow.misses,
                slow.skipped,
            )
            assert fast.checks_by_step.tolist() == slow.checks_by_step
            assert fast.misses_by_step.tolist() == slow.misses_by_step
            if rng.random() < 0.1:
                continue  # the predictor failed: nothing planned at this step
            index = rng.permutation(PEDS)[: rng.integers(0, PEDS + 1)]
            mean = rng.normal(scale=2.0, size=(len(index), H, 2))
            root = rng.normal(size=(len(index), H, 2, 2))
            cov = root @ root.swapaxes(-1, -2) + 0.1 * np.eye(2)
            tags = np.column_stack([np.full(len(index), step), index])
            padded = rng.random(len(index)) < 1 / 3
            scaled = fast.planned(step, index, mean, cov, tags=tags, padded=padded)
            assert close(scaled, slow.planned(step, index, mean, cov, padded))
            moved += not close(slow.scales(), np.ones(len(slow.scales())))
    rows = fast.kept()
    assert rows.shape == (fast.checks, 7) and rows[:, 4].sum() == fast.misses
    np.testing.assert_array_equal(rows[:, 5:], rows[:, [0, 2]])  # the tags came back with them
    ours = sorted(map(tuple, rows[:, :5]))
    theirs = sorted((float(m), float(t), float(p), d2, float(x)) for m, t, p, d2, x in slow.kept)
    assert close(ours, theirs)
    assert fast.checks > 5000 and 0 < fast.misses < fast.checks and fast.skipped > 300
    assert moved > 300 or method == "none"  # the levels did move: the scales were tested
