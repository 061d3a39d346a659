"""``python -m calibration.report [profile=quick] [allow_missing=false] [out_dir=reports]
[paths.mlflow_experiment=calibration]``: the paper's tables and figures regenerated from
MLflow runs.

Reads MLflow only (see ``configs/report.yaml``); writes ``<out_dir>/README.md`` with the
tables, the paper's claims checked, the left-out runs, and the files it lists.
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

from calibration.config import user_errors_exit


@hydra.main(config_path="../configs", config_name="report", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from calibration.reporting import write_report

    with user_errors_exit():
        paths = write_report(cfg)
    print(f"wrote {len(paths)} files; start at {Path(cfg.out_dir) / 'README.md'}")


if __name__ == "__main__":
    main()
