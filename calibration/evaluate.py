"""``python -m calibration.evaluate ckpt=<path> [out_dir=<dir>]``.

Scores the checkpoint's test split, writes ``metrics.json`` and ``predictions.npz`` into
``out_dir`` and logs both to the training's MLflow run.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig


def evaluate(cfg: DictConfig) -> dict[str, float]:
    from calibration.data.splits import build_split
    from calibration.forecaster import check_space, load_forecaster, read_tracking
    from calibration.scoring import save_predictions, score
    from calibration.tracking import log_to_run

    if not cfg.ckpt:
        raise ValueError("no checkpoint given; pass ckpt=<path to best.ckpt or last.ckpt>.")
    module = load_forecaster(cfg.ckpt)
    hp = module.hparams
    space = check_space(cfg.space or hp.space)
    scenes = build_split(str(cfg.paths.data_dir), **hp.meta["data"])["test"]
    metrics, predictions = score(module, scenes, space, cfg.batch_size, cfg.samples, cfg.seed)
    out_dir = Path(cfg.out_dir or Path(cfg.ckpt).parent / "eval")
    out_dir.mkdir(parents=True, exist_ok=True)
    pred_path = save_predictions(out_dir / "predictions.npz", predictions, space)
    metrics_path = out_dir / "metrics.json"
    metrics_path.write_text(json.dumps(metrics, indent=2) + "\n")
    tracking = read_tracking(cfg.ckpt)
    if tracking.get("run_id"):
        log_to_run(tracking.get("tracking_uri") or cfg.paths.tracking_uri, tracking["run_id"],
                   metrics, [metrics_path, pred_path],
                   tags={"eval_space": space, "predictions": str(pred_path)})
    for key, value in metrics.items():
        print(f"{key:>20s}  {value: .4f}")
    print(f"wrote {metrics_path} and {pred_path}")
    return metrics


@hydra.main(config_path="../configs", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        evaluate(cfg)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
