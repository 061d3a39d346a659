"""The readings of the paper's "the robot freezes", measured on real scenarios.

Each predictor is planned once per dataset and protocol with no freeze rule
(``planning.sim.freeze=none``, every step recorded); a freeze rule only ever ends an episode
earlier, so each reading's outcome is found by replaying its rule over the recorded steps:
the first step at which it fires makes the episode a ``frozen`` timeout, else the episode
ends as it did without the rule. (The first steps of every episode are the same under every
rule, so this equals planning each reading anew.)

    python benchmarks/freeze_study.py                       # constant velocity, eth + hotel
    python benchmarks/freeze_study.py --checkpoints results/fidelity --out freeze.csv

``--checkpoints`` adds the seed-0 checkpoints of the four NLL cells of the record. Prints
SR / CR / TR (and TR by cause) and the successful episodes' navigation time and path length
per predictor, dataset, protocol and reading. Needs CALIBRATION_DATA.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import pandas as pd

from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.predictors import PredictorSpec
from calibration.planning.runner import configured_scenarios, run_scenarios
from calibration.planning.simulator import frozen

#: (name, rule, window in seconds): today's rule first, then the candidates.
READINGS = [
    ("motion 2 s (former default)", "motion", 2.0),
    ("motion 10 s", "motion", 10.0),
    ("standstill 2 s", "standstill", 2.0),
    ("standstill 5 s", "standstill", 5.0),
    ("progress 5 s", "progress", 5.0),
    ("progress 10 s", "progress", 10.0),
    ("infeasible 2 s", "infeasible", 2.0),
    ("infeasible 4 s", "infeasible", 4.0),
    ("none (time limit)", "none", 2.0),
]
ARCHS = ("vlstm", "slstm", "social_stgcnn", "dstigcn")


def replay(row, rule: str, window_s: float, dt: float) -> tuple[str, str, int]:
    """``(outcome, timeout cause, steps)`` of a no-freeze episode under ``rule``."""
    trace = row.trace
    sim = SimConfig(freeze=rule, freeze_window_s=window_s)
    last_turn = trace[-1]["theta"] + dt * trace[-1]["omega"] if trace else 0.0  # Euler
    full = {
        "path": list(row.path),
        "heading": [step["theta"] for step in trace] + [last_turn],
        "goal_distance": [step["goal_distance_m"] for step in trace] + [row.goal_distance_m],
        "feasible": [step["status"] == "solved" for step in trace],
    }
    window = sim.freeze_steps(dt)
    last = len(trace) if row.outcome == "timeout" else len(trace) - 1
    for k in range(1, last + 1):
        history = {key: values[: k if key == "feasible" else k + 1] for key, values in full.items()}
        if frozen(rule, history, window, sim):
            return "timeout", "frozen", k
    return row.outcome, row.timeout_cause, len(trace)


def summarise(episodes: pd.DataFrame, dt: float) -> dict:
    """SR / CR / TR, TR by cause, and the successes' navigation time and path length."""
    n = len(episodes)
    out = {o: (episodes["outcome"] == o).sum() / n for o in ("success", "collision", "timeout")}
    for cause in ("frozen", "time_limit", "recording_end", "window_end", "error"):
        out[f"TR_{cause}"] = (episodes["cause"] == cause).sum() / n
    won = episodes[episodes["outcome"] == "success"]
    out["nav_time_s"] = float(won["steps"].mean() * dt) if len(won) else np.nan
    out["path_m"] = float(won["path_length_m"].mean()) if len(won) else np.nan
    out["episodes"] = n
    return out


def seed0_checkpoints(record: Path, dataset: str) -> dict[str, str]:
    """``{arch: best.ckpt}`` of the seed-0 NLL cells of ``dataset`` at the profile's defaults."""
    found = {}
    for folder in sorted(record.glob(f"*-nll-{dataset}-in_distribution-s0-*")):
        meta = json.loads((folder / "record.json").read_text())
        arch = folder.name.split("-nll-")[0]
        if arch in ARCHS and not any(o.startswith("space=") for o in meta["overrides"]):
            found[arch] = str(folder / meta["files_dir"] / "best.ckpt")
    return found


def study(data_dir: str, datasets, protocols, record: Path | None, workers: int) -> pd.DataFrame:
    from calibration.planning.closed_loop import predictor_spec

    planner = PlannerConfig()
    rows = []
    for dataset in datasets:
        predictors = {"constant_velocity": None}
        if record is not None:
            predictors |= seed0_checkpoints(record, dataset)
        for name, ckpt in predictors.items():
            if ckpt is None:
                spec, cut = PredictorSpec(kind="constant_velocity"), 0.7
            else:
                spec, cut = predictor_spec("checkpoint", ckpt, {}, None)
            for protocol in protocols:
                sim = SimConfig(protocol=protocol, freeze="none")
                scenarios = configured_scenarios(dataset, data_dir, cut, planner, sim)
                episodes = run_scenarios(
                    scenarios, spec, planner, sim, workers, keep_artefacts=True, record_steps=True
                )
                for label, rule, window in READINGS:
                    replayed = [replay(r, rule, window, planner.dt) for r in episodes.itertuples()]
                    table = episodes.assign(
                        outcome=[o for o, _, _ in replayed],
                        cause=[c for _, c, _ in replayed],
                        steps=[s for _, _, s in replayed],
                    )
                    rows.append(
                        {"predictor": name, "dataset": dataset, "protocol": protocol}
                        | {"reading": label}
                        | summarise(table, planner.dt)
                    )
                print(pd.DataFrame(rows[-len(READINGS) :]).round(3).to_string(index=False))
    return pd.DataFrame(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=["eth", "hotel"])
    parser.add_argument("--protocols", nargs="+", default=["paper", "strict"])
    parser.add_argument("--checkpoints", type=Path, help="a results record, e.g. results/fidelity")
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--out", type=Path, help="also write the table as CSV")
    args = parser.parse_args()
    data_dir = os.environ.get("CALIBRATION_DATA")
    if not data_dir:
        raise SystemExit("set CALIBRATION_DATA to the ETH/UCY folder.")
    table = study(data_dir, args.datasets, args.protocols, args.checkpoints, args.workers)
    if args.out:
        table.to_csv(args.out, index=False)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
