"""Numbers that README.md and docs/ quote from the fidelity record, checked against the report's
tables (``reports/fidelity/tables/*.csv``, which ``tests/test_committed_fidelity.py`` checks
against ``results/fidelity/``): a quote that drifts from its table fails here.

Each :class:`Quote` is a piece of prose with ``{}`` where a number stands and the values those
numbers round: a number is checked to the digits it is quoted with (``0.71`` against 0.7096
passes, ``0.61`` fails), its sign included (``−`` or ``+``). The prose is read with its line
breaks as spaces, and each quote must occur exactly once: rewording it fails here too, so a
regeneration that moves a number updates the prose and this list together."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parent.parent
TABLES = ROOT / "reports" / "fidelity" / "tables"
NUMBER = r"([−+-]?\d+(?:\.\d+)?)"
PAPER_LOSSES = ("nll", "cdf", "mhd")


@cache
def table(name: str) -> pd.DataFrame:
    return pd.read_csv(TABLES / f"{name}.csv", comment="#")


def cell(dataset: str, arch: str, loss: str, metric: str) -> pd.Series:
    """A row of ``noise_cells.csv`` (in distribution)."""
    t = table("noise_cells")
    found = t[
        (t["setting"] == "in_distribution")
        & (t["dataset"] == dataset)
        & (t["architecture"] == arch)
        & (t["loss"] == loss)
        & (t["metric"] == metric)
    ]
    assert len(found) == 1, (dataset, arch, loss, metric)
    return found.iloc[0]


def paired_row(claim: str, comparison: str) -> pd.Series:
    """A row of ``noise_tests.csv``."""
    t = table("noise_tests")
    found = t[(t["claim"] == claim) & (t["comparison"] == comparison)]
    assert len(found) == 1, (claim, comparison)
    return found.iloc[0]


def interval(claim: str, comparison: str) -> tuple[float, float, float]:
    row = paired_row(claim, comparison)
    return row["mean_difference"], row["ci_low"], row["ci_high"]


def intervals(claim: str, *comparisons: str) -> Callable[[], tuple[float, ...]]:
    """The mean difference and 95 % interval of each of a claim's comparisons, in order."""
    return lambda: tuple(x for c in comparisons for x in interval(claim, c))


def ends(claim: str, contains: str) -> tuple[float, float]:
    """The smallest- and the largest-magnitude mean difference over the rows of ``claim``
    whose comparison contains ``contains``, in that order."""
    t = table("noise_tests")
    t = t[t["dataset"].isna()]  # pooled over datasets
    rows = t[(t["claim"] == claim) & t["comparison"].str.contains(contains, regex=False)]
    assert len(rows), (claim, contains)
    return span(rows["mean_difference"])


def span(values) -> tuple[float, float]:
    """The smallest- and the largest-magnitude of ``values``."""
    ordered = sorted(values, key=abs)
    return ordered[0], ordered[-1]


def paper_pairs() -> pd.DataFrame:
    """The (cell, metric) pairs of the README's headline table: ADE and mean |ΔESV| of the
    paper's cells."""
    t = table("noise_cells")
    return t[t["metric"].isin(["ADE", "mean_abs_dESV"]) & t["paper"].notna()]


def walls(paper_only: bool = False) -> pd.Series:
    """``noise_wall.csv``'s cell wall times [s]; ``paper_only``: the paper's losses."""
    t = table("noise_wall")
    return (t[t["loss"].isin(PAPER_LOSSES)] if paper_only else t)["cell_wall_s"]


def level_grid() -> tuple[float, ...]:
    """The level grid's four intervals (VLSTM, SLSTM, Social-STGCNN, DSTIGCN), then the range
    of their sign tests' p."""
    rows = [
        interval("level grid", f"{a}: mean |ΔESV|: {b}* (level grid) − {b}*") for a, b in ARCH_NAMES
    ]
    p = table("noise_tests").query("claim == 'level grid' and dataset.isna()")["p_sign"]
    return (*(x for row in rows for x in row), p.min(), p.max())


def best_epoch_rows(arch: str, loss: str, dataset: str) -> pd.DataFrame:
    """A cell's per-seed rows of ``readings.csv`` at the best checkpoint (the study's rule)."""
    t = table("readings")
    return t[
        (t["reading"] == "epoch")
        & (t["variant"] == "best")
        & (t["architecture"] == arch)
        & (t["loss"] == loss)
        & (t["dataset"] == dataset)
    ]


def vlstm_cdf_hotel_seeds() -> tuple[float, ...]:
    """Mean |ΔESV| of VLSTM CDF HOTEL seeds 0, 1, 2 (best checkpoint), then their range."""
    rows = best_epoch_rows("vlstm", "cdf", "hotel").set_index("seed")["mean_abs_desv"]
    seeds = [rows[s] for s in (0, 1, 2)]
    return (*seeds, max(seeds) - min(seeds))


ORACLE = ROOT / "docs" / "tables" / "oracle_parity.csv"


def oracle_row(arch: str, dataset: str) -> Quote:
    """A row of docs/fidelity.md's oracle parity table: the original code's seeds, mean ± sd of
    mean |ΔESV| and ADE (``docs/tables/oracle_parity.csv``, written by
    ``benchmarks/oracle_parity.py``) beside ours (``readings.csv``, NLL, rows ``epoch`` ``best``),
    then the paper's mean |ΔESV| (``gaps.csv``) and the original's chosen epochs (fewest, most;
    how many are epoch 0)."""

    def values() -> tuple[float, ...]:
        original = pd.read_csv(ORACLE).query("model == @arch and dataset == @dataset")
        out = []
        for rows in (original, best_epoch_rows(arch, "nll", dataset)):
            out.append(len(rows))
            for metric in ("mean_abs_desv", "ade"):
                out += [rows[metric].mean(), rows[metric].std()]
        gaps = table("gaps").query("setting == 'in_distribution' and loss == 'nll'")
        paper = gaps.query("dataset == @dataset and architecture == @arch")["paper_mean_abs_desv"]
        epochs = original["epoch"]
        return (*out, paper.item(), epochs.min(), epochs.max(), (epochs == 0).sum())

    side = "{} | {} ± {} | {} ± {}"
    name = dict(ARCH_NAMES)[arch]
    row = f"| {name} | {dataset.upper()} | {side} | {side} | {{}} | {{}}–{{}} ({{}}) |"
    return Quote("docs/fidelity.md", row, values)


