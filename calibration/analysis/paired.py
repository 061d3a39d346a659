"""Claim C2 episode by episode: each NLL model against its CDF twin on the same episodes.

Twins are the usable runs of one architecture, dataset, split and seed with losses ``nll`` and
``cdf``; an episode pair is one (scenario, start–goal pair) planned by both (read from the
``episodes.csv`` of each run's planner folder, tag ``<prefix>_dir``). Per architecture (all
its datasets and seeds pooled) and protocol:

- paired success: ``nll_only`` / ``cdf_only`` = pairs only that loss's episode succeeded;
  McNemar's exact test is the two-sided binomial test of ``cdf_only`` among the discordant
  pairs at ½ (``p_success``);
- the paired difference of collision rate, CDF − NLL, with a bootstrap 95 % interval over
  episode pairs (``cr_low``, ``cr_high``; :func:`~calibration.analysis.stats.bootstrap_interval`).

A difference is significant at ``alpha`` when p < alpha, or when the interval excludes 0.

Pooling ignores that the episodes of one model share its seed. Over units instead
(:func:`unit_success`, :func:`unit_tables`): per dataset × seed, SR(CDF) − SR(NLL) over its
episode pairs (the report's paired tests over units), and each unit's 2 × 2 table of loss ×
success for the Cochran–Mantel–Haenszel test stratified by unit.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd

from calibration.analysis.stats import bootstrap_interval, exact_sign_p
from calibration.analysis.tables import ARCH_LABEL, ARCHS, method_label
from calibration.planning.config import PROTOCOLS, metric_prefix

log = logging.getLogger(__name__)
TWIN = ["arch", "dataset", "split", "seed"]
EPISODE = ["scenario", "pair"]
UNIT = ["dataset", "split", "seed"]  # a unit of the tests over units: one model's seed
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


def unit_success(pairs: pd.DataFrame) -> pd.Series:
    """SR(CDF) − SR(NLL) per unit over its episode ``pairs``, indexed by ``UNIT``."""
    success = pairs.assign(
        **{loss: pairs[f"outcome_{loss}"] == "success" for loss in ("nll", "cdf")}
    )
    rates = success.groupby(UNIT)[["nll", "cdf"]].mean()
    return rates["cdf"] - rates["nll"]


def unit_tables(pairs: pd.DataFrame) -> np.ndarray:
    """Per unit (``UNIT``) the 2 × 2 table [loss (CDF, NLL), (success, other)] of its
    episode ``pairs``: ``[units, 2, 2]``."""
    tables = []
    for _, unit in pairs.groupby(UNIT, sort=True):
        rows = [(unit[f"outcome_{loss}"] == "success").to_numpy() for loss in ("cdf", "nll")]
        tables.append([[ok.sum(), (~ok).sum()] for ok in rows])
    return np.array(tables, float).reshape(-1, 2, 2)


def c2_unit_pairs(runs: pd.DataFrame) -> dict[tuple[str, str], pd.DataFrame]:
    """(protocol, architecture) → its episode pairs, for those with any."""
    out = {}
    for protocol in PROTOCOLS:
        pairs = paired_outcomes(runs, metric_prefix(protocol))
        for arch in ARCHS:
            mine = pairs[pairs["arch"] == arch]
            if len(mine):
                out[(protocol, arch)] = mine
    return out


def c2_label(arch: str, protocol: str, how: str) -> str:
    """The comparison label of a C2 row."""
    sr = f"SR: {method_label(arch, 'cdf')} − {method_label(arch, 'nll')}"
    return f"{arch}: {sr}, {how} (protocol {protocol})"


def c2_statistics(
    pairs: dict[tuple[str, str], pd.DataFrame], alpha: float = 0.05, n_boot: int = 4000
) -> pd.DataFrame:
    """``COLUMNS``: one row per (protocol, architecture) of :func:`c2_unit_pairs`."""
    rows = [
        {"protocol": protocol, "architecture": arch, **paired_test(mine, alpha, n_boot)}
        for (protocol, arch), mine in pairs.items()
    ]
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
