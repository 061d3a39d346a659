"""The in-distribution split's readings (``split.unit``): frames (today's), windows, pedestrians."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from omegaconf import open_dict
from synthetic import scene_tracks

from calibration.analysis.shift import split_readings
from calibration.core.config import compose_config, training_errors
from calibration.data.datasets import scenes_of
from calibration.data.splits import (
    MIN_TRAIN_WINDOWS,
    MIN_VAL_WINDOWS,
    build_split,
    in_distribution_parts,
    pedestrian_parts,
    temporal_parts,
    window_parts,
)
from calibration.data.tracks import read_tracks
from calibration.data.windows import SEQ_LEN, SceneSet, build_windows
from calibration.forecasting.fitting import cell_key
from calibration.planning.config import PlannerConfig

ROOT = Path(__file__).resolve().parent.parent
FIELDS = ("positions", "ped_ids", "ptr", "start_frames", "sources")


def spans(scenes: SceneSet, tracks: np.ndarray) -> np.ndarray:
    """``[S, 2]`` first and last frame of each window."""
    frames = np.unique(tracks[:, 0])
    first = np.searchsorted(frames, scenes.start_frames)
    return np.stack([frames[first], frames[first + SEQ_LEN - 1]], axis=1)


@pytest.mark.parametrize("dataset", ["eth", "hotel", "zara"])
def test_frames_is_todays_split_bit_for_bit(data_dir, dataset):
    parts = build_split(data_dir, dataset, "in_distribution", unit="frames")
    # today's loop, written out: each file cut by frame, windows built within each part
    today: dict[str, list[SceneSet]] = {"train": [], "val": [], "test": []}
    for source in dict.fromkeys(parts["test"].sources):
        tracks = read_tracks(data_dir / "all_data" / f"{source}.txt")
        for part, rows in temporal_parts(tracks).items():
            today[part].append(build_windows(rows, source))
    for part, sets in today.items():
        expected = SceneSet.concat(sets)
        for field in FIELDS:
            np.testing.assert_array_equal(getattr(parts[part], field), getattr(expected, field))


def test_windows_cuts_the_windows_in_time_order_and_drops_the_straddlers():
    tracks = scene_tracks(3)
    whole = build_windows(tracks, "s")
    parts = window_parts(tracks, "s", cut=0.7, val_share=0.1)
    n_test = round(0.7 * len(whole))
    n_val = round(0.9 * n_test)
    np.testing.assert_array_equal(parts["train"].start_frames, whole.start_frames[:n_val])
    np.testing.assert_array_equal(parts["val"].start_frames, whole.start_frames[n_val:n_test])
    earlier = np.concatenate([spans(parts[p], tracks) for p in ("train", "val")])
    later = spans(whole.select(np.arange(len(whole)) >= n_test), tracks)
    shares = later[:, 0] <= earlier[:, 1].max()  # windows start in order: the last end decides
    assert 0 < shares.sum() < len(later), "the scene should have straddlers and clean windows"
    np.testing.assert_array_equal(parts["test"].start_frames, whole.start_frames[n_test:][~shares])
    test = spans(parts["test"], tracks)
    overlap = (test[:, None, 0] <= earlier[None, :, 1]) & (earlier[None, :, 0] <= test[:, None, 1])
    assert not overlap.any()
    kept = parts["test"].ptr[-1]
    np.testing.assert_array_equal(parts["test"].positions, whole.positions[-kept:])


def test_pedestrians_keeps_test_pedestrians_out_of_training_and_validation():
    tracks = scene_tracks(5)
    whole = build_windows(tracks, "s")
    parts = pedestrian_parts(tracks, "s", cut=0.7, val_share=0.1)
    counted = np.unique(whole.ped_ids)
    first = np.array([tracks[tracks[:, 1] == p, 0].min() for p in counted])
    order = counted[np.lexsort((counted, first))]
    n_test = round(0.7 * len(order))
    n_val = round(0.9 * n_test)
    groups = [set(order[:n_val]), set(order[n_val:n_test]), set(order[n_test:])]
    ids = {p: set(parts[p].ped_ids) for p in ("train", "val", "test")}
    assert ids["train"] <= groups[0] and ids["test"] <= groups[2]
    assert ids["val"] <= groups[0] | groups[1] and not ids["test"] & (ids["train"] | ids["val"])
    # every window is where the rule puts it: its latest group, or dropped when it mixes test in
    for s in range(len(whole)):
        peds = set(whole.scene(s)[1])
        latest = max(i for i, g in enumerate(groups) if peds & g)
        mixed = latest == 2 and not peds <= groups[2]
        name = ("train", "val", "test")[latest]
        assert (whole.start_frames[s] in parts[name].start_frames) != mixed
    assert sum(len(p) for p in parts.values()) < len(whole), "the scene should mix some windows"


def test_an_unknown_unit_is_one_line_naming_the_choices(data_dir):
    with pytest.raises(ValueError) as err:
        build_split(data_dir, "eth", "in_distribution", unit="people")
    assert str(err.value) == (
        "unknown split.unit 'people'; choose one of ['frames', 'windows', 'pedestrians']."
    )


@pytest.mark.parametrize("unit", ["windows", "pedestrians"])
def test_a_reading_with_too_few_windows_is_refused_naming_the_counts(data_dir, unit):
    parts = in_distribution_parts(data_dir, "eth", unit, val_share=0.02)
    train, val = len(parts["train"]), len(parts["val"])
    assert train >= MIN_TRAIN_WINDOWS and val < MIN_VAL_WINDOWS
    with pytest.raises(ValueError) as err:
        build_split(data_dir, "eth", "in_distribution", val_share=0.02, unit=unit)
    message = str(err.value)
    assert "\n" not in message
    assert f"leaves eth {train} training and {val} validation windows" in message
    assert len(build_split(data_dir, "eth", "in_distribution", unit=unit)["val"]) >= 5
    # today's reading is never refused: ETH's real cut holds 4 validation windows
    assert len(build_split(data_dir, "eth", "in_distribution", val_share=0.02)["val"]) < 5


def test_the_validation_floor_is_split_conformals_at_the_planners_p_col():
    assert MIN_VAL_WINDOWS == math.ceil(1 / PlannerConfig().p_col) == 5


def test_each_unit_is_its_own_cell_and_frames_keeps_todays_key():
    cell = ["model=social_stgcnn", "loss=nll", "data=eth", "split=in_distribution"]
    keys = {
        u: cell_key(compose_config("study", [*cell, f"split.unit={u}"]))
        for u in ("frames", "windows", "pedestrians")
    }
    today = compose_config("study", cell)
    with open_dict(today):
        del today.split["unit"]  # the cell as composed before the option existed
    assert keys["frames"] == cell_key(today)
    assert len(set(keys.values())) == 3


def test_todays_eth_cut_is_the_one_the_docs_describe(real_data):
    parts = build_split(real_data, "eth", "in_distribution", unit="frames")
    counts = {p: (len(s), len(np.unique(s.ped_ids))) for p, s in parts.items()}
    assert counts["train"] == (23, 9) and counts["val"] == (4, 4)


def test_the_committed_readings_table_is_the_data(real_data):
    """``docs/tables/split_readings.csv`` (``python benchmarks/split_readings.py --out <it>``)
    is what the readings give on the real files, and its counts add up."""
    committed = pd.read_csv(ROOT / "docs" / "tables" / "split_readings.csv")
    fresh = split_readings(real_data, ("eth", "hotel")).astype({"pedestrians": float})
    fresh = fresh.astype({"tracks": float})
    pd.testing.assert_frame_equal(committed, fresh, check_dtype=False, check_exact=False, atol=1e-4)
    for (dataset, _), g in committed.groupby(["dataset", "unit"]):
        whole = sum(
            len(build_windows(read_tracks(real_data / "all_data" / f"{s}.txt"), s))
            for s in scenes_of(dataset)
        )
        assert g["windows"].sum() == whole


def test_planning_refuses_a_checkpoint_of_another_reading(monkeypatch):
    from types import SimpleNamespace

    from calibration.forecasting import forecaster
    from calibration.planning.closed_loop import predictor_spec

    meta = {"data": {"split": "in_distribution", "cut": 0.7, "unit": "windows"}}
    loaded = SimpleNamespace(hparams=SimpleNamespace(meta=meta))
    monkeypatch.setattr(forecaster, "load_forecaster", lambda ckpt: loaded)
    with pytest.raises(ValueError, match="trained under split.unit=windows") as err:
        predictor_spec("checkpoint", "best.ckpt", {}, None)
    assert "\n" not in str(err.value)
    del meta["data"]["unit"]  # today's checkpoints plan after their cut
    assert predictor_spec("checkpoint", "best.ckpt", {}, None)[1] == 0.7


def test_a_cell_checks_its_unit_before_training():
    cell = ["model=social_stgcnn", "loss=nll", "data=eth"]
    (bad,) = training_errors(compose_config("study", [*cell, "split.unit=people"]))
    assert "split.unit" in bad and "frames | windows | pedestrians" in bad
    planned = compose_config("study", [*cell, "split.unit=windows", "study.plan=true"])
    assert [e for e in training_errors(planned) if "study.plan=false" in e]
    assert not training_errors(compose_config("study", [*cell, "split.unit=windows"]))
