"""The online calibrations in the loop, with the constant-velocity predictor (model-free).

Per dataset and method: the planner's loop coverage of its (1 − p_col) regions (target
0.80), SR / CR / TR, and the per-step collision rate (collided episodes' share of executed
control steps). Needs CALIBRATION_DATA.

    python benchmarks/online_study.py eth hotel
"""

from __future__ import annotations

import argparse
import os

import pandas as pd

from calibration.planning.config import PlannerConfig, SimConfig
from calibration.planning.memory import prepare_memory
from calibration.planning.predictors import PredictorSpec
from calibration.planning.runner import configured_scenarios, run_scenarios

#: (label, SimConfig options)
METHODS = [
    ("none", {}),
    ("aci (episode)", {"calibration": "aci"}),
    ("aci (dataset)", {"calibration": "aci", "aci_memory": "dataset"}),
    ("aci_horizon (dataset)", {"calibration": "aci_horizon", "aci_memory": "dataset"}),
    ("quantile (episode)", {"calibration": "quantile"}),
    ("quantile (dataset)", {"calibration": "quantile", "aci_memory": "dataset"}),
]


def study(data_dir: str, datasets, protocol: str, workers: int) -> pd.DataFrame:
    planner, spec, rows = PlannerConfig(), PredictorSpec(kind="constant_velocity"), []
    for dataset in datasets:
        for label, options in METHODS:
            sim = SimConfig(protocol=protocol, **options)
            scenarios = configured_scenarios(dataset, data_dir, 0.7, planner, sim)
            memory = prepare_memory(dataset, data_dir, 0.7, spec, planner, sim, scenarios)
            e = run_scenarios(scenarios, spec, planner, sim, workers, memory=memory)
            checks = e["region_checks"].sum()
            rows.append(
                {
                    "dataset": dataset,
                    "method": label,
                    "loop_coverage": float((e["region_coverage"] * e["region_checks"]).sum())
                    / checks,
                    "SR": (e["outcome"] == "success").mean(),
                    "CR": (e["outcome"] == "collision").mean(),
                    "TR": (e["outcome"] == "timeout").mean(),
                    "collision_per_step": (e["outcome"] == "collision").sum() / e["steps"].sum(),
                }
            )
            print(pd.DataFrame(rows[-1:]).round(3).to_string(index=False, header=False))
    return pd.DataFrame(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="*", default=["eth", "hotel"])
    parser.add_argument("--protocol", default="paper")
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    args = parser.parse_args()
    data_dir = os.environ.get("CALIBRATION_DATA")
    if not data_dir:
        raise SystemExit("set CALIBRATION_DATA to the ETH/UCY folder.")
    print(
        study(data_dir, args.datasets, args.protocol, args.workers).round(3).to_string(index=False)
    )


if __name__ == "__main__":
    main()
