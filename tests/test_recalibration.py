"""Post-hoc recalibration: recovered scales on synthetic Gaussians, no test leak, means kept."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from calibration.core.gaussian import Gaussian2D
from calibration.forecasting.posthoc import (
    METHODS,
    SCALE_BOUND,
    build,
    fit,
    fit_split,
    load,
    region_coverage_metrics,
)
from calibration.forecasting.scoring import RawPredictor, score
from calibration.metrics.esv import delta_esv


def synthetic(shrink, n=2000, steps=12, seed=0):
    """Targets drawn from random PD Gaussians ``[n, steps]``, covariances then divided by
    ``shrink`` (a scalar or one value per step): predictions ``shrink`` × over-confident."""
    gen = torch.Generator().manual_seed(seed)
    true = Gaussian2D.from_raw(torch.randn(n, steps, 5, generator=gen, dtype=torch.float64))
    target = true.sample(1, generator=gen)[0]
    shrink = torch.as_tensor(shrink, dtype=torch.float64).expand(steps)
    return Gaussian2D(true.mean, true.cov / shrink[:, None, None]), target


def mean_abs_desv(gauss, target):
    return delta_esv(gauss.mean, gauss.cov, target)["mean_abs_desv"].item()


def test_scale_recovers_the_shrink_and_calibrates():
    gauss, target = synthetic(3.0)
    recal = build("scale").fit(gauss, target)
    assert recal.scales[0] == pytest.approx(3.0, rel=0.02)
    fresh, fresh_target = synthetic(3.0, seed=1)  # scored on draws it was not fitted on
    assert mean_abs_desv(fresh, fresh_target) > 0.2
    assert mean_abs_desv(recal.transform(fresh), fresh_target) <= 0.01
    assert recal.fit_info["mean_abs_desv_after"] <= 0.01 < recal.fit_info["mean_abs_desv_before"]


def test_per_step_and_isotonic_recover_per_step_shrinks():
    shrink = torch.linspace(0.5, 4.0, 12)
    gauss, target = synthetic(shrink, n=4000)
    per_step = build("scale_per_step").fit(gauss, target)
    assert np.allclose(per_step.scales, shrink, rtol=0.03)
    isotonic = build("isotonic", p_col=0.2).fit(gauss, target)
    assert np.allclose(isotonic.scales, shrink, rtol=0.05)
    # its map sends the validation confidence levels onto uniform ones, monotonically
    u = (-torch.expm1(-gauss.mahalanobis_sq(target) / 2)).numpy()
    levels = isotonic.calibrated_level(u)
    assert (np.diff(np.asarray(isotonic.knots), axis=1) >= 0).all()
    for t in range(12):
        share = (levels[:, t][:, None] <= np.linspace(0.05, 0.95, 19)).mean(0)
        assert np.abs(share - np.linspace(0.05, 0.95, 19)).max() < 0.02


@pytest.mark.parametrize("method", METHODS)
def test_recalibration_keeps_means_and_round_trips(method, tmp_path):
    gauss, target = synthetic(2.0, n=500)
    recal = build(method).fit(gauss, target)
    out = recal.transform(gauss)
    assert torch.equal(out.mean, gauss.mean)
    again = load(recal.save(tmp_path / "r.json"))
    assert type(again) is type(recal) and again.scales == recal.scales
    assert torch.equal(again.transform(gauss).cov, out.cov)
    json.loads((tmp_path / "r.json").read_text())  # plain JSON, no pickle
    assert all(isinstance(v, str) for v in recal.params().values())


def test_scale_at_the_search_bound_warns():
    gauss, target = synthetic(1e5, n=200)
    with pytest.warns(UserWarning, match="search bound"):
        recal = build("scale").fit(gauss, target)
    assert recal.scales[0] == pytest.approx(SCALE_BOUND, rel=0.02)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build("scale").fit(*synthetic(2.0, n=200))  # inside the bounds: silent


def test_bad_method_and_split_are_user_errors():
    from omegaconf import OmegaConf

    with pytest.raises(ValueError, match=r"unknown recalibration 'temp'.*recalibration=<method>"):
        build("temp")
    with pytest.raises(ValueError, match="never on the test windows"):
        fit_split(OmegaConf.create({"fit_split": "test"}))
    with pytest.raises(ValueError, match="published weights .* fit_split=val"):
        fit_split(OmegaConf.create({"weights": "w.pth", "fit_split": None}))
    assert fit_split(OmegaConf.create({"ckpt": "best.ckpt"})) == "val"


class ConstantVelocity(torch.nn.Module):
    """Last observed displacement repeated, isotropic σ = 0.1 per step (a miscalibrated
    predictor of real pedestrians), as raw Gaussian parameters."""

    def forward(self, obs, mask):
        step = obs[:, :, -1] - obs[:, :, -2]  # [B, N, 2]
        raw = torch.zeros(*obs.shape[:2], 12, 5, dtype=obs.dtype)
        raw[..., :2] = step[:, :, None]
        raw[..., 2:4] = np.log(0.1)
        return raw


@pytest.fixture(scope="module")
def zara(data_dir):
    from calibration.data.splits import build_split

    return build_split(str(data_dir), "zara", "in_distribution")


def test_fitted_on_validation_windows_only(zara, tmp_path):
    """Through the entry points' path (``prepare``), with the test windows poisoned by NaN
    futures: a fit that read them would raise, or give the test windows' scale."""
    from dataclasses import replace

    from omegaconf import OmegaConf

    from calibration.forecasting.posthoc import prepare

    predict = RawPredictor(ConstantVelocity())
    poisoned = replace(zara["test"], positions=np.full_like(zara["test"].positions, np.nan))
    splits = {"train": zara["train"], "val": zara["val"], "test": poisoned}
    cfg = OmegaConf.create(
        {
            "recalibration": "scale",
            "batch_size": 64,
            "seed": 0,
            "paths": {"tracking_uri": "unused"},
        }
    )
    ckpt = str(tmp_path / "best.ckpt")
    recal, path = prepare(cfg, predict, splits, tmp_path / "eval", ckpt)
    assert recal.scales == fit("scale", predict, zara["val"], "val").scales
    assert recal.scales != fit("scale", predict, zara["test"], "val").scales  # a leak's value
    assert recal.fit_info["split"] == "val"
    assert path == tmp_path / "best.recal-scale-val.json" and path.is_file()  # beside the ckpt


