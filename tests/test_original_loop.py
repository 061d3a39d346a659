"""``train.loop=original``: the original Social-STGCNN / DSTIGCN loops as a reading — the
per-scene loss against a slow hand loop, equal weight per scene whatever its size, the
unbounded likelihood against scipy, the original's skipped scenes, uniform batches, divergence
flagged instead of failed, its own cell key, and one-line errors."""

from __future__ import annotations

import math

import mlflow
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from scipy.stats import multivariate_normal

from calibration.core.config import compose_config
from calibration.core.gaussian import Gaussian2D
from calibration.data.datamodule import SizeBucketSampler, UniformSampler
from calibration.forecasting.fitting import cell_key, module_options, train
from calibration.forecasting.forecaster import Diverged, DivergenceCheck, Forecaster
from calibration.forecasting.loops import epoch_positions, kept, loop_errors, original_loss
from calibration.losses import NLLLoss
from calibration.losses.nll import DENSITY_FLOOR, scene_nll

T = 12
CAP = -math.log(DENSITY_FLOOR)  # 46.05


def padded_batch(sizes: list[int], seed: int = 0):
    """Raw outputs, targets and mask of scenes of ``sizes`` pedestrians padded to the largest;
    padded slots hold NaN, which must not reach any value."""
    gen = torch.Generator().manual_seed(seed)
    b, n = len(sizes), max(sizes)
    raw = torch.randn(b, n, T, 5, generator=gen, dtype=torch.float64) * 0.7
    target = torch.randn(b, n, T, 2, generator=gen, dtype=torch.float64)
    mask = torch.zeros(b, n, T, dtype=torch.bool)
    for s, size in enumerate(sizes):
        mask[s, :size] = True
    raw[~mask], target[~mask] = math.nan, math.nan
    return raw, target, mask


def closed_form_nll(raw: np.ndarray, x: np.ndarray) -> float:
    """−log N(x; μ, Σ) with σ = exp, ρ = tanh of the raw outputs (scipy's density)."""
    sx, sy, rho = math.exp(raw[2]), math.exp(raw[3]), math.tanh(raw[4])
    cov = [[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]]
    return -multivariate_normal(mean=raw[:2], cov=cov).logpdf(x)


def test_the_per_scene_loss_equals_a_slow_loop_over_scenes():
    sizes = [2, 5, 3, 4]
    raw, target, mask = padded_batch(sizes)
    target[1, 0, 3] = raw[1, 0, 3, :2] + 40.0  # far beyond the density floor
    g = Gaussian2D.from_raw(raw, bounded=False)
    per_scene = scene_nll(g.mean, g.cov, target, mask)
    position, last = epoch_positions(batch_idx=3, batch_size=4, n=4, last_batch=True)
    loss = original_loss(per_scene, kept(position, group=8, last=last), per_forward=4)

    # by hand: scene positions 12..15 of an epoch ending at 15, groups of 8 → 15 is dropped
    # twice over (the 16th scene of a group and the epoch's last); the rest summed, ÷ 4
    means = []
    for s, size in enumerate(sizes):
        terms = [
            min(closed_form_nll(raw[s, p, t].numpy(), target[s, p, t].numpy()), CAP)
            for p in range(size)
            for t in range(T)
        ]
        means.append(sum(terms) / len(terms))
    assert per_scene.tolist() == pytest.approx(means, rel=1e-9)
    assert closed_form_nll(raw[1, 0, 3].numpy(), target[1, 0, 3].numpy()) > CAP  # floored
    assert float(loss) == pytest.approx(sum(means[:3]) / 4, rel=1e-9)


def test_a_scene_of_2_and_one_of_20_weigh_the_same():
    """The 20-pedestrian scene is the 2-pedestrian one ten times over: under the original
    loss both scenes pull their parameters equally; pooled (ours), ten times apart."""
    raw, target, _ = padded_batch([2])
    pad = (0, 0, 0, 0, 0, 18)  # 2 → 20 slots (zeros: the gradient is summed over real ones)
    both = torch.stack([F.pad(raw[0], pad), raw[0].repeat(10, 1, 1)]).requires_grad_()
    tgt = torch.stack([F.pad(target[0], pad), target[0].repeat(10, 1, 1)])
    mask = torch.ones(2, 20, T, dtype=torch.bool)
    mask[0, 2:] = False

    def pull(loss_fn) -> tuple[float, float]:
        both.grad = None
        g = Gaussian2D.from_raw(both, bounded=False)
        loss_fn(g.mean, g.cov, tgt, mask).backward()
        grad = (both.grad.abs() * mask[..., None]).sum(dim=(1, 2, 3))
        return float(grad[0]), float(grad[1])

    small, big = pull(lambda *a: original_loss(scene_nll(*a), torch.tensor([True, True]), 2))
    assert small == pytest.approx(big, rel=1e-9) and small > 0
    small, big = pull(NLLLoss())
    assert big == pytest.approx(10 * small, rel=1e-9)


