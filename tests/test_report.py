"""Reports: tables from runs, exclusions through a real MLflow store, ours vs the paper, claims,
figures, and ``write_report`` / ``python -m calibration.report`` end to end."""

from __future__ import annotations

import logging
import math
import re
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from calibration.analysis import write_report
from calibration.analysis.figures import write_figures
from calibration.analysis.readme import check_claims
from calibration.analysis.runs import DefaultCells, NoRunsError, load_runs
from calibration.analysis.tables import (
    METRICS,
    TABLES,
    MissingCellsError,
    TableSpec,
    compare,
    paper_values,
    render_latex,
    render_markdown,
    run_values,
    table_cells,
)
from calibration.core.config import compose_config

SMALL = TableSpec(
    "small",
    "Small",
    (("vlstm", "nll"), ("vlstm", "cdf")),
    ("ADE", "dESV1"),
    datasets=("eth", "hotel"),
)
SMALL_LATEX = r"""\begin{table}[htbp]
\centering
\caption{Small. * = trained with the CDF loss. Bold: best of each architecture's group (lower errors, $\Delta$ESV closer to zero, higher SR and min. intrusion distance, lower rest). $\pm$: std over seeds where there are several; for planning, the standard error over episodes. --: no usable run, or undefined (navigation time and path length without a success, intrusion distance without an intrusion).}
\label{tab:small}
\begin{tabular}{llcc}
\toprule
 &  & ADE & $\Delta\mathrm{ESV}_1$ \\
\midrule
ETH & VLSTM & 1.10 $\pm$ 0.14 & -0.110 $\pm$ 0.014 \\
 & VLSTM* & \textbf{0.90} & \textbf{0.020} \\
\midrule
HOTEL & VLSTM & \textbf{0.50} & 0.050 \\
 & VLSTM* & 0.60 & \textbf{-0.010} \\
\midrule
AVE & VLSTM & 0.80 & -0.030 \\
 & VLSTM* & \textbf{0.75} & \textbf{0.005} \\
\bottomrule
\end{tabular}
\end{table}
"""  # noqa: E501


def small_runs(drop: str | None = None) -> pd.DataFrame:
    """Two seeds of eth/vlstm/nll, one of every other cell of ``SMALL``."""
    rows = [
        ("a", "eth", "nll", "0", 1.0, -0.10),
        ("b", "eth", "nll", "1", 1.2, -0.12),
        ("c", "eth", "cdf", "0", 0.9, 0.02),
        ("d", "hotel", "nll", "0", 0.5, 0.05),
        ("e", "hotel", "cdf", "0", 0.6, -0.01),
    ]
    return pd.DataFrame(
        [
            {
                "run_id": i,
                "arch": "vlstm",
                "loss": lo,
                "dataset": d,
                "split": "in_distribution",
                "seed": s,
                "test/ade": ade,
                "test/desv_1": desv,
            }
            for i, d, lo, s, ade, desv in rows
            if i != drop
        ]
    )


def paper_runs() -> pd.DataFrame:
    """One run per study cell carrying the paper's numbers (the first table's, for a cell
    printed twice; its planning numbers under both protocols)."""
    paper = paper_values()
    paper = paper[paper["dataset"] != "ave"].drop_duplicates(
        ["setting", "dataset", "architecture", "loss", "metric"]
    )
    rows = []
    for (setting, dataset, arch, loss), g in paper.groupby(
        ["setting", "dataset", "architecture", "loss"]
    ):
        rows.append(
            {
                "run_id": f"{arch}-{loss}-{dataset}-{setting}",
                "arch": arch,
                "loss": loss,
                "dataset": dataset,
                "split": setting,
                "seed": "0",
                **{METRICS[m]: v for m, v in zip(g["metric"], g["paper"], strict=True)},
                **{
                    METRICS[f"strict_{m}"]: v
                    for m, v in zip(g["metric"], g["paper"], strict=True)
                    if f"strict_{m}" in METRICS
                },
            }
        )
    return pd.DataFrame(rows)