def oracle_eth() -> tuple[float, ...]:
    """The README's oracle sentence: the original Social-STGCNN's ETH mean |ΔESV| (mean, sd),
    its seeds at epoch 0, then the original DSTIGCN's ETH mean |ΔESV| and the paper's."""
    t = pd.read_csv(ORACLE).query("dataset == 'eth'")
    stgcnn, dstigcn = (t[t["model"] == m] for m in ("social_stgcnn", "dstigcn"))
    gaps = table("gaps").query("setting == 'in_distribution' and loss == 'nll'")
    paper = gaps.query("dataset == 'eth' and architecture == 'dstigcn'")["paper_mean_abs_desv"]
    return (
        stgcnn["mean_abs_desv"].mean(),
        stgcnn["mean_abs_desv"].std(),
        (stgcnn["epoch"] == 0).sum(),
        len(stgcnn),
        dstigcn["mean_abs_desv"].mean(),
        dstigcn["mean_abs_desv"].std(),
        paper.item(),
    )


def loop_units() -> tuple[float, ...]:
    """The fewest and most units of the loop coverage's rows."""
    rows = table("noise_tests").query("comparison.str.contains('loop coverage')")
    units = rows[rows["dataset"].isna()]["units"]
    return units.min(), units.max()


ARCH_NAMES = [
    ("vlstm", "VLSTM"),
    ("slstm", "SLSTM"),
    ("social_stgcnn", "Social-STGCNN"),
    ("dstigcn", "DSTIGCN"),
]
LABELS = {name: arch for arch, name in ARCH_NAMES}


def ensemble_against_cdf_on_hotel() -> tuple[float, ...]:
    """How many architectures' ensemble is above the CDF loss in mean |ΔESV| on HOTEL, then
    the differences of SLSTM, Social-STGCNN, DSTIGCN and VLSTM."""
    rows = [
        paired_row("ensemble", f"{a}: mean |ΔESV|: {b} ensemble − {b}* on HOTEL")["mean_difference"]
        for a, b in (ARCH_NAMES[1], ARCH_NAMES[2], ARCH_NAMES[3], ARCH_NAMES[0])
    ]
    return (sum(r > 0 for r in rows), *rows)


@dataclass(frozen=True)
class Quote:
    file: str
    text: str  # prose with {} for each number
    values: Callable[[], tuple[float, ...]]

    def pattern(self) -> re.Pattern:
        parts = [re.escape(part) for part in " ".join(self.text.split()).split("{}")]
        return re.compile(NUMBER.join(parts))


def headline_row(dataset: str, label: str) -> Quote:
    """A row of the README's headline table against ``noise_cells.csv``."""
    arch = LABELS[label.removesuffix("*").removesuffix("+MHD")]
    loss = "cdf" if label.endswith("*") else "mhd" if label.endswith("+MHD") else "nll"

    def values() -> tuple[float, ...]:
        ade, desv = (cell(dataset.lower(), arch, loss, m) for m in ("ADE", "mean_abs_dESV"))
        stats = ("mean", "std", "min", "max", "paper")
        return (ade["n_seeds"], *(ade[s] for s in stats), *(desv[s] for s in stats))

    spread = "{} ± {} [{}, {}] | {} |"
    return Quote("README.md", f"| {dataset} | {label} | {{}} | {spread} {spread}", values)


HEADLINE = [
    headline_row(dataset, f"{name}{suffix}")
    for dataset in ("ETH", "HOTEL")
    for name, suffix in [
        ("VLSTM", "*"),
        ("VLSTM", ""),
        ("SLSTM", "*"),
        ("SLSTM", "+MHD"),
        ("SLSTM", ""),
        ("Social-STGCNN", "*"),
        ("Social-STGCNN", ""),
        ("DSTIGCN", "*"),
        ("DSTIGCN", ""),
    ]
]


def pair_counts() -> tuple[float, ...]:
    """Of the headline pairs: how many are too noisy to tell (the paper inside our prediction
    interval, which is wider than the tolerance), the pairs, how many disagree, and how many
    lie within tolerance, of the pairs."""
    pairs = paper_pairs()
    agreement = pairs["agreement"].astype(str)
    noisy, disagree = (agreement.str.startswith(w).sum() for w in ("too noisy", "disagrees"))
    return noisy, len(pairs), disagree, pairs["within_tolerance"].sum(), len(pairs)


def above_paper() -> tuple[float, float, float]:
    """Of the cells with the paper's mean |ΔESV| (``noise_cells.csv``): how many of our means
    lie above it, of how many, and the one-sided sign test's p."""
    from scipy.stats import binomtest

    t = table("noise_cells")
    t = t[(t["metric"] == "mean_abs_dESV") & t["paper"].notna()]
    above = int((t["mean"] > t["paper"]).sum())
    return above, len(t), binomtest(above, len(t), 0.5, alternative="greater").pvalue


def reading_above(reading: str, variant: str) -> tuple[int, int]:
    """A reading's cells above the paper's mean |ΔESV|, of its cells with the paper's number
    (``readings_summary.csv``, every dataset together)."""
    t = table("readings_summary")
    row = t[(t["reading"] == reading) & (t["variant"] == variant) & (t["dataset"] == "all")]
    assert len(row) == 1, (reading, variant)
    return row["above_paper"].item(), row["with_paper"].item()


def scoring_above() -> tuple[int, int, int]:
    """The fewest and the most ETH + HOTEL cells above the paper's over the scoring readings
    (``scoring_readings.csv``), and the cells."""
    t = table("scoring_readings")
    t = t[t["dataset"] == "eth+hotel"]
    return t["above_paper"].min(), t["above_paper"].max(), t["cells"].max()


def freeze_tr(dataset: str, reading: str, predictor: str = "constant_velocity") -> float:
    """TR under the ``paper`` protocol in ``docs/tables/freeze_study.csv`` (written by
    ``python benchmarks/freeze_study.py --checkpoints results/fidelity --out <it>``)."""
    t = pd.read_csv(ROOT / "docs" / "tables" / "freeze_study.csv")
    row = t[(t["dataset"] == dataset) & (t["reading"] == reading) & (t["protocol"] == "paper")]
    return row[row["predictor"] == predictor]["timeout"].item()


