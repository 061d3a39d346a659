"""``python -m calibration.train model=vlstm loss=cdf data=zara split=in_distribution``.

Trains one Forecaster, tracked in MLflow (params, metrics, tags, checkpoint paths); keeps
``best.ckpt`` and ``last.ckpt`` under ``runs/checkpoints/<run_id>/``; ``ckpt_path=…/last.ckpt``
resumes the same run.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from calibration.core.config import user_errors_exit
from calibration.core.console import route_logging
from calibration.forecasting.fitting import train


@hydra.main(config_path="../configs", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    route_logging(cfg)
    with user_errors_exit():
        train(cfg)


if __name__ == "__main__":
    main()
