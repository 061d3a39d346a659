"""``reports/README.md``: the paper's claims checked on our numbers (and on the paper's own),
the left-out runs by name, the tables, ours beside the paper, and the figures.

Each claim is a concrete, numeric test of a sentence of the paper, run on a long frame of
cells (``tables.KEYS`` + a value column): our seed means or the paper's printed numbers.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from calibration.analysis.paired import c2_sentences
from calibration.analysis.tables import (
    ARCH_LABEL,
    ARCHS,
    DATASETS,
    IN_DIST,
    KEYS,
    LOO,
    STANDARD_ERRORS,
    TABLES,
    notes,
    on_budget,
    render_markdown,
)
from calibration.core import registry


class _Missing(Exception):
    """A number a claim needs is absent: ``table`` is the table it belongs to."""

    def __init__(self, table: str, what: str):
        super().__init__(f"{table} {what}")
        self.table = table


class Values:
    """``values(table, dataset, arch, loss, metric, setting)`` → the number (raises if absent).

    ``read`` collects the keys looked up; with an ``n_seeds`` column, :meth:`fewest_seeds`
    says how many seeds the least-seeded of them has. ``datasets``: those a claim reads
    dataset by dataset (the report's)."""

    def __init__(self, frame: pd.DataFrame, column: str, datasets: tuple[str, ...] = DATASETS):
        self.datasets = datasets
        keys = list(frame[KEYS].itertuples(index=False, name=None))
        self._values = {k: v for k, v in zip(keys, frame[column], strict=True) if np.isfinite(v)}
        seeds = frame["n_seeds"] if "n_seeds" in frame else [None] * len(keys)
        self._seeds = dict(zip(keys, seeds, strict=True))
        self.read: set[tuple] = set()
        self.skipped: list[str] = []  # cells a claim left out for a missing number

    def __call__(self, table, dataset, arch, loss, metric, setting=IN_DIST) -> float:
        key = (table, setting, dataset, arch, loss, metric)
        if key not in self._values:
            raise _Missing(table, f"{dataset}/{arch}/{loss}/{setting} {metric}")
        self.read.add(key)
        return self._values[key]

    def twins(self, table, arch, losses, metric, setting=IN_DIST) -> dict:
        """{dataset: (value per loss)} over :attr:`datasets` where every loss has ``metric``;
        the others are noted in ``skipped`` (raises when none has them all)."""
        out = {}
        for d in self.datasets:
            try:
                out[d] = tuple(self(table, d, arch, loss, metric, setting) for loss in losses)
            except _Missing as missing:
                self.skipped.append(str(missing))
        if not out:
            raise _Missing(table, f"{arch} {'/'.join(losses)} {metric} on every dataset")
        return out

    def average(self, table, arch, losses, metric, setting=IN_DIST) -> tuple[float, ...]:
        """Each loss's AVE of ``metric``, or, where an AVE is missing, its mean over the
        datasets every loss has (see :meth:`twins`)."""
        try:
            return tuple(self(table, "ave", arch, loss, metric, setting) for loss in losses)
        except _Missing:
            common = self.twins(table, arch, losses, metric, setting=setting)
            return tuple(np.mean([v[i] for v in common.values()]) for i in range(len(losses)))

    def fewest_seeds(self) -> int | None:
        """The fewest seeds of a cell read so far (None: no cell read, or no seed counts)."""
        seeds = [self._seeds[k] for k in self.read if self._seeds[k] is not None]
        return int(min(seeds)) if seeds else None


@dataclass(frozen=True)
class Verdict:
    holds: bool | None  # None: not evaluated (a number is missing)
    evidence: str
    seeds: int | None = None  # the fewest seeds of the cells it read (None: unknown)
    missing: tuple[str, ...] = ()  # the cells it had to do without

    @property
    def word(self) -> str:
        return {True: "holds", False: "does not hold", None: "not evaluated"}[self.holds]

    def told(self, shown: int | None = None) -> str:
        """The evidence with the missing cells, after ``shown`` of them cut (all in
        ``report.log``)."""
        if not self.missing:
            return self.evidence
        names = list(self.missing[:shown])
        if shown is not None and len(self.missing) > shown:
            names.append("… (every one in `report.log`)")
        return f"{self.evidence}; without {len(self.missing)} missing cell(s): {', '.join(names)}"


@dataclass(frozen=True)
class Claim:
    text: str
    source: str
    test: Callable[[Values, Mapping], tuple[bool, str]]

    def check(self, values: Values, opts: Mapping, skipped_tables: tuple[str, ...] = ()) -> Verdict:
        """The claim on ``values``; one that needs a table in ``skipped_tables`` (left out of the
        report) is said to be outside it."""
        values.read.clear()
        values.skipped.clear()
        try:
            holds, evidence = self.test(values, opts)
            missing = tuple(sorted(set(values.skipped)))
            return Verdict(bool(holds), evidence, values.fewest_seeds(), missing)
        except _Missing as missing:
            if missing.table in skipped_tables:
                why = f"{missing.table} is in `report.skip_tables`"
                return Verdict(None, f"outside this report ({why})")
            return Verdict(None, f"no value for {missing}")


def _pairs(v: Values, metric: str) -> list[tuple[str, str, float, float]]:
    """(arch, dataset, nll, cdf) of ``metric`` for the 16 pairs of Table III (those with both)."""
    return [
        (a, d, nll, cdf)
        for a in ARCHS
        for d, (nll, cdf) in v.twins("tp_result", a, ("nll", "cdf"), metric).items()
    ]


def _count(pairs, cdf_wins: Callable[[float, float], bool]) -> int:
    return sum(cdf_wins(nll, cdf) for _, _, nll, cdf in pairs)


def _cdf_lowers_esv(v, _):
    parts, wins = [], 0
    for a in ARCHS:
        t = f"appendix_{a}"
        nll, cdf = v.average(t, a, ("nll", "cdf"), "mean_abs_dESV")
        twins = v.twins(t, a, ("nll", "cdf"), "mean_abs_dESV")
        per = sum(c < n for n, c in twins.values())
        wins += cdf < nll
        parts.append(
            f"{ARCH_LABEL[a]} {cdf:.3f} vs {nll:.3f} (lower on {per}/{len(twins)} datasets)"
        )
    return wins == len(ARCHS), f"lower on average for {wins}/4 architectures: " + "; ".join(parts)


def _slstm_star_best(v, _):
    metrics = ("ADE", "FDE", "dESV1", "dESV2", "dESV3", "mean_abs_dESV")
    parts, wins = [], 0
    for m in metrics:
        score = {loss: abs(v("tp_mhd", "ave", "slstm", loss, m)) for loss in ("nll", "mhd", "cdf")}
        win = score["cdf"] < min(score["nll"], score["mhd"])
        wins += win
        shown = "/".join(f"{v('tp_mhd', 'ave', 'slstm', loss, m):.3f}" for loss in score)
        parts.append(f"{m} {shown}{'' if win else ' (not best)'}")
    return wins == len(metrics), (
        f"SLSTM* best on {wins}/{len(metrics)} (AVE, SLSTM / "
        "SLSTM+MHD / SLSTM*, |ΔESV| compared): " + "; ".join(parts)
    )


def _confidence(loss: str, metrics: tuple[str, ...], sign: int):
    """SLSTM with ``loss`` has the most positive (sign 1) / negative (−1) AVE ``metrics``."""

    def test(v, _):
        parts, wins = [], 0
        for m in metrics:
            value = {lo: v("tp_mhd", "ave", "slstm", lo, m) for lo in ("nll", "mhd", "cdf")}
            win = all(sign * value[loss] > sign * x for lo, x in value.items() if lo != loss)
            wins += win
            parts.append(f"{m} " + "/".join(f"{x:.3f}" for x in value.values()))
        return wins == len(metrics), (
            f"{wins}/{len(metrics)} (AVE, SLSTM / SLSTM+MHD / SLSTM*): " + "; ".join(parts)
        )

    return test


def _higher_sr(v, _):
    pairs = _pairs(v, "SR")
    up, down = _count(pairs, lambda n, c: c > n), _count(pairs, lambda n, c: c < n)
    mean_nll, mean_cdf = (np.mean([p[i] for p in pairs]) for i in (2, 3))
    return up > len(pairs) / 2, (
        f"SR higher with cdf in {up}/{len(pairs)} pairs, lower in "
        f"{down}; mean SR {mean_cdf:.3f} (cdf) vs {mean_nll:.3f} (nll)"
    )


def _ade_comparable(v, opts):
    tol = opts["ade_tolerance"]
    parts, ok = [], 0
    for a in ARCHS:
        nll, cdf = v.average(f"appendix_{a}", a, ("nll", "cdf"), "ADE")
        ok += cdf / nll <= 1 + tol
        parts.append(f"{ARCH_LABEL[a]} ×{cdf / nll:.2f}")
    pairs = _pairs(v, "ADE")
    worse = _count(pairs, lambda n, c: c > (1 + tol) * n)
    return ok == len(ARCHS), (
        f"average ADE of cdf within +{tol:.0%} of nll for {ok}/4 "
        f"architectures ({'; '.join(parts)}); more than +{tol:.0%} "
        f"worse in {worse}/{len(pairs)} (architecture, dataset) pairs"
    )


def _longer_paths(v, _):
    pairs = {m: _pairs(v, m) for m in ("nav_time_mean", "path_len_mean")}
    counts = {m: _count(p, lambda n, c: c > n) for m, p in pairs.items()}
    return all(counts[m] > len(p) / 2 for m, p in pairs.items()), (
        f"navigation time longer with cdf in {counts['nav_time_mean']}/"
        f"{len(pairs['nav_time_mean'])} pairs, path length in {counts['path_len_mean']}/"
        f"{len(pairs['path_len_mean'])}"
    )


def _lower_intrusion(v, _):
    pairs = _pairs(v, "intr_ratio_mean")
    down = _count(pairs, lambda n, c: c < n)
    return down > len(pairs) / 2, f"intrusion ratio lower with cdf in {down}/{len(pairs)} pairs"


def _ood_esv(v, _):
    def esv(d, loss):
        return v("tp_ood", d, "dstigcn", loss, "mean_abs_dESV", LOO)

    per = sum(esv(d, "cdf") < esv(d, "nll") for d in v.datasets)
    nll, cdf = esv("ave", "nll"), esv("ave", "cdf")
    return per > len(v.datasets) / 2 and cdf < nll, (
        f"lower with cdf on {per}/{len(v.datasets)} datasets; AVE {cdf:.3f} vs {nll:.3f}"
    )


def _ood_higher(v, _):
    def esv(d, loss, s):
        return v("tp_ood", d, "dstigcn", loss, "mean_abs_dESV", s)

    up = sum(esv(d, lo, LOO) > esv(d, lo, IN_DIST) for d in v.datasets for lo in ("nll", "cdf"))
    n = 2 * len(v.datasets)
    return up > n / 2, f"mean |ΔESV| higher under leave-one-out in {up}/{n} (dataset, loss) cells"


def _cdf_beats_scaling(v, _):
    parts, holds = [], True
    for metric, cdf_better in (("mean_abs_dESV", lambda c, s: c < s), ("SR", lambda c, s: c > s)):
        pairs = [
            pair
            for a in ARCHS
            for pair in v.twins("tp_recal", a, ("cdf", "nll+scale"), metric).values()
        ]
        wins = sum(cdf_better(c, s) for c, s in pairs)
        holds &= wins > len(pairs) / 2
        mean_cdf, mean_scaled = (np.mean([p[i] for p in pairs]) for i in (0, 1))
        parts.append(
            f"{metric} better with cdf in {wins}/{len(pairs)} pairs, mean {mean_cdf:.3f} (cdf) "
            f"vs {mean_scaled:.3f} (nll + scaling)"
        )
    return holds, "; ".join(parts)


CLAIMS = (
    Claim(
        "The CDF loss lowers mean |ΔESV| compared with NLL for every architecture, on "
        "average over the datasets.",
        "Table III, appendix, abstract",
        _cdf_lowers_esv,
    ),
    Claim(
        "Averaged over the datasets, SLSTM* has lower ADE/FDE and ΔESV closer to zero than "
        "SLSTM and SLSTM+MHD.",
        "Table II, text before it",
        _slstm_star_best,
    ),
    Claim(
        "SLSTM+MHD is under-confident: its ΔESV are more positive.",
        "Sec. V, after Table III",
        _confidence("mhd", ("dESV1", "dESV2", "dESV3"), 1),
    ),
    Claim(
        "SLSTM trained with NLL is over-confident: more negative ΔESV1 and ΔESV2.",
        "Sec. V, after Table III",
        _confidence("nll", ("dESV1", "dESV2"), -1),
    ),
    Claim(
        "Calibrated (CDF-trained) predictors raise the planning success rate over their NLL twins.",
        "Table III, Fig. 4",
        _higher_sr,
    ),
    Claim(
        "CDF-trained models keep ADE comparable to NLL; any increase is marginal.",
        "Sec. V, on Table III",
        _ade_comparable,
    ),
    Claim(
        "Planning with CDF-trained predictors takes moderately longer navigation time and "
        "path length.",
        "Sec. V-B",
        _longer_paths,
    ),
    Claim(
        "Planning with CDF-trained predictors lowers the intrusion ratio.",
        "Sec. V-B",
        _lower_intrusion,
    ),
    Claim(
        "Under leave-one-out training the CDF loss still lowers DSTIGCN's mean |ΔESV| on "
        "most datasets and on average.",
        "Table IV",
        _ood_esv,
    ),
    Claim(
        "ΔESV is generally higher under leave-one-out than under in-distribution training.",
        "Table IV",
        _ood_higher,
    ),
    Claim(
        "Calibrating in training beats calibrating afterwards: CDF-trained predictors have "
        "lower mean |ΔESV| and higher SR than their NLL twins rescaled on validation "
        "(NLL + scaling), in most pairs.",
        "beyond the paper: its case for the CDF loss, without a post-hoc baseline",
        _cdf_beats_scaling,
    ),
)


def check_claims(
    ours: pd.DataFrame,
    paper: pd.DataFrame,
    opts: Mapping,
    datasets: tuple[str, ...] = DATASETS,
    skipped_tables: tuple[str, ...] = (),
) -> list[tuple[Claim, Verdict, Verdict]]:
    """Each claim with its verdict on our cells (``mean``, already scoped to ``datasets``) and
    on the paper's (``paper``) over the same ``datasets`` (:func:`on_datasets`); a claim on a
    table the report leaves out (``skipped_tables``) is said to be outside it."""
    on_ours = Values(ours, "mean", datasets)
    on_paper = Values(on_datasets(paper, "paper", datasets), "paper", datasets)
    return [(c, c.check(on_ours, opts, skipped_tables), c.check(on_paper, opts)) for c in CLAIMS]


def on_datasets(frame: pd.DataFrame, column: str, datasets: tuple[str, ...]) -> pd.DataFrame:
    """``frame``'s cells on ``datasets`` only, its AVE cells the mean of ``column`` over them
    where all have it (the paper's printed AVE is over all four), so a claim reads the paper
    over the datasets it reads ours."""
    if set(datasets) == set(DATASETS):
        return frame
    kept = frame[frame["dataset"].isin(datasets)]
    group = [k for k in KEYS if k != "dataset"]
    full = kept.groupby(group).filter(lambda g: g["dataset"].nunique() == len(datasets))
    ave = full.groupby(group, as_index=False)[column].mean().assign(dataset="ave")
    return pd.concat([kept, ave], ignore_index=True)


def _seeds(n: int) -> str:
    return "rests on one seed" if n == 1 else f"{n} seeds"


def _cell(text: str) -> str:
    return str(text).replace("|", r"\|")


def _agreement(comparison: pd.DataFrame) -> str:
    """Per metric over the distinct cells (no AVE; no standard errors): the mean
    |ours − paper| with the metric's unit and how many cells we have of the paper's."""
    cells = comparison[comparison["dataset"] != "ave"].drop_duplicates(
        ["setting", "dataset", "architecture", "loss", "metric"]
    )
    shown = []
    for metric, g in cells.groupby("metric", sort=False):
        if metric in STANDARD_ERRORS:
            continue
        unit = registry.BY_PAPER[metric].unit if metric in registry.BY_PAPER else ""
        have = g.dropna(subset=["ours"])
        gap = f"{have['difference'].abs().mean():.3f}" if len(have) else "--"
        shown.append(f"{metric} {gap}{' ' + unit if unit else ''} ({len(have)}/{len(g)})")
    return "mean |ours − paper| (cells ours/paper): " + "; ".join(shown)


def protocol_paragraph(paper: pd.DataFrame, strict: pd.DataFrame) -> str:
    """What the protocol does to SR / CR / TR: means over the Table III cells both have."""
    rates = {"SR": "success", "CR": "collision", "TR": "timeout"}
    keys = ["dataset", "architecture", "loss"]
    frames = [
        cells[cells["metric"] == f"{prefix}{m}"].set_index(keys)["mean"].rename(m)
        for m in rates
        for prefix, cells in (("", paper), ("strict_", strict))
    ]
    table = pd.concat(frames, axis=1, keys=[(p, m) for m in rates for p in ("paper", "strict")])
    table = table.dropna()
    if table.empty:
        return "No Table III cell was planned under both protocols yet."
    mean = table.mean()
    shown = "; ".join(
        f"{m} {mean[('paper', m)]:.2f} (paper) vs {mean[('strict', m)]:.2f} (strict)" for m in rates
    )
    return (
        f"Over the {len(table)} Table III cells planned under both protocols: {shown}. The "
        "`paper` protocol checks collisions at the frames only, so a robot and a pedestrian "
        "that pass through each other between two frames (both move up to about 1 m a "
        "frame) do not count: its CR is lower. It also replays the recording past the "
        "40-frame window (up to `max_time_s`), so an episode that was still on its way when "
        "the window ended can still succeed or collide: its TR is lower and part of those "
        "timeouts become successes, part collisions. Both protocols use Table I's ±0.2 rad/s "
        "turn-rate bound."
    )


#: The one table the README shows whole; the others are files beside it.
HEADLINE = "tp_result"


def left_out_line(excluded: pd.DataFrame) -> str:
    """One line: how many runs the query matched but the tables leave out, by reason (the
    runs themselves in ``tables/runs_left_out.csv``)."""
    if excluded.empty:
        return "Runs left out: none; every run the query matched was used."
    kinds = excluded["reason"].map(left_out_kind).value_counts()
    counts = ", ".join(f"{n} {kind}" for kind, n in kinds.items())
    where = "each with its reason in `tables/runs_left_out.csv`"
    return f"Runs left out: {len(excluded)} ({counts}); {where}."


def left_out_kind(reason: str) -> str:
    """The kind of a left-out run's reason (its words up to the first detail)."""
    for kind in ("side evaluation", "superseded", "not part of this table", "status", "NaN"):
        if reason.startswith(kind) or f"; {kind}" in reason:
            return kind
    return reason.split(":")[0].split("(")[0].strip()


def render_readme(
    cells: Mapping[str, pd.DataFrame],
    excluded: pd.DataFrame,
    comparison: pd.DataFrame,
    claims,
    figures: list[Path],
    skipped: Mapping[str, str],
    out_dir: Path,
    summary: str,
    c2: pd.DataFrame | None = None,
    opening: list[str] | None = None,
    readings: list[str] | None = None,
    verdicts: list[str] | None = None,
    specs: Mapping | None = None,
    progress: list[str] | None = None,
) -> str:
    """The README's markdown (without its provenance header), verdicts first; ``c2``: the
    pooled statistics of :func:`calibration.analysis.paired.c2_statistics` (their own section
    without ``verdicts``, which hold claim C2 over units); ``opening``: the verdicts' summary
    after the report's first line (:func:`calibration.analysis.verdicts.headline`); ``readings``:
    the lines of :func:`calibration.analysis.choices.readings_markdown`; ``verdicts``: the
    lines of :func:`calibration.analysis.verdicts.noise_markdown` (after the claims, when given);
    ``specs``: the tables as the report scoped them (default ``TABLES``); ``progress``: what
    the study still lacks, after the verdicts."""
    scope = (specs or TABLES)[HEADLINE].datasets
    over = (
        ""
        if set(scope) == set(DATASETS)
        else f", on {' and '.join(d.upper() for d in scope)} only (the paper's averages "
        "recomputed over them)"
    )
    out = [
        "# Reproduction of “Rethinking Gaussian Trajectory Predictors”",
        "",
        summary,
        *(opening or [""]),
        left_out_line(excluded),
        "",
        "## The paper's claims",
        "",
        f"Each claim is tested on our numbers and, as a check of the test, on the paper's{over}.",
        "",
    ]
    one_seed = []
    for i, (claim, ours, paper) in enumerate(claims, 1):
        seeds = f" ({_seeds(ours.seeds)})" if ours.seeds else ""
        out += [
            f"{i}. {claim.text} ({claim.source})",
            f"   - ours: **{ours.word}**{seeds} — {ours.told(3)}; paper's numbers: {paper.word}"
            f" — {paper.evidence}",
        ]
        one_seed += [str(i)] * (ours.seeds == 1)
    out += [
        "",
        f"Our verdicts resting on one seed: {', '.join(one_seed)}."
        if one_seed
        else "None of our verdicts rests on one seed.",
        "",
        *([*verdicts, ""] if verdicts else []),
        *(progress or []),
    ]
    if not verdicts:
        out += ["## Claim C2 episode by episode", ""]
        if c2 is None or c2.empty:
            out.append("No NLL / CDF twins with planned episodes.")
        else:
            out += [
                "Each NLL model against its CDF twin on the same episodes (scenario and "
                "start–goal pair), every dataset and seed of the architecture pooled: McNemar's "
                "exact test on paired success, and the paired collision-rate difference (CDF − "
                "NLL) with a bootstrap 95 % interval. Numbers: `tables/c2_paired.csv`.",
                "",
                *c2_sentences(c2),
            ]
    out += ["", "## The paper's open choices, measured", "", *(readings or ["Not computed."])]
    out += [
        "",
        "**Planning protocols.** "
        + (
            protocol_paragraph(cells["tp_result"], cells["tp_result_strict"])
            if {"tp_result", "tp_result_strict"} <= set(cells)
            else "Table III was not planned under both protocols."
        ),
    ]
    out += [
        "",
        "## Tables",
        "",
        "+MHD = trained with NLL plus the Mahalanobis penalty. "
        + notes(latex=False, budget=any(on_budget(c) for c in cells.values())),
        "",
    ]
    specs = specs or TABLES
    if HEADLINE in specs:
        out += [
            f"### {specs[HEADLINE].title}",
            "",
            render_markdown(cells[HEADLINE], specs[HEADLINE], allow_missing=True),
            f"Markdown: `tables/{HEADLINE}.md`; LaTeX: `tables/{HEADLINE}.tex`; numbers: "
            f"`tables/{HEADLINE}.csv`.",
            "",
        ]
    others = [name for name in specs if name != HEADLINE]
    if others:
        listed = "; ".join(f"{specs[name].title} (`tables/{name}.md`)" for name in others)
        out += [f"The other tables (each also as .tex and .csv): {listed}.", ""]
    out += [
        "**Ours beside the paper.** Every printed number of the paper with ours: "
        "`tables/paper_comparison.csv` (per metric over the distinct cells: "
        + _agreement(comparison)
        + ").",
        "",
        "## Figures",
        "",
    ]
    pngs = [path for path in figures if path.suffix == ".png"]
    if pngs:
        out += [" ".join(f"![{p.stem}]({p.relative_to(out_dir).as_posix()})" for p in pngs), ""]
    if skipped:
        out.append("Skipped: " + "; ".join(f"{n} ({_cell(why)})" for n, why in skipped.items()))
    return re.sub(r"\n{3,}", "\n\n", "\n".join(out)).rstrip() + "\n"  # one blank line at most
