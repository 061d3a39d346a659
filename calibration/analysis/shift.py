"""What a split does to a dataset: how fast its pedestrians walk in each part, and how a
model's calibration on the test part depends on walking faster than anyone in training.

- :func:`part_speeds`: per dataset and part (train / val / test of the in-distribution cut),
  the windows, pedestrian tracks and their observed speed (mean step over the 8 observed
  frames, metres per frame): mean, median, 95th percentile, share below 0.1 m (standing).
- :func:`split_readings`: per dataset and in-distribution reading (``split.unit``), each
  part's windows, distinct pedestrians, tracks and share standing, and the windows dropped.
- :func:`speed_calibration`: per counted run with predictions, ΔESV₂ and mean |ΔESV| of its
  test pedestrians observed at most as fast as the training part's 95th percentile
  (``seen``) and faster (``faster``).
- :func:`shift_findings`: where a training part holds far more standing tracks than its test
  part, whether the model is over-confident on both sides of the training speeds.
- :func:`space_markdown`: the other candidate, the NLL baselines' training space, over seeds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from calibration.analysis.tables import ARCH_LABEL

SLOW_M = 0.1  # a mean step below this: standing or shuffling
SPEED_COLUMNS = ["dataset", "part", "windows", "tracks", "mean_m", "median_m", "p95_m", "slow"]
READING_COLUMNS = ["dataset", "unit", "part", "windows", "pedestrians", "tracks", "standing"]
READING_COLUMNS += ["refused"]
CALIBRATION_COLUMNS = ["dataset", "architecture", "loss", "seed", "group", "tracks"]
CALIBRATION_COLUMNS += ["dESV2", "mean_abs_dESV"]


def observed_speed(obs: np.ndarray) -> np.ndarray:
    """Mean step length [m per frame] of each track's observed frames ``obs [P, 8, 2]``."""
    return np.linalg.norm(np.diff(obs, axis=1), axis=-1).mean(1)


def part_speeds(data_dir: str | Path, datasets: tuple[str, ...], split: dict) -> pd.DataFrame:
    """``SPEED_COLUMNS`` for each dataset's parts under the in-distribution ``split``
    (``cut``, ``val_share``, ``min_peds``)."""
    from calibration import OBS_LEN
    from calibration.data.splits import build_split

    rows = []
    for dataset in datasets:
        parts = build_split(data_dir, dataset, "in_distribution", **split)
        for part, scenes in parts.items():
            speed = observed_speed(scenes.positions[:, :OBS_LEN])
            rows.append(
                {
                    "dataset": dataset,
                    "part": part,
                    "windows": len(scenes),
                    "tracks": len(speed),
                    "mean_m": float(speed.mean()) if len(speed) else np.nan,
                    "median_m": float(np.median(speed)) if len(speed) else np.nan,
                    "p95_m": float(np.percentile(speed, 95)) if len(speed) else np.nan,
                    "slow": float((speed < SLOW_M).mean()) if len(speed) else np.nan,
                }
            )
    return pd.DataFrame(rows, columns=SPEED_COLUMNS)


def split_readings(data_dir: str | Path, datasets: tuple[str, ...]) -> pd.DataFrame:
    """``READING_COLUMNS`` per dataset, unit and part (train / val / test, then ``dropped``:
    the windows of the whole files in no part); ``standing``: the share of the part's tracks
    observed slower than ``SLOW_M``; ``refused``: whether training refuses the reading
    (:func:`calibration.data.splits.reading_problem`)."""
    from calibration import OBS_LEN
    from calibration.data.datasets import scene_file, scenes_of
    from calibration.data.splits import UNITS, in_distribution_parts, reading_problem
    from calibration.data.tracks import read_tracks
    from calibration.data.windows import build_windows

    rows = []
    for dataset in datasets:
        whole = sum(
            len(build_windows(read_tracks(scene_file(data_dir, s)), s)) for s in scenes_of(dataset)
        )
        for unit in UNITS:
            parts = in_distribution_parts(data_dir, dataset, unit)
            refused = reading_problem(parts, dataset, unit) is not None
            for part, scenes in parts.items():
                speed = observed_speed(scenes.positions[:, :OBS_LEN])
                rows.append(
                    {
                        "dataset": dataset,
                        "unit": unit,
                        "part": part,
                        "windows": len(scenes),
                        "pedestrians": len(np.unique(scenes.ped_ids)),
                        "tracks": len(speed),
                        "standing": float((speed < SLOW_M).mean()) if len(speed) else np.nan,
                        "refused": refused,
                    }
                )
            dropped = whole - sum(len(p) for p in parts.values())
            rows.append(
                {"dataset": dataset, "unit": unit, "part": "dropped", "windows": dropped}
                | {"refused": refused}
            )
    counts = {"pedestrians": "Int64", "tracks": "Int64"}
    return pd.DataFrame(rows, columns=READING_COLUMNS).astype(counts)


def speed_calibration(runs: pd.DataFrame, speeds: pd.DataFrame) -> pd.DataFrame:
    """``CALIBRATION_COLUMNS``: each in-distribution training run's test pedestrians split at
    its dataset's training 95th percentile of observed speed (groups ``seen`` / ``faster``;
    a group of fewer than 20 tracks is left out)."""
    import torch

    from calibration.metrics.esv import delta_esv

    limit = speeds[speeds["part"] == "train"].set_index("dataset")["p95_m"]
    mine = runs[
        runs["side_of"].isna() & runs["predictions"].notna() & runs["dataset"].isin(limit.index)
    ]
    out = []
    for run in mine.itertuples():
        path = Path(run.predictions)
        if not path.is_file():
            continue
        p = np.load(path)
        fast = observed_speed(p["obs"]) > limit[run.dataset]
        for group, chosen in (("seen", ~fast), ("faster", fast)):
            if chosen.sum() < 20:
                continue
            t = [
                torch.as_tensor(p[k][chosen], dtype=torch.float64)
                for k in ("pos_mean", "pos_cov", "gt")
            ]
            esv = delta_esv(*t)
            out.append(
                {
                    "dataset": run.dataset,
                    "architecture": run.arch,
                    "loss": run.loss,
                    "seed": run.seed,
                    "group": group,
                    "tracks": int(chosen.sum()),
                    "dESV2": float(esv["desv_2"]),
                    "mean_abs_dESV": float(esv["mean_abs_desv"]),
                }
            )
    return pd.DataFrame(out, columns=CALIBRATION_COLUMNS)


