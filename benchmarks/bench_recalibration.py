"""Time fitting each post-hoc recalibrator on UNIV's validation splits against the issue's goal.

Run: ``.venv/bin/python benchmarks/bench_recalibration.py [--threads 1] [--repeats 3]``
(needs the ETH/UCY data: CALIBRATION_DATA). The predictor is an untrained VLSTM of the
default size (fitting does not depend on the weights, only on the number of windows). Each
figure is the best of ``--repeats`` calls of ``calibration.forecasting.posthoc.fit``: one scoring
pass
over the validation windows in batches of 64 (position Gaussians and targets) plus the fit.
"""

from __future__ import annotations

import argparse
import time

import torch

from calibration.core.config import compose_config
from calibration.data.splits import build_split
from calibration.forecasting.posthoc import METHODS, fit
from calibration.forecasting.scoring import RawPredictor
from calibration.models import build_model

SPLITS = ("in_distribution", "leave_one_out")
TARGET_S = 5.0  # issue: fitting on the UNIV validation split takes ≤ 5 s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data_dir = compose_config("evaluate").paths.data_dir
    torch.manual_seed(0)
    predict = RawPredictor(build_model("vlstm")).eval()
    for split in SPLITS:
        scenes = build_split(str(data_dir), "univ", split)["val"]
        print(
            f"UNIV {split} validation: {len(scenes)} windows, {scenes.num_sequences} "
            f"pedestrian-sequences × 12 steps; VLSTM, {args.threads} thread(s)"
        )
        bench(predict, scenes, args.repeats)


def bench(predict, scenes, repeats: int) -> None:
    for method in METHODS:
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            recalibrator = fit(method, predict, scenes, "val")
            times.append(time.perf_counter() - start)
        best = min(times)
        print(
            f"  {method:>15s}: {best:6.2f} s (target ≤ {TARGET_S:.0f} s: "
            f"{'met' if best <= TARGET_S else 'MISSED'}), "
            f"val mean |ΔESV| {recalibrator.fit_info['mean_abs_desv_before']:.3f} → "
            f"{recalibrator.fit_info['mean_abs_desv_after']:.3f}"
        )


if __name__ == "__main__":
    main()
