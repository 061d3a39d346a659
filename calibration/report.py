"""``python -m calibration.report [profile=quick] [allow_missing=false] [out_dir=reports]
[paths.mlflow_experiment=calibration]``: the paper's tables and figures regenerated from
MLflow runs.

Reads MLflow (see ``configs/report.yaml``), after importing the profile's results record
(``results/<profile>``, :mod:`calibration.experiments.record`) into the store; writes
``<out_dir>/README.md`` with the tables, the paper's claims checked, the left-out runs,
and the files it lists.
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

import calibration.planning.config  # noqa: F401 - registers the config group ``planning``
from calibration.core.config import user_errors_exit


@hydra.main(config_path="../configs", config_name="report", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from calibration.analysis import write_report
    from calibration.experiments.record import load_into_store
    from calibration.experiments.stages import stage_progress

    with user_errors_exit():
        for line in load_into_store(cfg):  # the committed results record, if any
            print(line)
        paths = write_report(cfg, stage_progress(cfg))
    print(f"wrote {len(paths)} files; start at {Path(cfg.out_dir) / 'README.md'}")


if __name__ == "__main__":
    main()
