"""Verdicts that account for seed noise (the fidelity profile; any report with several seeds).

Every statistic comes from :mod:`calibration.analysis.stats`.

- :func:`cell_spread`: per cell and metric, the mean ± std over seeds and the seed range beside
  the paper's number. A cell *agrees* with the paper when the paper's number (one run of
  theirs) lies inside our 95 % prediction interval for one more seed (mean ± t_{n−1}·s·
  √(1 + 1/n)); where that interval's half-width exceeds the tolerance (ADE ±15 %, mean |ΔESV|
  ±0.03) it is *too noisy to tell*; outside it, the cell *disagrees*. The tolerance is also
  checked on the mean.
- :func:`saturation`: a run whose coverage at a sigma level of ΔESV is ≥ 0.999 or ≤ 0.001 (its
  ΔESV at the bound, so the metric cannot tell how far off it is) is *saturated*; every cell,
  test and verdict that reads one says so.
- :func:`paired_tests`: each comparison (claim C1 per architecture, C3, claim 11, the
  level-grid CDF loss, calibration under shift (``SHIFT_PAIRS``, with the coverage gaps of
  :func:`gap_values`), the readings' pooling, space and checkpoint rule, and claim C2 over
  units, :func:`c2_tests`) as paired differences over its units, datasets × seeds: the mean
  difference with a bootstrap 95 % interval (expanded for few units), the exact sign test and
  the paired t-test. :func:`decide` adjusts each family's p-values (Benjamini–Hochberg; a
  family is the rows of one claim or reading read by one test) and gives the outcome:
  *supports* / *contradicts* when the interval excludes 0 on the claimed / the other side,
  the adjusted p is below ``ALPHA`` and there are at least ``MIN_UNITS`` units; else
  *inconclusive*, with the units a test would need for 80 % power at the observed effect.
- :func:`changed_verdicts`: where a one-seed report (the claims run) said otherwise.
- :func:`verdicts_beyond`: where a pooled verdict changes when datasets beyond a base set
  (``report.base_datasets``, e.g. ZARA beside ETH + HOTEL) join its units.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from calibration.analysis.choices import ADE_TOLERANCE, DESV_TOLERANCE
from calibration.analysis.claim_stats import COMPARISONS, Comparison, differences
from calibration.analysis.coverage import coverage_gaps
from calibration.analysis.paired import c2_label, c2_statistics, unit_success, unit_tables
from calibration.analysis.runs import CELL_TAGS
from calibration.analysis.stats import (
    ALPHA,
    bh_adjust,
    bootstrap_interval,
    cmh_test,
    exact_sign_p,
    prediction_interval,
    sign_test,
    sign_units_for_power,
    t_test,
    t_units_for_power,
)
from calibration.analysis.tables import (
    ARCHS,
    DATASET_LABEL,
    DATASETS,
    IN_DIST,
    method_label,
)
from calibration.metrics.esv import SIGMA_LEVELS

#: Fewer units decide nothing: a bootstrap over 2–5 differences has no sensible interval.
MIN_UNITS = 6
SPREAD_METRICS = ("ADE", "FDE", "dESV1", "dESV2", "dESV3", "mean_abs_dESV", "SR", "CR")
CELL = ["setting", "dataset", "architecture", "loss", "metric"]
RUN_CELL = ["setting", "dataset", "architecture", "loss"]
#: the coverage within this of 0 or 1 at a sigma level: saturated
SATURATION = 0.001
#: the paper's tables in the order their numbers are taken (a cell printed twice: the first)
PAPER_ORDER = ("appendix_vlstm", "appendix_slstm", "appendix_social_stgcnn", "appendix_dstigcn")
PAPER_ORDER += ("tp_mhd", "tp_result", "tp_ood")


def tolerance(metric: str, paper: float) -> float:
    """The half-width of the tolerance band around ``paper`` (NaN: the metric has none, or the
    paper has no number for the cell, as for our variants: nothing to be within)."""
    if metric in ("ADE", "FDE"):
        return ADE_TOLERANCE * abs(paper)
    if metric == "mean_abs_dESV" and np.isfinite(paper):
        return DESV_TOLERANCE
    return np.nan


def paper_numbers(paper: pd.DataFrame) -> pd.DataFrame:
    """One paper number per cell and metric (``CELL`` + ``paper``)."""
    order = {t: i for i, t in enumerate(PAPER_ORDER)}
    rows = paper[paper["table"].isin(order)].copy()
    rows["order"] = rows["table"].map(order)
    rows = rows.sort_values("order", kind="stable").drop_duplicates(CELL)
    return rows[[*CELL, "paper"]]


def saturation(values: pd.DataFrame) -> pd.DataFrame:
    """Per cell (``RUN_CELL``): ``n_seeds`` with ΔESV₁..₃ and ``saturated`` (how many of them
    have a sigma level's coverage ΔESVₖ + 1 − exp(−k²/2) within ``SATURATION`` of 0 or 1)."""
    names = [f"dESV{k}" for k in SIGMA_LEVELS]
    mine = values[values["metric"].isin(names)]
    wide = mine.pivot_table(index=[*RUN_CELL, "seed"], columns="metric", values="value")
    if wide.empty or not set(names) <= set(wide.columns):
        return pd.DataFrame(columns=[*RUN_CELL, "n_seeds", "saturated"])
    shares = np.array([-np.expm1(-(k**2) / 2) for k in SIGMA_LEVELS])
    coverage = wide[names].to_numpy() + shares
    at_bound = ((coverage >= 1 - SATURATION) | (coverage <= SATURATION)).any(axis=1)
    flags = pd.Series(at_bound, wide.index, name="saturated")
    return (
        flags.groupby(level=RUN_CELL)
        .agg(n_seeds="size", saturated="sum")
        .reset_index()
        .astype({"saturated": int})
    )


def saturated_label(sat: pd.DataFrame, cells: list[tuple]) -> str:
    """The saturated ``cells`` (``RUN_CELL`` tuples) with their share of seeds, e.g.
    ``HOTEL SLSTM+MHD 6/6`` ('' when none is)."""
    by = sat.set_index(RUN_CELL) if len(sat) else sat
    shown = []
    order = {d: i for i, d in enumerate(DATASETS)}
    for cell in sorted(dict.fromkeys(cells), key=lambda c: (order.get(c[1], 9), c[2:])):
        if cell in by.index and by.at[cell, "saturated"]:
            _, dataset, arch, loss = cell
            row = by.loc[cell]
            label = f"{DATASET_LABEL.get(dataset, dataset.upper())} {method_label(arch, loss)}"
            shown.append(f"{label} {row['saturated']}/{row['n_seeds']}")
    return "; ".join(shown)


def cell_spread(values: pd.DataFrame, paper: pd.DataFrame) -> pd.DataFrame:
    """Per cell and metric of ``SPREAD_METRICS``: seeds, mean, std, min, max, the paper's
    number, the 95 % prediction interval for one more seed (``pi_low``, ``pi_high``),
    ``agreement`` with the paper (see module; NaN without a paper number or below 2 seeds),
    ``within_tolerance`` (of the mean) and ``saturated`` (seeds of the cell that are)."""
    mine = values[values["metric"].isin(SPREAD_METRICS)]
    group = mine.groupby(CELL, sort=False)
    stats = group["value"].agg(n_seeds="size", mean="mean", std="std", min="min", max="max")
    stats = stats.reset_index()
    stats["seeds"] = group["seed"].agg(lambda s: ",".join(sorted(s, key=int))).values
    interval = group["value"].apply(lambda v: prediction_interval(v.to_numpy())).to_numpy()
    stats["pi_low"] = [low for low, _ in interval]
    stats["pi_high"] = [high for _, high in interval]
    out = stats.merge(paper_numbers(paper), on=CELL, how="left")
    band = np.array([tolerance(m, p) for m, p in zip(out["metric"], out["paper"], strict=True)])
    inside = (out["pi_low"] <= out["paper"]) & (out["paper"] <= out["pi_high"])
    noisy = (out["pi_high"] - out["pi_low"]) / 2 > band  # NaN band: never too noisy
    agreement = np.where(inside, np.where(noisy, "too noisy to tell", "agrees"), "disagrees")
    known = out["paper"].notna() & out["pi_low"].notna()
    out["agreement"] = pd.Series(agreement, out.index).where(known)
    out["tolerance"] = band
    gap = (out["paper"] - out["mean"]).abs()
    out["within_tolerance"] = (gap <= band).where(np.isfinite(band))
    sat = saturation(values)
    out = out.merge(sat.drop(columns="n_seeds"), on=RUN_CELL, how="left")
    out["saturated"] = out["saturated"].fillna(0).astype(int)
    return out


def above_paper(spread: pd.DataFrame, metric: str = "mean_abs_dESV") -> dict:
    """The one-sided sign test of our mean above the paper's number over the cells that have
    one: ``cells``, ``above``, ``p`` (binomial at ½, alternative: more above)."""
    cells = spread[(spread["metric"] == metric) & spread["paper"].notna()]
    above = int((cells["mean"] > cells["paper"]).sum())
    ties = int((cells["mean"] == cells["paper"]).sum())
    trials = len(cells) - ties
    return {"cells": len(cells), "above": above, "p": exact_sign_p(above, trials, "greater")}


@dataclass(frozen=True)
class ReadingComparison:
    """A reading's ``variant`` − ``default`` on ``metric`` (``test/<metric>`` of the reading
    rows) for ``arch`` and ``loss``, on ``dataset`` alone where given (units: its seeds);
    ``expect``: the sign that favours the variant."""

    claim: str
    arch: str
    loss: str
    reading: str
    default: str
    variant: str
    metric: str
    expect: int = -1
    dataset: str | None = None

    @property
    def label(self) -> str:
        name = {"mean_abs_desv": "mean |ΔESV|", "ade": "ADE"}[self.metric]
        where = f" on {DATASET_LABEL[self.dataset]}" if self.dataset else ""
        return (
            f"{name}: {method_label(self.arch, self.loss)} {self.reading} "
            f"{self.variant} − {self.default}{where}"
        )


#: Calibration under shift (stage 4's rows against the cells' own): (metric, row, against,
#: the sign that favours the row). ``coverage_gap``: |coverage − (1 − p_col)| of the planner's
#: region on the test windows (:func:`calibration.analysis.coverage.coverage_gaps`);
#: ``loop_coverage_gap``: the same of the coverage measured in the planner's loop.
SHIFT_PAIRS = (
    ("coverage_gap", "nll+conformal", "nll", -1),
    ("coverage_gap", "nll+conformal", "nll+scale", -1),
    ("loop_coverage_gap", "nll+aci", "nll", -1),
    ("loop_coverage_gap", "cdf+aci", "cdf", -1),
    ("SR", "nll+conformal", "nll+scale", 1),
    ("SR", "nll+aci", "nll", 1),
    ("SR", "cdf+aci", "cdf", 1),
)
#: Online calibration with memory across episodes (stage 7's rows; issue 31's claim-11 reading:
#: training-time, post-hoc or online, which plans best?), in the same form.
ONLINE_PAIRS = (
    ("loop_coverage_gap", "nll+aci_horizon-dataset", "nll+aci", -1),
    ("loop_coverage_gap", "nll+quantile-dataset", "nll+aci", -1),
    ("SR", "nll+aci_horizon-dataset", "nll", 1),
    ("SR", "nll+aci_horizon-dataset", "nll+scale", 1),
    ("SR", "nll+aci_horizon-dataset", "cdf", 1),
    ("SR", "nll+quantile-dataset", "nll", 1),
)
GAP_NAMES = {"coverage_gap": "test coverage gap", "loop_coverage_gap": "loop coverage gap"}
NOISE_COMPARISONS = (
    *COMPARISONS,
    *(Comparison("C11", a, "mean_abs_dESV", "cdf", "nll+scale", -1) for a in ARCHS),
    *(Comparison("C11", a, "SR", "cdf", "nll+scale", 1) for a in ARCHS),
    *(Comparison("level grid", a, "mean_abs_dESV", "cdf_level", "cdf", -1) for a in ARCHS),
    *(
        Comparison("ensemble", a, metric, "nll+ensemble", against, expect, across_seeds=True)
        for a in ARCHS
        for against in ("nll", "cdf")
        for metric, expect in (("mean_abs_dESV", -1), ("SR", 1))
    ),
    *(
        Comparison("shift", a, metric, loss, against, expect, name=GAP_NAMES.get(metric))
        for a in ARCHS
        for metric, loss, against, expect in SHIFT_PAIRS
    ),
    *(
        Comparison("online", a, metric, loss, against, expect, name=GAP_NAMES.get(metric))
        for a in ARCHS
        for metric, loss, against, expect in ONLINE_PAIRS
    ),
)
READING_COMPARISONS = (
    *(
        ReadingComparison("pooling", a, "cdf", "pooling", "batch", "scene", m)
        for a in ARCHS
        for m in ("mean_abs_desv", "ade")
    ),
    *(
        # per dataset: the candidate cause of one dataset's disagreement (ETH's)
        ReadingComparison("space", a, "nll", "space", "displacement", "position", m, -1, d)
        for d in ("eth", "hotel")
        for a in ARCHS
        for m in ("mean_abs_desv", "ade")
    ),
    *(
        ReadingComparison("checkpoint", a, loss, "epoch", "best", "last", m)
        for a in ARCHS
        for loss in ("nll", "cdf")
        for m in ("mean_abs_desv", "ade")
    ),
)
#: The claims that compare calibration methods: each comparison is also tested on each dataset
#: apart (family ``<claim> by dataset``, its rows before the pooled one; column ``dataset``).
BY_DATASET = ("C11", "level grid", "ensemble", "shift", "online")
TEST_COLUMNS = [
    "claim",
    "family",
    "dataset",
    "comparison",
    "expected",
    "test",
    "units",
    "seeds",
    "mean_difference",
    "std",
    "ci_low",
    "ci_high",
    "as_claimed",
    "opposite",
    "p_sign",
    "p_sign_bh",
    "p",
    "p_bh",
    "saturated",
    "units_for_power",
    "outcome",
]


def reading_differences(rows: pd.DataFrame, c: ReadingComparison) -> pd.Series:
    """``variant − default`` per (dataset, seed) from reading rows (in-distribution)."""
    mine = rows[
        (rows["reading"] == c.reading)
        & (rows["architecture"] == c.arch)
        & (rows["loss"] == c.loss)
        & (rows["setting"] == IN_DIST)
    ]
    if c.dataset:
        mine = mine[mine["dataset"] == c.dataset]
    if mine.empty:
        return pd.Series(dtype=float)
    wide = mine.pivot_table(index=["dataset", "seed"], columns="variant", values=c.metric)
    if not {c.default, c.variant} <= set(wide.columns):
        return pd.Series(dtype=float)
    return (wide[c.variant] - wide[c.default]).dropna()


def _units_for_power(values: np.ndarray, signs: dict, test: str) -> float:
    """Units the row's test needs for 80 % power at its observed effect (t: the mean over the
    std; sign: the share of units of the claimed sign, ties counted as units)."""
    if test == "t":
        return t_units_for_power(values.mean() / values.std(ddof=1))
    signed = signs["as_claimed"] + signs["opposite"]
    if not signed:
        return np.nan
    return np.ceil(sign_units_for_power(signs["as_claimed"] / signed) * len(values) / signed)


def paired_test(
    claim: str, label: str, expect: int, diff: pd.Series, saturated: str = "", dataset: str = ""
) -> dict:
    """The ``TEST_COLUMNS`` of one comparison's differences, but the adjusted p-values and the
    outcome (:func:`decide`); ``diff`` is indexed by unit (dataset, seed), and its order does
    not change the result. ``p`` is the t-test's, the sign test's where every unit has the same
    difference (the t statistic is undefined); none below 2 units. ``dataset``: the one dataset
    of a row read on one dataset apart ("": pooled over datasets)."""
    diff = diff.sort_index()  # one order, so one float sum, for one set of units
    values = diff.to_numpy(float)
    n = len(values)
    signs = sign_test(values, expect)
    p_t = t_test(values)
    test = "t" if np.isfinite(p_t) else "sign"
    low, high = bootstrap_interval(values) if n > 1 else (np.nan, np.nan)
    return {
        "claim": claim,
        "family": claim,
        "dataset": dataset,
        "comparison": label,
        "expected": "< 0" if expect < 0 else "> 0",
        "test": test if n > 1 else "",
        "units": n,
        "seeds": diff.index.get_level_values("seed").nunique() if n else 0,
        "mean_difference": float(values.mean()) if n else np.nan,
        "std": float(values.std(ddof=1)) if n > 1 else np.nan,
        "ci_low": low,
        "ci_high": high,
        "as_claimed": signs["as_claimed"],
        "opposite": signs["opposite"],
        "p_sign": signs["p_sign"] if n > 1 else np.nan,
        "p": (p_t if test == "t" else signs["p_sign"]) if n > 1 else np.nan,
        "saturated": saturated,
        "units_for_power": _units_for_power(values, signs, test) if n > 1 else np.nan,
    }


def c2_tests(
    pairs: dict[tuple[str, str], pd.DataFrame], pooled: pd.DataFrame, sat: pd.DataFrame
) -> list[dict]:
    """Claim C2 (CDF raises SR) per protocol and architecture, three ways: the paired
    difference SR(CDF) − SR(NLL) over the dataset × seed units (t and sign tests), McNemar's
    exact test on the episode pairs pooled over units (``pooled``: ``c2_statistics``), and the
    Cochran–Mantel–Haenszel test stratified by unit."""
    rows = []
    by = pooled.set_index(["protocol", "architecture"])
    for (protocol, arch), mine in pairs.items():
        cells = [
            (split, d, arch, loss)
            for split, d in mine[["split", "dataset"]].drop_duplicates().itertuples(index=False)
            for loss in ("nll", "cdf")
        ]
        flagged = saturated_label(sat, cells)
        label = c2_label(arch, protocol, "over units")
        rows.append(paired_test("C2", label, 1, unit_success(mine), flagged))
        r = by.loc[(protocol, arch)]
        discordant = r["nll_only"] + r["cdf_only"]
        share = r["cdf_only"] / discordant if discordant else np.nan
        needed = sign_units_for_power(share) * r["pairs"] / discordant if discordant else np.nan
        common = {
            "claim": "C2",
            "dataset": "",
            "expected": "> 0",
            "units": int(r["pairs"]),
            "seeds": mine["seed"].nunique(),
            "mean_difference": r["sr_cdf"] - r["sr_nll"],
            "saturated": flagged,
        }
        rows.append(
            common
            | {
                "family": "C2 McNemar",
                "comparison": c2_label(arch, protocol, "episode pairs pooled"),
                "test": "McNemar",
                "as_claimed": int(r["cdf_only"]),
                "opposite": int(r["nll_only"]),
                "p": r["p_success"],
                "units_for_power": np.ceil(needed),
            }
        )
        cmh = cmh_test(unit_tables(mine))
        how = f"stratified by unit, odds ratio {cmh['odds_ratio']:.2f}"
        rows.append(
            common
            | {
                "family": "C2 CMH",
                "comparison": c2_label(arch, protocol, how),
                "test": "CMH",
                "p": cmh["p"],
            }
        )
    return rows


def decide(tests: pd.DataFrame, alpha: float = ALPHA) -> pd.DataFrame:
    """``tests`` with ``p_bh`` and ``p_sign_bh`` (Benjamini–Hochberg within each ``family``)
    and the ``outcome`` (see module; "too few units (n)" below 2 units)."""
    out = tests.copy()
    for column in ("p", "p_sign"):
        out[f"{column}_bh"] = np.nan
        for _, index in out.groupby("family", sort=False).groups.items():
            out.loc[index, f"{column}_bh"] = bh_adjust(out.loc[index, column].to_numpy(float))
    expect = np.where(out["expected"] == "< 0", -1, 1)
    side = np.sign(out["mean_difference"].to_numpy(float))
    no_interval = out["ci_low"].isna() & out["test"].isin(["McNemar", "CMH"])
    excludes = no_interval | (out["ci_low"] > 0) | (out["ci_high"] < 0)
    decided = excludes & (out["p_bh"] < alpha) & (out["units"] >= MIN_UNITS)
    word = np.where(side == expect, "supports", "contradicts")
    outcome = pd.Series(np.where(decided, word, "inconclusive"), out.index)
    few = out["units"] < 2
    outcome[few] = [f"too few units ({n})" for n in out.loc[few, "units"]]
    out["outcome"] = outcome
    return out[TEST_COLUMNS]


def verdicts_beyond(
    tests: pd.DataFrame,
    values: pd.DataFrame,
    rows: pd.DataFrame,
    pairs: dict[tuple[str, str], pd.DataFrame],
    base: tuple[str, ...],
) -> pd.DataFrame:
    """Each pooled test of ``tests`` (:func:`paired_tests` over every unit of ``values``,
    ``rows`` and ``pairs``) beside the same test over the units of the ``base`` datasets only:
    ``claim, family, comparison, units_base, outcome_base, units, outcome, changed`` (a test
    with no unit on ``base`` has outcome_base "no units")."""

    def only(frame: pd.DataFrame) -> pd.DataFrame:
        return frame[frame["dataset"].isin(base)]

    kept = {key: only(p) for key, p in pairs.items() if len(only(p))}
    on_base = paired_tests(only(values), only(rows), kept, c2_statistics(kept) if kept else None)
    keys = ["claim", "family", "comparison"]
    every, mine = (
        t[t["dataset"].fillna("") == ""][[*keys, "units", "outcome"]] for t in (tests, on_base)
    )
    out = every.merge(mine, on=keys, how="left", suffixes=("", "_base"))
    out["outcome_base"] = out["outcome_base"].fillna("no units")
    out["units_base"] = out["units_base"].fillna(0).astype(int)
    out["changed"] = out["outcome"] != out["outcome_base"]
    return out[[*keys, "units_base", "outcome_base", "units", "outcome", "changed"]]


def gap_values(values: pd.DataFrame, runs: pd.DataFrame, p_col: float) -> pd.DataFrame:
    """The ``run_values`` rows of ``SHIFT_PAIRS``' coverage gaps: ``coverage_gap`` of each run
    with predictions, and ``loop_coverage_gap`` from each planned run's ``coverage``."""
    loop = values[values["metric"] == "coverage"]
    loop = loop.assign(metric="loop_coverage_gap", value=(loop["value"] - (1 - p_col)).abs())
    return pd.concat([coverage_gaps(runs, p_col), loop], ignore_index=True)


def paired_tests(
    values: pd.DataFrame,
    rows: pd.DataFrame,
    pairs: dict[tuple[str, str], pd.DataFrame] | None = None,
    pooled: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """``TEST_COLUMNS`` per comparison with units (``NOISE_COMPARISONS`` from run values,
    ``READING_COMPARISONS`` from reading rows, claim C2 from the episode ``pairs`` and their
    ``pooled`` statistics where given), decided (:func:`decide`)."""
    sat = saturation(values)
    out = []
    for c in NOISE_COMPARISONS:
        diff = differences(values, c)
        if len(diff):
            datasets = diff.index.get_level_values("dataset").unique()
            losses = [loss for loss in (c.loss, c.against) if loss]
            cells = [(IN_DIST, d, c.arch, loss) for d in datasets for loss in losses]
            label = f"{c.arch}: {c.label}"
            if c.claim in BY_DATASET and len(datasets) > 1:
                out += [
                    paired_test(
                        c.claim,
                        f"{label} on {DATASET_LABEL[d]}",
                        c.expect,
                        diff[diff.index.get_level_values("dataset") == d],
                        saturated_label(sat, [cell for cell in cells if cell[1] == d]),
                        d,
                    )
                    | {"family": f"{c.claim} by dataset"}
                    for d in sorted(datasets, key=list(DATASETS).index)
                ]
            out.append(paired_test(c.claim, label, c.expect, diff, saturated_label(sat, cells)))
    for c in READING_COMPARISONS:
        diff = reading_differences(rows, c)
        if len(diff):
            datasets = diff.index.get_level_values("dataset").unique()
            flagged = saturated_label(sat, [(IN_DIST, d, c.arch, c.loss) for d in datasets])
            out.append(paired_test(c.claim, c.label, c.expect, diff, flagged, c.dataset or ""))
    if pairs:
        out += c2_tests(pairs, pooled, sat)
    return decide(pd.DataFrame(out, columns=TEST_COLUMNS))


# --------------------------------------------------------------------------- vs one seed


def changed_verdicts(spread: pd.DataFrame, one_seed_report: Path) -> pd.DataFrame:
    """Per cell and metric that both have: the one-seed report's number (its
    ``paper_comparison.csv``) beside our mean ± std, and whether its verdict against the
    paper's tolerance differs from ours (``changed``), and whether that one number lies
    outside our mean ± 2 std (``outside_2std``)."""
    path = Path(one_seed_report) / "tables" / "paper_comparison.csv"
    columns = [*CELL, "one_seed", "mean", "std", "paper", "outside_2std", "changed"]
    if not path.is_file():
        return pd.DataFrame(columns=columns)
    theirs = pd.read_csv(path, comment="#").dropna(subset=["ours"])
    theirs = theirs.drop_duplicates(CELL)[[*CELL, "ours"]].rename(columns={"ours": "one_seed"})
    both = spread.merge(theirs, on=CELL, how="inner")
    both = both[np.isfinite([tolerance(m, 1.0) for m in both["metric"]])]
    band = np.array([tolerance(m, p) for m, p in zip(both["metric"], both["paper"], strict=True)])
    then = (both["one_seed"] - both["paper"]).abs() <= band
    both["outside_2std"] = ((both["one_seed"] - both["mean"]).abs() > 2 * both["std"]).where(
        both["n_seeds"] > 1
    )
    both["changed"] = then != both["within_tolerance"].astype(bool)
    return both[columns].reset_index(drop=True)


def wall_times(runs: pd.DataFrame) -> pd.DataFrame:
    """Per counted training run: its cell, wall time [s] (tag ``cell_wall_s``: training,
    scoring, planning and side evaluations, over every try) and torch's thread count as it
    trained (tag ``torch_threads``; ``unknown`` for a run that did not tag it)."""
    cells = runs[runs["side_of"].isna()] if "side_of" in runs else runs
    frame = cells.reindex(columns=[*CELL_TAGS, "cell_wall_s", "torch_threads"])
    frame = frame.assign(
        cell_wall_s=pd.to_numeric(frame["cell_wall_s"], errors="coerce"),
        torch_threads=frame["torch_threads"].fillna("unknown").astype(str),
    )
    return frame.dropna(subset=["cell_wall_s"]).reset_index(drop=True)
