"""Verdicts that account for seed noise (the fidelity profile; any report with several seeds).

- :func:`cell_spread`: per cell and metric, the mean ± std over seeds and the seed range beside
  the paper's number. A cell *agrees* with the paper when the paper's number (one run of
  theirs) lies within our mean ± 2 std; the tolerance (ADE ±15 %, mean |ΔESV| ±0.03) is also
  checked on the mean, and a cell whose std over seeds alone exceeds the tolerance is flagged.
- :func:`paired_tests`: each comparison (claim C1 per architecture, C3, claim 11, the
  level-grid CDF loss, calibration under shift (``SHIFT_PAIRS``, with the coverage gaps of
  :func:`gap_values`), the readings' pooling, space and checkpoint rule) as paired differences over
  its units, datasets × seeds: the mean difference with a bootstrap 95 % interval (expanded
  for few units, :func:`~calibration.analysis.paired.bootstrap_interval`),
  the exact sign test and the paired t-test of the mean difference. The outcome follows the
  interval: *supports* / *contradicts* when it excludes 0 on the claimed / the other side
  (with at least ``MIN_UNITS`` units), else *inconclusive*.
- :func:`ensemble_rows`: the NLL seeds of a cell moment-matched into one Gaussian per
  pedestrian and step (a deep ensemble), scored like a model.
- :func:`changed_verdicts`: where a one-seed report (the claims run) said otherwise.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import ttest_1samp

from calibration.analysis.choices import ADE_TOLERANCE, DESV_TOLERANCE
from calibration.analysis.claim_stats import COMPARISONS, Comparison, differences
from calibration.analysis.coverage import coverage_gaps
from calibration.analysis.paired import bootstrap_interval, exact_sign_p
from calibration.analysis.runs import CELL_TAGS
from calibration.analysis.tables import ARCHS, DATASET_LABEL, DATASETS, IN_DIST, method_label
from calibration.planning.predictors import moment_match

#: Fewer units decide nothing: a bootstrap over 2–5 differences has no sensible interval.
MIN_UNITS = 6
SPREAD_METRICS = ("ADE", "FDE", "dESV1", "dESV2", "dESV3", "mean_abs_dESV", "SR", "CR")
CELL = ["setting", "dataset", "architecture", "loss", "metric"]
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


def cell_spread(values: pd.DataFrame, paper: pd.DataFrame) -> pd.DataFrame:
    """Per cell and metric of ``SPREAD_METRICS``: seeds, mean, std, min, max, the paper's
    number, ``agrees`` (paper within mean ± 2 std), ``within_tolerance`` (of the mean),
    ``spread_exceeds_tolerance`` (std > the tolerance's half-width)."""
    mine = values[values["metric"].isin(SPREAD_METRICS)]
    stats = (
        mine.groupby(CELL, sort=False)["value"]
        .agg(n_seeds="size", mean="mean", std="std", min="min", max="max")
        .reset_index()
    )
    stats["seeds"] = (
        mine.groupby(CELL, sort=False)["seed"].agg(lambda s: ",".join(sorted(s, key=int))).values
    )
    out = stats.merge(paper_numbers(paper), on=CELL, how="left")
    band = np.array([tolerance(m, p) for m, p in zip(out["metric"], out["paper"], strict=True)])
    gap = (out["paper"] - out["mean"]).abs()
    several = out["n_seeds"] > 1
    out["agrees"] = (gap <= 2 * out["std"]).where(several & out["paper"].notna())
    out["tolerance"] = band
    out["within_tolerance"] = (gap <= band).where(np.isfinite(band))
    out["spread_exceeds_tolerance"] = (out["std"] > band).where(np.isfinite(band) & several)
    return out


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
TEST_COLUMNS = [
    "claim",
    "comparison",
    "expected",
    "units",
    "seeds",
    "mean_difference",
    "ci_low",
    "ci_high",
    "as_claimed",
    "opposite",
    "p_sign",
    "p_t",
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


def paired_test(claim: str, label: str, expect: int, diff: pd.Series) -> dict:
    """The ``TEST_COLUMNS`` of one comparison's differences (see module); ``diff`` is indexed by
    unit (dataset, seed), and its order does not change the result."""
    diff = diff.sort_index()  # one order, so one float sum, for one set of units
    values = diff.to_numpy(float)
    as_claimed = int((np.sign(values) == expect).sum())
    opposite = int((np.sign(values) == -expect).sum())
    low, high = bootstrap_interval(values) if len(values) > 1 else (np.nan, np.nan)
    p_t = float(ttest_1samp(values, 0.0).pvalue) if len(values) > 2 and values.std() else np.nan
    outcome = "inconclusive"
    if len(values) >= MIN_UNITS and np.isfinite(low) and (low > 0 or high < 0):
        outcome = "supports" if np.sign(values.mean()) == expect else "contradicts"
    return {
        "claim": claim,
        "comparison": label,
        "expected": "< 0" if expect < 0 else "> 0",
        "units": len(values),
        "seeds": diff.index.get_level_values("seed").nunique() if len(values) else 0,
        "mean_difference": float(values.mean()) if len(values) else np.nan,
        "ci_low": low,
        "ci_high": high,
        "as_claimed": as_claimed,
        "opposite": opposite,
        "p_sign": exact_sign_p(as_claimed, as_claimed + opposite),
        "p_t": p_t,
        "outcome": outcome,
    }


def gap_values(values: pd.DataFrame, runs: pd.DataFrame, p_col: float) -> pd.DataFrame:
    """The ``run_values`` rows of ``SHIFT_PAIRS``' coverage gaps: ``coverage_gap`` of each run
    with predictions, and ``loop_coverage_gap`` from each planned run's ``coverage``."""
    loop = values[values["metric"] == "coverage"]
    loop = loop.assign(metric="loop_coverage_gap", value=(loop["value"] - (1 - p_col)).abs())
    return pd.concat([coverage_gaps(runs, p_col), loop], ignore_index=True)


def paired_tests(values: pd.DataFrame, rows: pd.DataFrame) -> pd.DataFrame:
    """``TEST_COLUMNS`` per comparison with units (``NOISE_COMPARISONS`` from run values,
    ``READING_COMPARISONS`` from reading rows)."""
    out = []
    for c in NOISE_COMPARISONS:
        diff = differences(values, c)
        if len(diff):
            out.append(paired_test(c.claim, f"{c.arch}: {c.label}", c.expect, diff))
    for c in READING_COMPARISONS:
        diff = reading_differences(rows, c)
        if len(diff):
            out.append(paired_test(c.claim, c.label, c.expect, diff))
    return pd.DataFrame(out, columns=TEST_COLUMNS)


# --------------------------------------------------------------------------- ensemble

ENSEMBLE_COLUMNS = ["dataset", "architecture", "members", "seeds", "metric", "value"]


def ensemble_predictions(predictions: list[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The moment-matched ensemble of several seeds' ``predictions.npz`` of one cell (the same
    windows), as a ``predictions.npz`` of its own: the first's windows (``obs``, ``gt``,
    ``scene``, ...) with the mixture's ``pos_mean [N, 12, 2]`` / ``pos_cov [N, 12, 2, 2]``;
    no displacement Gaussians (a mixture of positions is not the sum of mixed steps)."""
    first = predictions[0]
    for p in predictions[1:]:
        if not (np.array_equal(p["ped_id"], first["ped_id"]) and np.allclose(p["gt"], first["gt"])):
            raise ValueError("the seeds' predictions do not cover the same windows")
    mean, cov = moment_match(
        np.stack([p["pos_mean"] for p in predictions]).astype(np.float64),
        np.stack([p["pos_cov"] for p in predictions]).astype(np.float64),
    )
    kept = {k: np.asarray(v) for k, v in first.items() if not k.startswith("disp_")}
    return kept | {"pos_mean": mean, "pos_cov": cov}


def ensemble_metrics(predictions: list[Mapping[str, np.ndarray]]) -> dict[str, float]:
    """:func:`prediction_metrics` of the moment-matched ensemble (:func:`ensemble_predictions`)
    of several seeds' ``predictions.npz``."""
    return prediction_metrics(ensemble_predictions(predictions))


def prediction_metrics(prediction: Mapping[str, np.ndarray]) -> dict[str, float]:
    """ADE, FDE, ΔESV₁..₃, mean |ΔESV| and NLL (position space) of one ``predictions.npz``
    (``pos_mean [N, 12, 2]``, ``pos_cov [N, 12, 2, 2]``, ``gt [N, 12, 2]``)."""
    import torch

    from calibration.losses import NLLLoss
    from calibration.metrics.esv import delta_esv

    mean = prediction["pos_mean"].astype(np.float64)
    cov = prediction["pos_cov"].astype(np.float64)
    gt = prediction["gt"].astype(np.float64)
    errors = np.linalg.norm(mean - gt, axis=-1)  # [N, 12]
    t = {k: torch.as_tensor(v) for k, v in (("mean", mean), ("cov", cov), ("gt", gt))}
    esv = {k: float(v) for k, v in delta_esv(t["mean"], t["cov"], t["gt"]).items()}
    lead = (1, *gt.shape[:-1])  # the loss's [B, N, T] with the windows as one batch
    nll = float(
        NLLLoss()(
            t["mean"].reshape(*lead, 2),
            t["cov"].reshape(*lead, 2, 2),
            t["gt"].reshape(*lead, 2),
            torch.ones(lead, dtype=torch.bool),
        )
    )
    return {
        "ADE": float(errors.mean()),
        "FDE": float(errors[:, -1].mean()),
        "dESV1": esv["desv_1"],
        "dESV2": esv["desv_2"],
        "dESV3": esv["desv_3"],
        "mean_abs_dESV": esv["mean_abs_desv"],
        "nll": nll,
    }


def ensemble_rows(runs: pd.DataFrame, loss: str = "nll") -> pd.DataFrame:
    """``ENSEMBLE_COLUMNS``: per in-distribution (dataset, architecture) with at least two
    seeds of ``loss`` whose predictions are on disk, their moment-matched ensemble."""
    mine = runs[
        (runs["loss"] == loss)
        & (runs["split"] == IN_DIST)
        & runs["side_of"].isna()
        & runs["predictions"].notna()
    ]
    out = []
    for (dataset, arch), group in mine.groupby(["dataset", "arch"], sort=True):
        files = [Path(p) for p in group["predictions"] if Path(p).is_file()]
        if len(files) < 2:
            continue
        metrics = ensemble_metrics([dict(np.load(f)) for f in files])
        seeds = ",".join(sorted(group["seed"], key=int))
        out += [
            {
                "dataset": dataset,
                "architecture": arch,
                "members": len(files),
                "seeds": seeds,
                "metric": k,
                "value": v,
            }
            for k, v in metrics.items()
        ]
    return pd.DataFrame(out, columns=ENSEMBLE_COLUMNS)


TEST_HEADER = (
    "| claim | comparison (expected) | units (seeds) | mean difference [95 % CI] | "
    "as claimed / opposite | p sign | p t | outcome |",
    "|---|---|---:|---:|---:|---:|---:|---|",
)


def _test_rows(tests: pd.DataFrame) -> list[str]:
    """One markdown table row per paired test of ``TEST_COLUMNS``."""
    bar = "\\|"
    return [
        f"| {t.claim} | {t.comparison.replace('|', bar)} ({t.expected}) | {t.units} "
        f"({t.seeds}) | {t.mean_difference:+.3f} [{t.ci_low:+.3f}, {t.ci_high:+.3f}] | "
        f"{t.as_claimed} / {t.opposite} | {t.p_sign:.3g} | {t.p_t:.3g} | {t.outcome} |"
        for t in tests.itertuples()
    ]


def paired_table(tests: pd.DataFrame, claim: str, intro: str) -> list[str]:
    """A markdown table of the paired tests of ``claim`` after ``intro`` (none: no lines)."""
    mine = tests[tests["claim"] == claim] if len(tests) else tests
    if not len(mine):
        return []
    return [
        "",
        intro,
        "",
        *TEST_HEADER,
        *_test_rows(mine),
    ]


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


# --------------------------------------------------------------------------- markdown


def _fmt(row: pd.Series, digits: int) -> str:
    """``mean ± std [min, max]`` over a cell's seeds (the mean alone for one seed)."""
    if not np.isfinite(row["mean"]):
        return "--"
    if row["n_seeds"] < 2:
        return f"{row['mean']:.{digits}f}"
    low, high = f"{row['min']:.{digits}f}", f"{row['max']:.{digits}f}"
    return f"{row['mean']:.{digits}f} ± {row['std']:.{digits}f} [{low}, {high}]"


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
    agree = main["agrees"].dropna()
    within = main["within_tolerance"].dropna()
    noisy = main["spread_exceeds_tolerance"].dropna()
    out += [
        f"{n_cells} cells (ADE and mean |ΔESV| each): the paper's number lies within our "
        f"mean ± 2 std in {int(agree.sum())} of {len(agree)} (cell, metric) pairs; our mean is "
        f"within the paper's tolerance (ADE ±15 %, mean |ΔESV| ±0.03) in {int(within.sum())} "
        f"of {len(within)}; in {int(noisy.sum())} of {len(noisy)} the std over seeds alone "
        "exceeds that tolerance (`tables/noise_cells.csv`).",
        "",
        "| dataset | model | seeds | ADE (mean ± std [min, max]) [m] | paper "
        "| mean \\|ΔESV\\| | paper | agrees (ADE, \\|ΔESV\\|) | spread > tolerance |",
        "|---|---|---:|---:|---:|---:|---:|---|---|",
    ]
    keys = ["setting", "dataset", "architecture", "loss"]
    main = main.assign(
        d=pd.Categorical(main["dataset"], DATASETS), a=pd.Categorical(main["architecture"], ARCHS)
    ).sort_values(["d", "a", "loss"], kind="stable")
    for _, cell in main.groupby(keys, sort=False):
        by = cell.set_index("metric")
        if not {"ADE", "mean_abs_dESV"} <= set(by.index) or by["paper"].isna().all():
            continue  # the paper's cells only (the post-hoc rows are in tables/noise_cells.csv)
        a, d = by.loc["ADE"], by.loc["mean_abs_dESV"]
        yes = {True: "yes", False: "no"}
        out.append(
            f"| {a['dataset'].upper()} | {method_label(a['architecture'], a['loss'])} | "
            f"{a['n_seeds']} | {_fmt(a, 3)} | "
            f"{a['paper']:.2f} | {_fmt(d, 3)} | "
            f"{d['paper']:.3f} | {yes.get(a['agrees'], '--')}, {yes.get(d['agrees'], '--')} | "
            f"{yes.get(a['spread_exceeds_tolerance'], '--')}, "
            f"{yes.get(d['spread_exceeds_tolerance'], '--')} |"
        )
    out += [
        "",
        "Paired tests over datasets × seeds (`tables/noise_tests.csv`): the mean difference "
        "with its bootstrap 95 % interval (expanded percentile: as wide as the t interval for "
        "normal differences), the sign test and the paired t-test; the outcome "
        f"follows the interval, from {MIN_UNITS} units on (fewer: inconclusive).",
        "",
        *TEST_HEADER,
    ]
    of_claims = tests["claim"].str.match(r"C\d") if len(tests) else pd.Series(dtype=bool)
    out += _test_rows(tests[of_claims])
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
    if not ensemble.empty:
        wide = ensemble.pivot_table(
            index=["dataset", "architecture", "members"], columns="metric", values="value"
        ).reset_index()
        out += [
            "",
            "Deep ensemble (beyond the paper): the NLL seeds of each cell moment-matched into one "
            "Gaussian per pedestrian and step (`tables/noise_ensemble.csv`).",
            "",
            "| dataset | model | members | ADE [m] | mean \\|ΔESV\\| | ΔESV₂ |",
            "|---|---|---:|---:|---:|---:|",
        ]
        out += [
            f"| {r.dataset.upper()} | {method_label(r.architecture, 'nll')} ensemble | "
            f"{r.members} | {r.ADE:.3f} | {r.mean_abs_dESV:.3f} | {r.dESV2:+.3f} |"
            for r in wide.itertuples()
        ]
    out += paired_table(
        tests,
        "ensemble",
        "The planned ensemble (`tables/tp_ensemble.md`) against a single seed drawn at random: "
        "per unit (dataset, seed of the other row) the ensemble's number minus that seed's; "
        "the ensemble is one per dataset, so the spread is the other row's over seeds.",
    )
    out += paired_table(
        tests,
        "shift",
        "Calibration under shift (`tables/tp_online.md`), each row against its cell's own, "
        "paired per dataset and seed. The coverage gap is |coverage − (1 − p_col)| of the "
        "planner's region: on the test windows (*test*, from `predictions.npz`) or of the "
        "positions the robot saw in its loop (*loop*).",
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