STAGE_COST = ROOT / "docs" / "tables" / "stage_cost.csv"
#: docs/fidelity.md's cost table: the cells of the ZARA / UNIV stage, then a seed's two totals
STAGE_CELLS = [
    ("dstigcn", "cdf", "DSTIGCN*"),
    ("dstigcn", "nll", "DSTIGCN"),
    ("social_stgcnn", "cdf", "Social-STGCNN*"),
    ("social_stgcnn", "nll", "Social-STGCNN"),
    ("slstm", "cdf", "SLSTM*"),
    ("slstm", "nll", "SLSTM"),
    ("vlstm", "cdf", "VLSTM*"),
    ("vlstm", "nll", "VLSTM"),
    ("slstm", "mhd", "SLSTM+MHD"),
]
STAGE_SEEDS = [
    ("seed", "all", "a seed, all 9 cells"),
    ("seed", "without dstigcn", "without DSTIGCN"),
]


def stage_cost(dataset: str, arch: str, loss: str) -> pd.Series:
    """A row of ``docs/tables/stage_cost.csv`` (``python benchmarks/stage_cost.py``)."""
    t = pd.read_csv(STAGE_COST)
    found = t[(t["dataset"] == dataset) & (t["architecture"] == arch) & (t["loss"] == loss)]
    assert len(found) == 1, (dataset, arch, loss)
    return found.iloc[0]


def stage_cost_row(dataset: str, arch: str, loss: str, label: str) -> Quote:
    """A row of docs/fidelity.md's cost table against ``stage_cost.csv``."""
    seed = arch == "seed"
    measured = "— | — | — |" if seed else "{} | {} | {} |"
    columns = ["epoch_s", "epoch_wall_s", "epochs"] * (not seed)
    columns += ["train_job_h", "plannings", "plan_job_h", "job_h"]
    columns += ["wall_h_2_jobs"] * seed + ["peak_rss_mib"]
    wall = "{} |" if seed else "— |"
    text = f"| {dataset.upper()} | {label} | {measured} {{}} | {{}} | {{}} | {{}} | {wall} {{}} |"
    return Quote("docs/fidelity.md", text, lambda: tuple(stage_cost(dataset, arch, loss)[columns]))


def dstigcn_seed_hours(dataset: str) -> float:
    """Job-hours a seed of DSTIGCN's two cells of the stage on ``dataset``."""
    return sum(stage_cost(dataset, "dstigcn", loss)["job_h"] for loss in ("cdf", "nll"))


STAGE_ROWS = [
    stage_cost_row(dataset, *row)
    for dataset in ("zara", "univ")
    for row in [*STAGE_CELLS, *STAGE_SEEDS]
]


def stage_cells_column(column: str) -> pd.Series:
    t = pd.read_csv(STAGE_COST)
    return t[t["architecture"] != "seed"][column]


def split_reading(dataset: str, column: str, *cells: str) -> tuple[float, ...]:
    """``column`` of ``docs/tables/split_readings.csv`` at each ``unit/part`` of ``cells``
    (written by ``python benchmarks/split_readings.py --out <it>``); shares in per cent."""
    t = pd.read_csv(ROOT / "docs" / "tables" / "split_readings.csv").set_index(
        ["dataset", "unit", "part"]
    )
    scale = 100 if column == "standing" else 1
    return tuple(t.loc[(dataset, *c.split("/")), column] * scale for c in cells)


