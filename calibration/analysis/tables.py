"""The paper's result tables (II, III, IV, appendix) from the usable runs, and ours vs the paper's.

Cells are kept long, keyed like the paper's CSVs (``paper/*.csv``): table, setting, dataset,
architecture, loss, metric (the paper's metric names). Per cell: ``mean`` over seeds, ``std``
over seeds (NaN for one seed), ``n_seeds`` and the ``run_ids``. The planning ``*_pm`` metrics
are standard errors over episodes; over seeds they combine as the standard error of the seed
average, √(Σ se²) / n. The AVE row is the mean of the four datasets' means; its std is over
the seeds that have every dataset. ``setting`` uses the split names (the paper's
``out_of_distribution`` is our ``leave_one_out``).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from calibration.analysis.runs import source_run
from calibration.core import registry
from calibration.core.budget import FULL as FULL_BUDGET
from calibration.planning.config import metric_prefix

PAPER_DIR = Path(__file__).resolve().parent / "paper"
IN_DIST, LOO = "in_distribution", "leave_one_out"
DATASETS = ("eth", "hotel", "zara", "univ")
ARCHS = ("vlstm", "slstm", "social_stgcnn", "dstigcn")
KEYS = ["table", "setting", "dataset", "architecture", "loss", "metric"]
CELL_COLUMNS = [*KEYS, "mean", "std", "n_seeds", "run_ids", "budget"]
ARCH_LABEL = {
    "vlstm": "VLSTM",
    "slstm": "SLSTM",
    "social_stgcnn": "Social-STGCNN",
    "dstigcn": "DSTIGCN",
}
LOSS_SUFFIX = {
    "nll": "",
    "mhd": "+MHD",
    "cdf": "*",
    "cdf_level": "* (level grid)",
    "nll+scale": " + scaling",
    "nll+scale_per_step": " + per-step scaling",
    "nll+isotonic": " + isotonic",
    "nll+conformal": " + conformal",
    "nll+aci": " + ACI",
    "cdf+aci": "* + ACI",
    "nll+aci_horizon-dataset": " + per-horizon ACI (memory)",
    "cdf+aci_horizon-dataset": "* + per-horizon ACI (memory)",
    "nll+quantile-dataset": " + quantile tracker (memory)",
    "cdf+quantile-dataset": "* + quantile tracker (memory)",
    "nll+ensemble": " ensemble",
}
#: Beyond the paper: NLL recalibrated after training (no training) and the level-grid CDF loss.
RECALIBRATION_LOSSES = ("nll", "nll+scale", "nll+isotonic", "nll+conformal", "cdf", "cdf_level")
#: Calibration in training, after it and in the planner's loop (no training, no scoring:
#: ACI restarting each episode, per-horizon ACI and the quantile tracker with memory across
#: episodes, ``study.online``), side by side (both protocols).
ONLINE_METHODS = (
    *("nll", "nll+scale", "nll+conformal", "nll+aci", "nll+aci_horizon-dataset"),
    *("nll+quantile-dataset", "cdf", "cdf+aci", "cdf+aci_horizon-dataset", "cdf+quantile-dataset"),
)
#: Table III's rows (either protocol): NLL, NLL + scaling (beyond the paper), CDF.
TABLE3_METHODS = tuple((a, loss) for a in ARCHS for loss in ("nll", "nll+scale", "cdf"))
#: The NLL seeds of a cell as one moment-matched ensemble, beside one seed's rows.
ENSEMBLE_METHODS = ("nll", "nll+scale", "nll+ensemble", "cdf")
#: The rows the study plans under both protocols (Table III's, ``tp_online``'s, the ensemble's).
BOTH_PROTOCOL_ROWS = (
    frozenset(loss for _, loss in TABLE3_METHODS) | set(ONLINE_METHODS) | set(ENSEMBLE_METHODS)
)
DATASET_LABEL = {"eth": "ETH", "hotel": "HOTEL", "zara": "ZARA", "univ": "UNIV", "ave": "AVE"}
SETTING_LABEL = {IN_DIST: "In-distribution", LOO: "Leave-one-out"}
MISSING = "--"

#: the paper's metric name → the MLflow key it is read from (``calibration.core.registry``)
METRICS = {name: metric.key for name, metric in registry.BY_PAPER.items()}
#: The planning metrics under the strict protocol: ``strict_<name>`` from ``plan_strict/…``.
PLANNING_METRICS = [m for m, metric in registry.BY_PAPER.items() if metric.group == "plan"]
METRICS |= {
    f"strict_{m}": f"{metric_prefix('strict')}/{registry.BY_PAPER[m].name}"
    for m in PLANNING_METRICS
}
STANDARD_ERRORS = {m for m in METRICS if m.endswith("_pm")}


@dataclass(frozen=True)
class Column:
    """One printed column: its metric, LaTeX and markdown headers, which value is best
    (``lower``, ``higher`` or ``zero`` = closest to zero), digits, and its ± metric if any."""

    metric: str
    latex: str
    text: str
    better: str = "lower"
    digits: int = 2
    pm: str | None = None


COLUMNS = {
    c.metric: c
    for c in (
        Column("ADE", "ADE", "ADE"),
        Column("FDE", "FDE", "FDE"),
        Column("bon_ADE", r"$\overline{\mathrm{ADE}}$", "BoN ADE"),
        Column("bon_FDE", r"$\overline{\mathrm{FDE}}$", "BoN FDE"),
        *(
            Column(f"dESV{k}", rf"$\Delta\mathrm{{ESV}}_{k}$", f"ΔESV{k}", "zero", 3)
            for k in (1, 2, 3)
        ),
        Column("mean_abs_dESV", r"$\overline{|\Delta\mathrm{ESV}|}$", r"mean \|ΔESV\|", digits=3),
        Column("SR", "SR", "SR", "higher"),
        Column("CR", "CR", "CR"),
        Column("TR", "TR", "TR"),
        Column("nav_time_mean", "Nav. time [s]", "nav. time [s]", pm="nav_time_pm"),
        Column("path_len_mean", "Path len. [m]", "path len. [m]", pm="path_len_pm"),
        Column("intr_ratio_mean", r"Intr. ratio [\%]", "intr. ratio [%]", pm="intr_ratio_pm"),
        Column(
            "min_intr_dist_mean",
            "Min. intr. dist. [m]",
            "min. intr. dist. [m]",
            "higher",
            pm="min_intr_dist_pm",
        ),
        # beyond the paper: the share of predicted positions inside the planned region; its
        # target is 1 − p_col, so no value is "best" (none bold)
        Column("coverage", "Cov.", "coverage", "none", 3),
    )
}
COLUMNS |= {
    f"strict_{c.metric}": dataclasses.replace(
        c, metric=f"strict_{c.metric}", pm=c.pm and f"strict_{c.pm}"
    )
    for c in list(COLUMNS.values())
    if c.metric in PLANNING_METRICS
}


@dataclass(frozen=True)
class TableSpec:
    """Rows: datasets (+ AVE) × ``methods`` (architecture, loss); columns: ``settings`` ×
    ``columns``. Bold marks the best method of each (setting, dataset, architecture).
    ``extra`` metrics go into the table's CSV only."""

    name: str
    title: str
    methods: tuple[tuple[str, str], ...]
    columns: tuple[str, ...]
    settings: tuple[str, ...] = (IN_DIST,)
    average: bool = True
    datasets: tuple[str, ...] = DATASETS
    extra: tuple[str, ...] = ()
    in_paper: bool = True  # the paper prints it (``paper/<name>.csv``)
    opt_in: bool = False  # only in a report whose profile names it (``report.add_tables``)

    @property
    def metrics(self) -> list[str]:
        """The printed metrics, their ± metrics and the CSV-only ones."""
        pms = (COLUMNS[c].pm for c in self.columns if COLUMNS[c].pm)
        return [*self.columns, *pms, *self.extra]

    @property
    def rows(self) -> tuple[str, ...]:
        """The datasets of the rows, with ``ave`` last when the table has an AVE row."""
        return (*self.datasets, "ave") if self.average else self.datasets