def test_small_table_latex_exact_and_markdown():
    cells = table_cells(run_values(small_runs()), SMALL)
    assert render_latex(cells, SMALL) == SMALL_LATEX
    markdown = render_markdown(cells, SMALL)
    assert "| ETH | VLSTM* | **0.90** | **0.020** |" in markdown
    assert "| ETH | VLSTM | 1.10 ± 0.14 | -0.110 ± 0.014 |" in markdown


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed")
def test_tables_compile(tmp_path):
    values = run_values(paper_runs())
    tables = [render_latex(table_cells(run_values(small_runs()), SMALL), SMALL)]
    tables += [  # the rows beyond the paper have no numbers here: printed as --
        render_latex(table_cells(values, spec), spec, allow_missing=True)
        for spec in TABLES.values()
    ]
    (tmp_path / "t.tex").write_text(
        "\\documentclass{article}\\usepackage{booktabs}\n\\begin{document}\n"
        + "\\clearpage\n".join(tables)
        + "\\end{document}\n"
    )
    proc = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "t.tex"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout[-3000:]


def test_mean_std_over_seeds_and_combined_standard_error():
    cells = table_cells(run_values(small_runs()), SMALL).set_index(["dataset", "loss", "metric"])
    eth = cells.loc[("eth", "nll", "ADE")]
    assert eth["mean"] == pytest.approx(1.1) and eth["std"] == pytest.approx(math.sqrt(0.02))
    assert eth["n_seeds"] == 2 and eth["run_ids"] == "a;b"
    assert math.isnan(cells.loc[("eth", "cdf", "ADE"), "std"])
    # AVE: the mean of the dataset means; std only over seeds having every dataset (here one)
    assert cells.loc[("ave", "nll", "ADE"), "mean"] == pytest.approx(0.8)
    assert math.isnan(cells.loc[("ave", "nll", "ADE"), "std"])

    spec = TableSpec(
        "plan",
        "Plan",
        (("vlstm", "nll"),),
        ("nav_time_mean", "strict_SR"),
        average=False,
        datasets=("eth",),
        extra=("nav_steps_mean",),
    )
    runs = pd.DataFrame(
        [
            {
                "run_id": f"r{i}",
                "arch": "vlstm",
                "loss": "nll",
                "dataset": "eth",
                "split": "in_distribution",
                "seed": str(i),
                "plan/nav_time_s_mean": m,
                "plan/nav_time_s_se": se,
                "plan/nav_steps_mean": m / 0.4,
                "plan_strict/success_rate": sr,
            }
            for i, m, se, sr in ((0, 10.0, 0.3, 0.5), (1, 12.0, 0.4, 0.7))
        ]
    )
    plan = table_cells(run_values(runs), spec).set_index("metric")
    assert plan.loc["nav_time_mean", "mean"] == pytest.approx(11.0)  # seconds
    assert plan.loc["nav_time_pm", "mean"] == pytest.approx(0.25)  # √(0.3² + 0.4²) / 2
    assert plan.loc["nav_steps_mean", "mean"] == pytest.approx(27.5)  # kept in the CSV
    assert plan.loc["strict_SR", "mean"] == pytest.approx(0.6)  # from plan_strict/
    latex = render_latex(table_cells(run_values(runs), spec), spec)
    assert "11.00 $\\pm$ 0.25" in latex and "Nav. time [s]" in latex and "27.5" not in latex


def test_missing_cell_refused_or_marked():
    runs = small_runs(drop="e")
    runs.loc[runs["run_id"] == "d", "test/desv_1"] = np.nan
    cells = table_cells(run_values(runs), SMALL)
    with pytest.raises(MissingCellsError) as err:
        render_latex(cells, SMALL)
    assert err.value.missing == {
        "small": ["hotel/vlstm/nll (no dESV1)", "hotel/vlstm/cdf (no usable run)"]
    }
    assert "hotel/vlstm/cdf (no usable run)" in str(err.value)
    latex = render_latex(cells, SMALL, allow_missing=True)
    assert "HOTEL & VLSTM & 0.50 & -- \\\\\n & VLSTM* & -- & -- \\\\" in latex
    assert " & VLSTM* & -- & -- \\\\\n\\bottomrule" in latex  # no AVE without every dataset