def test_recalibrated_scores_keep_ade_and_match_the_fit(zara):
    predict = RawPredictor(ConstantVelocity())
    recal = fit("scale", predict, zara["val"], "val")
    raw, raw_pred = score(predict, zara["test"], n_samples=2)
    cal, cal_pred = score(predict, zara["test"], n_samples=2, recalibrator=recal)
    for key in ("test/ade", "test/fde", "test/bon_ade", "test/bon_fde"):
        assert cal[key] == raw[key]
    assert np.array_equal(cal_pred["pos_mean"], raw_pred["pos_mean"])
    assert not np.array_equal(cal_pred["pos_cov"], raw_pred["pos_cov"])
    # the scored metric on the validation windows is the objective the fit minimised
    val = score(predict, zara["val"], n_samples=1, recalibrator=recal)[0]["test/mean_abs_desv"]
    info = recal.fit_info
    assert val == pytest.approx(info["mean_abs_desv_after"], abs=1e-6)
    assert info["mean_abs_desv_after"] < info["mean_abs_desv_before"] - 0.02
    with pytest.raises(ValueError, match="space=position"):
        score(predict, zara["test"], reading="displacement", recalibrator=recal)


def test_recalibrate_a_checkpoint_end_to_end(tmp_path, tracking_uri, data_dir):
    """Train a tiny cell, score it, recalibrate it: a side run of the cell's run (``side_of``,
    ``differs``, ``recalibration`` / ``base_loss``), files under ``eval/<what differs>``,
    params on the cell's run, whose test metrics stay."""
    import mlflow

    from calibration.core.config import compose_config
    from calibration.forecasting.fitting import train
    from calibration.forecasting.scorecard import evaluate

    paths = [f"paths.data_dir={data_dir}", f"paths.tracking_uri={tracking_uri}"]
    trained = train(
        compose_config(
            "train",
            paths
            + [
                f"paths.runs_dir={tmp_path}/runs",
                "data=eth",
                "profile.max_epochs=1",
                "model.net.hidden_size=16",
                "model.net.embedding_size=8",
            ],
        )
    )
    ckpt = trained["ckpt_best"]
    plain = evaluate(compose_config("evaluate", paths + [f"ckpt={ckpt}"]))
    cfg = compose_config("recalibrate", paths + [f"ckpt={ckpt}", "method=isotonic"])
    recalibrated = evaluate(cfg)
    assert recalibrated["test/ade"] == plain["test/ade"]
    assert recalibrated["test/mean_abs_desv"] != plain["test/mean_abs_desv"]

    client = mlflow.MlflowClient(tracking_uri)
    cell = client.get_run(trained["run_id"])
    assert cell.data.metrics["test/mean_abs_desv"] == pytest.approx(plain["test/mean_abs_desv"])
    assert cell.data.tags["eval_dropout"] == "false"
    scales = cell.data.params["recal/isotonic-p0.2/val/scales"].split(",")
    assert len(scales) == 12
    (side,) = client.search_runs(
        [cell.info.experiment_id], filter_string=f"tags.side_of = '{trained['run_id']}'"
    )
    tags = side.data.tags
    assert tags["recalibration"] == "isotonic" and tags["base_loss"] == "nll"
    assert tags["differs"] == "recalibration=isotonic" and tags["loss"] == "nll"
    assert "cell_key" not in tags
    folder = Path(ckpt).parent / "eval" / "recalibration-isotonic"
    assert tags["predictions"] == str((folder / "predictions.npz").resolve())
    assert tags["arch"] == "vlstm" and tags["dataset"] == "eth"
    assert side.data.metrics["test/mean_abs_desv"] == pytest.approx(
        recalibrated["test/mean_abs_desv"]
    )
    coverage = [recalibrated[f"recal/region_coverage_step{t:02d}"] for t in range(1, 13)]
    assert side.data.metrics["recal/region_coverage"] == recalibrated["recal/region_coverage"]
    assert min(coverage) <= recalibrated["recal/region_coverage"] <= max(coverage)
    written = json.loads((folder / "metrics.json").read_text())
    assert written["recal/region_coverage_step12"] == coverage[-1]
    saved = load(tags["recalibration_file"])
    assert [f"{s:.6g}" for s in saved.scales] == scales
    again = evaluate(cfg)  # the saved recalibrator is loaded: the same scores, a new side run
    assert again["test/mean_abs_desv"] == recalibrated["test/mean_abs_desv"]
    assert list(Path(ckpt).parent.glob("*.json")) == [Path(tags["recalibration_file"])]
    assert len(client.search_runs([cell.info.experiment_id])) == 3


