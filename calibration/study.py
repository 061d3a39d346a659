"""``python -m calibration.study -m experiment=table3 seed=0``: the paper's study as sweeps.

Each Hydra job is one study *cell* (architecture × loss × dataset × split × space × seed ×
profile), run by :func:`calibration.experiments.cells.run_cell`: re-running a sweep skips the
finished cells, resumes the interrupted ones and completes the ones that lack an evaluation or
a planning.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from calibration.core.config import user_errors_exit
from calibration.core.console import route_logging, study_cell
from calibration.core.sweep import follow_sweep, leave_if_stopped
from calibration.experiments.cells import run_cell


@hydra.main(config_path="../configs", config_name="study", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """One cell; a failure is reported and leaves the cell incomplete, so the rest of a sweep
    goes on and a re-run picks the cell up again."""
    route_logging(cfg)
    follow_sweep()  # a worker stops (its run KILLED) once its sweep's process is gone
    name = f"{cfg.model.name}/{cfg.loss.name}/{cfg.data.name}/{cfg.split.name}/seed {cfg.seed}"
    stopped = None
    try:
        with user_errors_exit(), study_cell(cfg, name) as cell:  # SIGTERM / SIGINT: 128 + n
            try:
                cell.done(run_cell(cfg))
            except Exception as err:  # noqa: BLE001 - a failed cell must not stop the sweep
                cell.failed(err)
                if not cfg.study.keep_going:
                    sys.exit(1)
    except SystemExit as end:
        stopped = end.code if isinstance(end.code, int) and end.code >= 128 else None
        raise
    finally:
        leave_if_stopped(stopped)


if __name__ == "__main__":
    main()