def test_comparison_joins_paper_cells():
    runs = paper_runs()
    runs.loc[runs["run_id"] == "slstm-cdf-univ-in_distribution", "test/ade"] = 0.80
    values = run_values(runs)
    cells = pd.concat([table_cells(values, spec) for spec in TABLES.values()])
    table = compare(cells, paper_values())
    assert len(table) == len(paper_values()) and table["ours"].notna().all()
    row = table.set_index(["table", "dataset", "architecture", "loss", "setting", "metric"]).loc[
        ("tp_mhd", "univ", "slstm", "cdf", "in_distribution", "ADE")
    ]
    assert (row["paper"], row["ours"]) == (0.77, 0.80)
    assert row["difference"] == pytest.approx(0.03)
    loo = table[(table["table"] == "tp_ood") & (table["setting"] == "leave_one_out")]
    assert len(loo) == 30 and loo["ours"].notna().all()
    # Off by more than rounding: the changed ADE (printed in three tables) and the AVE cells
    # that the paper's README finds are not the mean of the four printed datasets.
    off = table[table["difference"].abs() > 0.0051]
    keys = ["table", "dataset", "architecture", "loss", "metric"]
    assert set(off[keys].itertuples(index=False, name=None)) == {
        *((t, "univ", "slstm", "cdf", "ADE") for t in ("tp_mhd", "tp_result", "appendix_slstm")),
        ("tp_ood", "ave", "dstigcn", "cdf", "FDE"),
        ("appendix_dstigcn", "ave", "dstigcn", "cdf", "FDE"),
        ("appendix_dstigcn", "ave", "dstigcn", "nll", "bon_ADE"),
        ("appendix_social_stgcnn", "ave", "social_stgcnn", "nll", "dESV2"),
        ("appendix_social_stgcnn", "ave", "social_stgcnn", "cdf", "dESV2"),
        ("appendix_social_stgcnn", "ave", "social_stgcnn", "cdf", "dESV3"),
    }


def test_claims_on_the_papers_numbers():
    values = run_values(paper_runs())
    cells = pd.concat([table_cells(values, spec) for spec in TABLES.values()])
    claims = check_claims(cells, paper_values(), {"ade_tolerance": 0.1})
    paper = [p.holds for _, _, p in claims]
    assert paper[0] is True and paper[2] is True  # CDF lowers |ΔESV|; MHD under-confident
    assert paper[3] is False  # NLL over-confident: its ΔESV1 is positive (paper README, 6.)
    assert [o.holds for _, o, _ in claims] == paper  # our AVE rows reproduce the printed ones
    missing = check_claims(cells.iloc[:0], paper_values(), {"ade_tolerance": 0.1})[0][1]
    assert missing.holds is None and "no value for appendix_vlstm" in missing.evidence


def test_claims_on_two_datasets_read_the_paper_over_the_same_two():
    """A report scoped to ETH and HOTEL (the fidelity profile's) tests each claim on those two
    only, for ours and the paper's alike: with the paper's numbers as our runs both verdicts
    agree, and no claim misses a ZARA or UNIV cell."""
    from calibration.analysis.build import scoped_tables

    scope = ("eth", "hotel")
    values = run_values(paper_runs())
    specs = scoped_tables({"datasets": list(scope)})
    cells = pd.concat([table_cells(values, spec) for spec in specs.values()])
    claims = check_claims(cells, paper_values(), {"ade_tolerance": 0.1}, scope)
    assert [o.holds for _, o, _ in claims] == [p.holds for _, _, p in claims]
    assert not any(o.missing for _, o, _ in claims)
    cells = cells[cells["table"] != "tp_ood"]
    without_ood = check_claims(cells, paper_values(), {"ade_tolerance": 0.1}, scope, ("tp_ood",))
    ours_ood = without_ood[8][1]  # claim 9 reads Table IV (tp_ood), left out of the report
    assert ours_ood.holds is None and ours_ood.evidence.startswith("outside this report (tp_ood")
    assert "1/2 datasets" in claims[0][2].evidence or "2/2 datasets" in claims[0][2].evidence


