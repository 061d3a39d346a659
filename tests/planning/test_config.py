"""configs/planning/default.yaml mirrors the planner's dataclass defaults."""

from __future__ import annotations

from calibration.config import compose_config
from calibration.planning.mpc import PlannerConfig
from calibration.planning.simulator import SimConfig


def test_planning_yaml_equals_dataclass_defaults():
    cfg = compose_config("plan")
    assert dict(cfg.planning.planner) == PlannerConfig().to_dict()
    assert dict(cfg.planning.sim) == SimConfig().to_dict()
