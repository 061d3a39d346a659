"""Fit a post-hoc recalibration of a checkpoint on its validation split, then score the test split.

``python -m calibration.recalibrate ckpt=<best.ckpt> method=<m>`` (``scale``,
``scale_per_step``, ``isotonic`` or ``conformal``) fits the recalibrator
(:mod:`calibration.recalibration`) on the checkpoint's validation windows, saves it beside
the checkpoint (``<stem>.recal-<method>-<split>.json``), logs its scales to the checkpoint's
MLflow run as params, and scores the test split in a side run of
the checkpoint's run (``tracking.side_run``: ``differs`` names the recalibration; tags
``recalibration`` and ``base_loss``; files under ``<checkpoint folder>/eval/<what differs>``;
the cell's own test metrics stay as they are). Everything of ``evaluate`` applies;
``evaluate`` and ``plan`` take ``recalibration=<method>`` the same way (a planning joins the
newest side run of the same recalibration). Published weights (``weights=``) come without a
validation split of their own: pass ``fit_split=val`` or ``fit_split=train`` explicitly.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

import calibration.planning.config  # noqa: F401 - registers planning/default for Hydra
from calibration.evaluate import run
from calibration.recalibration import AT_P_COL, build, load

FIT_SPLITS = ("val", "train")


def planner_p_col(cfg: DictConfig) -> float:
    """The planner's collision probability: ``planning.planner.p_col``, or its default."""
    from calibration.planning.config import PlannerConfig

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
    """The recalibrator's options from ``cfg``: the planner's p_col for ``isotonic`` and
    ``conformal``."""
    return {"p_col": planner_p_col(cfg)} if method in AT_P_COL else {}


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


def recalibration_differs(cfg: DictConfig) -> dict[str, str]:
    """What a recalibrated evaluation or planning changes (a side run's ``differs``):
    ``recalibration``, and ``fit_split`` where it is not ``val``; empty without one."""
    if not cfg.get("recalibration"):
        return {}
    method, split = check_options(cfg)
    return {"recalibration": method} | ({"fit_split": split} if split != "val" else {})


def check_options(cfg: DictConfig) -> tuple[str, str]:
    """``(method, fit split)`` of ``cfg``, refusing bad ones before any work."""
    build(cfg.recalibration)
    return cfg.recalibration, fit_split(cfg)


def prepare(cfg: DictConfig, predict, splits: dict, out_dir: Path, ckpt: str | None):
    """``(recalibrator, its file)`` of ``cfg.recalibration`` for checkpoint ``ckpt`` (None:
    ``cfg.weights``, saved in ``out_dir``): loaded, or fitted on ``splits[fit split]`` and
    saved."""
    method, split = check_options(cfg)
    path = recalibrator_path(cfg, ckpt, out_dir, method, split).resolve()
    if path.is_file():
        print(f"recalibration {method}: loaded {path}")
        return load(path), path
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        recalibrator = fit(
            method,
            predict,
            splits[split],
            split,
            cfg.get("batch_size", 64),
            cfg.get("seed") or 0,
            bool(cfg.get("eval_dropout")),
            **method_options(method, cfg),
        )
    for warning in caught:
        print(f"warning: {warning.message}")
    path.parent.mkdir(parents=True, exist_ok=True)
    recalibrator.save(path)
    info = recalibrator.fit_info
    print(
        f"recalibration {method} fitted on {info['points']} {split} points: scales "
        f"{[round(s, 4) for s in recalibrator.scales]}, {split} mean |ΔESV| "
        f"{info['mean_abs_desv_before']:.4f} → {info['mean_abs_desv_after']:.4f}; wrote {path}"
    )
    return recalibrator, path


def planning_spec(cfg: DictConfig, spec):
    """``plan``'s hook: ``spec`` (a checkpoint's) with the per-step covariance scales of
    ``cfg.recalibration`` (the fit of the checkpoint's evaluation, or a new one)."""
    from dataclasses import replace

    from calibration import PRED_LEN
    from calibration.data.splits import build_split
    from calibration.forecaster import load_forecaster

    check_options(cfg)
    if spec.kind != "checkpoint":
        raise ValueError("recalibration= plans a trained predictor: pass ckpt=<checkpoint>.")
    module = load_forecaster(spec.checkpoint)
    splits = build_split(str(cfg.paths.data_dir), **module.hparams.meta["data"])
    recalibrator, _ = prepare(cfg, module, splits, Path(spec.checkpoint).parent, spec.checkpoint)
    scales = recalibrator.step_scales(PRED_LEN, torch.float64).tolist()
    return replace(spec, cov_scales=tuple(scales))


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
    run(cfg)


if __name__ == "__main__":
    main()
