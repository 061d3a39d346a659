"""Architectures: shapes, gradients, padding invariance, permutation behaviour, sizes,
published weights and input errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from calibration.models import build_model, parameter_count
from calibration.models.__main__ import ORIGINAL_SIZES, main
from calibration.models.dstigcn import DSTIGCN, DeformConv3d
from calibration.models.social_lstm import neighbours, occupancy
from calibration.models.social_stgcnn import (
    MaskedBatchNorm2d,
    SocialSTGCNN,
    normalized_laplacian,
)
from calibration.models.weights import WeightsError, load_published_weights

ARCHS = ["vlstm", "slstm", "social_stgcnn", "dstigcn"]
OURS = ["slstm", "social_stgcnn", "dstigcn"]
SPLITS = ["eth", "hotel", "univ", "zara1", "zara2"]
#: Every configuration whose batching behaviour differs (DSTIGCN's integer-offset mode too).
VARIANTS = {name: (name, {}) for name in ARCHS} | {
    "dstigcn_integer": ("dstigcn", {"integer_offsets": True})
}


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def walk(n: int, seed: int) -> torch.Tensor:
    """One scene of ``n`` pedestrians walking within a few metres of each other: [n, 8, 2]."""
    g = torch.Generator().manual_seed(seed)
    start = torch.rand(n, 1, 2, generator=g) * 6 - 3
    velocity = torch.randn(n, 1, 2, generator=g) * 0.4
    steps = velocity + 0.05 * torch.randn(n, 8, 2, generator=g)
    return start + steps.cumsum(1)


def pad(scenes: list[torch.Tensor], slots: int, fill: float = math.nan):
    """Padded batch: each scene's pedestrians at random slots of ``slots``, the rest ``fill``."""
    obs = torch.full((len(scenes), slots, 8, 2), fill)
    mask = torch.zeros(len(scenes), slots, dtype=torch.bool)
    where = []
    for b, s in enumerate(scenes):
        idx = torch.randperm(slots)[: len(s)].sort().values
        obs[b, idx], mask[b, idx] = s, True
        where.append(idx)
    return obs, mask, where


def alone(model: nn.Module, scene: torch.Tensor) -> torch.Tensor:
    return model(scene[None], torch.ones(1, len(scene), dtype=torch.bool))[0]


@pytest.mark.parametrize("name", ARCHS)
def test_forward_backward(name):
    model = build_model(name).train()
    obs, mask, _ = pad([walk(3, 1), walk(5, 2)], 6, fill=1e3)
    out = model(obs, mask)
    assert out.shape == (2, 6, 12, 5)
    assert torch.isfinite(out).all()
    out[mask].square().mean().backward()
    for pname, p in model.named_parameters():
        if pname.startswith(("tpcnns.4.", "prelus.4.")):  # registered, unused, as the original
            assert p.grad is None
            continue
        assert p.grad is not None and torch.isfinite(p.grad).all(), pname


@pytest.mark.parametrize("name", ARCHS)
@pytest.mark.parametrize("n", [1, 60])
def test_scene_sizes(name, n):
    model = build_model(name).eval()
    scene = walk(n, n)
    with torch.no_grad():
        out = alone(model, scene)
    assert out.shape == (n, 12, 5) and torch.isfinite(out).all()


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("train", [False, True], ids=["eval", "train"])
def test_padding_invariance(variant, train):
    """A batch of scenes padded with NaN slots anywhere gives each scene's output alone;
    in training mode (dropout off) Social-STGCNN's BatchNorm uses per-scene statistics."""
    name, options = VARIANTS[variant]
    if train and name != "social_stgcnn":
        options = options | {"dropout": 0.0}
    model = build_model(name, **options).train(train)
    scenes = [walk(4, 3), walk(2, 4), walk(7, 5)]
    obs, mask, where = pad(scenes, 10)
    with torch.no_grad():
        batched = model(obs, mask)
        for b, scene in enumerate(scenes):
            torch.testing.assert_close(batched[b, where[b]], alone(model, scene))
    if name in OURS:  # ours zero padded slots first, so even NaN padding gives finite outputs
        assert torch.isfinite(batched).all()


@pytest.mark.parametrize("variant", VARIANTS)
def test_permutation_behaviour(variant):
    """VLSTM / SLSTM are permutation equivariant; Social-STGCNN's TXP-CNN and DSTIGCN's
    interaction convs run along the pedestrian index, so they depend on pedestrian order."""
    name, options = VARIANTS[variant]
    model = build_model(name, **options).eval()
    scene, perm = walk(6, 7), torch.tensor([3, 0, 5, 1, 4, 2])
    with torch.no_grad():
        out, permuted = alone(model, scene), alone(model, scene[perm])
    if name in ("vlstm", "slstm"):
        torch.testing.assert_close(permuted, out[perm])
    else:
        assert (permuted - out[perm]).abs().max() > 1e-3


