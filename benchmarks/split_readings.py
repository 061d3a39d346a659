"""The in-distribution split's readings (``split.unit``) on ETH and HOTEL, without training.

    python benchmarks/split_readings.py                 # prints the table
    python benchmarks/split_readings.py --out docs/tables/split_readings.csv

Per dataset, unit (frames: today's cut at 70 % of the frames; windows: at 70 % of the whole
files' windows in time order; pedestrians: at 70 % of the windowed pedestrians in order of
first appearance) and part: windows, distinct pedestrians, tracks, the share of tracks
standing (observed slower than 0.1 m per frame), and the windows dropped (in no part);
``refused``: training refuses the reading (under 10 training or 5 validation windows).
Needs CALIBRATION_DATA.
"""

from __future__ import annotations

import argparse
import os

from calibration.analysis.shift import split_readings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=["eth", "hotel"])
    parser.add_argument("--out", help="write the table as CSV here")
    args = parser.parse_args()
    data_dir = os.environ.get("CALIBRATION_DATA", "data/eth_ucy")
    table = split_readings(data_dir, tuple(args.datasets))
    print(table.to_string(index=False, float_format="%.3f"))
    if args.out:
        table.to_csv(args.out, index=False, float_format="%.4f")


if __name__ == "__main__":
    main()
