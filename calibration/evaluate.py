"""Score a checkpoint (or published weights) on a test split.

``python -m calibration.evaluate ckpt=<path> [out_dir=<dir>]`` writes ``metrics.json`` and
``predictions.npz`` into ``out_dir`` (default ``<checkpoint folder>/eval``) and logs both to
the training's MLflow run: the cell's own ``test/*``.

Anything else is a *side evaluation* in a child run of the training run, tagged ``side_of``
and ``differs``, written under ``<checkpoint folder>/eval/<what differs>``; the cell's own
metrics are never touched: another ``score.*`` reading (where and how ΔESV is scored),
``samples=`` (best-of-N) or ``seed=``, another dataset (``data=hotel``: cross-dataset scoring,
under the checkpoint's split unless ``split=`` is given) or split, ``windows.min_peds=``,
dropout at scoring (``eval_dropout=true``), a post-hoc recalibration
(``recalibration=<method>``, ``python -m calibration.recalibrate``; tags ``recalibration`` and
``base_loss``). ``model=`` is refused with ``ckpt=``.

``python -m calibration.evaluate model=social_stgcnn weights=<file.pth> data=eth
split=leave_one_out out_dir=<dir>`` scores a published state_dict, in a new run.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from calibration.forecasting.scorecard import run


@hydra.main(config_path="../configs", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