def test_slstm_pools_neighbours():
    """SLSTM's outputs depend on neighbours within its grid, not on far-away pedestrians."""
    model = build_model("slstm").eval()
    scene = walk(3, 8)
    far = scene.clone()
    far[2] += 100.0
    with torch.no_grad():
        full, far_out = alone(model, scene), alone(model, far)
        pair = alone(model, scene[:2])
    assert (full[:2] - pair).abs().max() > 1e-4
    torch.testing.assert_close(far_out[:2], pair)


def test_social_grid_cells():
    """Cells follow the original grid: x-major index cx + 4·cy over [−4, 4) m, self excluded."""
    pos = torch.tensor([[[0.0, 0.0], [1.0, 1.0], [-4.0, -0.5], [4.0, 0.0], [0.0, 3.99]]])
    onehot = occupancy(pos, neighbours(torch.ones(1, 5, dtype=torch.bool))).view(1, 5, 5, 16)
    cells = {(j, c) for j, c in onehot[0, 0].nonzero().tolist()}
    # (1, 1) → cell (2, 2) = 10; (−4, −0.5) → (0, 1) = 4; (0, 3.99) → (2, 3) = 14; (4, 0) outside.
    assert cells == {(1, 10), (2, 4), (4, 14)}


@pytest.mark.parametrize("name", ARCHS)
def test_parameter_counts(name):
    model = build_model(name)
    assert abs(parameter_count(model) / ORIGINAL_SIZES[name] - 1) < 0.05
    if name in ("social_stgcnn", "dstigcn"):  # the published state_dicts' sizes, exactly
        assert sum(t.numel() for t in model.state_dict().values()) == ORIGINAL_SIZES[name]


def test_summary_prints_each_models_own_counts(capsys):
    main(["--summary"])
    rows = {line.split()[0]: line.split()[1:] for line in capsys.readouterr().out.splitlines()[1:]}
    assert set(rows) == set(ARCHS)
    for name, (params, state, _, ratio) in rows.items():
        model = build_model(name)
        count = parameter_count(model)
        assert int(params.replace(",", "")) == count
        assert int(state.replace(",", "")) == sum(t.numel() for t in model.state_dict().values())
        assert float(ratio) == pytest.approx(count / ORIGINAL_SIZES[name], abs=1e-3)


@pytest.mark.parametrize("split", SPLITS)
@pytest.mark.parametrize("folder", ["social_stgcnn", "dstigcn"])
def test_published_weights_load_strict(reference, folder, split):
    model = SocialSTGCNN() if folder == "social_stgcnn" else DSTIGCN(integer_offsets=True)
    path = reference / folder / f"{split}.pth"
    load_published_weights(model, path)
    published = torch.load(path, weights_only=True, map_location="cpu")
    for key, value in model.state_dict().items():
        assert torch.equal(value, published[key]), key


def test_first_release_weights_refused(reference):
    path = reference / "social_stgcnn_first_release" / "eth.pth"
    with pytest.raises(WeightsError, match=r"first_release/eth\.pth.*do not fit SocialSTGCNN") as e:
        load_published_weights(SocialSTGCNN(), path)
    assert "st_gcns.0.gcn.conv.weight (file (40, 2, 1, 1), model (5, 2, 1, 1))" in str(e.value)


def test_bad_weights_refused(tmp_path):
    state = SocialSTGCNN().state_dict()
    state["tpcnn_output.weight"] = state.pop("tpcnn_ouput.weight")
    wrong = tmp_path / "wrong.pth"
    torch.save(state, wrong)
    with pytest.raises(WeightsError, match="wrong.pth") as e:
        load_published_weights(SocialSTGCNN(), wrong)
    assert "missing keys tpcnn_ouput.weight" in str(e.value)
    assert "unexpected keys tpcnn_output.weight" in str(e.value)
    torch.save([1, 2], tmp_path / "list.pth")
    with pytest.raises(WeightsError, match="plain state_dict"):
        load_published_weights(SocialSTGCNN(), tmp_path / "list.pth")
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsError, match="junk.pth: cannot be read"):
        load_published_weights(SocialSTGCNN(), tmp_path / "junk.pth")
    with pytest.raises(WeightsError, match="no such weights file"):
        load_published_weights(SocialSTGCNN(), tmp_path / "absent.pth")


@pytest.mark.parametrize("name", ARCHS)
def test_unknown_option_refused(name):
    with pytest.raises(ValueError, match=f"model '{name}' does not accept"):
        build_model(name, no_such_flag=True)


