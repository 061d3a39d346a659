"""The report's *Verdicts over seeds* as markdown, and its opening lines: the tables of
:mod:`calibration.analysis.noise` (cells against the paper, the paired tests, claim C2 over
units beside pooled)."""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np
import pandas as pd

from calibration.analysis.noise import MIN_UNITS, RUN_CELL, above_paper
from calibration.analysis.stats import ALPHA
from calibration.analysis.tables import ARCHS, DATASETS, method_label


def _fmt(row: pd.Series, digits: int) -> str:
    """``mean ± std [min, max]`` over a cell's seeds (the mean alone for one seed)."""
    if not np.isfinite(row["mean"]):
        return "--"
    if row["n_seeds"] < 2:
        return f"{row['mean']:.{digits}f}"
    low, high = f"{row['min']:.{digits}f}", f"{row['max']:.{digits}f}"
    return f"{row['mean']:.{digits}f} ± {row['std']:.{digits}f} [{low}, {high}]"


TEST_HEADER = (
    "| claim | comparison (expected) | units (seeds) | mean difference [95 % CI] | "
    "as claimed / opposite | p sign [BH] | p [BH] (test) | outcome |",
    "|---|---|---:|---:|---:|---:|---:|---|",
)


def _p(p: float, adjusted: float, units: int) -> str:
    if units < 2:
        return f"too few units ({units})"
    return "--" if not np.isfinite(p) else f"{p:.3g} [{adjusted:.3g}]"


def _outcome(t) -> str:
    """The outcome, the units for 80 % power of an inconclusive one, and its saturated cells."""
    word = t.outcome
    if word == "inconclusive" and np.isfinite(t.units_for_power):
        more = "more than 10 000" if np.isinf(t.units_for_power) else f"{t.units_for_power:.0f}"
        word += f" (80 % power: {more} units)"
    return word + (
        f"; saturated: {t.saturated}" if isinstance(t.saturated, str) and t.saturated else ""
    )


def _test_rows(tests: pd.DataFrame) -> list[str]:
    """One markdown table row per paired test of ``TEST_COLUMNS``."""
    bar = "\\|"
    return [
        f"| {t.claim} | {t.comparison.replace('|', bar)} ({t.expected}) | {t.units} "
        f"({t.seeds}) | {t.mean_difference:+.3f} [{t.ci_low:+.3f}, {t.ci_high:+.3f}] | "
        f"{t.as_claimed:.0f} / {t.opposite:.0f} | {_p(t.p_sign, t.p_sign_bh, t.units)} | "
        f"{_p(t.p, t.p_bh, t.units)} ({t.test}) | {_outcome(t)} |"
        for t in tests.itertuples()
    ]


def _apart(tests: pd.DataFrame) -> pd.Series:
    """Whether each row is read on one dataset apart (column ``dataset``; none without it)."""
    if "dataset" not in tests:
        return pd.Series(False, tests.index)
    return tests["dataset"].fillna("") != ""


def pooled(tests: pd.DataFrame) -> pd.DataFrame:
    """The rows pooled over datasets (not those read on one dataset apart)."""
    return tests[~_apart(tests)]


def with_datasets(tests: pd.DataFrame, shown: pd.DataFrame) -> pd.DataFrame:
    """``shown``'s pooled rows, each after its rows on one dataset apart (ETH, HOTEL, ...)."""
    apart = tests[_apart(tests)]
    parts = []
    for _, row in shown.iterrows():
        mine = apart[
            (apart["claim"] == row["claim"])
            & apart["comparison"].str.startswith(f"{row['comparison']} on ", na=False)
        ]
        parts += [mine, row.to_frame().T]
    return pd.concat(parts, ignore_index=True) if parts else shown


