"""``write_report(cfg)``: MLflow runs → tables, ours vs the paper, figures and README."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from pathlib import Path

import pandas as pd

from calibration.analysis.choices import (
    gaps,
    paper_cells,
    profile_records,
    reading_rows,
    reading_summary,
    readings_headline,
    readings_markdown,
)
from calibration.analysis.claim_stats import claim_statistics
from calibration.analysis.coverage import coverage_markdown, region_coverage
from calibration.analysis.ensemble import ensemble_rows
from calibration.analysis.figures import write_figures
from calibration.analysis.history import val_history
from calibration.analysis.noise import (
    cell_spread,
    changed_verdicts,
    gap_values,
    paired_tests,
    verdicts_beyond,
    wall_times,
)
from calibration.analysis.paired import c2_sentences, c2_statistics, c2_unit_pairs
from calibration.analysis.provenance import store_name, write_text
from calibration.analysis.readme import check_claims, render_readme
from calibration.analysis.rescoring import (
    baselines,
    flag_cells,
    scoring_cells,
    scoring_headline,
    scoring_markdown,
    scoring_rows,
    scoring_summary,
    trained_runs,
)
from calibration.analysis.runs import load_runs
from calibration.analysis.shift import (
    part_speeds,
    shift_markdown,
    space_markdown,
    speed_calibration,
)
from calibration.analysis.tables import (
    DATASETS,
    TABLES,
    MissingCellsError,
    compare,
    missing_cells,
    paper_values,
    render_latex,
    render_markdown,
    run_values,
    table_cells,
)
from calibration.analysis.timeouts import cause_table, causes_markdown
from calibration.analysis.verdicts import beyond_markdown, headline, noise_markdown, paired_table
from calibration.core.config import compose_config
from calibration.planning.config import PlannerConfig, rule_in_force

log = logging.getLogger(__name__)


class _Collect(logging.Handler):
    """Keeps the report's log lines for ``report.log``."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.lines: list[str] = []
        self.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))

    def emit(self, record):
        self.lines.append(self.format(record))


def write_report(cfg: Mapping, progress: list[str] | None = None) -> list[Path]:
    """Write the report of the runs ``cfg`` selects (``configs/report.yaml``); return the paths.

    Under ``<out_dir>``: ``tables/<table>.tex|csv``, ``tables/paper_comparison.csv``,
    ``tables/c2_paired.csv`` (claim C2 episode by episode), ``tables/claims_per_dataset.csv``
    (claims C1 and C3 by dataset over seeds; their tests are in ``noise_tests.csv``),
    ``tables/readings.csv``, ``readings_summary.csv`` and ``gaps.csv`` (the paper's open
    choices measured, :mod:`calibration.analysis.choices`),
    ``figures/fig{3..6}_*.pdf|png``, ``figures/val_desv_per_epoch.pdf|png`` (validation
    mean |ΔESV| per epoch), ``README.md`` and ``report.log``. Raises
    :class:`~calibration.analysis.runs.NoRunsError` when the query matches no run and
    :class:`~calibration.analysis.tables.MissingCellsError` (before writing anything) when
    a table lacks cells and ``allow_missing`` is false. ``progress``: markdown lines on what
    the study still lacks (``experiments.stages.stage_progress``), printed before the claims.
    """
    collect, logger = _Collect(), logging.getLogger("calibration.analysis")
    level = logger.level
    logger.addHandler(collect)
    logger.setLevel(min(logger.getEffectiveLevel(), logging.INFO))
    try:
        return _write(cfg, Path(cfg["out_dir"]), collect, progress or [])
    finally:
        logger.removeHandler(collect)
        logger.setLevel(level)


def _budgets(runs: pd.DataFrame) -> dict[tuple, str]:
    """(setting, dataset, arch, loss) → the epoch budget tag of the counted runs' cells."""
    keys = zip(runs["split"], runs["dataset"], runs["arch"], runs["loss"], strict=True)
    return dict(zip(keys, runs["epoch_budget"].fillna("full"), strict=True))


def scoped_tables(scope: Mapping) -> dict:
    """``TABLES`` as the profile's ``report`` block scopes them: only ``datasets`` (all four
    by default), without ``skip_tables``, with the opt-in tables it names in ``add_tables``."""
    keep = tuple(scope.get("datasets") or ())
    out = {}
    for name, spec in TABLES.items():
        skipped = name in (scope.get("skip_tables") or ())
        if skipped or (spec.opt_in and name not in (scope.get("add_tables") or ())):
            continue
        datasets = tuple(d for d in spec.datasets if d in keep) if keep else spec.datasets
        out[name] = dataclasses.replace(spec, datasets=datasets)
    return out


