"""Fit a post-hoc recalibration of a checkpoint on its validation split, then score the test split.

``python -m calibration.recalibrate ckpt=<best.ckpt> method=scale|scale_per_step|isotonic``
fits the recalibrator (:mod:`calibration.recalibration`) on the checkpoint's validation
windows, saves it beside the checkpoint (``<stem>.recal-<method>-<split>.json``), logs its
scales to the checkpoint's MLflow run as params, and scores the test split in a new MLflow run
tagged ``recalibration``, ``base_loss`` and ``parent_run`` (the cell's own run keeps its own
test metrics). Everything of ``evaluate`` applies; ``evaluate`` and ``plan`` take
``recalibration=<method>`` the same way. Published weights (``weights=``) come without a
validation split of their own: pass ``fit_split=val`` or ``fit_split=train`` explicitly.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from calibration.config import user_errors_exit
from calibration.recalibration import build, load

FIT_SPLITS = ("val", "train")
#: tags of the training run a recalibrated run does not inherit (they name the cell's own run)
OWN_TAGS = ("cell_key", "cell_complete", "predictions", "plan_dir", "mlflow.runName")


def planner_p_col(cfg: DictConfig) -> float:
    """The planner's collision probability: ``planning.planner.p_col``, or its default."""
    from calibration.planning.mpc import PlannerConfig

    return float(OmegaConf.select(cfg, "planning.planner.p_col", default=PlannerConfig.p_col))


def fit_split(cfg: DictConfig) -> str:
    """The split a recalibrator is fitted on; never test, explicit for published weights."""
    split = cfg.get("fit_split")
    if split is None and cfg.get("weights"):
        raise ValueError(
            "published weights come without a validation split of their own: pass "
            "fit_split=val (the validation part of this split=) or fit_split=train."
        )
    split = split or "val"
    if split not in FIT_SPLITS:
        raise ValueError(
            f"fit_split={split!r}: a recalibrator is fitted on one of {list(FIT_SPLITS)}, "
            "never on the test windows it is scored on."
        )
    return split


def fit(
    method: str,
    predict,
    scenes,
    split: str,
    batch_size: int = 64,
    seed: int = 0,
    dropout: bool = False,
    **options,
):
    """A recalibrator ``method`` fitted on ``scenes`` (the ``split`` windows) through
    ``predict`` in position space, under the same dropout mode as the scoring; ``options``
    go to the recalibrator (``p_col`` for isotonic)."""
    from calibration.gaussian import Gaussian2D
    from calibration.scoring import score

    recalibrator = build(method, **options)
    if len(scenes) == 0:
        raise ValueError(
            f"the {split} split has no windows to fit recalibration={method} on; pass "
            f"fit_split={'train' if split == 'val' else 'val'}."
        )
    _, pred = score(predict, scenes, "position", batch_size, 1, seed, dropout)
    gauss = Gaussian2D(*(torch.from_numpy(pred[k]).double() for k in ("pos_mean", "pos_cov")))
    recalibrator.fit_info = {"split": split, "eval_dropout": dropout}
    return recalibrator.fit(gauss, torch.from_numpy(pred["gt"]).double())


def method_options(method: str, cfg: DictConfig) -> dict:
    """The recalibrator's options from ``cfg``: the planner's p_col for ``isotonic``."""
    return {"p_col": planner_p_col(cfg)} if method == "isotonic" else {}


def recalibrator_path(
    cfg: DictConfig, ckpt: str | None, out_dir: Path, method: str, split: str
) -> Path:
    """Beside the checkpoint ``ckpt`` (in ``out_dir`` for published weights), named after it,
    the method, the isotonic match level, the fit split and the dropout mode."""
    label = build(method, **method_options(method, cfg)).label
    tail = f"{label}-{split}" + ("-dropout" if cfg.get("eval_dropout") else "")
    if ckpt:
        return Path(ckpt).parent / f"{Path(ckpt).stem}.recal-{tail}.json"
    return out_dir / f"{Path(cfg.weights).stem}.recal-{tail}.json"


def side_tags(cfg: DictConfig) -> dict[str, str]:
    """The tags that tell a recalibrated run of a checkpoint from its others."""
    return {
        "recalibration": cfg.recalibration,
        "fit_split": fit_split(cfg),
        "eval_dropout": str(bool(cfg.get("eval_dropout"))).lower(),
    }


