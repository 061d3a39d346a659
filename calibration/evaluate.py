"""Score a checkpoint (or published weights) on its test split.

``python -m calibration.evaluate ckpt=<path> [out_dir=<dir>]`` writes ``metrics.json`` and
``predictions.npz`` into ``out_dir`` and logs both to the training's MLflow run.
``python -m calibration.evaluate model=social_stgcnn weights=<file.pth> data=eth
split=leave_one_out out_dir=<dir>`` does the same for a published state_dict, in a new run.
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from calibration.config import user_errors_exit
from calibration.console import route_logging


def _from_checkpoint(cfg: DictConfig):
    """(predict fn, data options, space, out_dir, tracking) of a Forecaster checkpoint."""
    from calibration.forecaster import check_space, load_forecaster, read_tracking

    module = load_forecaster(cfg.ckpt)
    space = check_space(cfg.space or module.hparams.space)
    out_dir = Path(cfg.out_dir or Path(cfg.ckpt).parent / "eval")
    return module, module.hparams.meta["data"], space, out_dir, read_tracking(cfg.ckpt)


def _from_weights(cfg: DictConfig):
    """(predict fn, data options, space, out_dir, tracking) of a published state_dict."""
    import mlflow

    from calibration.forecaster import check_space
    from calibration.gaussian import Gaussian2D
    from calibration.models import build_model
    from calibration.models.weights import load_published_weights
    from calibration.tracking import git_commit, prepare_tracking_uri
    from calibration.train import data_options

    if "model" not in cfg or "data" not in cfg:
        raise ValueError("weights= needs model=<architecture> and data=<dataset> as well.")
    arch, dataset, split = cfg.model.name, cfg.data.name, cfg.split.name
    net = load_published_weights(
        build_model(arch, **OmegaConf.to_container(cfg.model.net, resolve=True)), cfg.weights
    ).eval()
    space = check_space(cfg.space or "position")
    data = data_options(cfg)
    uri = prepare_tracking_uri(cfg.paths.tracking_uri)
    client = mlflow.MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name(cfg.paths.mlflow_experiment)
    exp_id = (
        experiment.experiment_id
        if experiment
        else client.create_experiment(cfg.paths.mlflow_experiment)
    )
    tags = {
        "arch": arch,
        "loss": "published",
        "dataset": dataset,
        "split": split,
        "space": space,
        "seed": str(cfg.seed),
        "profile": "published",
        "git_commit": git_commit(),
        "weights": str(Path(cfg.weights).resolve()),
    }
    run = client.create_run(exp_id, tags=tags, run_name=f"{arch}-weights-{dataset}")
    client.set_terminated(run.info.run_id)
    out_dir = Path(cfg.out_dir or Path(cfg.paths.runs_dir) / "eval" / f"{arch}-{dataset}")

    def predict(obs, mask):
        return Gaussian2D.from_raw(net(obs, mask))

    return predict, data, space, out_dir, {"run_id": run.info.run_id, "tracking_uri": uri}


def evaluate(cfg: DictConfig) -> dict[str, float]:
    from calibration.data.splits import build_split
    from calibration.scoring import save_predictions, score
    from calibration.tracking import log_to_run

    if cfg.ckpt and cfg.weights:
        raise ValueError("pass either ckpt=<checkpoint> or weights=<state_dict>, not both.")
    if not cfg.ckpt and not cfg.weights:
        raise ValueError(
            "no checkpoint given; pass ckpt=<path to best.ckpt or last.ckpt> "
            "(or weights=<file.pth> model=<arch> data=<dataset>)."
        )
    predict, data, space, out_dir, tracking = (
        _from_checkpoint(cfg) if cfg.ckpt else _from_weights(cfg)
    )
    scenes = build_split(str(cfg.paths.data_dir), **data)["test"]
    metrics, predictions = score(predict, scenes, space, cfg.batch_size, cfg.samples, cfg.seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    pred_path = save_predictions(out_dir / "predictions.npz", predictions, space)
    metrics_path = out_dir / "metrics.json"
    metrics_path.write_text(json.dumps(metrics, indent=2) + "\n")
    if tracking.get("run_id"):
        log_to_run(
            tracking.get("tracking_uri") or cfg.paths.tracking_uri,
            tracking["run_id"],
            metrics,
            [metrics_path, pred_path],
            tags={"eval_space": space, "predictions": str(pred_path.resolve())},
        )
    for key, value in metrics.items():
        print(f"{key:>20s}  {value: .4f}")
    print(f"wrote {metrics_path} and {pred_path}")
    return metrics


@hydra.main(config_path="../configs", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    route_logging(cfg)
    with user_errors_exit():
        evaluate(cfg)


if __name__ == "__main__":
    main()