QUOTES = [
    *HEADLINE,
    # the ZARA / UNIV stage's cost (docs/tables/stage_cost.csv)
    *STAGE_ROWS,
    Quote(
        "docs/fidelity.md",
        "(1-minute load {}–{} on its two cores), so the wall seconds were {}–{}× the CPU seconds",
        lambda: (
            stage_cells_column("load").min(),
            stage_cells_column("load").max(),
            (stage_cells_column("epoch_wall_s") / stage_cells_column("epoch_s")).min(),
            (stage_cells_column("epoch_wall_s") / stage_cells_column("epoch_s")).max(),
        ),
    ),
    Quote(
        "docs/fidelity.md",
        "A constant-velocity row took {} / {} s (paper / strict) on ZARA and {} / {} s on UNIV",
        lambda: tuple(
            stage_cost(d, "seed", "all")[f"plan_{p}_s"]
            for d in ("zara", "univ")
            for p in ("paper", "strict")
        ),
    ),
    Quote(
        "docs/fidelity.md",
        "its two cells project to {} job-hours a seed on ZARA. On UNIV they project to {} "
        "job-hours, within the rule too; a UNIV seed's wall time on two jobs is bounded by "
        "DSTIGCN*'s single job ({} job-hours)",
        lambda: (
            dstigcn_seed_hours("zara"),
            dstigcn_seed_hours("univ"),
            stage_cost("univ", "dstigcn", "cdf")["job_h"],
        ),
    ),
    Quote(
        "docs/fidelity.md",
        "The largest peak is DSTIGCN's on UNIV ({} MiB; its maps grow with the square of the "
        "pedestrians per scene), ZARA's at most {} MiB",
        lambda: (
            stage_cost("univ", "seed", "all")["peak_rss_mib"],
            stage_cost("zara", "seed", "all")["peak_rss_mib"],
        ),
    ),
    # the split's readings (docs/tables/split_readings.csv)
    Quote(
        "docs/fidelity.md",
        "training holds {} windows of {} pedestrians (today {} of {}), {} % of its tracks "
        "standing (today {} %); validation {} windows of {}; test {} windows of {} pedestrians, "
        "{} % standing (today {} of {}, {} %); it drops {} windows.",
        lambda: (
            *split_reading("eth", "windows", "windows/train"),
            *split_reading("eth", "pedestrians", "windows/train"),
            *split_reading("eth", "windows", "frames/train"),
            *split_reading("eth", "pedestrians", "frames/train"),
            *split_reading("eth", "standing", "windows/train", "frames/train"),
            *split_reading("eth", "windows", "windows/val"),
            *split_reading("eth", "pedestrians", "windows/val"),
            *split_reading("eth", "windows", "windows/test"),
            *split_reading("eth", "pedestrians", "windows/test"),
            *split_reading("eth", "standing", "windows/test"),
            *split_reading("eth", "windows", "frames/test"),
            *split_reading("eth", "pedestrians", "frames/test"),
            *split_reading("eth", "standing", "frames/test"),
            *split_reading("eth", "windows", "windows/dropped"),
        ),
    ),
    Quote(
        "docs/fidelity.md",
        "The pedestrians reading leaves ETH {} validation window and is refused",
        lambda: split_reading("eth", "windows", "pedestrians/val"),
    ),
    Quote(
        "docs/fidelity.md",
        "training {} / {} / {} windows (frames / windows / pedestrians), test {} / {} / {}, test "
        "tracks standing {} / {} / {} %, windows dropped {} / {} / {}.",
        lambda: tuple(
            x
            for column, part in (
                ("windows", "train"),
                ("windows", "test"),
                ("standing", "test"),
                ("windows", "dropped"),
            )
            for x in split_reading(
                "hotel", column, *(f"{u}/{part}" for u in ("frames", "windows", "pedestrians"))
            )
        ),
    ),
    # the freeze readings (docs/tables/freeze_study.csv)
    Quote(
        "README.md",
        "the timeout rate is {} on ETH and {} on HOTEL, against {} / {} under the former rule",
        lambda: (
            freeze_tr("eth", "standstill 5 s"),
            freeze_tr("hotel", "standstill 5 s"),
            freeze_tr("eth", "motion 2 s (former default)"),
            freeze_tr("hotel", "motion 2 s (former default)"),
        ),
    ),
    # compute (noise_wall.csv)
    Quote(
        "README.md",
        "The {} planned cells took {} job-hours",
        lambda: (len(walls()), walls().sum() / 3600),
    ),
    Quote(
        "docs/fidelity.md",
        "The {} planned cells took {} job-hours here, a cell {} min median",
        lambda: (len(walls()), walls().sum() / 3600, walls().median() / 60),
    ),
    Quote(
        "docs/fidelity.md",
        "A paper cell took {} min (median; {}–{} min) and the {} paper cells {} job-hours",
        lambda: (
            walls(True).median() / 60,
            walls(True).min() / 60,
            walls(True).max() / 60,
            len(walls(True)),
            walls(True).sum() / 3600,
        ),
    ),
    Quote(
        "docs/fidelity.md",
        "seed of the paper's 18 cells is about {} minutes of wall time on two jobs",
        lambda: (walls(True).sum() / 60 / 6 / 2,),
    ),
    # the (cell, metric) pairs against the paper (noise_cells.csv)
    Quote(
        "README.md",
        "prediction interval for one more seed in {} of the {} (cell, metric) pairs above, but "
        "every one of those intervals is wider than the paper's tolerance (ADE ±15 %, mean |ΔESV| "
        "±0.03): *too noisy to tell*; {} disagree, none agrees; our mean is within the tolerance "
        "in {} of {}",
        pair_counts,
    ),
    Quote(
        "README.md",
        "Our mean |ΔESV| lies above the paper's in {} of {} cells (one-sided sign test p = {}).",
        lambda: above_paper(),
    ),
    Quote(
        "README.md",
        "The original code bases' training loops leave {} of {} NLL cells above the paper's, as "
        "ours do ({} of {}), and the 20 ΔESV scoring readings leave {}–{} of {}. Only the CDF "
        "loss pooled per scene leaves fewer: {} of its {} cells, against {} of {} pooled per batch",
        lambda: (
            *reading_above("loop", "original"),
            *reading_above("loop", "ours"),
            *scoring_above(),
            *reading_above("pooling", "scene"),
            *reading_above("pooling", "batch"),
        ),
    ),
    Quote(
        "docs/fidelity.md",
        "over six seeds and leave {} of {} NLL cells above the paper's mean |ΔESV|, as ours ({} "
        "of {}); the scoring readings (no training) leave {}–{} of {} (the report's opening",
        lambda: (
            *reading_above("loop", "original"),
            *reading_above("loop", "ours"),
            *scoring_above(),
        ),
    ),
    Quote(
        "docs/fidelity.md",
        "The MHD weight at 1 (stage 10, six seeds) leaves {} of the {} SLSTM + MHD cells above the "
        "paper's, against {} of {} at 10",
        lambda: (*reading_above("mhd_weight", "1"), *reading_above("mhd_weight", "10")),
    ),
    # C1 and C3 (noise_tests.csv)
    Quote(
        "README.md",
        "SLSTM {} [95 % CI {}, {}] (on ETH",
        lambda: interval("C1", "slstm: mean |ΔESV|: SLSTM* − SLSTM"),
    ),
    Quote(
        "README.md",
        "VLSTM {} [{}, {}], DSTIGCN {} [{}, {}] and Social-STGCNN {} [{}, {}], all *inconclusive*",
        lambda: (
            *interval("C1", "vlstm: mean |ΔESV|: VLSTM* − VLSTM"),
            *interval("C1", "dstigcn: mean |ΔESV|: DSTIGCN* − DSTIGCN"),
            *interval("C1", "social_stgcnn: mean |ΔESV|: Social-STGCNN* − Social-STGCNN"),
        ),
    ),
    Quote(
        "README.md",
        "ΔESV₁ of SLSTM+MHD minus SLSTM* {} [{}, {}], {} of {} units",
        lambda: (
            *interval("C3", "slstm: ΔESV1: SLSTM+MHD − SLSTM*"),
            paired_row("C3", "slstm: ΔESV1: SLSTM+MHD − SLSTM*")["as_claimed"],
            paired_row("C3", "slstm: ΔESV1: SLSTM+MHD − SLSTM*")["units"],
        ),
    ),
    # claim 11, the ensemble, pooling, shift, space, the checkpoint rule (noise_tests.csv)
    Quote(
        "README.md",
        "|ΔESV| differences {} to {}, every interval spanning zero; DSTIGCN's SR lower, "
        "{} [{}, {}], but not after the adjustment",
        lambda: (
            *ends("C11", "mean |ΔESV|"),
            *interval("C11", "dstigcn: SR: DSTIGCN* − DSTIGCN + scaling"),
        ),
    ),
    Quote(
        "README.md",
        "falls against a single NLL seed for VLSTM ({} [{}, {}]), SLSTM ({} [{}, {}]) and DSTIGCN "
        "({} [{}, {}]), not Social-STGCNN ({} [{}, {}]); against the CDF loss it is "
        "significantly lower for none (SLSTM {} [{}, {}];",
        intervals(
            "ensemble",
            *(f"{a}: mean |ΔESV|: {b} ensemble − {b}" for a, b in ARCH_NAMES[:2]),
            "dstigcn: mean |ΔESV|: DSTIGCN ensemble − DSTIGCN",
            "social_stgcnn: mean |ΔESV|: Social-STGCNN ensemble − Social-STGCNN",
            "slstm: mean |ΔESV|: SLSTM ensemble − SLSTM*",
        ),
    ),
    Quote(
        "README.md",
        "lowers mean |ΔESV| on ETH for SLSTM ({} [{}, {}]) and DSTIGCN ({} [{}, {}]), both "
        "decided, and raises it on HOTEL for SLSTM ({} [{}, {}]) and Social-STGCNN "
        "({} [{}, {}]), both decided against it; on HOTEL it is above the CDF loss for {} of 4 "
        "architectures on average (SLSTM {}, Social-STGCNN {}, DSTIGCN {}; VLSTM {})",
        lambda: (
            *intervals(
                "ensemble",
                "slstm: mean |ΔESV|: SLSTM ensemble − SLSTM on ETH",
                "dstigcn: mean |ΔESV|: DSTIGCN ensemble − DSTIGCN on ETH",
                "slstm: mean |ΔESV|: SLSTM ensemble − SLSTM on HOTEL",
                "social_stgcnn: mean |ΔESV|: Social-STGCNN ensemble − Social-STGCNN on HOTEL",
            )(),
            *ensemble_against_cdf_on_hotel(),
        ),
    ),
    Quote(
        "README.md",
        "Social-STGCNN's SR against NLL + scaling goes opposite ways: {} on ETH, {} on HOTEL",
        lambda: tuple(
            paired_row(
                "C11", f"social_stgcnn: SR: Social-STGCNN* − Social-STGCNN + scaling on {d}"
            )["mean_difference"]
            for d in ("ETH", "HOTEL")
        ),
    ),
    Quote(
        "README.md",
        "SR falls only for Social-STGCNN ({} [{}, {}] against NLL, {} [{}, {}] against CDF); it "
        "rises against NLL for VLSTM ({} [{}, {}]) and against the CDF loss for DSTIGCN "
        "({} [{}, {}])",
        intervals(
            "ensemble",
            "social_stgcnn: SR: Social-STGCNN ensemble − Social-STGCNN",
            "social_stgcnn: SR: Social-STGCNN ensemble − Social-STGCNN*",
            "vlstm: SR: VLSTM ensemble − VLSTM",
            "dstigcn: SR: DSTIGCN ensemble − DSTIGCN*",
        ),
    ),
    Quote(
        "README.md",
        "mean |ΔESV| on average for all four architectures ({} to {}), significantly for "
        "SLSTM* ({} [{}, {}]; DSTIGCN* {} not after the adjustment), but raises ADE for all "
        "four on average, significantly for DSTIGCN* ({} m [{}, {}], {} of {} units)",
        lambda: (
            *ends("pooling", "mean |ΔESV|"),
            *interval("pooling", "mean |ΔESV|: SLSTM* pooling scene − batch"),
            interval("pooling", "mean |ΔESV|: DSTIGCN* pooling scene − batch")[0],
            *interval("pooling", "ADE: DSTIGCN* pooling scene − batch"),
            paired_row("pooling", "ADE: DSTIGCN* pooling scene − batch")["opposite"],
            paired_row("pooling", "ADE: DSTIGCN* pooling scene − batch")["units"],
        ),
    ),
    Quote(
        "README.md",
        "(|coverage − 0.8| {} to {}), though none is decided after the adjustment, and not "
        "closer than NLL + scaling (farther for VLSTM {} [{}, {}] and SLSTM {})",
        lambda: (
            *span(
                interval("shift", f"{a}: test coverage gap: {b} + conformal − {b}")[0]
                for a, b in ARCH_NAMES[1:]
            ),
            *interval("shift", "vlstm: test coverage gap: VLSTM + conformal − VLSTM + scaling"),
            interval("shift", "slstm: test coverage gap: SLSTM + conformal − SLSTM + scaling")[0],
        ),
    ),
    Quote(
        "README.md",
        "narrows the loop's coverage gap for all eight rows ({} to {}, every unit as claimed)",
        lambda: ends("shift", "loop coverage gap"),
    ),
    Quote(
        "README.md",
        "it costs SR for the CDF-trained models ({} to {}; *contradicts* for SLSTM* and "
        "Social-STGCNN* after the adjustment)",
        lambda: span(interval("shift", f"{a}: SR: {b}* + ACI − {b}*")[0] for a, b in ARCH_NAMES),
    ),
    Quote(
        "README.md",
        "(Social-STGCNN's falls most, {} [{}, {}]). Against scaling, conformal's SR is no "
        "different (Social-STGCNN {} [{}, {}], adjusted p",
        intervals(
            "shift",
            "social_stgcnn: SR: Social-STGCNN + ACI − Social-STGCNN",
            "social_stgcnn: SR: Social-STGCNN + conformal − Social-STGCNN + scaling",
        ),
    ),
    Quote(
        "README.md",
        "mean |ΔESV| on ETH falls for SLSTM ({} [{}, {}]; DSTIGCN {} [{}, {}], adjusted p 0.052) "
        "but not for VLSTM ({} [{}, {}];",
        intervals(
            "space",
            *(
                f"mean |ΔESV|: {b} space position − displacement on ETH"
                for b in ("SLSTM", "DSTIGCN", "VLSTM")
            ),
        ),
    ),
    Quote(
        "docs/fidelity.md",
        "epoch calibrates worse for SLSTM (mean |ΔESV| {} [{}, {}], adjusted p 0.007); its "
        "intervals also exclude 0 for SLSTM* ({} [{}, {}]), Social-STGCNN ({} [{}, {}]) and "
        "Social-STGCNN* ({} [{}, {}]), but not after the adjustment over the 16 rows; it predicts "
        "significantly better for none (DSTIGCN's ADE falls most, {} [{}, {}])",
        intervals(
            "checkpoint",
            *(
                f"mean |ΔESV|: {b} epoch last − best"
                for b in ("SLSTM", "SLSTM*", "Social-STGCNN", "Social-STGCNN*")
            ),
            "ADE: DSTIGCN epoch last − best",
        ),
    ),
    # the level grid (noise_tests.csv): README, docs/fidelity.md
    Quote(
        "README.md",
        "|ΔESV| is {} [{}, {}] (VLSTM), {} [{}, {}] (SLSTM), {} [{}, {}] (Social-STGCNN) and "
        "{} [{}, {}] (DSTIGCN), every one *inconclusive* (sign tests' p {} to {})",
        level_grid,
    ),
    Quote(
        "docs/fidelity.md",
        "|ΔESV| is {} [{}, {}] (VLSTM*), {} [{}, {}] (SLSTM*), {} [{}, {}] (Social-STGCNN*) and "
        "{} [{}, {}] (DSTIGCN*): inconclusive for all four (units lower under `cdf_level`: 7, 5, "
        "3 and 7 of 12; sign tests' p {} to {})",
        level_grid,
    ),
    # one seed is an anecdote (readings.csv)
    Quote(
        "docs/fidelity.md",
        "seeds 0 / 1 / 2 of VLSTM CDF gave mean |ΔESV| {} / {} / {} (`tables/readings.csv`, "
        "rows `epoch` `best`), a range of {}",
        vlstm_cdf_hotel_seeds,
    ),
    # the loop coverage's units (noise_tests.csv; why: test_the_loop_coverage_units_...)
    Quote(
        "docs/fidelity.md",
        "The loop coverage's rows have {}–{} units: the {} seed-0 paper cells",
        lambda: (*loop_units(), len(cells_without_region_coverage())),
    ),
    # ETH's speeds (noise_speeds.csv)
    Quote(
        "docs/conformal.md",
        "the training part's pedestrians walk {} m per frame on average, the test part's {} m",
        lambda: tuple(
            table("noise_speeds").set_index(["dataset", "part"]).loc[("eth", part), "mean_m"]
            for part in ("train", "test")
        ),
    ),
    # oracle parity (docs/tables/oracle_parity.csv)
    Quote(
        "README.md",
        "(mean |ΔESV| {} ± {}, its best epoch 0 in {} of {} seeds); the original DSTIGCN on ETH is "
        "as far from the paper as ours ({} ± {} against the paper's {})",
        oracle_eth,
    ),
    *(oracle_row(a, d) for a in ("social_stgcnn", "dstigcn") for d in ("eth", "hotel")),
]