def test_the_unbounded_likelihood_is_the_closed_form_bivariate_normal():
    """σ = exp and ρ = tanh unclamped (the originals'), also where ours clamps: σ below 1e-3
    or above 1e2, |ρ| above 0.99."""
    raw = torch.tensor(
        [[0.1, -0.2, -7.5, 0.3, 0.4], [0.0, 0.5, 4.9, 5.0, -3.2], [1.0, 1.0, 0.2, -0.1, 2.8]],
        dtype=torch.float64,
    )
    x = torch.tensor([[0.1001, -0.25], [30.0, -80.0], [1.5, 1.4]], dtype=torch.float64)
    nll = scene_nll(*unbatched(Gaussian2D.from_raw(raw, bounded=False)), x[:, None, None], ones(3))
    want = [closed_form_nll(r.numpy(), p.numpy()) for r, p in zip(raw, x, strict=True)]
    assert max(want) < CAP
    assert nll.tolist() == pytest.approx(want, rel=1e-10)
    bounded = scene_nll(*unbatched(Gaussian2D.from_raw(raw)), x[:, None, None], ones(3))
    assert all(abs(a - b) > 1e-3 for a, b in zip(bounded.tolist(), want, strict=True))


def unbatched(g: Gaussian2D) -> tuple[torch.Tensor, torch.Tensor]:
    """Three entries as three scenes of one pedestrian and one step."""
    return g.mean[:, None, None], g.cov[:, None, None]


def ones(b: int) -> torch.Tensor:
    return torch.ones(b, 1, 1, dtype=torch.bool)


def test_the_density_floor_caps_the_nll_without_gradient():
    raw = torch.tensor([[0.0, 0.0, -2.0, -2.0, 0.0]], dtype=torch.float64, requires_grad=True)
    g = Gaussian2D.from_raw(raw, bounded=False)
    nll = scene_nll(
        g.mean[:, None, None], g.cov[:, None, None], torch.tensor([[[[9.0, 0]]]]).double(), ones(1)
    )
    assert float(nll) == pytest.approx(CAP)
    nll.sum().backward()
    assert torch.count_nonzero(raw.grad) == 0


