"""Claims C1 and C3 dataset by dataset and seed by seed: paired differences and a sign test.

A :class:`Comparison` is one metric of one architecture: loss ``loss`` against loss
``against`` (or against 0). Its *units* are the (dataset, seed) pairs of in-distribution runs
where both have the metric; per unit the difference ``loss − against`` (the same seed trained
with both losses; runs of one cell and seed are unique, :mod:`calibration.analysis.runs`).

- per dataset: the mean, the std over seeds (NaN for one seed) and the seed count;
- over all units (datasets × seeds): the exact two-sided sign test, the binomial test at ½ of
  the units in the claimed direction among the non-zero ones (ties dropped). The outcome is
  ``supports`` / ``contradicts`` when p < alpha and the majority agrees / disagrees with the
  claim, else ``inconclusive``.

Why the sign test, not Wilcoxon's signed-rank test: the differences' scale varies by dataset
(a mean |ΔESV| gap of 0.2 on HOTEL beside 0.002 on ZARA), so ranking magnitudes across datasets
weighs the datasets where calibration errs most, and the signed-rank null (differences
symmetric about 0) is not credible across such units. The sign test asks only whether the
claimed direction holds in more units than chance, which is what "lowers" and "more positive"
say, assuming nothing but independent units; it is the exact binomial test that claim C2's
McNemar test already uses (:func:`~calibration.analysis.paired.exact_sign_p`). Its cost is
power: with one seed a comparison has at most 4 units and p ≥ 0.125, so it cannot decide.
Seeds of one dataset share its test set: the test speaks of these datasets, not of others.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from calibration.analysis.paired import exact_sign_p
from calibration.analysis.tables import (
    ARCHS,
    COLUMNS,
    DATASET_LABEL,
    DATASETS,
    IN_DIST,
    method_label,
)

IDS = ["claim", "architecture", "metric", "loss", "against"]
CELL_COLUMNS = [*IDS, "dataset", "mean", "std", "n_seeds"]
TEST_COLUMNS = [
    *IDS,
    "comparison",
    "expected",
    "units",
    "seeds",
    "as_claimed",
    "opposite",
    "ties",
    "p_sign",
    "outcome",
]


@dataclass(frozen=True)
class Comparison:
    """``metric`` of ``arch``: ``loss`` − ``against`` (None: against 0); the claim expects
    the sign ``expect`` (−1: lower, +1: higher). ``across_seeds``: ``loss`` is one row per
    dataset made of all its seeds (the deep ensemble), set against each seed of ``against``:
    the ensemble against a single seed drawn at random, on these datasets. ``name``: the
    metric's printed name where it is no table's column (a quantity derived for the test)."""

    claim: str
    arch: str
    metric: str
    loss: str
    against: str | None
    expect: int
    across_seeds: bool = False
    name: str | None = None

    @property
    def label(self) -> str:
        metric = self.name or COLUMNS[self.metric].text.replace("\\|", "|")
        left = method_label(self.arch, self.loss)
        return (
            f"{metric}: {left} − {method_label(self.arch, self.against)}"
            if self.against
            else (f"{metric} of {left}")
        )


COMPARISONS = (
    *(Comparison("C1", a, "mean_abs_dESV", "cdf", "nll", -1) for a in ARCHS),
    *(
        Comparison("C3", "slstm", f"dESV{k}", "mhd", against, 1)
        for k in (1, 2, 3)
        for against in (None, "nll", "cdf")
    ),
)


def differences(values: pd.DataFrame, comparison: Comparison) -> pd.Series:
    """``loss − against`` per unit, indexed by (dataset, seed), from ``run_values`` rows."""
    mine = values[
        (values["setting"] == IN_DIST)
        & (values["architecture"] == comparison.arch)
        & (values["metric"] == comparison.metric)
        & values["dataset"].isin(DATASETS)
    ]

    def of(loss: str) -> pd.Series:
        return mine[mine["loss"] == loss].set_index(["dataset", "seed"])["value"]

    left = of(comparison.loss)
    if comparison.across_seeds:
        right = of(comparison.against)
        one = left.groupby(level="dataset").first()  # the one row of each dataset
        datasets = right.index.get_level_values("dataset")
        left = pd.Series(one.reindex(datasets).to_numpy(), right.index)
        return (left - right).dropna()
    return (left - of(comparison.against) if comparison.against else left).dropna()


def sign_test(diff: np.ndarray, expect: int, alpha: float = 0.05) -> dict:
    """The sign test of ``diff [units]`` against the claimed sign ``expect`` (see module)."""
    as_claimed = int((np.sign(diff) == expect).sum())
    opposite = int((np.sign(diff) == -expect).sum())
    p = exact_sign_p(as_claimed, as_claimed + opposite)
    outcome = "inconclusive"
    if p < alpha:
        outcome = "supports" if as_claimed > opposite else "contradicts"
    return {
        "units": len(diff),
        "as_claimed": as_claimed,
        "opposite": opposite,
        "ties": len(diff) - as_claimed - opposite,
        "p_sign": p,
        "outcome": outcome,
    }


def claim_statistics(
    values: pd.DataFrame, comparisons=COMPARISONS, alpha: float = 0.05
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(``CELL_COLUMNS`` per comparison × dataset, ``TEST_COLUMNS`` per comparison) from
    :func:`calibration.analysis.tables.run_values` rows; comparisons without a unit are
    left out."""
    cells, tests = [], []
    for c in comparisons:
        diff = differences(values, c)
        if diff.empty:
            continue
        ids = dict(zip(IDS, (c.claim, c.arch, c.metric, c.loss, c.against or "0"), strict=True))
        per = diff.groupby(level="dataset").agg(["mean", "std", "size"])
        cells += [
            {**ids, "dataset": d, "mean": r["mean"], "std": r["std"], "n_seeds": int(r["size"])}
            for d, r in per.reindex([d for d in DATASETS if d in per.index]).iterrows()
        ]
        seeds = diff.index.get_level_values("seed").nunique()
        expected = "< 0" if c.expect < 0 else "> 0"
        test = sign_test(diff.to_numpy(), c.expect, alpha)
        tests.append({**ids, "comparison": c.label, "expected": expected, "seeds": seeds, **test})
    return pd.DataFrame(cells, columns=CELL_COLUMNS), pd.DataFrame(tests, columns=TEST_COLUMNS)