def normalised(path: str) -> str:
    return " ".join((ROOT / path).read_text(encoding="utf-8").split())


def as_quoted(value: float, quoted: str) -> str:
    """``value`` written as ``quoted`` is: its digits after the point, its sign's glyph."""
    digits = len(quoted.split(".")[1]) if "." in quoted else 0
    text = f"{value:.{digits}f}"
    if quoted.startswith("−"):
        text = text.replace("-", "−", 1)
    if quoted.startswith("+") and not text.startswith("-"):
        text = "+" + text
    return text


def mismatch(quote: Quote, text: str) -> str | None:
    """Why ``text`` (whitespace normalised) does not quote ``quote``'s numbers, or None."""
    found = quote.pattern().findall(text)
    if len(found) != 1:
        return f"{quote.file}: the quote {quote.text!r} occurs {len(found)} times"
    quoted = found[0] if isinstance(found[0], tuple) else (found[0],)
    values = quote.values()
    assert len(values) == len(quoted), quote.text
    expected = tuple(as_quoted(v, q) for v, q in zip(values, quoted, strict=True))
    if quoted != expected:
        return f"{quote.file}: {quote.text!r} quotes {quoted}, its tables give {expected}"
    return None


@pytest.mark.skipif(not TABLES.is_dir(), reason="no committed fidelity report")
@pytest.mark.parametrize("quote", QUOTES, ids=lambda q: f"{q.file}: {q.text[:48]}")
def test_a_quoted_number_is_its_tables(quote):
    assert mismatch(quote, normalised(quote.file)) is None