def test_an_opt_in_table_is_only_in_a_report_that_names_it():
    from calibration.analysis.build import scoped_tables

    assert "tp_ensemble" not in scoped_tables({}) and "tp_result" in scoped_tables({})
    named = scoped_tables({"add_tables": ["tp_ensemble"], "skip_tables": ["tp_ood"]})
    assert "tp_ensemble" in named and "tp_ood" not in named


def _predictions(path, seed: int, scale: float):
    """A predictions.npz of 4 windows × 3 pedestrians with covariances ``scale`` × truth."""
    rng = np.random.default_rng(seed)
    p = 12
    steps = rng.normal(0, 0.3, (p, 20, 2))
    track = np.cumsum(steps, axis=1)
    cov = np.cumsum(np.tile(0.09 * np.eye(2), (p, 12, 1, 1)), axis=1)
    np.savez(
        path,
        obs=track[:, :8],
        gt=track[:, 8:],
        pos_mean=track[:, 7:8] + 0 * track[:, 8:],
        pos_cov=scale * cov,
        disp_mean=np.zeros((p, 12, 2)),
        disp_cov=cov,
        scene=np.repeat(np.arange(4), 3),
        ped_id=np.tile(np.arange(3), 4),
        scene_source=np.array(["students001"] * p),
        scene_start_frame=np.repeat(np.arange(4) * 10, 3),
        space=np.array("position"),
    )
    return str(path)


def _plan_dir(path, outcome: str):
    import matplotlib.pyplot as plt

    path.mkdir()
    for stem in ("rollout_zara01_0_right_left", "rollout_zara01_1_bottom_top"):
        fig, ax = plt.subplots(figsize=(2, 2))
        ax.plot([0, 1], [0, 1])
        fig.savefig(path / f"{stem}.png")
        plt.close(fig)
    pd.DataFrame(
        {
            "scenario": ["zara01_0", "zara01_1"],
            "pair": ["right_left", "bottom_top"],
            "outcome": ["success", outcome],
        }
    ).to_csv(path / "episodes.csv", index=False)
    return str(path)


def test_figures_from_synthetic_predictions(tmp_path, caplog):
    from calibration.analysis.provenance import Provenance

    runs = paper_runs()
    runs["predictions"], runs["plan_dir"] = None, None
    for i, (arch, dataset, loss) in enumerate(
        [
            ("slstm", "univ", "nll"),
            ("slstm", "univ", "mhd"),
            ("slstm", "univ", "cdf"),
            ("slstm", "zara", "nll"),
            ("slstm", "zara", "cdf"),
        ]
    ):
        row = runs.index[runs["run_id"] == f"{arch}-{loss}-{dataset}-in_distribution"]
        runs.loc[row, "predictions"] = _predictions(tmp_path / f"p{i}.npz", i, [1, 4, 0.3][i % 3])
    for loss, outcome in (("nll", "collision"), ("cdf", "success")):
        row = runs.index[runs["run_id"] == f"dstigcn-{loss}-zara-in_distribution"]
        runs.loc[row, "plan_dir"] = _plan_dir(tmp_path / f"plan_{loss}", outcome)
    cells = table_cells(run_values(runs), TABLES["tp_result"])
    prov = Provenance("sqlite:///x.db", "calibration", "q", 1, 1, "abc", (), "now")
    opts = {
        "cdf": {"arch": "slstm", "dataset": "univ", "losses": ["nll", "mhd", "cdf"]},
        "trajectories": {
            "arch": "slstm",
            "dataset": "zara",
            "losses": ["nll", "cdf"],
            "scene": None,
            "max_peds": 6,
        },
        "rollouts": {
            "arch": "dstigcn",
            "dataset": "zara",
            "losses": ["nll", "cdf"],
            "scenario": None,
        },
    }
    out = tmp_path / "figures"
    caplog.set_level(logging.INFO, logger="calibration.analysis")
    paths, skipped = write_figures(runs, cells, opts, out, prov)
    assert "Fig. 6 shows rollout_zara01_1_bottom_top (cdf won, nll did not)" in caplog.text
    assert skipped == {  # drawn from a store in test_val_history_figure_from_a_store
        "val_desv_per_epoch": "no in-distribution NLL or CDF run has a val/mean_abs_desv history"
    }
    for name in ("fig3_cdf", "fig4_differences", "fig5_trajectories", "fig6_rollouts"):
        assert (out / f"{name}.png").stat().st_size > 1000 and (out / f"{name}.pdf").exists()
    assert len(paths) == 8

    # Without inputs every figure is skipped with its reason, and no stale file stays behind.
    bare = runs.assign(predictions=None, plan_dir=None)
    paths, skipped = write_figures(bare, cells.iloc[:0], opts, out, prov)
    assert paths == [] and not list(out.iterdir())
    assert skipped["fig6_rollouts"] == "no planner folder of every one of ['nll', 'cdf']"
    assert "dstigcn-nll-zara-in_distribution" in caplog.text  # the run without plan_dir, by id