TRAJECTORY = ("ADE", "FDE", "dESV1", "dESV2", "dESV3", "mean_abs_dESV")
PLANNING = (
    "SR",
    "CR",
    "TR",
    "nav_time_mean",
    "path_len_mean",
    "intr_ratio_mean",
    "min_intr_dist_mean",
)
TABLES = {
    spec.name: spec
    for spec in (
        TableSpec(
            "tp_mhd",
            "Table II: SLSTM trained with NLL, NLL + MHD and the CDF loss",
            (("slstm", "nll"), ("slstm", "mhd"), ("slstm", "cdf")),
            TRAJECTORY,
        ),
        TableSpec(
            "tp_result",
            "Table III: trajectory prediction and uncertainty-aware MPC planning (protocol paper)",
            TABLE3_METHODS,
            ("ADE", "FDE", "mean_abs_dESV", *PLANNING),
            average=False,
            extra=("nav_steps_mean", "nav_steps_pm"),
        ),
        TableSpec(
            "tp_result_strict",
            "Table III under the strict protocol (continuous collision checks, episodes "
            "within their window)",
            TABLE3_METHODS,
            ("ADE", "FDE", "mean_abs_dESV", *(f"strict_{m}" for m in PLANNING)),
            average=False,
            extra=("strict_nav_steps_mean", "strict_nav_steps_pm"),
            in_paper=False,
        ),
        TableSpec(
            "tp_recal",
            "Calibration in training vs after training (beyond the paper)",
            tuple((a, loss) for a in ARCHS for loss in RECALIBRATION_LOSSES),
            ("mean_abs_dESV", "ADE", "SR", "CR"),
            in_paper=False,
        ),
        TableSpec(
            "tp_online",
            "Calibration in training, after training and in the planner's loop (beyond the "
            "paper; protocol paper, the strict protocol's numbers in the CSV)",
            tuple((a, loss) for a in ARCHS for loss in ONLINE_METHODS),
            ("SR", "CR", "TR", "coverage", "nav_time_mean", "intr_ratio_mean"),
            extra=tuple(
                f"strict_{m}"
                for m in ("SR", "CR", "TR", "coverage", "nav_time_mean", "intr_ratio_mean")
            ),
            in_paper=False,
        ),
        TableSpec(
            "tp_ensemble",
            "A deep ensemble of the NLL seeds beside one seed's NLL, NLL + scaling and CDF rows "
            "(beyond the paper; one ensemble per cell, so no spread over seeds: the others' "
            "mean over seeds; protocol paper, the strict protocol's numbers in the CSV)",
            tuple((a, loss) for a in ARCHS for loss in ENSEMBLE_METHODS),
            ("mean_abs_dESV", "ADE", "SR", "CR", "TR", "coverage"),
            extra=tuple(f"strict_{m}" for m in ("SR", "CR", "TR", "coverage")),
            in_paper=False,
            opt_in=True,
        ),
        TableSpec(
            "tp_ood",
            "Table IV: DSTIGCN under in-distribution and leave-one-out training",
            (("dstigcn", "nll"), ("dstigcn", "cdf")),
            ("ADE", "FDE", "mean_abs_dESV"),
            settings=(IN_DIST, LOO),
        ),
        *(
            TableSpec(
                f"appendix_{a}",
                f"Appendix: trajectory prediction of {ARCH_LABEL[a]}",
                ((a, "nll"), (a, "cdf")),
                ("ADE", "FDE", "bon_ADE", "bon_FDE", "dESV1", "dESV2", "dESV3", "mean_abs_dESV"),
            )
            for a in ARCHS
        ),
    )
}