def test_every_row_of_the_cost_table_is_checked():
    rows = re.findall(r"^\| (?:ZARA|UNIV) \|.*$", (ROOT / "docs/fidelity.md").read_text(), re.M)
    assert len(rows) == len(STAGE_ROWS) == len(pd.read_csv(STAGE_COST))


def test_every_row_of_the_readme_headline_table_is_checked():
    rows = re.findall(r"^\| (?:ETH|HOTEL) \|.*$", (ROOT / "README.md").read_text(), re.MULTILINE)
    assert len(rows) == len(HEADLINE) == len(paper_pairs()) // 2


#: issue 30's drifted numbers, each put back into its quote (the fourth, README's "p ≥ 0.15",
#: was an inequality the smallest p, 0.146, breaks; its quote now gives the range)
DRIFTED = [
    ("seeds 0 / 1 / 2 of VLSTM CDF gave mean |ΔESV|", ("0.110", "0.195", "0.054", "0.141")),
    ("A paper cell took", ("3.2", "1.1", "29.6", "106", "8.2")),
    ("the training part's pedestrians", ("0.12", "0.61")),
]


@pytest.mark.skipif(not TABLES.is_dir(), reason="no committed fidelity report")
@pytest.mark.parametrize(("marker", "numbers"), DRIFTED, ids=[d[0][:24] for d in DRIFTED])
def test_a_drifted_number_fails_its_check(marker, numbers):
    (quote,) = [q for q in QUOTES if marker in q.text]
    text = quote.text.format(*numbers)
    assert "quotes" in (mismatch(quote, " ".join(text.split())) or "")
    assert as_quoted(-0.011, "+0.011") == "-0.011"  # a sign flip is a drift too


RECORD = ROOT / "results" / "fidelity"


@cache
def planned_cells() -> tuple[tuple[str, str, str, str, bool], ...]:
    """(architecture, loss, seed, commit, whether its ``plan/episodes.csv`` has
    ``region_coverage``) of every planned record (the unplanned ones have no episodes)."""
    out = []
    for path in sorted(RECORD.glob("*/record.json")):
        record = json.loads(path.read_text())
        episodes = path.parent / record["files_dir"] / "plan" / "episodes.csv"
        if episodes.is_file():
            arch, loss = path.parent.name.split("-")[:2]
            seed = next(o for o in record["overrides"] if o.startswith("seed=")).split("=")[1]
            commit = record["provenance"]["git_commit"]
            has = "region_coverage" in episodes.open().readline().rstrip().split(",")
            out.append((arch, loss, seed, commit, has))
    return tuple(out)


def cells_without_region_coverage() -> list[tuple[str, ...]]:
    return [cell[:4] for cell in planned_cells() if not cell[4]]