def space_markdown(rows: pd.DataFrame) -> list[str]:
    """The space reading per dataset and architecture over seeds (reading rows of
    :mod:`calibration.analysis.choices`, in-distribution): the NLL baselines trained on
    displacements (the default) and on positions, mean ± std of ΔESV₂ and mean |ΔESV|."""
    mine = rows[(rows["reading"] == "space") & (rows["setting"] == "in_distribution")]
    if mine.empty:
        return []
    out = [
        "",
        "The training space, the other candidate: the NLL baselines trained on displacements "
        "(the default) and on positions, scored alike in position space, mean ± std over seeds "
        "(`tables/readings.csv`, rows `space`), displacement → position:",
        "",
        "| dataset | model | seeds | ADE [m] | ΔESV₂ | mean \\|ΔESV\\| |",
        "|---|---|---:|---:|---:|---:|",
    ]
    groups = mine.groupby(["dataset", "architecture", "variant"])  # displacement first
    summary = groups.agg(
        seeds=("seed", "size"),
        ade=("ade", "mean"),
        desv2=("desv_2", "mean"),
        desv2_std=("desv_2", "std"),
        mad=("mean_abs_desv", "mean"),
        mad_std=("mean_abs_desv", "std"),
    ).reset_index()
    for (dataset, arch), g in summary.groupby(["dataset", "architecture"], sort=True):
        if len(g) != 2:
            continue
        d, p = g.itertuples()  # displacement, position
        out.append(
            f"| {dataset.upper()} | {ARCH_LABEL[arch]} | {d.seeds}, {p.seeds} | {d.ade:.3f} → "
            f"{p.ade:.3f} | {d.desv2:+.3f} ± {np.nan_to_num(d.desv2_std):.3f} → {p.desv2:+.3f} "
            f"± {np.nan_to_num(p.desv2_std):.3f} | {d.mad:.3f} ± {np.nan_to_num(d.mad_std):.3f} "
            f"→ {p.mad:.3f} ± {np.nan_to_num(p.mad_std):.3f} |"
        )
    return out


#: A training part this much more often slow than its test part (share of tracks) is a shift
#: in who walks, the reading :func:`shift_findings` states.
SLOW_SHARE_GAP = 0.3


def shift_findings(speeds: pd.DataFrame, calibration: pd.DataFrame, loss: str = "nll") -> list[str]:
    """One line per dataset whose training part is ``SLOW_SHARE_GAP`` more often slow than its
    test part: the two shares, and ``loss``'s mean ΔESV₂ on the test pedestrians within the
    training part's speeds and beyond them; where both are over-confident (< 0), the reading
    that speeds the model never saw do not explain it."""
    share = speeds.pivot_table(index="dataset", columns="part", values="slow")
    groups = calibration[calibration["loss"] == loss].groupby(["dataset", "group"])
    desv2 = groups["dESV2"].mean()
    out = []
    for dataset, row in share.iterrows():
        if not {"train", "test"} <= set(row.index) or row["train"] - row["test"] < SLOW_SHARE_GAP:
            continue
        line = (
            f"- **{dataset.upper()}**: {row['train']:.0%} of the training part's tracks are slow, "
            f"against {row['test']:.0%} of the test part's."
        )
        seen, faster = desv2.get((dataset, "seen")), desv2.get((dataset, "faster"))
        if seen is not None and faster is not None:
            line += (
                f" {loss.upper()} is over-confident where ΔESV₂ < 0: {seen:+.3f} on the test "
                f"pedestrians within the training part's speeds, {faster:+.3f} beyond them."
            )
            if seen < 0 and faster < 0:
                line += (
                    " Over-confident on both sides, so speeds it never saw are not the cause: "
                    "the cut leaves the training part few walkers to learn their spread from."
                )
        out.append(line)
    return ["", *out] if out else []


def shift_markdown(speeds: pd.DataFrame, calibration: pd.DataFrame) -> list[str]:
    """The report's lines on the temporal cut's shift."""
    if speeds.empty:
        return []
    out = [
        "",
        "### Disagreement that no seed explains: the temporal cut's shift",
        "",
        "How fast pedestrians walk in each part of the in-distribution cut (observed mean step "
        f"[m per frame]; slow: below {SLOW_M} m; `tables/noise_speeds.csv`):",
        "",
        "| dataset | part | windows | tracks | mean | median | 95th pct. | slow |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    out += [
        f"| {r.dataset.upper()} | {r.part} | {r.windows} | {r.tracks} | {r.mean_m:.3f} | "
        f"{r.median_m:.3f} | {r.p95_m:.3f} | {r.slow:.0%} |"
        for r in speeds.itertuples()
    ]
    if not calibration.empty:
        out += [
            "",
            "Calibration of the test pedestrians observed at most as fast as the training "
            "part's 95th percentile (*seen*) and faster (*faster*), per run: "
            "`tables/noise_speed_calibration.csv`.",
        ]
        out += shift_findings(speeds, calibration)
    return out
