"""DSTIGCN's fused interaction layers against independent slow references: a per-position
scalar loop, and the original layout (three transposed deformable convs, each sampling with
``F.grid_sample`` 3-D), outputs and gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from test_models import pad, walk

from calibration.models.dstigcn import DSTIGCN, DeformableInteraction, DeformConv3d


def loop_deform(conv: DeformConv3d, x: torch.Tensor) -> torch.Tensor:
    """Slow reference of one deformable conv, kernel along dim 0, on one unpadded scene
    ``x [1, C, D0, D1, D2]``: per position and kernel point, 1-based position + kernel +
    offset; integer mode (the original's rule): floor outside the valid range, clamp to the
    zero-padded extent, round, read; otherwise clamp and interpolate trilinearly."""
    _, c, d0, d1, d2 = x.shape
    offset = conv.offset_conv_kernel(x)[0]  # [9, D0, D1, D2]
    xp = F.pad(x, (0, 0, 0, 0, 1, 1))[0]
    size, lo, hi = (d0 + 2, d1, d2), (1, 0, 0), (d0, d1 - 1, d2 - 1)
    w = conv.conv_kernel.weight[:, :, 0, 0, 0].view(-1, c, 3)
    out = torch.zeros(w.shape[0], d0, d1, d2, dtype=x.dtype)
    for i, j, k in np.ndindex(d0, d1, d2):
        for n in range(3):
            p = []
            for dim, base in enumerate((i + n, j + 1, k + 1)):
                q = base + offset[3 * dim + n, i, j, k].item()
                if conv.integer_offsets and (q < lo[dim] or q > hi[dim]):
                    q = math.floor(q)
                p.append(min(max(q, 0), size[dim] - 1))
            if conv.integer_offsets:
                value = xp[:, round(p[0]), round(p[1]), round(p[2])]
            else:
                value = 0
                for corner in np.ndindex(2, 2, 2):
                    index, weight = [], 1.0
                    for q, up, top in zip(p, corner, size, strict=True):
                        index.append(min(math.floor(q) + up, top - 1))
                        weight *= q - math.floor(q) if up else 1 - (q - math.floor(q))
                    value = value + weight * xp[:, index[0], index[1], index[2]]
            out[:, i, j, k] += w[:, :, n] @ value
    return out[None]


def grid_sample_deform(conv: DeformConv3d, x: torch.Tensor, sizes: torch.Tensor) -> torch.Tensor:
    """The previous implementation of one deformable conv (kernel along dim 0) on a padded
    batch ``x [B, C, D0, D1, D2]``, ``sizes [B, 3]``: offsets by ``Conv3d``, trilinear
    sampling by ``F.grid_sample`` 3-D (integer mode: a gather), mixing by a 1×1×1 ``Conv3d``."""
    b, c, d0, d1, d2 = x.shape
    offset = conv.offset_conv_kernel(x).view(b, 3, 3, d0, d1, d2)
    padded = F.pad(x, (0, 0, 0, 0, 1, 1))
    extents = padded.shape[2:]
    ramp = [torch.arange(1, n + 1, dtype=x.dtype) for n in (d0, d1, d2)]
    bases = (
        ramp[0].view(1, 1, d0, 1, 1) + torch.arange(-1.0, 2.0, dtype=x.dtype).view(1, 3, 1, 1, 1),
        ramp[1].view(1, 1, 1, d1, 1),
        ramp[2].view(1, 1, 1, 1, d2),
    )
    coords = []
    for dim, base in enumerate(bases):
        pad_ = 1 if dim == 0 else 0
        size = sizes[:, dim].view(b, 1, 1, 1, 1)
        p = base + offset[:, dim]
        if conv.integer_offsets:
            p = torch.where((p < pad_) | (p > size + pad_ - 1), p.floor(), p)
        coords.append(torch.minimum(p.clamp_min(0), size + 2 * pad_ - 1))
    if conv.integer_offsets:
        q = [p.round().long() for p in coords]
        flat = (q[0] * (d1 * d2) + q[1] * d2 + q[2]).flatten(1)
        sampled = padded.flatten(2).gather(2, flat[:, None].expand(-1, c, -1))
    else:
        grid = torch.stack([coords[d] / (extents[d] - 1) * 2 - 1 for d in (2, 1, 0)], -1)
        sampled = F.grid_sample(
            padded, grid.view(b, 3 * d0, d1, d2, 3), "bilinear", "border", align_corners=True
        )
    return conv.conv_kernel(sampled.reshape(b, 3 * c, d0, d1, d2))


#: Each conv's dims in the original's transposed layout (it swaps dim 0 and its kernel dim).
PERMS = ([0, 1, 2], [1, 0, 2], [2, 1, 0])


def reference_layer(layer: DeformableInteraction, x, sizes, keep, deform=grid_sample_deform):
    """The original's layer: each conv runs on the input transposed to put its kernel dim
    first, its output transposed back; PReLU of the sum, plus the input."""
    y = 0
    for j, conv in enumerate((layer.convd3d1, layer.convd3d2, layer.convd3d3)):
        y = y + deform(conv, x.transpose(2, 2 + j), sizes[:, PERMS[j]]).transpose(2, 2 + j)
    return (layer.activation(y) + x) * keep


def exaggerate_offsets(model: torch.nn.Module, scale: float) -> None:
    """Offsets of several cells, so that sampling positions get clamped."""
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, DeformConv3d):
                m.offset_conv_kernel.weight.mul_(scale)


MODES = pytest.mark.parametrize("integer", [True, False], ids=["integer", "trilinear"])


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@MODES
def test_grid_sample_reference_matches_loop(integer):
    conv = DeformConv3d(2, integer_offsets=integer)
    exaggerate_offsets(conv, 8)
    x = torch.randn(1, 2, 4, 3, 3)
    with torch.no_grad():
        torch.testing.assert_close(
            grid_sample_deform(conv, x, torch.tensor([[4.0, 3.0, 3.0]])), loop_deform(conv, x)
        )


@MODES
def test_layer_matches_loop(integer):
    """The fused layer on one unpadded scene equals the three per-position loops."""
    layer = DeformableInteraction(2, integer_offsets=integer)
    exaggerate_offsets(layer, 8)
    x, sizes, keep = torch.randn(1, 2, 4, 3, 3), torch.tensor([[4.0, 3.0, 3.0]]), 1.0
    with torch.no_grad():
        loop = reference_layer(layer, x, sizes, keep, lambda conv, xt, _: loop_deform(conv, xt))
        torch.testing.assert_close(layer(x, sizes, keep), loop)


def outputs_and_gradients(model, obs, mask):
    obs = obs.clone().requires_grad_(True)
    out = model(obs, mask)
    weights = torch.linspace(-1, 1, out[mask].numel(), dtype=out.dtype).view_as(out[mask])
    (out[mask] * weights).sum().backward()
    grads = {n: p.grad for n, p in model.named_parameters()}
    return out[mask], obs.grad, grads


def assert_same_outputs_and_gradients(model, obs, mask, monkeypatch, cls, reference, unused):
    """``model``'s outputs and gradients (inputs, every parameter) equal those with
    ``cls.forward`` replaced by ``reference``, within float32 / float64 rounding; a parameter
    without a gradient there must lack one here too, and satisfy ``unused(name)``."""
    ours = outputs_and_gradients(model, obs, mask)
    model.zero_grad()
    monkeypatch.setattr(cls, "forward", reference)
    theirs = outputs_and_gradients(model, obs, mask)
    small = 1e-5 if obs.dtype == torch.float32 else 1e-10
    tol = dict(rtol=small, atol=small)
    torch.testing.assert_close(ours[0], theirs[0], **tol)
    torch.testing.assert_close(ours[1].nan_to_num(), theirs[1].nan_to_num(), **tol)
    assert ours[2].keys() == theirs[2].keys()
    for name, grad in theirs[2].items():
        if grad is None:
            assert unused(name) and ours[2][name] is None, name
            continue
        torch.testing.assert_close(ours[2][name], grad, **tol, msg=name)


@MODES
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_model_matches_grid_sample_reference(integer, dtype, monkeypatch):
    """Training mode, a padded batch of scenes of 1–7 pedestrians: outputs and gradients
    (inputs and every parameter, offset convs included) equal the previous implementation's."""
    fast = DSTIGCN(integer_offsets=integer, dropout=0.0).to(dtype).train()
    exaggerate_offsets(fast, 6)
    obs, mask, _ = pad([walk(4, 3), walk(1, 4), walk(7, 5), walk(2, 6)], 9)
    assert_same_outputs_and_gradients(  # integer offsets: offset convs get no gradient, as before
        fast,
        obs.to(dtype),
        mask,
        monkeypatch,
        DeformableInteraction,
        reference_layer,
        unused=lambda name: integer and "offset_conv_kernel" in name,
    )