@pytest.mark.skipif(not RECORD.is_dir(), reason="no committed fidelity record")
def test_the_loop_coverage_units_are_the_planned_cells_with_region_coverage():
    """docs/fidelity.md's reason why the loop coverage's rows have fewer units: the seed-0
    cells planned at c03854d have no ``region_coverage``; every other unit is there."""
    lacking = cells_without_region_coverage()
    assert {(seed, commit[:7]) for _, _, seed, commit in lacking} == {("0", "c03854d")}
    rows = table("noise_tests").query("comparison.str.contains('loop coverage')")
    rows = rows[rows["dataset"].isna()]  # pooled over datasets
    assert len(rows) == 8
    for row in rows.itertuples():
        arch = row.comparison.split(":")[0]
        loss = "cdf" if "*" in row.comparison else "nll"
        covered = [c for c in planned_cells() if c[:2] == (arch, loss) and c[4]]
        assert row.units == len(covered), row.comparison


# docs/conformal.md: why the loop covers less than the test windows
SPLIT_CSV = ROOT / "docs" / "tables" / "loop_coverage_split.csv"


def split_value(dataset: str, predictor: str, method: str, split: str, group: str) -> float:
    """A coverage of ``docs/tables/loop_coverage_split.csv`` (written by ``python
    benchmarks/online_study.py --split ... --out <it>``)."""
    t = pd.read_csv(SPLIT_CSV, dtype={"group": str})
    row = t[
        (t["dataset"] == dataset)
        & (t["predictor"] == predictor)
        & (t["method"] == method)
        & (t["split"] == split)
        & (t["group"] == group)
    ]
    return row["coverage"].item()


def padded_shares() -> tuple[float, float]:
    t = pd.read_csv(SPLIT_CSV, dtype={"group": str}).query("group == 'padded'")["share"]
    return 100 * t.min(), 100 * t.max()


SSTGCNN, CV, NONE = "social_stgcnn", "constant_velocity", "none"
SKIP, ACI = "none, short histories skipped", "aci_horizon (dataset)"
SPLIT_QUOTES = [
    Quote(
        "docs/conformal.md",
        "hardly changes with the distance (HOTEL: {} within 2 m, {} beyond 5 m)",
        lambda: tuple(split_value("hotel", CV, NONE, "distance", g) for g in ("<2 m", ">=5 m")),
    ),
    Quote(
        "docs/conformal.md",
        "the nearest regions cover more (HOTEL: {} within 2 m, {} beyond 5 m)",
        lambda: tuple(
            split_value("hotel", SSTGCNN, NONE, "distance", g) for g in ("<2 m", ">=5 m")
        ),
    ),
    Quote(
        "docs/conformal.md",
        "(HOTEL: {} in the loop against {} offline",
        lambda: (
            split_value("hotel", SSTGCNN, NONE, "tau", "01"),
            split_value("hotel", SSTGCNN, NONE, "offline", "01"),
        ),
    ),
    Quote(
        "docs/conformal.md",
        "Padded pedestrians are {}–{} % of the loop's checks, and the trained model covers them "
        "at {} (HOTEL) and {} (ETH)",
        lambda: (
            *padded_shares(),
            *(split_value(d, SSTGCNN, NONE, "history", "padded") for d in ("hotel", "eth")),
        ),
    ),
    Quote(
        "docs/conformal.md",
        "cover {} in the loop against {} offline, so history and complete futures explain the "
        "whole gap (loop {})",
        lambda: (
            split_value("eth", SSTGCNN, NONE, "window", "test-window"),
            split_value("eth", SSTGCNN, NONE, "offline", "all"),
            split_value("eth", SSTGCNN, NONE, "all", "all"),
        ),
    ),
    Quote(
        "docs/conformal.md",
        "On HOTEL they cover {} against {}, so a part is left. Padded neighbours also lower the "
        "full-history pedestrians' coverage through the social graph: skipping them raises it "
        "from {} to {}, and the test-window checks from {} to {}.",
        lambda: (
            split_value("hotel", SSTGCNN, NONE, "window", "test-window"),
            split_value("hotel", SSTGCNN, NONE, "offline", "all"),
            split_value("hotel", SSTGCNN, NONE, "history", "full"),
            split_value("hotel", SSTGCNN, SKIP, "history", "full"),
            split_value("hotel", SSTGCNN, NONE, "window", "test-window"),
            split_value("hotel", SSTGCNN, SKIP, "window", "test-window"),
        ),
    ),
    Quote(
        "docs/conformal.md",
        "We have not pinned down the rest ({} against {}).",
        lambda: (
            split_value("hotel", SSTGCNN, SKIP, "window", "test-window"),
            split_value("hotel", SSTGCNN, NONE, "offline", "all"),
        ),
    ),
    Quote(
        "docs/conformal.md",
        "its full-history checks cover {} and {} (HOTEL) with or without the padded neighbours",
        lambda: tuple(split_value("hotel", CV, m, "history", "full") for m in (NONE, SKIP)),
    ),
    Quote(
        "docs/conformal.md",
        "brings the average to {} (HOTEL) and {} (ETH). It does so by over-covering full "
        "histories ({}) while padded ones stay at {}.",
        lambda: (
            split_value("hotel", SSTGCNN, ACI, "all", "all"),
            split_value("eth", SSTGCNN, ACI, "all", "all"),
            split_value("hotel", SSTGCNN, ACI, "history", "full"),
            split_value("hotel", SSTGCNN, ACI, "history", "padded"),
        ),
    ),
]


ONLINE_CSV = ROOT / "docs" / "tables" / "online_cv.csv"


def online_value(protocol: str, dataset: str, method: str, column: str) -> float:
    """A number of ``docs/tables/online_cv.csv`` (``python benchmarks/online_study.py eth
    hotel --protocol paper strict --out <it>``)."""
    t = pd.read_csv(ONLINE_CSV)
    row = t[(t["protocol"] == protocol) & (t["dataset"] == dataset) & (t["method"] == method)]
    return row[column].item()


def _coverage(protocol: str, dataset: str, method: str) -> float:
    return online_value(protocol, dataset, method, "loop_coverage")


CAP_CSV = ROOT / "docs" / "tables" / "online_cap.csv"


def cap_rows(cap: float, levels: str = "step") -> pd.DataFrame:
    """The rows of ``docs/tables/online_cap.csv`` at one largest scale and ``levels`` (``python
    benchmarks/online_study.py eth hotel --caps 25 400 --levels step history ... --out <it>``)."""
    t = pd.read_csv(CAP_CSV)
    return t[(t["scale_max"] == cap) & (t["levels"] == levels)]