def noise_section(
    values, runs, rows, paper, cfg: Mapping, trained, pairs: dict, c2: pd.DataFrame, readings
) -> tuple[list[str], list[str], dict]:
    """The README's opening verdicts, its *Verdicts over seeds* and their tables
    (:mod:`calibration.analysis.noise`, :mod:`calibration.analysis.shift` where the data is on
    this machine); ``trained``: each run's chosen epoch and barely-trained flag; ``pairs`` /
    ``c2``: claim C2's episode pairs and their pooled statistics; ``readings``: the opening's
    lines on the readings."""
    scope = dict(cfg.get("report") or {})
    spread = flag_cells(cell_spread(values, paper), trained)
    coverage_rows = gap_values(values, runs, PlannerConfig.p_col)
    measured = pd.concat([values, coverage_rows], ignore_index=True)
    tests = paired_tests(measured, rows, pairs, c2)
    ensemble = ensemble_rows(runs)
    changed = (
        changed_verdicts(spread, Path(scope["compare_with"]))
        if scope.get("compare_with")
        else pd.DataFrame()
    )
    walls = wall_times(runs)
    base = tuple(scope.get("base_datasets") or ())
    added = sorted(set(values["dataset"]) - set(base), key=list(DATASETS).index) if base else []
    files = {
        "noise_wall": walls,
        "noise_cells": spread,
        "noise_tests": tests,
        "noise_ensemble": ensemble,
        "noise_changed": changed,
    }
    lines = noise_markdown(spread, tests, ensemble, changed, walls)
    if added:
        files["noise_datasets"] = verdicts_beyond(tests, measured, rows, pairs, base)
        lines += beyond_markdown(files["noise_datasets"], base, added)
    data_dir = Path(str(cfg["paths"]["data_dir"]))
    if (data_dir / "all_data").is_dir():
        datasets = tuple(sorted(set(runs["dataset"]) & {"eth", "hotel", "zara", "univ"}))
        cell = compose_config("train", ["split=in_distribution"])
        split = {"cut": cell.split.cut, "val_share": cell.split.val_share}
        split["min_peds"] = cell.windows.min_peds
        speeds = part_speeds(data_dir, datasets, split)
        calibration = speed_calibration(runs[runs["split"] == "in_distribution"], speeds)
        files |= {"noise_speeds": speeds, "noise_speed_calibration": calibration}
        lines += shift_markdown(speeds, calibration)
    else:
        lines += ["", f"(The split's shift is not measured: no ETH/UCY data at {data_dir}.)"]
    lines += space_markdown(rows) + paired_table(
        tests,
        "space",
        "Trained on positions against on displacements, paired per dataset over its seeds:",
    )
    return headline(spread, tests, readings), lines, files