def test_sigma_ellipses_are_one_sigma():
    from calibration.analysis.figures import sigma_ellipses

    cov = np.array([[4.0, 1.2], [1.2, 1.0]])
    curve = sigma_ellipses(np.array([1.0, 2.0]), cov) - [1.0, 2.0]
    d2 = np.einsum("pi,ij,pj->p", curve, np.linalg.inv(cov), curve)
    np.testing.assert_allclose(d2, 1.0, atol=1e-9)


def _log(
    client, exp_id, tags, metrics, status="FINISHED", start=0, name=None, complete=True
) -> str:
    from mlflow.entities import Metric, RunTag

    run = client.create_run(exp_id, start_time=start, tags=tags, run_name=name)
    run_id = run.info.run_id
    client.log_batch(
        run_id,
        metrics=[Metric(k, v, 0, 0) for k, v in metrics.items()],
        tags=[RunTag("cell_complete", "true")] * complete,
    )
    if status != "RUNNING":
        client.set_terminated(run_id, status)
    return run_id


def _tags(arch, loss, dataset, split="in_distribution", seed="0", profile="quick"):
    tags = {
        "arch": arch,
        "loss": loss,
        "dataset": dataset,
        "split": split,
        "seed": seed,
        "space": "position",
        "profile": profile,
        "git_commit": "abc123",
    }
    return tags | {"cell_key": QUICK_CELLS.key(tags)}  # the cell's default configuration


QUICK_CELLS = DefaultCells(dict(compose_config("report").profile))


def test_exclusions_by_name_through_mlflow(tracking_uri):
    import mlflow

    client = mlflow.MlflowClient(tracking_uri)
    exp = client.create_experiment("calibration")
    ok = {"test/ade": 0.5, "test/fde": 1.0}
    older = _log(client, exp, _tags("vlstm", "nll", "eth"), ok, start=1)
    good = _log(client, exp, _tags("vlstm", "nll", "eth"), ok, start=2, name="good")
    failed = _log(client, exp, _tags("vlstm", "cdf", "eth"), ok, "FAILED", 3)
    running = _log(client, exp, _tags("vlstm", "cdf", "hotel"), ok, "RUNNING", 4)
    incomplete = _log(client, exp, _tags("vlstm", "cdf", "zara"), ok, start=5, complete=False)
    nan = _log(client, exp, _tags("vlstm", "cdf", "univ"), {**ok, "test/ade": math.nan}, start=6)
    _log(client, exp, _tags("vlstm", "cdf", "univ", profile="paper"), ok, start=7)

    found = load_runs(tracking_uri, "calibration", "quick")
    assert found.runs["run_id"].tolist() == [good]
    assert found.runs.loc[0, "test/ade"] == 0.5 and math.isnan(found.runs.loc[0, "test/nll"])
    reasons = dict(zip(found.excluded["run_id"], found.excluded["reason"], strict=True))
    assert reasons == {
        nan: "NaN metric(s) test/ade",
        incomplete: "cell not complete (tag cell_complete is not 'true')",
        running: "status RUNNING",
        failed: "status FAILED",
        older: f"superseded by newer run {good} of the same cell and seed",
    }
    cells = dict(zip(found.excluded["run_id"], found.excluded["cell"], strict=True))
    assert cells[failed] == "vlstm/cdf/eth/in_distribution seed 0"
    prov = found.provenance
    assert (prov.matched, prov.used) == (6, 1) and prov.run_commits == ("abc123",)
    assert prov.query == "tags.profile = 'quick'"
    with pytest.raises(NoRunsError, match="make reproduce"):
        load_runs(tracking_uri, "calibration", "nope")


