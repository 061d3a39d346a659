"""Claim C2 episode by episode: each NLL model against its CDF twin on the same episodes.

Twins are the usable runs of one architecture, dataset, split and seed with losses ``nll`` and
``cdf``; an episode pair is one (scenario, start–goal pair) planned by both (read from the
``episodes.csv`` of each run's planner folder, tag ``<prefix>_dir``). Per architecture (all
its datasets and seeds pooled) and protocol:

- paired success: ``nll_only`` / ``cdf_only`` = pairs only that loss's episode succeeded;
  McNemar's exact test is the two-sided binomial test of ``cdf_only`` among the discordant
  pairs at ½ (``p_success``);
- the paired difference of collision rate, CDF − NLL, with a bootstrap 95 % interval over
  episode pairs (``cr_low``, ``cr_high``; :func:`bootstrap_interval`).

A difference is significant at ``alpha`` when p < alpha, or when the interval excludes 0.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import binomtest, norm
from scipy.stats import t as student_t

from calibration.analysis.tables import ARCH_LABEL, ARCHS
from calibration.planning.config import PROTOCOLS, metric_prefix

log = logging.getLogger(__name__)
TWIN = ["arch", "dataset", "split", "seed"]
EPISODE = ["scenario", "pair"]
COLUMNS = [
    "protocol",
    "architecture",
    "pairs",
    "sr_nll",
    "sr_cdf",
    "nll_only",
    "cdf_only",
    "p_success",
    "success_significant",
    "cr_nll",
    "cr_cdf",
    "cr_difference",
    "cr_low",
    "cr_high",
    "collision_significant",
]


def _episodes(runs: pd.DataFrame, prefix: str) -> pd.DataFrame:
    """Every planned episode of the NLL / CDF runs: ``TWIN`` + loss + ``EPISODE`` + outcome."""
    frames = []
    column = f"{prefix}_dir"
    for _, run in runs[runs["loss"].isin(["nll", "cdf"])].iterrows():
        folder = run.get(column)
        path = Path(folder) / "episodes.csv" if isinstance(folder, str) else None
        if path is None or not path.is_file():
            log.info("run %s: no %s episodes, left out of the paired test", run["run_id"], prefix)
            continue
        episodes = pd.read_csv(path, usecols=[*EPISODE, "outcome"])
        frames.append(episodes.assign(**{k: run[k] for k in [*TWIN, "loss"]}))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def paired_outcomes(runs: pd.DataFrame, prefix: str) -> pd.DataFrame:
    """One row per episode pair: ``TWIN`` + ``EPISODE`` + ``outcome_nll`` + ``outcome_cdf``."""
    episodes = _episodes(runs, prefix)
    if episodes.empty:
        return pd.DataFrame(columns=[*TWIN, *EPISODE, "outcome_nll", "outcome_cdf"])
    nll, cdf = (episodes[episodes["loss"] == loss].drop(columns="loss") for loss in ("nll", "cdf"))
    return nll.merge(cdf, on=[*TWIN, *EPISODE], suffixes=("_nll", "_cdf"), validate="one_to_one")


def bootstrap_interval(
    differences: np.ndarray, n_boot: int = 20000, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """Expanded percentile bootstrap interval of the mean of ``differences [n]`` (pairs
    resampled; their order does not matter).

    A plain percentile interval is too narrow for a dozen units: it has the spread of the
    normal quantile and the n-denominator standard deviation. Its tails are widened so that,
    for normal differences, it is the t interval (Hesterberg's expanded percentile interval:
    tail Φ(−√(n/(n−1))·q), q the t quantile at 1 − (1 − level)/2 with n − 1 degrees of
    freedom); with hundreds of pairs the widening vanishes."""
    x, n = np.sort(differences), len(differences)
    means = x[np.random.default_rng(seed).integers(0, n, (n_boot, n))].mean(1)
    tail = norm.cdf(-np.sqrt(n / (n - 1)) * student_t.ppf(1 - (1 - level) / 2, n - 1))
    low, high = np.quantile(means, [tail, 1 - tail])
    return float(low), float(high)


def exact_sign_p(wins: int, trials: int) -> float:
    """Two-sided exact binomial p-value of ``wins`` of ``trials`` at ½ (1 when no trial):
    McNemar's exact test on discordant pairs, the sign test on non-zero differences."""
    return float(binomtest(wins, trials, 0.5).pvalue) if trials else 1.0


def paired_test(pairs: pd.DataFrame, alpha: float = 0.05, n_boot: int = 4000) -> dict:
    """The statistics of ``COLUMNS`` (but protocol and architecture) for episode ``pairs``."""
    success = {loss: (pairs[f"outcome_{loss}"] == "success").to_numpy() for loss in ("nll", "cdf")}
    collision = {
        loss: (pairs[f"outcome_{loss}"] == "collision").to_numpy(float) for loss in ("nll", "cdf")
    }
    nll_only = int((success["nll"] & ~success["cdf"]).sum())
    cdf_only = int((success["cdf"] & ~success["nll"]).sum())
    p = exact_sign_p(cdf_only, nll_only + cdf_only)
    difference = collision["cdf"] - collision["nll"]
    low, high = bootstrap_interval(difference, n_boot) if len(difference) else (np.nan, np.nan)
    return {
        "pairs": len(pairs),
        "sr_nll": float(success["nll"].mean()),
        "sr_cdf": float(success["cdf"].mean()),
        "nll_only": nll_only,
        "cdf_only": cdf_only,
        "p_success": p,
        "success_significant": bool(p < alpha),
        "cr_nll": float(collision["nll"].mean()),
        "cr_cdf": float(collision["cdf"].mean()),
        "cr_difference": float(difference.mean()),
        "cr_low": low,
        "cr_high": high,
        "collision_significant": bool(low > 0 or high < 0),
    }


def c2_statistics(runs: pd.DataFrame, alpha: float = 0.05, n_boot: int = 4000) -> pd.DataFrame:
    """``COLUMNS``: one row per protocol × architecture that has episode pairs."""
    rows = []
    for protocol in PROTOCOLS:
        pairs = paired_outcomes(runs, metric_prefix(protocol))
        for arch in ARCHS:
            mine = pairs[pairs["arch"] == arch]
            if len(mine):
                stats = paired_test(mine, alpha, n_boot)
                rows.append({"protocol": protocol, "architecture": arch, **stats})
    return pd.DataFrame(rows, columns=COLUMNS)


def c2_sentences(stats: pd.DataFrame, alpha: float = 0.05) -> list[str]:
    """One markdown line per row: whether the architecture's differences are significant."""
    lines = []
    for r in stats.itertuples():
        sr = "significant" if r.success_significant else "not significant"
        cr = "significant" if r.collision_significant else "not significant"
        lines.append(
            f"- {ARCH_LABEL[r.architecture]} (`{r.protocol}`, {r.pairs} episode pairs): SR "
            f"{r.sr_nll:.3f} (NLL) → {r.sr_cdf:.3f} (CDF), {r.nll_only} vs {r.cdf_only} "
            f"discordant, McNemar exact p = {r.p_success:.3g}: **{sr}** at {alpha:g}; CR "
            f"difference {r.cr_difference:+.3f} [{r.cr_low:+.3f}, {r.cr_high:+.3f}]: **{cr}**."
        )
    return lines
