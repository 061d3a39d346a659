"""The scoring readings of ΔESV (``evaluate score.*``) against analytic values and a slow
reference: known Gaussians and points drawn from them, Hotelling's law for sampled
covariances, per-step against pooled counts."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats

from calibration.core.gaussian import Gaussian2D
from calibration.metrics.esv import StepDeltaESV, delta_esv, ideal_sigma_shares
from calibration.metrics.scoring_reading import ScoringReading, reading_esv

T = 12


def displacement_gaussians(n: int, seed: int, rho: float = 0.6) -> Gaussian2D:
    """``n`` pedestrians' displacement Gaussians ``[n, T]``, σ and ρ varying per step."""
    g = torch.Generator().manual_seed(seed)
    mean = 0.4 * torch.randn(n, T, 2, generator=g, dtype=torch.float64)
    sx, sy = (0.05 + 0.3 * torch.rand(n, T, generator=g, dtype=torch.float64) for _ in "xy")
    r = rho * (2 * torch.rand(n, T, generator=g, dtype=torch.float64) - 1)
    cov = torch.stack(
        (torch.stack((sx**2, r * sx * sy), -1), torch.stack((r * sx * sy, sy**2), -1)), -2
    )
    return Gaussian2D(mean, cov)


def drawn_future(disp: Gaussian2D, origin: torch.Tensor, seed: int) -> torch.Tensor:
    """True positions ``[n, T, 2]``: one draw of every displacement Gaussian, summed."""
    step = disp.sample(1, torch.Generator().manual_seed(seed))[0]
    return origin[:, None] + step.cumsum(-2)