def _shown(mean: float, std: float, n: int) -> str:
    return f"{mean:+.3f} ± {std:.3f} ({n})" if n > 1 else f"{mean:+.3f} (1)"


def _one_seed(labels: list[str], total: int) -> str:
    why = "(at most 4 units, so p ≥ 0.125: no outcome can be significant)"
    if len(labels) == total:
        return f"Every comparison rests on one seed {why}."
    if labels:
        return f"Resting on one seed {why}: " + "; ".join(labels) + "."
    return "Every comparison has several seeds."


def claim_markdown(cells: pd.DataFrame, tests: pd.DataFrame, alpha: float = 0.05) -> list[str]:
    """The comparisons as a markdown table (mean ± std over seeds per dataset, the seed count
    in brackets, and the sign test), then which comparisons rest on one seed."""
    if tests.empty:
        return ["No in-distribution runs of the NLL / CDF or SLSTM+MHD cells to compare."]
    by = {key: g for key, g in cells.groupby(IDS, sort=False)}
    header = " | ".join(DATASET_LABEL[d] for d in DATASETS)
    lines = [
        f"| claim | comparison (expected) | {header} | as claimed / opposite | sign-test p | "
        "outcome |",
        "|---|---|" + "---:|" * len(DATASETS) + "---:|---:|---|",
    ]
    one_seed = []
    for t in tests.itertuples():
        g = by[(t.claim, t.architecture, t.metric, t.loss, t.against)].set_index("dataset")
        label = t.comparison.replace("|", r"\|")
        shown = [
            _shown(g.at[d, "mean"], g.at[d, "std"], g.at[d, "n_seeds"]) if d in g.index else "--"
            for d in DATASETS
        ]
        lines.append(
            f"| {t.claim} | {label} ({t.expected}) | " + " | ".join(shown) + f" | "
            f"{t.as_claimed} / {t.opposite} | {t.p_sign:.3g} | {t.outcome} |"
        )
        if t.seeds == 1:
            one_seed.append(f"{t.claim} {label}")
    lines += [
        "",
        f"Outcome at {alpha:g}: *supports* / *contradicts* where p < {alpha:g}, else "
        "*inconclusive*. " + _one_seed(one_seed, len(tests)),
    ]
    return lines