def test_published_weights_need_an_explicit_fit_split(data_dir, reference):
    from calibration.core.config import compose_config
    from calibration.forecasting.scorecard import evaluate

    cfg = compose_config(
        "recalibrate",
        [
            "model=social_stgcnn",
            f"weights={reference / 'social_stgcnn' / 'eth.pth'}",
            "data=eth",
            f"paths.data_dir={data_dir}",
        ],
    )
    with pytest.raises(ValueError, match="fit_split=val"):
        evaluate(cfg)


def test_planner_sees_the_scaled_covariances():
    from calibration.planning.predictors import ConstantVelocityPredictor, ScaledPredictor

    base = ConstantVelocityPredictor()
    scales = tuple(np.linspace(0.5, 2.0, 12))
    obs = np.cumsum(np.ones((3, 8, 2)), axis=1)
    mean, cov = base.predict(obs)
    scaled_mean, scaled_cov = ScaledPredictor(base, scales).predict(obs)
    assert np.array_equal(scaled_mean, mean)
    np.testing.assert_allclose(scaled_cov, cov * np.asarray(scales)[None, :, None, None])


def test_study_adds_the_post_hoc_rows_once(tmp_path, tracking_uri, data_dir):
    """``study.recalibrations``: the NLL cell gets one complete side run (``recalibration=scale``)
    with test and planning metrics under both protocols, which the report counts as the row
    ``nll+scale``; a rerun adds nothing."""
    import mlflow

    from calibration.analysis.runs import load_runs
    from calibration.core.config import compose_config
    from calibration.experiments.cells import run_cell

    cfg = compose_config(
        "study",
        [
            f"paths.runs_dir={tmp_path}/runs",
            f"paths.tracking_uri={tracking_uri}",
            f"paths.data_dir={data_dir}",
            "model=vlstm",
            "loss=nll",
            "data=eth",
            "profile.max_epochs=1",
            "model.net.hidden_size=16",
            "model.net.embedding_size=8",
            "profile.plan_max_scenarios=1",
            "planning.sim.max_time_s=2",  # 5 steps per episode: the plumbing, not the planner
            "planning.figures.pairs=[bottom_top]",
            "study.plan=true",
            "study.recalibrations=[scale]",
        ],
    )
    cell = run_cell(cfg)
    client = mlflow.MlflowClient(tracking_uri)
    (side,) = client.search_runs(
        [client.get_run(cell).info.experiment_id], f"tags.side_of = '{cell}'"
    )
    assert side.info.status == "FINISHED" and side.data.tags["cell_complete"] == "true"
    assert side.data.tags["differs"] == "recalibration=scale"
    planned = {"test/mean_abs_desv", "plan/success_rate", "plan_strict/success_rate"}
    assert planned <= set(side.data.metrics)
    cell_run = client.get_run(cell)
    assert cell_run.data.metrics["test/ade"] == side.data.metrics["test/ade"]
    assert "recal/scale/val/scales" in cell_run.data.params
    ckpt_dir = Path(cell_run.data.tags["ckpt_best"]).parent
    assert [p.name for p in ckpt_dir.glob("*.json")] == ["best.recal-scale-val.json"]  # one fit
    assert run_cell(cfg) == cell
    assert len(client.search_runs([side.info.experiment_id])) == 2
    net = ["model.net.hidden_size=16", "model.net.embedding_size=8"]
    found = load_runs(tracking_uri, "calibration", dict(cfg.profile), net)
    rows = dict(zip(found.runs["loss"], found.runs["run_id"], strict=True))
    assert rows == {"nll": cell, "nll+scale": side.info.run_id}
    # Another freeze rule: the cell and its row are planned again, nothing is trained again.
    trained = Path(cell_run.data.tags["ckpt_best"]).stat().st_mtime_ns
    assert {cell_run.data.tags[f"{p}_freeze"] for p in ("plan", "plan_strict")} == {"standstill/5s"}
    OmegaConf.update(cfg, "planning.sim.freeze", "none")
    assert run_cell(cfg) == cell
    assert len(client.search_runs([side.info.experiment_id])) == 2
    assert Path(cell_run.data.tags["ckpt_best"]).stat().st_mtime_ns == trained
    for run in (client.get_run(cell), client.get_run(side.info.run_id)):
        assert {run.data.tags[f"{p}_freeze"] for p in ("plan", "plan_strict")} == {"none/5s"}