def on_target(cap: float, levels: str = "step") -> tuple[int, float, float]:
    g = cap_rows(cap, levels)
    return (
        int(((g["coverage"] - 0.8).abs() <= 0.05).sum()),
        g["coverage"].min(),
        g["coverage"].max(),
    )


CAP_QUOTES = [
    Quote(
        "docs/conformal.md",
        "Under 25, {} of 8 checkpoints come within 0.80 ± 0.05 (loop coverage {}–{}). Under 400 "
        "all {} do ({}–{}).",
        lambda: (*on_target(25.0), *on_target(400.0)),
    ),
    Quote(
        "docs/conformal.md",
        "They are {}–{} % of the checks. Under 25 they cover {}–{}, while the full histories "
        "cover {}–{}.",
        lambda: (
            100 * cap_rows(25.0)["padded_share"].min(),
            100 * cap_rows(25.0)["padded_share"].max(),
            cap_rows(25.0)["padded"].min(),
            cap_rows(25.0)["padded"].max(),
            cap_rows(25.0)["full_history"].min(),
            cap_rows(25.0)["full_history"].max(),
        ),
    ),
    Quote(
        "README.md",
        "per-horizon ACI brings {} of the 8 seed-0 NLL checkpoints within 0.80 ± 0.05 in the loop "
        "under the default largest covariance scale (25), and all {} under 400 "
        "(`planning.sim.online_scale_max`), at a cost in SR ({} to {} on average)",
        lambda: (
            on_target(25.0)[0],
            on_target(400.0)[0],
            cap_rows(25.0)["SR"].mean(),
            cap_rows(400.0)["SR"].mean(),
        ),
    ),
    Quote(
        "docs/conformal.md",
        "Over the eight, SR falls from {} on average to {}",
        lambda: (cap_rows(25.0)["SR"].mean(), cap_rows(400.0)["SR"].mean()),
    ),
]


def uncalibrated() -> pd.DataFrame:
    """The cap table's rows of the checkpoints planned without online calibration."""
    t = pd.read_csv(CAP_CSV)
    return t[t["levels"] == "none"]


HISTORY_QUOTES = [
    Quote(
        "docs/conformal.md",
        "Under 400, by history, {} of 8 checkpoints come within 0.80 ± 0.05 ({}–{}).",
        lambda: on_target(400.0, "history"),
    ),
    Quote(
        "docs/conformal.md",
        "The padded histories cover {}–{}, and the full ones fall to {}–{}.",
        lambda: (
            cap_rows(400.0, "history")["padded"].min(),
            cap_rows(400.0, "history")["padded"].max(),
            cap_rows(400.0, "history")["full_history"].min(),
            cap_rows(400.0, "history")["full_history"].max(),
        ),
    ),
    Quote(
        "docs/conformal.md",
        "SR is {} on average, against {} with one level per step under 400 and {} for the same "
        "checkpoints planned without online calibration (loop coverage {}–{}). Under 25, by "
        "history, SR is {} and {} of 8 are on target.",
        lambda: (
            cap_rows(400.0, "history")["SR"].mean(),
            cap_rows(400.0)["SR"].mean(),
            uncalibrated()["SR"].mean(),
            uncalibrated()["coverage"].min(),
            uncalibrated()["coverage"].max(),
            cap_rows(25.0, "history")["SR"].mean(),
            on_target(25.0, "history")[0],
        ),
    ),
    Quote(
        "docs/conformal.md",
        "Equal SR is not: SR falls from {} to {} at best.",
        lambda: (uncalibrated()["SR"].mean(), cap_rows(400.0, "history")["SR"].mean()),
    ),
    Quote(
        "README.md",
        "under 400 gives them those regions: {} of 8 on target at SR {}, against {} without online "
        "calibration",
        lambda: (
            on_target(400.0, "history")[0],
            cap_rows(400.0, "history")["SR"].mean(),
            uncalibrated()["SR"].mean(),
        ),
    ),
]


SPLIT_QUOTES += (
    CAP_QUOTES
    + HISTORY_QUOTES
    + [
        Quote(
            "docs/conformal.md",
            "neither ACI (paper protocol\n  {}) nor the tracker ({}) gets near 0.80",
            lambda: (
                _coverage("paper", "eth", "aci (episode)"),
                _coverage("paper", "eth", "quantile (episode)"),
            ),
        ),
        Quote(
            "docs/conformal.md",
            "{} on ETH\n  and {} on HOTEL (paper), {} and {} (strict)",
            lambda: tuple(
                _coverage(p, d, ACI) for p in ("paper", "strict") for d in ("eth", "hotel")
            ),
        ),
        Quote(
            "docs/conformal.md",
            "The tracker with memory** reaches {} on ETH and {} on HOTEL (paper)",
            lambda: tuple(_coverage("paper", d, "quantile (dataset)") for d in ("eth", "hotel")),
        ),
        Quote(
            "docs/conformal.md",
            "without online calibration HOTEL's SR falls from {}\n  to {} and its TR rises from {} "
            "to {}",
            lambda: (
                *(online_value(p, "hotel", NONE, "SR") for p in ("paper", "strict")),
                *(online_value(p, "hotel", NONE, "TR") for p in ("paper", "strict")),
            ),
        ),
    ]
)


@pytest.mark.parametrize("quote", SPLIT_QUOTES, ids=lambda q: q.text[:48])
def test_a_quoted_loop_coverage_split_is_its_csv(quote):
    assert mismatch(quote, normalised(quote.file)) is None


@pytest.mark.parametrize(
    "renderer, csv, rows",
    [
        ("online_markdown", "ONLINE_CSV", 24),  # 6 methods x 2 datasets x 2 protocols
        ("split_markdown", "SPLIT_CSV", 14),  # 7 rows per dataset
        ("cap_markdown", "CAP_CSV", 40),  # 4 checkpoints x 2 datasets x (1 + 2 levels x 2 caps)
    ],
)
def test_a_docs_table_of_online_study_is_rendered_from_its_csv(renderer, csv, rows):
    """Each table of ``benchmarks/online_study.py`` in docs/conformal.md is its ``--markdown``
    of the committed CSV: a heading, a rule and ``rows`` rows."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import online_study

    rendered = getattr(online_study, renderer)(pd.read_csv(globals()[csv]))
    assert rendered in (ROOT / "docs" / "conformal.md").read_text(encoding="utf-8")
    assert rendered.count("\n") == 1 + rows