class MissingCellsError(ValueError):
    """Tables lack cells; ``missing`` maps each table to its missing cells."""

    def __init__(self, missing: dict[str, list[str]]):
        self.missing = missing
        listed = "; ".join(f"{t}: {', '.join(cells)}" for t, cells in missing.items())
        super().__init__(
            f"{sum(map(len, missing.values()))} table cell(s) lack a usable run or a metric, so "
            f"no table was written: {listed}. Run those cells (`make reproduce`) or pass "
            f"allow_missing=true to mark them {MISSING}."
        )


def method_label(arch: str, loss: str) -> str:
    return ARCH_LABEL[arch] + LOSS_SUFFIX[loss]


def run_values(runs: pd.DataFrame, metrics: Mapping[str, str] = METRICS) -> pd.DataFrame:
    """One row per (usable run, metric) with a finite value: setting, dataset, architecture,
    loss, seed, run_id, epoch_budget (``full`` or ``<epochs>/<model's epochs>``), metric, value.
    ``metrics``: metric name → the runs' column that holds it."""
    ids = ["setting", "dataset", "architecture", "loss", "seed", "run_id", "epoch_budget"]
    frame = runs.rename(columns={"arch": "architecture", "split": "setting"})
    frame = frame.assign(run_id=[source_run(row) for _, row in frame.iterrows()])
    budget = frame["epoch_budget"] if "epoch_budget" in frame else pd.Series(index=frame.index)
    frame = frame.assign(epoch_budget=budget.fillna(FULL_BUDGET))
    keys = [key for key in metrics.values() if key in frame]
    long = frame.melt(id_vars=ids, value_vars=keys, var_name="key", value_name="value")
    long["value"] = pd.to_numeric(long["value"], errors="coerce")
    long["metric"] = long.pop("key").map({key: m for m, key in metrics.items()})
    return long[np.isfinite(long["value"])].reset_index(drop=True)


