"""``python -m calibration.readings [profile=claims] [<report override> ...]``: the side
evaluations behind the report's readings (:mod:`calibration.reporting.readings`).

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

from calibration.config import compose_config, user_errors_exit
from calibration.console import route_logging, say


def side_evaluations(cfg: DictConfig) -> list[tuple[str, list[str]]]:
    """(run id, ``evaluate`` overrides) of each reading's side evaluation not yet logged, for
    the cells the report ``cfg`` (``configs/report.yaml``) counts."""
    from calibration.reporting.readings import pending_side_evaluations
    from calibration.reporting.runs import load_runs

    uri = str(cfg.paths.tracking_uri)
    counted = load_runs(
        uri,
        cfg.paths.mlflow_experiment,
        dict(cfg.profile),
        list(cfg.get("cell_overrides") or ()),
    ).runs
    todo = []
    for cell in counted.itertuples():
        if isinstance(cell.side_of, str):  # a post-hoc row
            continue
        todo += pending_side_evaluations(uri, cell.run_id, cell.loss, cell.split)
    return todo


@hydra.main(config_path="../configs", config_name="report", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from calibration.evaluate import evaluate

    route_logging(cfg)
    with user_errors_exit():
        todo = side_evaluations(cfg)
        say(f"{len(todo)} side evaluation(s) for the readings of profile {cfg.profile.name}")
        for i, (run_id, overrides) in enumerate(todo, 1):
            say(f"[{i}/{len(todo)}] run {run_id}: {' '.join(overrides)}")
            eval_cfg = compose_config("evaluate", overrides)
            eval_cfg.paths = cfg.paths
            evaluate(eval_cfg)


if __name__ == "__main__":
    main()