def recalibrated_run(
    tracking: dict, tracking_uri: str, tags: dict[str, str], extra: dict[str, str] | None = None
) -> dict:
    """The MLflow run of ``tracking``'s run recalibrated as ``tags`` say (one per parent and
    tags, so evaluation and planning share it): found, or created with the parent's tags (none
    of its cell bookkeeping) and ``extra``; returns its ``{"run_id", "tracking_uri"}``."""
    import mlflow

    client = mlflow.MlflowClient(tracking_uri=tracking_uri)
    parent = client.get_run(tracking["run_id"])
    tags = tags | {"parent_run": tracking["run_id"]}
    query = " AND ".join(f"tags.{k} = '{v}'" for k, v in tags.items())
    found = client.search_runs([parent.info.experiment_id], filter_string=query, max_results=1)
    if found:
        return {"run_id": found[0].info.run_id, "tracking_uri": tracking_uri}
    inherited = {k: v for k, v in parent.data.tags.items() if k not in OWN_TAGS}
    base = inherited.get("loss", "?")
    method = tags["recalibration"]
    run = client.create_run(
        parent.info.experiment_id,
        tags=inherited | {"base_loss": base, "loss": f"{base}+{method}"} | tags | (extra or {}),
        run_name=f"{parent.info.run_name}-{method}",
    )
    client.set_terminated(run.info.run_id)
    return {"run_id": run.info.run_id, "tracking_uri": tracking_uri}


def check_options(cfg: DictConfig) -> tuple[str, str]:
    """``(method, fit split)`` of ``cfg``, refusing bad ones before any work."""

    build(cfg.recalibration)
    return cfg.recalibration, fit_split(cfg)


def prepare(
    cfg: DictConfig, predict, splits: dict, tracking: dict, out_dir: Path, ckpt: str | None
):
    """The recalibrator of ``cfg.recalibration`` for checkpoint ``ckpt`` (None: ``cfg.weights``)
    — loaded, or fitted and saved — the tracking of the run its scores go to, and their
    output folder."""

    method, split = check_options(cfg)
    path = recalibrator_path(cfg, ckpt, out_dir, method, split)
    if path.is_file():
        recalibrator = load(path)
        print(f"recalibration {method}: loaded {path}")
    else:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            recalibrator = fit(
                method,
                predict,
                splits[split],
                split,
                cfg.get("batch_size", 64),
                cfg.get("seed", 0),
                bool(cfg.get("eval_dropout")),
                **method_options(method, cfg),
            )
        for warning in caught:
            print(f"warning: {warning.message}")
        recalibrator.save(path)
        info = recalibrator.fit_info
        print(
            f"recalibration {method} fitted on {info['points']} {split} points: scales "
            f"{[round(s, 4) for s in recalibrator.scales]}, {split} mean |ΔESV| "
            f"{info['mean_abs_desv_before']:.4f} → {info['mean_abs_desv_after']:.4f}; "
            f"wrote {path}"
        )
    uri = tracking.get("tracking_uri") or cfg.paths.tracking_uri
    if tracking.get("run_id"):
        log_params(uri, tracking["run_id"], recalibrator.params())
        tracking = recalibrated_run(
            tracking, uri, side_tags(cfg), {"recalibration_file": str(path.resolve())}
        )
    if not cfg.get("out_dir"):
        out_dir = out_dir.with_name(f"{out_dir.name}-{method}")
    return recalibrator, tracking, out_dir


def prepare_planning(cfg: DictConfig, spec, tracking: dict, out_dir: Path):
    """``plan``'s hook: ``spec`` with the recalibrator's per-step covariance scales, the run
    the planning metrics go to, and their folder."""
    from dataclasses import replace

    from calibration import PRED_LEN
    from calibration.data.splits import build_split
    from calibration.forecaster import load_forecaster

    check_options(cfg)
    if spec.kind != "checkpoint":
        raise ValueError("recalibration= plans a trained predictor: pass ckpt=<checkpoint>.")
    module = load_forecaster(spec.checkpoint)
    splits = build_split(str(cfg.paths.data_dir), **module.hparams.meta["data"])
    recalibrator, tracking, out_dir = prepare(
        cfg, module, splits, tracking, out_dir, spec.checkpoint
    )
    scales = recalibrator.step_scales(PRED_LEN, torch.float64).tolist()
    return replace(spec, cov_scales=tuple(scales)), tracking, out_dir


def log_params(tracking_uri: str, run_id: str, params: dict[str, str]) -> None:
    """Params once per key: one that cannot be logged (a refit that disagrees with a logged
    value) is reported, not fatal."""
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    for key, value in params.items():
        try:
            client.log_param(run_id, key, value)
        except MlflowException as err:  # e.g. logged before with another value
            print(f"note: param {key} not logged to run {run_id}: {err}")


@hydra.main(config_path="../configs", config_name="recalibrate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from calibration.evaluate import evaluate

    with user_errors_exit():
        evaluate(cfg)


if __name__ == "__main__":
    main()