def _budgets(budgets: pd.Series) -> str:
    """The distinct epoch budgets of a cell's runs (``;``-joined), empty where all ran full."""
    return ";".join(
        sorted({b for part in budgets for b in str(part).split(";")} - {FULL_BUDGET, ""})
    )


def _aggregate(values: pd.DataFrame) -> pd.DataFrame:
    """Per (setting, dataset, architecture, loss, metric): mean, std, n_seeds, run_ids, budget
    (the epoch budgets of its runs, empty where all trained their full epochs)."""
    group = ["setting", "dataset", "architecture", "loss", "metric"]
    grouped = values.assign(square=values["value"] ** 2).groupby(group, sort=False)
    cells = grouped.agg(
        mean=("value", "mean"),
        std=("value", "std"),
        n_seeds=("value", "size"),
        square=("square", "sum"),
        run_ids=("run_id", lambda ids: ";".join(sorted(ids))),
        budget=("epoch_budget", _budgets),
    ).reset_index()
    se = cells["metric"].isin(STANDARD_ERRORS)
    cells.loc[se, "mean"] = np.sqrt(cells.loc[se, "square"]) / cells.loc[se, "n_seeds"]
    cells.loc[se, "std"] = math.nan
    return cells.drop(columns="square")


def _average(values: pd.DataFrame, cells: pd.DataFrame, n_datasets: int) -> pd.DataFrame:
    """AVE cells: the mean over the datasets, where all are there (no ± metrics)."""
    group = ["setting", "architecture", "loss", "metric"]
    cells = cells[~cells["metric"].isin(STANDARD_ERRORS)]
    full = cells.groupby(group).filter(lambda g: g["dataset"].nunique() == n_datasets)
    if full.empty:
        return full
    ave = (
        full.groupby(group)
        .agg(
            mean=("mean", "mean"),
            n_seeds=("n_seeds", "min"),
            run_ids=("run_ids", ";".join),
            budget=("budget", _budgets),
        )
        .reset_index()
    )
    per_seed = values.groupby([*group, "seed"]).agg(
        value=("value", "mean"), datasets=("dataset", "nunique")
    )
    per_seed = per_seed[per_seed["datasets"] == n_datasets]
    std = per_seed.groupby(group)["value"].std().rename("std")
    return ave.join(std, on=group).assign(dataset="ave")


def table_cells(values: pd.DataFrame, spec: TableSpec) -> pd.DataFrame:
    """The cells of ``spec`` (``CELL_COLUMNS``) from :func:`run_values` rows."""
    methods = pd.MultiIndex.from_frame(values[["architecture", "loss"]]).isin(spec.methods)
    values = values[
        methods
        & values["setting"].isin(spec.settings)
        & values["dataset"].isin(spec.datasets)
        & values["metric"].isin(spec.metrics)
    ]
    cells = _aggregate(values)
    if spec.average:
        cells = pd.concat([cells, _average(values, cells, len(spec.datasets))], ignore_index=True)
    order = {
        "setting": spec.settings,
        "dataset": spec.rows,
        "architecture": dict(spec.methods),
        "loss": dict.fromkeys(loss for _, loss in spec.methods),
        "metric": spec.metrics,
    }
    rank = {column: {v: i for i, v in enumerate(items)} for column, items in order.items()}
    cells = cells.sort_values(list(order), key=lambda col: col.map(rank[col.name]))
    return cells.assign(table=spec.name).reindex(columns=CELL_COLUMNS).reset_index(drop=True)


def _keys(cells: pd.DataFrame):
    """(setting, dataset, architecture, loss, metric) of each cell."""
    return zip(
        cells["setting"],
        cells["dataset"],
        cells["architecture"],
        cells["loss"],
        cells["metric"],
        strict=True,
    )


def _lookup(cells: pd.DataFrame) -> dict[tuple, tuple[float, float]]:
    return dict(zip(_keys(cells), zip(cells["mean"], cells["std"], strict=True), strict=True))


