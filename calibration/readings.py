"""``python -m calibration.readings [profile=claims] [<report override> ...]``: the side
evaluations behind the report's readings (:mod:`calibration.analysis.choices`).

For every cell the profile's report counts, its ``last.ckpt`` (last epoch against best by
validation) and its ``best.ckpt`` with dropout active at scoring, each a side run of the cell's
run (``tracking.side_run``); one already logged is skipped, so a re-run is cheap and an
interrupted one resumes. The readings that need other trainings (training space, the CDF
loss's pooling, full epochs) are study sweeps: ``reproduce.readings`` and
``reproduce.budget_checks`` of the profile, run by ``make reproduce``.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from calibration.analysis.choices import run_side_evaluations
from calibration.core.config import user_errors_exit
from calibration.core.console import route_logging


@hydra.main(config_path="../configs", config_name="report", version_base="1.3")
def main(cfg: DictConfig) -> None:
    route_logging(cfg)
    with user_errors_exit():
        run_side_evaluations(cfg)


if __name__ == "__main__":
    main()
