"""Time each online calibration's update of one control step against the issue's goal.

Run: ``.venv/bin/python benchmarks/bench_aci.py [--peds 20] [--steps 2000] [--against REV]``.
Each control step checks the predictions of the last 12 steps that target the frame just
observed (20 pedestrians each, 240 checks), updates the level and scales the new prediction's
covariances (``calibration.planning.aci``): per method (``planning.sim.calibration``), the
figure is the median over ``--steps`` steps in steady state (12 predictions pending) of
``observe`` + ``planned``, CPU time. With memory across episodes an episode replays the pass's
levels (``replay``), which costs the checks without the update. The per-horizon methods are
timed also by history (``planning.sim.online_by_history``, a third of the pedestrians padded).
``--against REV`` times the ``aci.py`` of git revision ``REV`` too (not by history), step by
step in turn with this one (a shared machine's drift moves both alike), and checks that both
give the same scales.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from calibration.planning import aci
from calibration.planning.config import ONLINE_CALIBRATIONS, PlannerConfig, SimConfig
from calibration.planning.memory import PER_HORIZON

TARGET_MS = 0.1  # issues 21, 31: ≤ 0.1 ms per control step at 20 pedestrians
HORIZON = 12


def module_at(rev: str):
    """``calibration/planning/aci.py`` as it was at git revision ``rev``, as a module."""
    root = Path(__file__).resolve().parents[1]
    source = subprocess.run(
        ["git", "show", f"{rev}:calibration/planning/aci.py"],
        cwd=root,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    name = f"aci_at_{rev.replace('~', '_').replace('^', '_')}"
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(name, loader=None))
    sys.modules[name] = module  # dataclasses look their module up
    exec(compile(source, f"{rev}:aci.py", "exec"), module.__dict__)  # noqa: S102 - our own file
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peds", type=int, default=20)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--against", help="git revision whose aci.py to time beside this one")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n = args.peds
    mean = rng.normal(size=(n, HORIZON, 2))
    cov = np.tile(np.eye(2), (n, HORIZON, 1, 1)) * 0.3
    index = np.arange(n)
    frames = rng.normal(size=(args.steps + HORIZON, n, 2))
    planner = PlannerConfig(horizon=HORIZON)
    padded = index % 3 == 0
    against = {args.against: module_at(args.against)} if args.against else {}
    rows = [
        (method, memory, history)
        for method in ONLINE_CALIBRATIONS
        for memory in (("episode", "dataset") if method != "none" else ("episode",))
        for history in ((False, True) if method in PER_HORIZON else (False,))
    ]
    for method, memory, history in rows:
        versions = {"now": aci} | ({} if history else against)
        sim = SimConfig(calibration=method, aci_gamma=0.01, online_by_history=history)
        online = {k: m.online_calibrator(planner, sim) for k, m in versions.items()}
        if memory == "dataset":
            for calibrator in online.values():
                calibrator.replay = np.tile(calibrator.level, (len(frames), 1))
        times = {k: [] for k in versions}
        for step in range(args.steps + HORIZON):
            for key, calibrator in online.items():
                start = time.process_time_ns()
                calibrator.observe(step, frames[step])
                if history:
                    calibrator.planned(step, index, mean, cov, padded=padded)
                else:
                    calibrator.planned(step, index, mean, cov)
                if step >= HORIZON:
                    times[key].append((time.process_time_ns() - start) / 1e6)
        if len(versions) > 1:
            scales = [np.asarray(c.scales()) for c in online.values()]
            assert np.allclose(*scales, rtol=1e-12, atol=0), f"{method}: scales differ"
        for key, spent in times.items():
            median = float(np.median(spent))
            print(
                f"{method:>11s} ({memory} memory{', by history' * history}) [{key}], {n} "
                f"pedestrians x {HORIZON} "
                f"pending predictions: median {median:.4f} ms CPU per control step (p90 "
                f"{np.percentile(spent, 90):.4f} ms) over {len(spent)} steps; goal <= "
                f"{TARGET_MS} ms: {'met' if median <= TARGET_MS else 'NOT met'}"
            )


if __name__ == "__main__":
    main()