def paired_table(tests: pd.DataFrame, claim: str, intro: str) -> list[str]:
    """A markdown table of the decided paired tests of ``claim`` (pooled over datasets, each
    after its rows on each dataset apart) after ``intro``, and how many are inconclusive
    (none: no lines)."""
    mine = pooled(tests[tests["claim"] == claim]) if len(tests) else tests
    if not len(mine):
        return []
    decided = mine[mine["outcome"].isin(["supports", "contradicts"])]
    rest = len(mine) - len(decided)
    apart = tests[(tests["claim"] == claim) & _apart(tests)]
    each = (
        f" On each dataset apart, {apart['outcome'].isin(['supports', 'contradicts']).sum()} of "
        f"{len(apart)} decided."
        if len(apart)
        else ""
    )
    count = (
        f"{len(decided)} of {len(mine)} decided over both datasets; the {rest} inconclusive, "
        f"with the units each would need for 80 % power: rows `{claim}` of "
        f"`tables/noise_tests.csv`.{each}"
    )
    if not len(decided):
        return ["", f"{intro} {count}"]
    shown = with_datasets(tests, decided)
    return ["", intro, "", *TEST_HEADER, *_test_rows(shown), "", count]


def c2_table(tests: pd.DataFrame) -> list[str]:
    """Claim C2 per protocol and architecture, over units beside pooled, and where the two
    readings disagree."""
    mine = tests[tests["claim"] == "C2"]
    if not len(mine):
        return []
    lines = [
        "",
        "Claim C2 (CDF raises SR) per protocol and architecture: over units (SR(CDF) − SR(NLL) "
        "per dataset × seed, t-test), pooled over episode pairs (McNemar's exact test) and "
        "stratified by unit (Cochran–Mantel–Haenszel on each unit's loss × success table); "
        "p [BH-adjusted within each of the three families].",
        "",
        "| protocol | model | over units: ΔSR [95 % CI], + / − | p [BH] | outcome "
        "| pooled: ΔSR, CDF-only / NLL-only pairs | McNemar p [BH] | CMH p [BH] | outcomes "
        "(pooled, CMH) |",
        "|---|---|---:|---:|---|---:|---:|---:|---|",
    ]
    disagree = []
    rows = list(mine.itertuples())
    for units, pooled, cmh in zip(rows[::3], rows[1::3], rows[2::3], strict=True):
        arch = units.comparison.split(":")[0]
        protocol = re.search(r"\(protocol (\w+)\)$", units.comparison).group(1)
        lines.append(
            f"| {protocol} | {method_label(arch, 'nll')} | {units.mean_difference:+.3f} "
            f"[{units.ci_low:+.3f}, {units.ci_high:+.3f}], {units.as_claimed:.0f} / "
            f"{units.opposite:.0f} | {_p(units.p, units.p_bh, units.units)} | {_outcome(units)} | "
            f"{pooled.mean_difference:+.3f}, {pooled.as_claimed:.0f} / {pooled.opposite:.0f} | "
            f"{_p(pooled.p, pooled.p_bh, pooled.units)} | {_p(cmh.p, cmh.p_bh, cmh.units)} | "
            f"{pooled.outcome}, {cmh.outcome} |"
        )
        if pooled.outcome != units.outcome:
            disagree.append(
                f"{method_label(arch, 'nll')} (`{protocol}`): pooled {pooled.outcome}, over "
                f"units {units.outcome} (stratified by unit: {cmh.outcome})"
            )
    lines += [
        "",
        (
            "Where the pooled and unit-level readings disagree: " + "; ".join(disagree) + ". "
            "Pooling counts every episode as independent, so the spread between seeds, which "
            "the units carry, does not enter it: a pooled verdict that the units do not "
            "confirm rests on the episodes of these seeds, not on the loss."
            if disagree
            else "The pooled and unit-level readings agree for every architecture."
        ),
    ]
    return lines


def beyond_markdown(table: pd.DataFrame, base: Sequence[str], added: Sequence[str]) -> list[str]:
    """The lines of :func:`calibration.analysis.noise.verdicts_beyond`'s ``table``: how many
    pooled verdicts change when the ``added`` datasets join the ``base`` ones, and which."""
    names = " + ".join(d.upper() for d in base)
    changed = table[table["changed"]]
    lines = [
        "",
        f"With {' + '.join(d.upper() for d in added)} beside {names} "
        f"(`tables/noise_datasets.csv`): {len(changed)} of {len(table)} pooled verdicts change "
        f"against the same tests over {names} alone.",
    ]
    for r in changed.itertuples():
        lines.append(
            f"- {r.claim}, {r.comparison}: {r.outcome_base} ({r.units_base} units) → "
            f"{r.outcome} ({r.units} units)"
        )
    return lines