def test_a_recalibrated_row_counts_only_as_a_side_run_of_the_counted_run(tracking_uri):
    """``nll+scale`` comes from the side run (only change: ``recalibration=scale``) of the
    run that counts for the cell; one of a superseded run, or one that changes more, does not."""
    import mlflow

    client = mlflow.MlflowClient(tracking_uri)
    exp = client.create_experiment("calibration")
    ok = {"test/ade": 0.5, "test/mean_abs_desv": 0.1}
    older = _log(client, exp, _tags("vlstm", "nll", "eth"), ok, start=1)
    good = _log(client, exp, _tags("vlstm", "nll", "eth"), ok, start=2)
    side = {k: v for k, v in _tags("vlstm", "nll", "eth").items() if k != "cell_key"}

    def recalibrated(parent, start, differs="recalibration=scale", **kw):
        tags = side | {"side_of": parent, "differs": differs, "recalibration": "scale"}
        return _log(client, exp, tags, {**ok, "test/mean_abs_desv": 0.05}, start=start, **kw)

    stale = recalibrated(older, 3)
    wider = recalibrated(good, 4, "eval_dropout=true, recalibration=scale")
    unfinished = recalibrated(good, 5, complete=False)
    row = recalibrated(good, 6)
    found = load_runs(tracking_uri, "calibration", "quick")
    runs = found.runs.set_index("run_id")
    assert sorted(runs.index) == sorted([good, row])
    assert runs.at[row, "loss"] == "nll+scale" and runs.at[good, "loss"] == "nll"
    assert runs.at[row, "test/mean_abs_desv"] == 0.05
    reasons = dict(zip(found.excluded["run_id"], found.excluded["reason"], strict=True))
    assert reasons[stale] == f"side evaluation of run {older} (recalibration=scale)"
    assert reasons[wider].startswith(f"side evaluation of run {good} (eval_dropout=true")
    assert reasons[unfinished] == "cell not complete (tag cell_complete is not 'true')"


def _study(client, exp, skip: tuple = ()) -> None:
    """Every study cell as one run carrying the paper's numbers (but those in ``skip``)."""
    for start, row in enumerate(paper_runs().to_dict("records")):
        if row["run_id"] in skip:
            continue
        metrics = {k: v for k, v in row.items() if k in METRICS.values() and np.isfinite(v)}
        _log(
            client,
            exp,
            _tags(row["arch"], row["loss"], row["dataset"], row["split"]),
            metrics,
            start=start,
            name=row["run_id"],
        )


