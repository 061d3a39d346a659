"""Time the adaptive conformal update of one control step against the issue's goal.

Run: ``.venv/bin/python benchmarks/bench_aci.py [--peds 20] [--steps 2000]``. Each control
step of an ACI episode checks the predictions of the last 12 steps that target the frame just
observed (20 pedestrians each, 240 checks), updates α and scales the new prediction's
covariances (``calibration.planning.aci``): the figure is the median over ``--steps`` steps
in steady state (12 predictions pending) of ``observe`` + ``planned``, CPU time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from calibration.planning.aci import AdaptiveConformal

TARGET_MS = 0.1  # issue 21: ≤ 0.1 ms per control step at 20 pedestrians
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
    online = AdaptiveConformal(0.2, gamma=0.01, horizon=HORIZON)
    times = []
    for step in range(args.steps + HORIZON):
        start = time.process_time_ns()
        online.observe(step, frames[step])
        online.planned(step, index, mean, cov)
        if step >= HORIZON:
            times.append((time.process_time_ns() - start) / 1e6)
    median = float(np.median(times))
    print(
        f"ACI update, {n} pedestrians x {HORIZON} pending predictions: median {median:.4f} ms "
        f"CPU per control step (p90 {np.percentile(times, 90):.4f} ms) over {len(times)} steps; "
        f"goal <= {TARGET_MS} ms: {'met' if median <= TARGET_MS else 'NOT met'}"
    )


if __name__ == "__main__":
    main()
