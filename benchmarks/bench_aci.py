"""Time each online calibration's update of one control step against the issue's goal.

Run: ``.venv/bin/python benchmarks/bench_aci.py [--peds 20] [--steps 2000]``. Each control
step checks the predictions of the last 12 steps that target the frame just observed (20
pedestrians each, 240 checks), updates the level and scales the new prediction's covariances
(``calibration.planning.aci``): per method (``planning.sim.calibration``), the figure is the
median over ``--steps`` steps in steady state (12 predictions pending) of ``observe`` +
``planned``, CPU time. With memory across episodes an episode replays the pass's levels
(``replay``), which costs the checks without the update.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from calibration.planning.aci import online_calibrator
from calibration.planning.config import ONLINE_CALIBRATIONS, PlannerConfig, SimConfig

TARGET_MS = 0.1  # issues 21, 31: ≤ 0.1 ms per control step at 20 pedestrians
HORIZON = 12


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peds", type=int, default=20)
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n = args.peds
    mean = rng.normal(size=(n, HORIZON, 2))
    cov = np.tile(np.eye(2), (n, HORIZON, 1, 1)) * 0.3
    index = np.arange(n)
    frames = rng.normal(size=(args.steps + HORIZON, n, 2))
    planner = PlannerConfig(horizon=HORIZON)
    for method in ONLINE_CALIBRATIONS:
        for memory in ("episode", "dataset") if method != "none" else ("episode",):
            online = online_calibrator(planner, SimConfig(calibration=method, aci_gamma=0.01))
            if memory == "dataset":
                online.replay = np.tile(online.level, (len(frames), 1))
            times = []
            for step in range(args.steps + HORIZON):
                start = time.process_time_ns()
                online.observe(step, frames[step])
                online.planned(step, index, mean, cov)
                if step >= HORIZON:
                    times.append((time.process_time_ns() - start) / 1e6)
            median = float(np.median(times))
            print(
                f"{method:>11s} ({memory} memory), {n} pedestrians x {HORIZON} pending "
                f"predictions: median {median:.4f} ms CPU per control step (p90 "
                f"{np.percentile(times, 90):.4f} ms) over {len(times)} steps; goal <= "
                f"{TARGET_MS} ms: {'met' if median <= TARGET_MS else 'NOT met'}"
            )


if __name__ == "__main__":
    main()
