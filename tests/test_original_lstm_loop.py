"""``train.loop=original`` for the LSTMs (Golchoubian's loop): a step's loss and gradient
against a transcription of its per-sequence likelihood and accumulation, its loader's full
batches, its epoch measure (the mean over scenes of their ADE), and a short fit of each."""

from __future__ import annotations

import math

import mlflow
import numpy as np
import pytest
import torch

from calibration.core.config import compose_config
from calibration.data.datamodule import UniformSampler, scene_loader
from calibration.data.splits import build_split
from calibration.forecasting.fitting import cell_key, module_options, train
from calibration.forecasting.forecaster import Forecaster
from calibration.forecasting.loops import ORIGINAL, loop_errors, original_loss, scene_ade

PER_STEP = 10  # the original's batch_size: sequences per optimiser step


def original_sequence_loss(raw: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    """A transcription of the original's loss of one sequence: for each frame and each
    pedestrian present, the bivariate density of the displacement under σ = exp, ρ = tanh,
    floored at 1e-20, −log, summed and divided by the entries counted; then ÷ batch_size.
    ``raw [P, K, 5]`` predicts displacements 2..K+1 of ``positions [P, K + 2, 2]``."""
    mux, muy, sx, sy, corr = raw.unbind(-1)  # [P, K] each: the original's frames × nodes
    sx, sy, corr = torch.exp(sx), torch.exp(sy), torch.tanh(corr)
    step = positions.diff(dim=1)[:, 1:]
    normx, normy = step[..., 0] - mux, step[..., 1] - muy
    z = (normx / sx) ** 2 + (normy / sy) ** 2 - 2 * corr * normx * normy / (sx * sy)
    neg_rho = 1 - corr**2
    density = torch.exp(-z / (2 * neg_rho)) / (2 * math.pi * sx * sy * neg_rho.sqrt())
    result = -torch.log(torch.clamp(density, min=1e-20))
    loss, counter = 0.0, 0
    for frame in range(raw.shape[1]):  # every pedestrian is present in every frame here
        for ped in range(raw.shape[0]):
            loss = loss + result[ped, frame]
            counter += 1
    return loss / counter / PER_STEP


def lstm(arch: str) -> Forecaster:
    cfg = compose_config("train", [f"model={arch}", "loss=nll", "train.loop=original"])
    torch.manual_seed(0)
    return Forecaster(**module_options(cfg)).double().eval()  # eval: no dropout draws


@pytest.mark.parametrize("arch", ["vlstm", "slstm"])
def test_a_step_is_the_originals_per_sequence_losses_accumulated(arch, data_dir):
    """Ten scenes padded into one batch give the loss and the gradient of the original's ten
    sequences run one at a time, each its own mean over (frame, pedestrian) of its observed
    and predicted transitions, ÷ 10, backward after each (Golchoubian train.py:514-528)."""
    module = lstm(arch)
    scenes = build_split(data_dir=str(data_dir), dataset="eth")["train"]
    batch = next(iter(scene_loader(scenes, PER_STEP, shuffle=True, uniform=True)))
    batch.obs, batch.fut = batch.obs.double(), batch.fut.double()
    sizes = batch.mask.sum(1).tolist()
    assert len(sizes) == PER_STEP and len(set(sizes)) > 1  # padded: the sizes differ

    disp, pos, observed = module.distributions(batch)
    gauss, target = module.in_space(batch, disp, pos)
    added = ORIGINAL[arch].added(torch.arange(PER_STEP), PER_STEP, PER_STEP - 1)
    assert added.all()  # no skipped sequence (the GCNs' loops skip some)
    ours = original_loss(module.scene_losses(batch, gauss, target, observed), added, PER_STEP)
    ours_grad = torch.autograd.grad(ours, list(module.parameters()))

    want, grads = 0.0, [torch.zeros_like(p) for p in module.parameters()]
    for s, size in enumerate(sizes):
        obs = batch.obs[s : s + 1, :size]
        raw = module.net(obs, torch.ones(1, size, dtype=torch.bool))[0]
        positions = torch.cat((obs[0], batch.fut[s, :size]), dim=1)
        loss = original_sequence_loss(raw, positions)
        for g, d in zip(grads, torch.autograd.grad(loss, list(module.parameters())), strict=True):
            g += d
        want += float(loss.detach())
    assert raw.shape[1] == 6 + 12  # the observed transitions are scored
    assert float(ours) == pytest.approx(want, rel=1e-10)
    for a, b in zip(ours_grad, grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-12)


def test_the_loader_never_draws_the_short_batch():
    """The original cuts its shuffled sequences into batches while ``seq + batch_size ≤ n``
    (Golchoubian DataLoader.py:470): 23 scenes in tens are two batches, the last 3 left out."""
    sampler = UniformSampler(np.full(23, 3), PER_STEP, shuffle=True, seed=4, drop_last=True)
    sampler.set_epoch(2)
    order = np.random.default_rng((4, 2)).permutation(23).tolist()
    by_hand, seq = [], 0
    while seq + PER_STEP <= 23:
        by_hand.append(order[seq : seq + PER_STEP])
        seq += PER_STEP
    assert list(sampler) == by_hand and len(sampler) == 2


def test_the_epoch_measure_is_the_mean_over_scenes_of_their_ade():
    """The original picks its epoch by ADE over validation sequences run one at a time: per
    frame the mean error over the pedestrians present, the mean over frames, summed over the
    sequences ÷ their number (Golchoubian helper.py:284-334, test.py:363, 397, 453-459)."""
    gen = torch.Generator().manual_seed(1)
    mean, target = torch.randn(2, 4, 6, 12, 2, generator=gen, dtype=torch.float64)
    sizes = [2, 6, 3, 5]
    mask = torch.zeros(4, 6, 12, dtype=torch.bool)
    for s, size in enumerate(sizes):
        mask[s, :size] = True
    mean[~mask] = math.nan  # padding must not reach any value
    total = 0.0
    for s, size in enumerate(sizes):
        frames = [
            sum(math.dist(mean[s, p, t].tolist(), target[s, p, t].tolist()) for p in range(size))
            / size
            for t in range(12)
        ]
        total += sum(frames) / len(frames)
    assert float(scene_ade(mean, target, mask).mean()) == pytest.approx(total / 4, rel=1e-12)


def test_the_lstm_readings_key_and_refusals():
    base = ["model=vlstm", "loss=nll", "data=hotel", "profile=fidelity"]
    ours = compose_config("study", base)
    original = compose_config("study", [*base, "train.loop=original"])
    assert cell_key(ours) != cell_key(original) and "loop" not in module_options(ours)
    assert module_options(original)["model"]["score_observed"] is True
    assert not module_options(ours)["model"]["score_observed"]
    assert loop_errors("original", "slstm", "nll") == []
    assert loop_errors("original", "slstm", "cdf") == [
        "train.loop=original trains the NLL (the originals' loss), not loss=cdf."
    ]
    assert loop_errors("original", "trajectron", "nll") == [
        "train.loop=original reads the loops of social_stgcnn | dstigcn | vlstm | slstm only, "
        "not model=trajectron; use train.loop=ours."
    ]


@pytest.mark.parametrize("arch", ["vlstm", "slstm"])
def test_an_lstm_trains_under_its_original_loop(arch, tmp_path, tracking_uri, data_dir):
    """Three epochs on the synthetic ETH: full batches of 10 only (138 windows → 13), the
    epoch kept the one of least ``val/scene_ade``."""
    paths = train(
        compose_config(
            "train",
            [
                f"model={arch}",
                "loss=nll",
                "data=eth",
                "train.loop=original",
                "profile.max_epochs=3",
                "profile.limit_train_batches=4",
                f"paths.runs_dir={tmp_path}/runs",
                f"paths.tracking_uri={tracking_uri}",
                f"paths.data_dir={data_dir}",
            ],
        )
    )
    client = mlflow.MlflowClient(tracking_uri)
    run = client.get_run(paths["run_id"])
    assert run.info.status == "FINISHED" and run.data.tags["loop"] == "original"
    assert "diverged" not in run.data.tags
    assert run.data.metrics["time/full_epoch_batches"] == 138 // PER_STEP
    history = client.get_metric_history(paths["run_id"], "val/scene_ade")
    history = [h.value for h in sorted(history, key=lambda h: h.step)]
    assert len(history) == 3 and run.data.tags["best_epoch"] == str(int(np.argmin(history)))
    callbacks = torch.load(paths["ckpt_best"], weights_only=True)["callbacks"]
    assert any("'monitor': 'val/scene_ade'" in key for key in callbacks)
