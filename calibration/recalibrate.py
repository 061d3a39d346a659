"""Fit a post-hoc recalibration of a checkpoint on its validation split, then score the test split.

``python -m calibration.recalibrate ckpt=<best.ckpt> method=<m>`` (``scale``,
``scale_per_step``, ``isotonic`` or ``conformal``) fits the recalibrator
(:mod:`calibration.forecasting.posthoc`) on the checkpoint's validation windows, saves it beside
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

import hydra
from omegaconf import DictConfig

import calibration.planning.config  # noqa: F401 - registers planning/default for Hydra
from calibration.forecasting.scorecard import run


@hydra.main(config_path="../configs", config_name="recalibrate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