def headline(spread: pd.DataFrame, tests: pd.DataFrame, readings: Sequence[str] = ()) -> list[str]:
    """The report's opening lines: ours against the paper over all cells (one-sided sign test
    of mean |ΔESV|), the same read other ways (``readings``: lines of
    :func:`calibration.analysis.choices.readings_headline` and
    :func:`calibration.analysis.rescoring.scoring_headline`), and the claims' verdicts over
    seeds."""
    if spread.empty:
        return []
    above = above_paper(spread)
    lines = [
        f"- **Ours against the paper**: our mean |ΔESV| lies above the paper's in "
        f"{above['above']} of {above['cells']} cells (one-sided sign test, p = {above['p']:.2g}):"
        " our predictors are less calibrated than the paper's (`tables/noise_cells.csv`).",
        *readings,
    ]
    claims = tests[tests["claim"].str.fullmatch(r"C\d+")] if len(tests) else tests
    for claim, rows in claims.groupby("claim", sort=False):
        rows = rows[~rows["family"].str.contains(" ")]  # C2: the reading over units
        counts = rows["outcome"].value_counts()
        shown = ", ".join(f"{n} {word}" for word, n in counts.items())
        power = rows.loc[rows["outcome"] == "inconclusive", "units_for_power"].dropna()
        need = (
            f"; the inconclusive need {power.min():.0f}–{power.max():.0f} units for 80 % power"
            if len(power)
            else ""
        )
        lines.append(f"- **{claim}** over units ({rows['units'].max()} at most): {shown}{need}.")
    return ["", *lines, ""]


def _agreement_counts(main: pd.DataFrame) -> str:
    words = main["agreement"].dropna()
    counts = words.value_counts()
    shown = ", ".join(f"{counts.get(w, 0)} {w}" for w in ("agrees", "too noisy to tell"))
    return f"{shown}, {counts.get('disagrees', 0)} disagree of {len(words)}"