#: Planning statistics undefined by construction (no successful / no intruding episode):
#: printed as gaps, never a reason to refuse a table whose run exists.
UNDEFINED_OK = frozenset(m for m, key in METRICS.items() if registry.metric(key).may_be_undefined)


def missing_cells(cells: pd.DataFrame, spec: TableSpec) -> list[str]:
    """``dataset/arch/loss [setting] (what is missing)`` for every cell without a value."""
    have = {k for k, (mean, _) in _lookup(cells).items() if np.isfinite(mean)}
    cells_with_values = {k[:4] for k in have}
    missing = []
    for setting, dataset, (arch, loss) in itertools.product(
        spec.settings, spec.datasets, spec.methods
    ):
        cell = (setting, dataset, arch, loss)
        lacking = [
            m
            for m in spec.columns
            if (*cell, m) not in have and not (m in UNDEFINED_OK and cell in cells_with_values)
        ]
        if lacking:
            where = f" {setting}" if len(spec.settings) > 1 else ""
            what = (
                f"no {', '.join(lacking)}"
                if (setting, dataset, arch, loss) in cells_with_values
                else "no usable run"
            )
            missing.append(f"{dataset}/{arch}/{loss}{where} ({what})")
    return missing


def check_complete(cells: pd.DataFrame, spec: TableSpec) -> None:
    """Raise :class:`MissingCellsError` naming the cells ``spec`` lacks."""
    missing = missing_cells(cells, spec)
    if missing:
        raise MissingCellsError({spec.name: missing})


def _number(value: float, digits: int) -> str:
    return f"{round(value, digits) + 0.0:.{digits}f}"


def _display(cells: pd.DataFrame, spec: TableSpec, latex: bool) -> tuple[pd.DataFrame, np.ndarray]:
    """The printed strings (rows × columns) and where they are bold."""
    stat, pm = _lookup(cells), r"$\pm$" if latex else "±"
    budgeted = {
        key[:4]
        for key, budget in zip(_keys(cells), cells["budget"].fillna(""), strict=True)
        if budget
    }
    flag = r"$^\dagger$" if latex else "†"  # as in notes()
    cols = [(s, COLUMNS[c]) for s in spec.settings for c in spec.columns]
    text, score = [], []
    for dataset, (arch, loss) in itertools.product(spec.rows, spec.methods):
        row_text, row_score = [], []
        for setting, col in cols:
            mean, std = stat.get((setting, dataset, arch, loss, col.metric), (math.nan, math.nan))
            if col.pm:
                std = stat.get((setting, dataset, arch, loss, col.pm), (math.nan, math.nan))[0]
            if not np.isfinite(mean):
                row_text.append(MISSING)
                row_score.append(math.nan)
                continue
            shown = _number(mean, col.digits)
            spread = f" {pm} {_number(std, col.digits)}" if np.isfinite(std) else ""
            budget = flag if (setting, dataset, arch, loss) in budgeted else ""
            row_text.append(shown + spread + budget)
            value = float(shown)  # ties as printed, like the paper's bold
            score_of = {"lower": value, "higher": -value, "zero": abs(value), "none": math.nan}
            row_score.append(score_of[col.better])
        text.append(row_text)
        score.append(row_score)
    # Best of each group (same dataset and architecture, one row per loss), on printed values.
    score = np.array(score).reshape(len(spec.rows), len(spec.methods), len(cols))
    best = np.zeros(score.shape, dtype=bool)
    for arch in dict(spec.methods):
        members = [i for i, (a, _) in enumerate(spec.methods) if a == arch]
        block = score[:, members]
        low = np.where(np.isfinite(block), block, np.inf).min(axis=1, keepdims=True)
        enough = np.isfinite(block).sum(axis=1, keepdims=True) >= 2
        best[:, members] = enough & (block == low)
    index = pd.MultiIndex.from_tuples(
        [(DATASET_LABEL[d], method_label(a, lo)) for d in spec.rows for a, lo in spec.methods]
    )
    header = [col.latex if latex else col.text for _, col in cols]
    columns = (
        pd.MultiIndex.from_arrays([[SETTING_LABEL[s] for s, _ in cols], header])
        if len(spec.settings) > 1
        else pd.Index(header)
    )
    return pd.DataFrame(text, index=index, columns=columns), best.reshape(len(text), len(cols))


