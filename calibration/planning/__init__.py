"""The uncertainty-aware MPC evaluator: scenarios, convexified MPC, closed loop, metrics.

Entry points: :func:`calibration.planning.runner.run_dataset` (every scenario × start–goal
pair of a dataset, in parallel) → :func:`calibration.planning.metrics.summarise`;
:func:`calibration.planning.runner.plan_scene_file` for one user-supplied tracks file.
"""


def rollout_stem(scenario: str, pair: str) -> str:
    """File stem of the rollout figure of one episode (scenario names hold ``/``)."""
    return f"rollout_{scenario.replace('/', '-')}_{pair}"