def _write(cfg: Mapping, out: Path, collect: _Collect, progress: list[str]) -> list[Path]:
    runset = load_runs(
        str(cfg["paths"]["tracking_uri"]),
        cfg["paths"]["mlflow_experiment"],
        dict(cfg["profile"]),
        list(cfg.get("cell_overrides") or ()),
        rule_in_force(cfg["planning"]) if "planning" in cfg else None,
    )
    store = store_name(
        cfg["paths"]["results_dir"], cfg["profile"]["name"], runset.provenance.tracking_uri
    )
    prov = dataclasses.replace(runset.provenance, tracking_uri=store)
    log.info("%d runs matched %r, %d used", prov.matched, prov.query, prov.used)
    for r in runset.excluded.itertuples():
        log.warning("left out run %s (%s, %s): %s", r.run_id, r.run_name, r.cell, r.reason)
    values = run_values(runset.runs)
    scope = dict(cfg.get("report") or {})
    specs = scoped_tables(scope)
    cells = {name: table_cells(values, spec) for name, spec in specs.items()}
    missing = {
        name: holes for name, spec in specs.items() if (holes := missing_cells(cells[name], spec))
    }
    if missing and not (cfg["allow_missing"] or scope.get("allow_missing")):
        raise MissingCellsError(missing)
    for name, holes in missing.items():
        log.warning("table %s: %d cell(s) marked --: %s", name, len(holes), ", ".join(holes))

    paths = []
    for name, spec in specs.items():
        tex = render_latex(cells[name], spec, allow_missing=True)
        paths.append(write_text(out / "tables" / f"{name}.tex", tex, prov))
        markdown = f"# {spec.title}\n\n" + render_markdown(cells[name], spec, allow_missing=True)
        paths.append(write_text(out / "tables" / f"{name}.md", markdown, prov))
        paths.append(
            write_text(out / "tables" / f"{name}.csv", cells[name].to_csv(index=False), prov)
        )
    every_cell, paper = pd.concat(cells.values(), ignore_index=True), paper_values()
    comparison = compare(every_cell, paper)
    paths.append(
        write_text(out / "tables" / "paper_comparison.csv", comparison.to_csv(index=False), prov)
    )
    left_out = runset.excluded.to_csv(index=False)
    paths.append(write_text(out / "tables" / "runs_left_out.csv", left_out, prov))
    history = val_history(str(cfg["paths"]["tracking_uri"]), runset.runs)
    figures, skipped = write_figures(
        runset.runs, cells["tp_result"], cfg["figures"], out / "figures", prov, history
    )
    paths += figures
    claims = check_claims(
        every_cell,
        paper,
        cfg["claims"],
        tuple(scope.get("datasets") or DATASETS),
        tuple(scope.get("skip_tables") or ()),
    )
    for claim, ours, _ in claims:
        log.info("claim %r: %s (%s)", claim.text, ours.word, ours.told())
    summary = (
        f"Profile `{cfg['profile']['name']}`: {prov.used} of "
        f"{prov.matched} runs matched by `{prov.query}` in experiment "
        f"`{prov.experiment}` ({prov.tracking_uri}); report code at {prov.git_commit}."
        + (f" {line[0].upper()}{line[1:]}." if (line := prov.rule_line()) else "")
    )
    per_dataset = claim_statistics(values)
    paths.append(
        write_text(out / "tables" / "claims_per_dataset.csv", per_dataset.to_csv(index=False), prov)
    )
    pairs = c2_unit_pairs(runset.runs)
    c2 = c2_statistics(pairs)
    paths.append(write_text(out / "tables" / "c2_paired.csv", c2.to_csv(index=False), prov))
    for line in c2_sentences(c2):
        log.info("claim C2 paired: %s", line.removeprefix("- ").replace("**", ""))
    records = profile_records(
        str(cfg["paths"]["tracking_uri"]), prov.experiment, cfg["profile"]["name"]
    )
    rows = reading_rows(runset.runs, records, dict(cfg["profile"]), paper)
    summary_rows = reading_summary(rows)
    trained = trained_runs(runset.runs)
    gap = flag_cells(gaps(comparison, _budgets(runset.runs), rows), trained)
    scored = scoring_cells(scoring_rows(runset.runs, paper_cells(paper)))
    scoring = scoring_summary(scored)
    rescored = {
        "scoring_readings": scoring,
        "scoring_readings_cells": scored,
        "baselines": baselines(trained),
        "trained_runs": trained,
    }
    p_col = PlannerConfig.p_col
    coverage = region_coverage(runset.runs, p_col)
    paths.append(write_text(out / "tables" / "coverage.csv", coverage.to_csv(index=False), prov))
    timeouts = cause_table(runset.runs)
    tables = {"readings": rows, "readings_summary": summary_rows, "gaps": gap} | rescored
    tables["timeout_causes"] = timeouts
    for name, frame in tables.items():
        paths.append(write_text(out / "tables" / f"{name}.csv", frame.to_csv(index=False), prov))
    verdicts, opening = None, []
    readings = [
        line for line in (readings_headline(summary_rows), scoring_headline(scoring)) if line
    ]
    if values.groupby(["setting", "dataset", "architecture", "loss"])["seed"].nunique().max() > 1:
        opening, verdicts, noise_files = noise_section(
            values, runset.runs, rows, paper, cfg, trained, pairs, c2, readings
        )
        for name, frame in noise_files.items():
            paths.append(
                write_text(out / "tables" / f"{name}.csv", frame.to_csv(index=False), prov)
            )
    readme = render_readme(
        cells,
        runset.excluded,
        comparison,
        claims,
        figures,
        skipped,
        out,
        summary,
        c2,
        opening,
        readings_markdown(rows, summary_rows, gap)
        + scoring_markdown(scoring, rescored["baselines"], trained)
        + coverage_markdown(coverage, p_col)
        + causes_markdown(timeouts),
        verdicts,
        specs,
        progress,
    )
    paths.append(write_text(out / "README.md", readme, prov))
    log.info("wrote %d files under %s", len(paths) + 1, out)
    paths.append(write_text(out / "report.log", "\n".join(collect.lines) + "\n", prov))
    return paths