def test_a_split_without_validation_windows_names_the_fix(data_dir):
    from calibration.data.splits import build_split

    empty = build_split(str(data_dir), "zara", "in_distribution", val_share=0.0)["val"]
    assert len(empty) == 0
    with pytest.raises(ValueError, match="val split has no windows.*pass fit_split=train"):
        fit("scale", RawPredictor(ConstantVelocity()), empty, "val")


def test_split_conformal_covers_at_least_one_minus_p_col():
    """Exchangeable windows, covariances 3 × too small: averaged over 300 calibration draws of
    n = 40, the (1 − p_col) ellipse covers ≥ 1 − p_col (minus a binomial slack) and at most
    1 − p_col + 1 / (n + 1) (continuous scores), step by step."""
    p_col, n, trials = 0.2, 40, 300
    coverage = []
    for trial in range(trials):
        gauss, target = synthetic(3.0, n=n, seed=2 * trial)
        recal = build("conformal", p_col=p_col).fit(gauss, target)
        fresh, fresh_target = synthetic(3.0, n=200, seed=2 * trial + 1)
        d2 = recal.transform(fresh).mahalanobis_sq(fresh_target)  # [200, 12]
        coverage.append((d2 <= -2 * np.log(p_col)).double().mean(0).numpy())
    coverage = np.mean(coverage, axis=0)  # [12]
    slack = 3 * np.sqrt(p_col * (1 - p_col) / (trials * 200))  # sd of the mean, many draws
    assert (coverage >= 1 - p_col - slack).all(), coverage
    assert (coverage <= 1 - p_col + 1 / (n + 1) + slack).all(), coverage
    assert build("conformal", p_col=p_col).label == "conformal-p0.2"  # names its files


def test_region_coverage_metrics_count_the_points_inside_the_ellipse():
    gauss, target = synthetic(3.0, n=500, seed=7)
    predictions = {
        "gt": target.numpy(),
        "pos_mean": gauss.mean.numpy(),
        "pos_cov": gauss.cov.numpy(),
    }
    metrics = region_coverage_metrics(predictions, 0.2)
    inside = (gauss.mahalanobis_sq(target) <= -2 * math.log(0.2)).double()  # [500, 12]
    assert metrics["recal/region_coverage"] == pytest.approx(float(inside.mean()), abs=1e-12)
    for t in range(12):
        assert metrics[f"recal/region_coverage_step{t + 1:02d}"] == pytest.approx(
            float(inside[:, t].mean()), abs=1e-12
        )
    assert metrics["recal/region_coverage"] < 0.8 - 0.2  # covariances 3 × too small


def test_conformal_refuses_too_few_windows_and_bad_p_col():
    gauss, target = synthetic(1.0, n=4)
    with pytest.raises(ValueError, match="at least 5 validation windows per step, got 4"):
        build("conformal", p_col=0.2).fit(gauss, target)
    for p_col in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="0 < p_col < 1"):
            build("conformal", p_col=p_col).fit(gauss, target)