def notes(latex: bool, budget: bool = False) -> str:
    """What bold, * and ± mean (and †, where a cell is on an epoch ``budget``)."""
    pm, desv = (r"$\pm$", r"$\Delta$ESV") if latex else ("±", "ΔESV")
    dagger = r"$^\dagger$" if latex else "†"
    return (
        f"* = trained with the CDF loss. Bold: best of each architecture's group (lower "
        f"errors, {desv} closer to zero, higher SR and min. intrusion distance, lower "
        f"rest). {pm}: std over seeds where there are several; for planning, the standard "
        f"error over episodes. {MISSING}: no usable run, or undefined (navigation time and "
        f"path length without a success, intrusion distance without an intrusion)."
    ) + (
        f" {dagger}: trained on an epoch budget, fewer epochs than the model's own (run tag "
        "epoch_budget)."
        if budget
        else ""
    )


def on_budget(cells: pd.DataFrame) -> bool:
    """Whether any cell trained on an epoch budget."""
    return bool(cells["budget"].fillna("").astype(bool).any())


def render_latex(cells: pd.DataFrame, spec: TableSpec, allow_missing: bool = False) -> str:
    """The table as a booktabs ``table`` environment (labels escaped)."""
    if not allow_missing:
        check_complete(cells, spec)
    text, best = _display(cells, spec, latex=True)
    styler = text.style.apply(
        lambda _: np.where(best, "textbf:--rwrap;", ""), axis=None
    ).format_index(escape="latex", axis=0)
    width, wide = 2 + text.shape[1], text.shape[1] > 6
    if wide:  # full width and small type, as in the paper
        styler.set_table_styles(
            [
                {"selector": "scriptsize", "props": ":;"},
                {"selector": "setlength", "props": r":{\tabcolsep}{3pt};"},
            ]
        )
    latex = styler.to_latex(
        hrules=True,
        clines="skip-last;data",
        multirow_align="naive",  # label on the group's first row: no multirow package
        multicol_align="c",
        column_format="ll" + "c" * text.shape[1],
        position="htbp",
        position_float="centering",
        environment="table*" if wide else None,
        caption=f"{spec.title}. {notes(latex=True, budget=on_budget(cells))}",
        label=f"tab:{spec.name}",
    )
    rule = f"\\cline{{1-{width}}}\n"
    return latex.replace(rule + "\\bottomrule", "\\bottomrule").replace(rule, "\\midrule\n")


def render_markdown(cells: pd.DataFrame, spec: TableSpec, allow_missing: bool = False) -> str:
    """The table as a GitHub markdown table (bold as ``**…**``)."""
    if not allow_missing:
        check_complete(cells, spec)
    text, best = _display(cells, spec, latex=False)
    header = [" ".join(c) if isinstance(c, tuple) else c for c in text.columns]
    lines = [
        "| Dataset | Method | " + " | ".join(header) + " |",
        "|---|---|" + "---:|" * len(header),
    ]
    for (dataset, method), row, bold in zip(text.index, text.to_numpy(), best, strict=True):
        shown = [f"**{t}**" if b else t for t, b in zip(row, bold, strict=True)]
        lines.append(f"| {dataset} | {method} | " + " | ".join(shown) + " |")
    return "\n".join(lines) + "\n"


def paper_values(tables=TABLES) -> pd.DataFrame:
    """The paper's printed numbers: ``KEYS`` + ``paper`` (float) + ``paper_note``."""
    frames = []
    for name in (name for name, spec in tables.items() if spec.in_paper):
        frame = pd.read_csv(PAPER_DIR / f"{name}.csv", dtype={"note": str}, keep_default_na=False)
        if "setting" not in frame:
            frame["setting"] = IN_DIST
        frame["setting"] = frame["setting"].replace({"out_of_distribution": LOO})
        frames.append(frame.rename(columns={"value": "paper", "note": "paper_note"}))
    paper = pd.concat(frames, ignore_index=True)
    paper["paper"] = paper["paper"].astype(float)
    return paper[[*KEYS, "paper", "paper_note"]]


def compare(cells: pd.DataFrame, paper: pd.DataFrame) -> pd.DataFrame:
    """Every number of the paper beside ours (NaN where we have none) and ours − paper."""
    ours = cells[[*KEYS, "mean"]].rename(columns={"mean": "ours"})
    table = paper.merge(ours, on=KEYS, how="left", validate="one_to_one")
    table["difference"] = table["ours"] - table["paper"]
    return table[
        [
            "table",
            "dataset",
            "architecture",
            "loss",
            "setting",
            "metric",
            "paper",
            "ours",
            "difference",
            "paper_note",
        ]
    ]