@pytest.mark.parametrize("scenes", [300, 256, 130, 40])
def test_the_scenes_added_are_the_originals(scenes):
    """The original adds scene ``cnt`` (0-based) unless its 1-based count is a multiple of 128
    or it is the epoch's last; our batches of 32 (× 4 accumulated) add the same ones."""
    by_hand = [c for c in range(scenes) if (c + 1) % 128 != 0 and c != scenes - 1]
    ours = []
    batches = -(-scenes // 32)
    for i in range(batches):
        n = min(32, scenes - 32 * i)
        position, last = epoch_positions(i, 32, n, last_batch=i == batches - 1)
        ours += position[kept(position, 128, last)].tolist()
    assert ours == by_hand


def test_uniform_batches_are_consecutive_cuts_of_a_permutation():
    sizes = np.array([2, 9, 3, 2, 8, 4, 2, 7, 5, 3, 2, 6, 2])
    sampler = UniformSampler(sizes, batch_size=4, shuffle=True, seed=1)
    epochs = []
    for epoch in range(2):
        sampler.set_epoch(epoch)
        batches = list(sampler)
        assert [len(b) for b in batches] == [4, 4, 4, 1]  # the short one last
        order = sum(batches, [])
        assert order == np.random.default_rng((1, epoch)).permutation(13).tolist()
        epochs.append(order)
    assert epochs[0] != epochs[1]
    assert sum(list(UniformSampler(sizes, 4, shuffle=False)), []) == list(range(13))
    bucketed = list(SizeBucketSampler(sizes, 4, shuffle=True, seed=1, pool=None))
    assert all(list(sizes[b]) == sorted(sizes[b]) for b in bucketed)  # what uniform is not


def test_divergence_is_flagged_instead_of_failing():
    class Trainer:
        current_epoch, global_step, callback_metrics = 3, 40, {}

    flagging = DivergenceCheck(1.0, 5.0, fail=False)
    flagging.on_train_batch_end(Trainer(), None, torch.tensor(math.nan), None, 0)
    flagging.on_train_batch_end(Trainer(), None, torch.tensor(math.inf), None, 1)
    assert flagging.flag.startswith("diverged: training loss nan at epoch 3")
    restored = DivergenceCheck(1.0, 5.0, fail=False)
    restored.load_state_dict(flagging.state_dict())
    assert restored.flag == flagging.flag
    with pytest.raises(Diverged, match="training loss nan"):
        DivergenceCheck(1.0, 5.0).on_train_batch_end(
            Trainer(), None, torch.tensor(math.nan), None, 0
        )


def test_the_loop_keeps_its_own_cell_key():
    base = ["model=social_stgcnn", "loss=nll", "data=hotel", "profile=fidelity"]
    from calibration.experiments.record import _expected_key, overrides_of

    ours = compose_config("study", base)
    original = compose_config("study", [*base, "train.loop=original"])
    assert cell_key(ours) != cell_key(original)
    assert "loop" not in module_options(ours)  # today's keys stand
    assert "train.loop=original" in overrides_of(original)
    assert _expected_key(tuple(overrides_of(original))) == cell_key(original)
    dstigcn = module_options(compose_config("train", ["model=dstigcn", "train.loop=original"]))
    assert dstigcn["model"]["integer_offsets"] and dstigcn["model"]["always_dropout"]
    assert dstigcn["optim"]["weight_decay"] == 1e-4 and dstigcn["optim"]["gradient_clip"] == 10


def test_a_committed_record_keeps_its_key_under_ours(real_data):
    from pathlib import Path

    record = next(Path("results/fidelity").glob("social_stgcnn-nll-hotel-*-s0-*/record.json"))
    import json

    data = json.loads(record.read_text())
    assert cell_key(compose_config("study", data["overrides"])) == data["cell_key"]
    looped = compose_config("study", [*data["overrides"], "train.loop=original"])
    assert cell_key(looped) != data["cell_key"]


def test_unknown_or_unread_loops_are_one_line_errors(tmp_path):
    cfg = compose_config("train", ["train.loop=fast", f"paths.runs_dir={tmp_path}"])
    with pytest.raises(ValueError) as err:
        train(cfg)
    assert str(err.value) == "train.loop=fast must be one of ours | original."
    assert loop_errors("original", "vlstm", "nll") == []  # the LSTMs: test_original_lstm_loop
    assert len(loop_errors("original", "dstigcn", "cdf")) == 1
    with pytest.raises(ValueError, match=r"unknown train.loop 'x'; choose one of \['ours'"):
        Forecaster(**module_options(compose_config("train", ["model=social_stgcnn"])), loop="x")


def test_a_diverging_original_run_finishes_flagged_on_its_best_finite_epoch(
    tmp_path, tracking_uri, data_dir
):
    """SGD at lr 0.3 blows Social-STGCNN up after its first epoch on the synthetic tree: the
    run ends FINISHED with tag ``diverged``, its best checkpoint the finite epoch; val/loss is
    the per-scene mean without the last validation window. At lr 1 no epoch is finite: the
    run fails."""
    from calibration.data.datamodule import scene_loader
    from calibration.data.splits import build_split
    from calibration.forecasting.forecaster import load_forecaster

    cell = [
        "model=social_stgcnn",
        "loss=nll",
        "data=eth",
        "train.loop=original",
        "profile.max_epochs=4",
        f"paths.runs_dir={tmp_path}/runs",
        f"paths.tracking_uri={tracking_uri}",
        f"paths.data_dir={data_dir}",
    ]
    paths = train(compose_config("train", [*cell, "model.train.nll.lr=0.3"]))
    run = mlflow.MlflowClient(tracking_uri).get_run(paths["run_id"])
    assert run.info.status == "FINISHED" and run.data.tags["loop"] == "original"
    assert run.data.tags["diverged"].startswith("diverged: ")
    history = mlflow.MlflowClient(tracking_uri).get_metric_history(paths["run_id"], "val/loss")
    history = [h.value for h in sorted(history, key=lambda h: h.step)]
    assert run.data.tags["best_epoch"] == "0" and math.isfinite(history[0])
    assert len(history) == 4 and not any(math.isfinite(h) for h in history[1:])

    module = load_forecaster(paths["ckpt_best"])
    val = build_split(data_dir=str(data_dir), dataset="eth")["val"]
    with torch.no_grad():
        batch = next(iter(scene_loader(val, len(val), shuffle=False, uniform=True)))
        disp, _, _ = module.distributions(batch)
        per_scene = scene_nll(disp.mean, disp.cov, batch.targets("displacement"), batch.step_mask)
    keep = kept(batch.scene_index, 128, len(val) - 1)
    assert len(val) >= 2 and not keep[-1]
    assert history[0] == pytest.approx(float(per_scene[keep].mean()), rel=1e-5)
    assert history[0] != pytest.approx(float(per_scene.mean()), rel=1e-5)

    with pytest.raises(Diverged, match="no epoch had a finite val/loss"):
        train(compose_config("train", [*cell, "model.train.nll.lr=1"]))
