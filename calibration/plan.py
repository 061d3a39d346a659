"""Plan with the uncertainty-aware MPC in closed loop.

``python -m calibration.plan ckpt=<path> data=zara`` (or ``predictor=constant_velocity``)
runs every scenario × start–goal pair of the dataset's test part (after the checkpoint's own
temporal cut) over the CPU cores under ``planning.sim.protocol`` (paper | strict), logs
``plan/*`` (paper) or ``plan_strict/*`` to the checkpoint's MLflow run (or a new run), writes
``episodes.csv`` and rollout figures into ``out_dir``. ``scene_file=<tracks.txt>
start=[x,y] goal=[x,y]`` plans one episode in a user's own scene. ``recalibration=<method>``
plans a checkpoint with its post-hoc recalibrated covariances
(``python -m calibration.recalibrate``) in the side run of that recalibration
(``tracking.joined_side_run``: the one its evaluation opened, or a new one), files under
``<checkpoint folder>/eval/<what differs>/<prefix>``.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from calibration.core.config import user_errors_exit
from calibration.core.console import route_logging
from calibration.planning.closed_loop import plan


@hydra.main(config_path="../configs", config_name="plan", version_base="1.3")
def main(cfg: DictConfig) -> None:
    route_logging(cfg)
    with user_errors_exit():
        plan(cfg)


if __name__ == "__main__":
    main()
