"""Claims C1 and C3 dataset by dataset and seed by seed: the comparisons and their differences.

A :class:`Comparison` is one metric of one architecture: loss ``loss`` against loss
``against`` (or against 0). Its *units* are the (dataset, seed) pairs of in-distribution runs
where both have the metric; per unit the difference ``loss − against`` (the same seed trained
with both losses; runs of one cell and seed are unique, :mod:`calibration.analysis.runs`).
:func:`claim_statistics` gives, per dataset, the mean, the std over seeds (NaN for one seed)
and the seed count; the tests over all units are :mod:`calibration.analysis.noise`'s.
Seeds of one dataset share its test set: the tests speak of these datasets, not of others.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from calibration.analysis.tables import (
    ARCHS,
    COLUMNS,
    DATASETS,
    IN_DIST,
    method_label,
)

IDS = ["claim", "architecture", "metric", "loss", "against"]
CELL_COLUMNS = [*IDS, "dataset", "mean", "std", "n_seeds"]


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


def claim_statistics(values: pd.DataFrame, comparisons=COMPARISONS) -> pd.DataFrame:
    """``CELL_COLUMNS`` per comparison × dataset from
    :func:`calibration.analysis.tables.run_values` rows; comparisons without a unit are
    left out."""
    cells = []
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
    return pd.DataFrame(cells, columns=CELL_COLUMNS)
