"""benchmarks/oracle_parity.py without the original code: its data feeding and its refusals."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from calibration import OBS_LEN
from calibration.data.windows import build_windows

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import oracle_parity as op  # noqa: E402


def scene_set():
    """Two windows of a toy part: frames 0..209 step 10, three walkers (one leaves early)."""
    rng = np.random.default_rng(0)
    rows = []
    for ped, frames in ((1, range(0, 210, 10)), (2, range(0, 210, 10)), (3, range(0, 200, 10))):
        xy = np.round(np.cumsum(rng.normal(0.4, 0.2, (len(frames), 2)), 0), 2)
        rows += [(f, ped, x, y) for f, (x, y) in zip(frames, xy, strict=True)]
    return build_windows(np.array(rows, dtype=np.float64), "toy")


def test_displacements_rebuild_our_positions():
    scenes = scene_set()
    seq, rel = op.window_tensors(scenes.positions)
    assert seq.shape == rel.shape == (scenes.num_sequences, 2, 20)
    assert torch.all(rel[:, :, 0] == 0)
    rebuilt = seq[:, :, :1] + rel.double().cumsum(2)
    expected = torch.from_numpy(scenes.positions.transpose(0, 2, 1).astype(np.float64))
    torch.testing.assert_close(rebuilt, expected, atol=1e-5, rtol=0)


def test_equal_steps_in_the_files_decimals_are_equal_displacements():
    """1.00 → 1.01 and 1.06 → 1.07 differ in float32 arithmetic, not in the original's float64 of
    the rounded values cast to float32: its graph weight 1 / ‖Δ‖ is 0 only if the two are equal."""
    positions = np.array([[[1.00, 0.0], [1.01, 0.0]], [[1.06, 0.0], [1.07, 0.0]]], np.float32)
    assert positions[0, 1, 0] - positions[0, 0, 0] != positions[1, 1, 0] - positions[1, 0, 0]
    _, rel = op.window_tensors(positions)
    assert rel[0, 0, 1] == rel[1, 0, 1]


def test_the_original_dataset_holds_our_scenes_in_its_layout():
    """Per scene, the original's tensors (obs [n, 2, 8], future displacements [n, 2, 12]) are our
    windows: the targets cumulate from the last observed position to our future positions."""
    scenes = scene_set()
    utils = SimpleNamespace(TrajectoryDataset=type("TrajectoryDataset", (), {}))
    utils.poly_fit = lambda traj, traj_len, threshold: float(traj.shape == (2, 20))
    graphs = lambda utils, data: {"v_obs": [data.obs_traj_rel[s:e] for s, e in data.seq_start_end]}  # noqa: E731
    data = op.original_dataset(utils.TrajectoryDataset, utils, scenes, graphs)
    assert data.num_seq == len(scenes) == 2
    assert torch.all(data.non_linear_ped == 1) and data.loss_mask.shape == (
        scenes.num_sequences,
        20,
    )
    for s, (start, end) in enumerate(data.seq_start_end):
        positions, _ = scenes.scene(s)
        assert data.obs_traj[start:end].shape == (len(positions), 2, OBS_LEN)
        future = data.obs_traj[start:end, :, -1:] + data.pred_traj_rel[start:end].cumsum(2)
        torch.testing.assert_close(future, data.pred_traj[start:end], atol=1e-5, rtol=0)
        expected = torch.from_numpy(positions[:, OBS_LEN:].transpose(0, 2, 1))
        torch.testing.assert_close(data.pred_traj[start:end], expected, atol=1e-5, rtol=0)
        assert torch.equal(data.v_obs[s], data.obs_traj_rel[start:end])


@pytest.mark.parametrize(
    ("option", "repo", "commit"),
    [
        ("--stgcnn", "abduallahmohamed/Social-STGCNN", "333d3a5"),
        ("--dstigcn", "Chenwangxing/DSTIGCN_Master", "32a6dd9"),
    ],
)
def test_a_path_without_the_original_code_is_one_line(tmp_path, option, repo, commit):
    (tmp_path / "train.py").write_text("print('not it')\n")
    with pytest.raises(SystemExit) as exit_:
        op.main([option, str(tmp_path), "--out", str(tmp_path / "rows.csv")])
    message = str(exit_.value)
    assert "\n" not in message and option in message
    assert f"https://github.com/{repo}" in message and commit in message
    assert not (tmp_path / "rows.csv").exists()


def test_rows_already_written_are_skipped(tmp_path):
    out = tmp_path / "rows.csv"
    row = dict.fromkeys(op.COLUMNS, 0.5) | {"model": "dstigcn", "dataset": "eth", "seed": 3}
    op.append_row(out, row)
    op.append_row(out, row | {"seed": 4})
    assert op.done_rows(out) == {("dstigcn", "eth", 3), ("dstigcn", "eth", 4)}
    assert out.read_text().splitlines()[0] == ",".join(op.COLUMNS)
    assert op.seed_list("0-5") == [0, 1, 2, 3, 4, 5] and op.seed_list("1,4") == [1, 4]
