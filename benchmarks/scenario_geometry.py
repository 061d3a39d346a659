"""The planning scenarios' geometry beside the paper's, under the readings it leaves open.

The paper (Experiments) cuts 40-frame scenarios every 20 frames from each test part, puts "a
rectangular region enclosing the ground-truth trajectories of pedestrians" around each, and
counts 44 / 64 / 52 / 108 scenarios (start-goal episodes) on ETH / HOTEL / UNIV / ZARA with
scene densities 0.16 / 0.26 / 0.31 / 0.15 ped/m². Per dataset and reading this prints the
episodes, the density (pedestrians present per frame, averaged, over the rectangle's area;
and distinct pedestrians of the window over it) and the start-goal distance (mean ± standard
error over episodes). Readings:

- ``any frame`` (ours): the rectangle around every position of the window;
- ``whole window``: around the pedestrians present in all of its frames;
- ``scored``: around the pedestrians with a full 20-frame track (8 observed + 12 predicted)
  in the window, the ones a predictor is scored on;
- ``+1 m`` / ``-1 m``: today's rectangle grown or shrunk by 1 m on every side;
- ``last window dropped``: today's, without each test part's last window (the scenario
  count alone).

    CALIBRATION_DATA=<ETH/UCY folder> python benchmarks/scenario_geometry.py eth hotel
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import pandas as pd

from calibration.planning.scenarios import PAIRS, dataset_scenarios, start_goal

PAPER = {
    "eth": {"episodes": 44, "density": 0.16},
    "hotel": {"episodes": 64, "density": 0.26},
    "univ": {"episodes": 52, "density": 0.31},
    "zara": {"episodes": 108, "density": 0.15},
}
FULL_TRACK = 20


def _rect(points: np.ndarray) -> np.ndarray:
    """``[4]`` (x_min, y_min, x_max, y_max) of ``points [M, 2]`` (NaN rows ignored)."""
    points = points[~np.isnan(points[:, 0])]
    return np.concatenate([points.min(axis=0), points.max(axis=0)])


def rectangles(scenario) -> dict[str, np.ndarray | None]:
    """The reading → rectangle of one scenario (``None`` where no pedestrian qualifies)."""
    window = scenario.positions[scenario.history : scenario.history + scenario.window]
    present = ~np.isnan(window[..., 0])  # [T, P]
    ours = scenario.rect
    whole = present.all(axis=0)
    run = np.zeros(present.shape[1], int)
    longest = np.zeros(present.shape[1], int)
    for frame in present:
        run = np.where(frame, run + 1, 0)
        longest = np.maximum(longest, run)
    scored = longest >= FULL_TRACK
    grown = ours + np.array([-1.0, -1.0, 1.0, 1.0])
    shrunk = ours + np.array([1.0, 1.0, -1.0, -1.0])
    return {
        "any frame (ours)": ours,
        "whole window": _rect(window[:, whole].reshape(-1, 2)) if whole.any() else None,
        "scored": _rect(window[:, scored].reshape(-1, 2)) if scored.any() else None,
        "+1 m": grown,
        "-1 m": shrunk if np.all(shrunk[2:] > shrunk[:2]) else None,
    }


def geometry(dataset: str, data_dir: str) -> pd.DataFrame:
    """One row per reading: episodes, densities, start-goal distance (mean, standard error)."""
    scenarios = dataset_scenarios(dataset, data_dir)
    rows: dict[str, dict[str, list]] = {}
    for scenario in scenarios:
        window = scenario.positions[scenario.history : scenario.history + scenario.window]
        present = ~np.isnan(window[..., 0])
        for reading, rect in rectangles(scenario).items():
            if rect is None:
                continue
            area = float(np.prod(rect[2:] - rect[:2]))
            row = rows.setdefault(reading, {"per_frame": [], "distinct": [], "distance": []})
            row["per_frame"].append(present.sum(axis=1).mean() / area)
            row["distinct"].append(present.any(axis=0).sum() / area)
            for pair in PAIRS:
                start, goal = start_goal(rect, pair)
                row["distance"].append(float(np.linalg.norm(goal - start)))
    out = []
    for reading, row in rows.items():
        distance = np.asarray(row["distance"])
        out.append(
            {
                "dataset": dataset,
                "reading": reading,
                "episodes": len(distance),
                "density_per_frame": float(np.mean(row["per_frame"])),
                "density_distinct": float(np.mean(row["distinct"])),
                "start_goal_m": float(distance.mean()),
                "start_goal_se": float(distance.std(ddof=1) / np.sqrt(len(distance))),
            }
        )
    last = {s.name.rpartition("/")[0] for s in scenarios}  # one last window per scene file
    out.append({"dataset": dataset, "reading": "last window dropped"})
    out[-1]["episodes"] = len(PAIRS) * (len(scenarios) - len(last))
    paper = PAPER.get(dataset, {})
    out.append({"dataset": dataset, "reading": "paper"} | paper)
    return pd.DataFrame(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="*", default=["eth", "hotel", "univ", "zara"])
    args = parser.parse_args()
    data_dir = os.environ.get("CALIBRATION_DATA")
    if not data_dir:
        raise SystemExit("set CALIBRATION_DATA to the ETH/UCY folder.")
    table = pd.concat([geometry(d, data_dir) for d in args.datasets], ignore_index=True)
    print(table.round(3).to_string(index=False))


if __name__ == "__main__":
    main()