def noise_markdown(
    spread: pd.DataFrame,
    tests: pd.DataFrame,
    ensemble: pd.DataFrame,
    changed: pd.DataFrame,
    walls: pd.DataFrame | None = None,
) -> list[str]:
    """The report's section *Verdicts over seeds*."""
    out = ["## Verdicts over seeds", ""]
    if spread.empty:
        return [*out, "No usable runs."]
    if walls is not None and len(walls):
        seconds = walls["cell_wall_s"]
        threads = walls["torch_threads"].value_counts().sort_index()
        out += [
            f"Compute: {len(walls)} cells, {seconds.sum() / 3600:.1f} job-hours in all; a cell "
            f"took {seconds.median() / 60:.1f} min (median; {seconds.min() / 60:.1f}–"
            f"{seconds.max() / 60:.1f}) of training, scoring, planning and side evaluations; "
            "torch threads as trained: "
            + ", ".join(f"{t} in {n}" for t, n in threads.items())
            + " (`tables/noise_wall.csv`, from each record's provenance).",
            "",
        ]
    main = spread[spread["metric"].isin(["ADE", "mean_abs_dESV"])]
    n_cells = len(main[main["metric"] == "ADE"])
    within = main["within_tolerance"].dropna()
    out += [
        f"{n_cells} cells (ADE and mean |ΔESV| each). Against the paper: its number inside our "
        "95 % prediction interval for one more seed (mean ± t·s·√(1 + 1/n), n − 1 degrees of "
        "freedom) *agrees*, unless that interval's half-width exceeds the tolerance (ADE ±15 %, "
        "mean |ΔESV| ±0.03): *too noisy to tell*; outside it, *disagrees*. "
        f"{_agreement_counts(main)} (cell, metric) pairs; our mean is within the tolerance in "
        f"{int(within.sum())} of {len(within)} (`tables/noise_cells.csv`). *saturated k/n*: k of "
        "the n seeds have a sigma level's coverage ≥ 0.999 or ≤ 0.001 (ΔESV at its bound).",
        "",
        "| dataset | model | seeds | ADE (mean ± std [min, max]) [m] | paper "
        "| mean \\|ΔESV\\| | paper | agreement (ADE, \\|ΔESV\\|) |",
        "|---|---|---:|---:|---:|---:|---:|---|",
    ]
    main = main.assign(
        d=pd.Categorical(main["dataset"], DATASETS), a=pd.Categorical(main["architecture"], ARCHS)
    ).sort_values(["d", "a", "loss"], kind="stable")
    for _, cell in main.groupby(RUN_CELL, sort=False):
        by = cell.set_index("metric")
        if not {"ADE", "mean_abs_dESV"} <= set(by.index) or by["paper"].isna().all():
            continue  # the paper's cells only (the post-hoc rows are in tables/noise_cells.csv)
        a, d = by.loc["ADE"], by.loc["mean_abs_dESV"]
        sat = f" (saturated {a['saturated']}/{a['n_seeds']})" if a["saturated"] else ""
        words = [w if isinstance(w, str) else "--" for w in (a["agreement"], d["agreement"])]
        out.append(
            f"| {a['dataset'].upper()} | {method_label(a['architecture'], a['loss'])}{sat} | "
            f"{a['n_seeds']} | {_fmt(a, 3)} | {a['paper']:.2f} | {_fmt(d, 3)} | "
            f"{d['paper']:.3f} | {', '.join(words).replace(' to tell', '')} |"
        )
    families = ", ".join(dict.fromkeys(tests["family"])) if len(tests) else ""
    out += [
        "",
        "Paired tests over datasets × seeds (`tables/noise_tests.csv`): the mean difference "
        "with its bootstrap 95 % interval (expanded percentile: as wide as the t interval for "
        "normal differences), the sign test and the paired t-test (the sign test where every "
        "unit has the same difference). Every p is adjusted by Benjamini–Hochberg within its "
        f"family (the rows of one claim or reading read by one test: {families}). A row "
        "*supports* / *contradicts* the claim when its interval excludes 0 on that side **and** "
        f"its adjusted p < {ALPHA:g}, from {MIN_UNITS} units on; else *inconclusive*, with the "
        "units its test would need for 80 % power at the observed effect (at 0.05, "
        "unadjusted).",
        "",
        *TEST_HEADER,
    ]
    of_claims = tests["claim"].str.match(r"C\d") if len(tests) else pd.Series(dtype=bool)
    claims = pooled(tests[of_claims & (tests["claim"] != "C2")])
    out += _test_rows(with_datasets(tests, claims))
    out += c2_table(tests)
    readings = tests[~of_claims]
    if len(readings):
        outcomes = readings["outcome"].value_counts()
        counts = ", ".join(f"{n} {outcome}" for outcome, n in outcomes.items())
        kinds = ", ".join(sorted(set(readings["claim"])))
        out += [
            "",
            f"The readings' comparisons ({kinds}; not claims of the paper): {len(readings)}, "
            f"of which {counts} (each in `tables/noise_tests.csv`).",
        ]
    scored = " scored (`tables/noise_ensemble.csv`) and" if not ensemble.empty else ""
    out += paired_table(
        tests,
        "ensemble",
        "Deep ensemble (beyond the paper): the NLL seeds of each cell moment-matched into one "
        f"Gaussian per pedestrian and step,{scored} planned (`tables/tp_ensemble.md`), against a "
        "single seed drawn at random: per unit (dataset, seed of the other row) the ensemble's "
        "number minus that seed's; the ensemble is one per dataset, so the spread is the other "
        "row's over seeds.",
    )
    out += paired_table(
        tests,
        "shift",
        "Calibration under shift (`tables/tp_online.md`), each row against its cell's own, "
        "paired per dataset and seed. The coverage gap is |coverage − (1 − p_col)| of the "
        "planner's region: on the test windows (*test*, from `predictions.npz`) or of the "
        "positions the robot saw in its loop (*loop*).",
    )
    out += paired_table(
        tests,
        "online",
        "Online calibration with memory across episodes (`tables/tp_online.md`; claim 11 read "
        "again: training-time, post-hoc or online, which plans best?): per-horizon ACI and the "
        "quantile tracker against the episode's ACI (loop coverage gap) and against NLL, NLL + "
        "scaling and the CDF loss (SR), paired per dataset and seed.",
    )
    if not changed.empty:
        flips = changed[changed["changed"]]
        outside = changed["outside_2std"].dropna()
        out += [
            "",
            f"Against the one-seed claims run (`tables/noise_changed.csv`): of {len(changed)} "
            f"(cell, metric) pairs both have, {len(flips)} change their verdict against the "
            f"paper's tolerance, and the one-seed number lies outside our mean ± 2 std in "
            f"{int(outside.sum())} of {len(outside)}.",
        ]
    return out