@pytest.mark.parametrize("name", OURS)
def test_empty_scenes_refused(name):
    model = build_model(name)
    obs, mask, _ = pad([walk(3, 1), walk(2, 2)], 4)
    mask[1] = False
    with pytest.raises(ValueError, match=r"scene\(s\) \[1\] of the batch have no pedestrians"):
        model(obs, mask)
    with pytest.raises(ValueError, match="empty batch"):
        model(torch.zeros(2, 0, 8, 2), torch.zeros(2, 0, dtype=torch.bool))
    with pytest.raises(ValueError, match="expected obs"):
        model(obs[..., 0], mask)


def test_laplacian_matches_networkx():
    nx = pytest.importorskip("networkx")
    disp = (torch.randn(5, 8, 2, dtype=torch.float64) * 64).round() / 64
    disp[:, 0] = 0
    disp[1, 3:] = 0  # stationary
    disp[2] = disp[0]  # identical displacements: no edge
    mask = torch.tensor([True, True, True, False, True, True, False])
    padded = torch.zeros(7, 8, 2, dtype=torch.float64)
    padded[mask] = disp
    graph = normalized_laplacian(padded[None], mask[None])[0]
    for t in range(8):
        d = disp[:, t]
        dist = torch.cdist(d, d)
        adj = torch.where(dist > 0, 1 / dist, 0.0).fill_diagonal_(1).numpy()
        expected = nx.normalized_laplacian_matrix(nx.from_numpy_array(adj)).toarray()
        np.testing.assert_allclose(graph[t][mask][:, mask].numpy(), expected, atol=1e-12)
    assert graph[:, ~mask].abs().sum() == 0 and graph[:, :, ~mask].abs().sum() == 0
    assert graph[0].abs().sum() == 0  # all first-step displacements are 0: A = I, L = 0


def test_masked_batchnorm_is_per_scene_batchnorm():
    """Full mask, one scene: nn.BatchNorm2d; several scenes: one BatchNorm2d call each."""
    bn, ours = nn.BatchNorm2d(3), MaskedBatchNorm2d(3)
    scenes = [torch.randn(1, 3, 8, n) for n in (2, 5, 3)]
    keep = torch.zeros(3, 1, 1, 5)
    batch = torch.full((3, 3, 8, 5), 7.0)
    for b, x in enumerate(scenes):
        batch[b, ..., : x.shape[-1]], keep[b, ..., : x.shape[-1]] = x[0], 1
    out = ours(batch, keep)
    for b, x in enumerate(scenes):
        torch.testing.assert_close(out[b, ..., : x.shape[-1]], bn(x)[0])
    for name in ("running_mean", "running_var", "num_batches_tracked"):
        torch.testing.assert_close(getattr(ours, name), getattr(bn, name))


def test_stgcnn_training_statistics_per_scene():
    """Training on a padded batch updates BatchNorm running statistics as one forward per
    scene (the original's loop) would."""
    batched, sequential = SocialSTGCNN().train(), SocialSTGCNN().train()
    sequential.load_state_dict(batched.state_dict())
    scenes = [walk(4, 3), walk(2, 4), walk(6, 5)]
    obs, mask, _ = pad(scenes, 8)
    batched(obs, mask)
    for scene in scenes:
        alone(sequential, scene)
    for key, value in batched.state_dict().items():
        torch.testing.assert_close(value, sequential.state_dict()[key])


def test_dstigcn_offset_modes():
    """Zero offsets: bilinear and integer sampling agree; bilinear offsets get gradients,
    integer ones (the original's rounding) none."""
    bilinear, integer = DSTIGCN(), DSTIGCN(integer_offsets=True)
    with torch.no_grad():
        for m in bilinear.modules():
            if isinstance(m, DeformConv3d):
                m.offset_conv_kernel.weight.zero_()
    integer.load_state_dict(bilinear.state_dict())
    scene = walk(5, 9)
    torch.testing.assert_close(alone(bilinear.eval(), scene), alone(integer.eval(), scene))
    fresh_bilinear, fresh_integer = DSTIGCN(), DSTIGCN(integer_offsets=True)
    for model in (fresh_bilinear, fresh_integer):
        alone(model.train(), scene).sum().backward()
    offsets = [n for n, _ in DSTIGCN().named_parameters() if "offset_conv_kernel" in n]
    grads = dict(fresh_bilinear.named_parameters())
    assert all(grads[n].grad is not None and grads[n].grad.abs().sum() > 0 for n in offsets)
    grads = dict(fresh_integer.named_parameters())
    assert all(grads[n].grad is None for n in offsets)


def test_dstigcn_dropout_modes():
    scene = walk(4, 10)
    with torch.no_grad():
        model = DSTIGCN().eval()
        torch.testing.assert_close(alone(model, scene), alone(model, scene))
        model = DSTIGCN(always_dropout=True).eval()
        assert not torch.allclose(alone(model, scene), alone(model, scene))