def test_write_report_end_to_end(tracking_uri, tmp_path):
    import mlflow

    client = mlflow.MlflowClient(tracking_uri)
    exp = client.create_experiment("calibration")
    _study(client, exp, skip=("vlstm-cdf-eth-in_distribution",))
    failed = _log(
        client, exp, _tags("vlstm", "cdf", "eth"), {"test/ade": 1.0}, "FAILED", name="crashed"
    )
    out = tmp_path / "reports"
    args = [f"paths.tracking_uri={tracking_uri}", f"out_dir={out}"]
    with pytest.raises(MissingCellsError, match=r"tp_result: .*eth/vlstm/cdf \(no usable run\)"):
        write_report(compose_config("report", args))
    assert not out.exists()  # refused before writing anything

    paths = write_report(compose_config("report", [*args, "allow_missing=true"]))
    names = {p.relative_to(out).as_posix() for p in paths}
    assert {
        "README.md",
        "report.log",
        "tables/tp_result.tex",
        "tables/tp_result_strict.tex",
        "tables/tp_mhd.csv",
        "tables/tp_mhd.md",
        "tables/paper_comparison.csv",
        "tables/c2_paired.csv",
        "tables/claims_per_dataset.csv",
        "tables/readings.csv",
        "tables/gaps.csv",
    } <= names
    for path in paths:
        if path.suffix in (".tex", ".csv", ".log"):
            head = path.read_text().splitlines()[:5]
            assert "MLflow query" in head[1] and "runs: 44 matched, 43 used" in head[2]
    readme = (out / "README.md").read_text()
    left_out = pd.read_csv(out / "tables" / "runs_left_out.csv", comment="#")
    row = left_out.set_index("run_id").loc[failed]
    assert row["run_name"] == "crashed" and "status FAILED" in row["reason"]
    assert readme.startswith("<!--\n") and "Runs left out: 1 (1 status)" in readme
    assert "Skipped: fig3_cdf (" in readme
    assert "ours: **holds**" in readme
    # claims first, then the headline table inline, the other tables as files beside it
    order = ["## The paper's claims", "### Table III:", "## Figures"]
    assert sorted(order, key=readme.index) == order and len(readme.splitlines()) <= 300
    assert "### Table II:" not in readme and "`tables/tp_mhd.md`" in readme
    assert (out / "tables" / "tp_mhd.md").read_text().count("| HOTEL |") >= 3
    assert "-- | --" in (out / "README.md").read_text()
    assert "Over the 31 Table III cells planned under both protocols: SR" in readme
    assert "No NLL / CDF twins with planned episodes." in readme  # no planner folders here
    one_seed = re.search(r"Our verdicts resting on one seed: ([\d, ]+)\.", readme).group(1)
    assert one_seed == "1, 2, 3, 4, 5, 6, 7, 8, 9, 10"  # 1, 5-8 without the missing cell:
    assert "missing cell(s): tp_result eth/vlstm/cdf/in_distribution SR" in readme
    assert "## The paper's open choices, measured" in readme  # no variants in this store
    assert "No reading was measured in these runs." in readme
    per = pd.read_csv(out / "tables" / "claims_per_dataset.csv", comment="#")
    mhd = per[(per["claim"] == "C3") & (per["metric"] == "dESV1") & (per["against"] == "0")]
    assert len(mhd) == 4 and (mhd["n_seeds"] == 1).all()  # one seed on each of 4 datasets
    log = (out / "report.log").read_text()
    assert f"left out run {failed}" in log and "figure fig5_trajectories skipped" in log
    table = pd.read_csv(out / "tables" / "paper_comparison.csv", comment="#")
    assert table["ours"].isna().sum() == 14 + 2 * 8  # the cell in tp_result, appendix row + AVE

    with pytest.raises(NoRunsError, match="no runs in MLflow experiment 'other'"):
        write_report(compose_config("report", [*args, "paths.mlflow_experiment=other"]))


