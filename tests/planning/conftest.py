"""Fixtures of the planning tests."""

from __future__ import annotations

import numpy as np
import pytest
from planning_helpers import scenario_of

from calibration.planning.scenarios import Scenario


@pytest.fixture
def static_ped() -> Scenario:
    """One pedestrian standing at (8, 0) for 40 frames."""
    return scenario_of(np.tile([8.0, 0.0], (40, 1, 1)))