@pytest.fixture(scope="module")
def calibrated():
    n = 4000
    disp = displacement_gaussians(n, seed=0)
    origin = torch.randn(n, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    return disp, origin, drawn_future(disp, origin, seed=2)


@pytest.mark.parametrize("space", ["position", "displacement"])
@pytest.mark.parametrize("pooling", ["pooled", "per_step"])
def test_points_drawn_from_the_predictions_cover_at_the_nominal_levels(calibrated, space, pooling):
    disp, origin, fut = calibrated
    out = reading_esv(ScoringReading(space=space, pooling=pooling), disp, origin, fut)
    # 48 000 points: a share's standard error is ≤ 0.0023
    assert max(abs(out[f"desv_{k}"]) for k in (1, 2, 3)) < 0.012
    assert out["mean_abs_desv"] < 0.01


def test_dropping_the_correlation_of_correlated_predictions_miscalibrates_them():
    disp = displacement_gaussians(2000, seed=14, rho=0.98)
    origin = torch.zeros(2000, 2, dtype=torch.float64)
    fut = drawn_future(disp, origin, seed=15)
    kept = reading_esv(ScoringReading(space="displacement"), disp, origin, fut)
    dropped = reading_esv(
        ScoringReading(space="displacement", correlation="drop"), disp, origin, fut
    )
    assert dropped["mean_abs_desv"] > kept["mean_abs_desv"] + 0.01


@pytest.mark.parametrize("space", ["position", "displacement", "position_step", "sampled"])
def test_dropping_the_correlation_of_a_diagonal_covariance_changes_nothing(space):
    disp = displacement_gaussians(300, seed=3, rho=0.0)
    origin = torch.zeros(300, 2, dtype=torch.float64)
    fut = drawn_future(displacement_gaussians(300, seed=4), origin, seed=5)  # not calibrated
    kept, dropped = (
        reading_esv(ScoringReading(space=space, correlation=c), disp, origin, fut, None, gen)
        for c, gen in (
            ("keep", torch.Generator().manual_seed(6)),
            ("drop", torch.Generator().manual_seed(6)),
        )
    )
    assert kept == dropped


def test_position_step_scores_the_position_means_with_the_unsummed_covariances(calibrated):
    disp, origin, fut = calibrated
    ours = reading_esv(ScoringReading(space="position_step"), disp, origin, fut)
    mean = origin[:, None] + disp.mean.cumsum(-2)
    expected = {k: float(v) for k, v in delta_esv(mean, disp.cov, fut).items()}
    assert ours == expected
    assert ours["desv_2"] < -0.3  # a step's covariance is far below the summed one's
    first = reading_esv(ScoringReading(space="position"), disp[:, :1], origin, fut[:, :1])
    assert (
        reading_esv(ScoringReading(space="position_step"), disp[:, :1], origin, fut[:, :1]) == first
    )


@pytest.mark.parametrize("samples", [5, 20])
def test_sampled_covariance_follows_hotellings_law(samples):
    """With S trajectories drawn from the true law, a new point's d² under their empirical mean
    and covariance is ``2 (S − 1)(S + 1) / (S (S − 2)) · F(2, S − 2)``: its coverage of d² ≤ k²
    is that F's CDF, below the χ²₂ value (over-confident for few samples)."""
    n = 20000
    disp = displacement_gaussians(n, seed=7)
    origin = torch.zeros(n, 2, dtype=torch.float64)
    fut = drawn_future(disp, origin, seed=8)
    reading = ScoringReading(space="sampled", samples=samples)
    out = reading_esv(reading, disp, origin, fut, None, torch.Generator().manual_seed(9))
    s = samples
    scale = 2 * (s - 1) * (s + 1) / (s * (s - 2))
    expected = [stats.f.cdf(k**2 / scale, 2, s - 2) for k in (1, 2, 3)]
    ideal = ideal_sigma_shares().numpy()
    for k in (1, 2, 3):
        assert out[f"desv_{k}"] == pytest.approx(expected[k - 1] - ideal[k - 1], abs=0.006)
    assert out["desv_2"] < -0.01  # over-confident, unlike the analytic covariance


def test_per_step_equals_pooled_when_every_step_scores_alike():
    """The same d² at every step (equal counts, equal coverage): per_step = pooled."""
    n = 500
    g = torch.Generator().manual_seed(10)
    error = torch.randn(n, 1, 2, generator=g, dtype=torch.float64).expand(n, T, 2)
    mean = torch.zeros(n, T, 2, dtype=torch.float64)
    cov = torch.eye(2, dtype=torch.float64).expand(n, T, 2, 2) * 0.7
    pooled, per_step = StepDeltaESV(T, "pooled"), StepDeltaESV(T, "per_step")
    for metric in (pooled, per_step):
        metric.update(mean, cov, error)
    assert pooled.compute() == per_step.compute()


def reference_per_step(mean, cov, target, mask) -> dict[str, float]:
    """Slow reference: per step the χ²₂ CDF of each point's d² (numpy, loops), the shares at
    the sigma and the 100 confidence levels, then the mean over the steps."""
    levels = (np.arange(100) + 0.5) / 100
    per = []
    for t in range(mean.shape[1]):
        d2 = []
        for i in range(mean.shape[0]):
            if mask[i, t]:
                e = target[i, t] - mean[i, t]
                d2.append(e @ np.linalg.solve(cov[i, t], e))
        d2 = np.array(d2)
        if not len(d2):
            continue
        p = stats.chi2.cdf(d2, 2)
        row = {f"desv_{k}": np.mean(d2 <= k**2) - stats.chi2.cdf(k**2, 2) for k in (1, 2, 3)}
        row["mean_abs_desv"] = np.mean([abs(np.mean(p <= q) - q) for q in levels])
        per.append(row)
    return {k: float(np.mean([r[k] for r in per])) for k in per[0]}


def test_per_step_matches_a_slow_reference_with_uneven_counts():
    n = 120
    disp = displacement_gaussians(n, seed=11)
    origin = torch.zeros(n, 2, dtype=torch.float64)
    fut = 1.3 * drawn_future(disp, origin, seed=12)  # miscalibrated
    mask = torch.rand(n, T, generator=torch.Generator().manual_seed(13)) > 0.3
    mask[:, 5] = False  # a step without a point is left out
    reading = ScoringReading(space="position", pooling="per_step")
    ours = reading_esv(reading, disp, origin, fut, mask)
    pos = disp.cumulate(origin, dim=-1)
    ref = reference_per_step(pos.mean.numpy(), pos.cov.numpy(), fut.numpy(), mask.numpy())
    assert ours == pytest.approx(ref, abs=1e-6)  # float32 results; a count is 1/84
    pooled = reading_esv(ScoringReading(space="position"), disp, origin, fut, mask)
    assert pooled == pytest.approx(
        {k: float(v) for k, v in delta_esv(pos.mean, pos.cov, fut, mask).items()}
    )
    assert abs(pooled["mean_abs_desv"] - ours["mean_abs_desv"]) > 1e-4  # uneven: they differ


@pytest.mark.parametrize(
    ("option", "value", "choices"),
    [
        ("space", "world", "position, displacement, position_step, sampled"),
        ("correlation", "half", "keep, drop"),
        ("pooling", "scene", "pooled, per_step"),
    ],
)
def test_an_unknown_scoring_option_is_one_line_listing_the_choices(option, value, choices):
    with pytest.raises(ValueError, match=rf"^score\.{option}={value} is not one of {choices}\.$"):
        ScoringReading(**{option: value})