def test_cli_error_without_store(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "calibration.report",
            f"paths.tracking_uri=sqlite:///{tmp_path}/x.db",
            f"out_dir={tmp_path}/r",
            f"hydra.run.dir={tmp_path}/hydra",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1
    assert proc.stderr.startswith(f"error: no MLflow store at {tmp_path}/x.db;")
    assert "make reproduce" in proc.stderr and not (tmp_path / "x.db").exists()


def _history(client, run_id, values, epochs=True, start=0, steps=15, time=1000):
    """Log ``values`` as ``val/mean_abs_desv`` per epoch (at steps 15, 30, …), with Lightning's
    ``epoch`` metric at those steps and at a training step of each epoch."""
    from mlflow.entities import Metric

    metrics = []
    for i, v in enumerate(values):
        epoch, step = start + i, steps * (start + i + 1)
        metrics.append(Metric("val/mean_abs_desv", v, time + step, step))
        if epochs:
            metrics += [Metric("epoch", epoch, time + s, s) for s in (step - 5, step)]
    client.log_batch(run_id, metrics=metrics)


def test_val_history_figure_from_a_store(tracking_uri, tmp_path):
    import mlflow
    from PIL import Image

    from calibration.analysis.history import val_history

    client = mlflow.MlflowClient(tracking_uri)
    exp = client.create_experiment("calibration")
    ok = {"test/ade": 0.5, "test/mean_abs_desv": 0.1}
    ids = {
        (arch, loss, seed): _log(client, exp, _tags(arch, loss, "zara", seed=seed), ok, start=i)
        for i, (arch, loss, seed) in enumerate(
            [("vlstm", "nll", "0"), ("vlstm", "cdf", "0"), ("vlstm", "cdf", "1")]
            + [("slstm", "mhd", "0"), ("dstigcn", "nll", "0")]
        )
    }
    _history(client, ids["vlstm", "nll", "0"], [0.30, 0.25, 0.20])
    _history(client, ids["vlstm", "cdf", "0"], [0.28, 0.15, 0.10])
    _history(
        client, ids["vlstm", "cdf", "0"], [0.12], start=1, time=9000
    )  # resumed: epoch 1 again, later
    _history(client, ids["vlstm", "cdf", "1"], [0.26, 0.11], epochs=False)  # no epoch metric
    _history(client, ids["slstm", "mhd", "0"], [0.5, 0.4])  # not NLL / CDF: not drawn
    loo = _log(client, exp, _tags("vlstm", "nll", "zara", "leave_one_out"), ok, start=9)
    _history(client, loo, [0.9, 0.8])  # leave-one-out: not drawn

    runs = load_runs(tracking_uri, "calibration", "quick").runs
    history = val_history(tracking_uri, runs).sort_values(["loss", "seed", "epoch"])
    got = list(history[["loss", "seed", "epoch", "value"]].itertuples(index=False, name=None))
    assert got == [
        ("cdf", "0", 0, 0.28),
        ("cdf", "0", 1, 0.12),  # the resumed run's later entry
        ("cdf", "0", 2, 0.10),
        ("cdf", "1", 0, 0.26),
        ("cdf", "1", 1, 0.11),
        ("nll", "0", 0, 0.30),
        ("nll", "0", 1, 0.25),
        ("nll", "0", 2, 0.20),
    ]
    assert set(history["arch"]) == {"vlstm"}  # DSTIGCN NLL has no history

    out = tmp_path / "reports"
    cfg = [f"paths.tracking_uri={tracking_uri}", f"out_dir={out}", "allow_missing=true"]
    write_report(compose_config("report", cfg))
    png = out / "figures" / "val_desv_per_epoch.png"
    assert png.stat().st_size > 1000 and png.with_suffix(".pdf").is_file()
    assert "MLflow query" in Image.open(png).info["Description"]
    readme = (out / "README.md").read_text()
    assert "![val_desv_per_epoch](figures/val_desv_per_epoch.png)" in readme


def test_cells_on_an_epoch_budget_are_flagged():
    """A cell with one run on a budget is marked † (LaTeX: a dagger) and the notes say why;
    a table without such a cell says nothing of budgets."""
    runs = small_runs().assign(epoch_budget="full")
    runs.loc[runs["run_id"] == "d", "epoch_budget"] = "20/200"
    cells = table_cells(run_values(runs), SMALL)
    assert set(cells.loc[cells["dataset"] == "hotel", "budget"]) >= {"20/200"}
    assert set(cells.loc[cells["dataset"] == "eth", "budget"]) == {""}
    markdown = render_markdown(cells, SMALL)
    assert "| HOTEL | VLSTM | **0.50†** |" in markdown and "| ETH | VLSTM* | **0.90** |" in markdown
    assert "| AVE | VLSTM | 0.80† |" in markdown  # an average over a budgeted cell is too
    latex = render_latex(cells, SMALL)
    assert r"0.50$^\dagger$" in latex and "trained on an epoch budget" in latex
    assert "epoch budget" not in render_latex(table_cells(run_values(small_runs()), SMALL), SMALL)
