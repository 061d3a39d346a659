"""DSTIGCN (Chen et al., 2025; GitHub Chenwangxing/DSTIGCN_Master), on padded batches of
whole scenes.

Per scene: displacements V ``[8, N, 2]`` (first step 0, as the original loader builds them)
→ spatial attention (Linear 2→64, query / key 64→64, 4 heads of 16, softmax(QKᵀ/√64))
``[8, 4, N, N]`` → three deformable spatial-temporal interaction layers over that map (each
sums three deformable convs with a kernel of 3 along time, along rows and along columns, then
PReLU, plus an identity shortcut) → mask = sigmoid(out) + I, adjacency = softmax(out · mask)
→ graph convolution PReLU(Linear 2→16 (no bias) of A·V) ``[N, 8, 4, 16]`` → gated temporal
CNN (Conv2d 8→12 3×3 + PReLU times a channel gate sigmoid(MLP(avgpool + maxpool)), then four
12→12 gated blocks with residuals and dropout 0.1) → Linear 16→5 averaged over the heads
``[N, 12, 5]``. Module names are the original's, so its published state_dicts load with
``strict=True``; 17,667 parameters.

Two quirks of the original sit behind flags (the published weights were trained with both):
``integer_offsets=True`` rounds the sampling positions to integers (its offset convs then get
no gradient), and ``always_dropout=True`` keeps the TCN dropout active in eval mode. The
defaults are bilinear (trilinear, over the three dims) sampling, differentiable in the
offsets, and train-time-only dropout. The sampling grid itself is the original's in both modes
(see :class:`DeformConv3d`).

Batching: each scene's real pedestrians are moved to the front (keeping their order), the
attention softmaxes run over real pedestrians only, padded rows / columns of the interaction
maps are zeroed after every layer (what the original's zero padding reads), and sampling
positions are clamped to each scene's own extent; the temporal CNN is per pedestrian. Each
scene's output therefore equals the original's on that scene alone.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from calibration import OBS_LEN, PRED_LEN
from calibration.models.scenes import (
    check_scenes,
    displacements,
    real_first,
    restore_order,
)


class DeformConv3d(nn.Module):
    """The original's deformable 3-D conv (kernel (3, 1, 1), zero padding (1, 0, 0), no bias).

    ``x [B, C, D0, D1, D2]`` (zero beyond each scene's extent), ``sizes [B, 3]`` (each scene's
    real extent per dim) → ``[B, C, D0, D1, D2]``. A conv predicts, at every position and for
    each of the 3 kernel points, an offset in all three dims; the input is sampled there and
    a 1×1×1 conv mixes the C × 3 samples.

    Sampling grid (the original's): coordinates count in the input zero-padded along D0, and
    start at 1 in *every* dim although only D0 is padded, so with zero offsets kernel point k
    of position (d0, d1, d2) reads (d0 + k − 1, d1 + 1, d2 + 1), clamped to the scene.
    ``integer_offsets``: as the original, a position outside the valid range is floored, all
    are clamped to the scene's padded extent and rounded. Otherwise positions are clamped to
    the scene's padded extent and the input is interpolated trilinearly (``grid_sample``).
    """

    def __init__(self, channels: int, integer_offsets: bool = False) -> None:
        super().__init__()
        self.integer_offsets = integer_offsets
        self.conv_kernel = nn.Conv3d(3 * channels, channels, 1, bias=False)
        self.offset_conv_kernel = nn.Conv3d(channels, 9, (3, 1, 1), padding=(1, 0, 0), bias=False)

    def forward(self, x: Tensor, sizes: Tensor) -> Tensor:
        b, c, d0, d1, d2 = x.shape
        offset = self.offset_conv_kernel(x).view(b, 3, 3, d0, d1, d2)  # [B, dim, k, D0, D1, D2]
        padded = F.pad(x, (0, 0, 0, 0, 1, 1))  # [B, C, D0 + 2, D1, D2]
        extents = padded.shape[2:]

        def ramp(n: int, start: int) -> Tensor:
            return torch.arange(start, start + n, device=x.device, dtype=x.dtype)

        bases = (  # 1-based positions, plus the kernel points (−1, 0, 1) along D0
            ramp(d0, 1).view(1, 1, d0, 1, 1) + ramp(3, -1).view(1, 3, 1, 1, 1),
            ramp(d1, 1).view(1, 1, 1, d1, 1),
            ramp(d2, 1).view(1, 1, 1, 1, d2),
        )
        coords = []  # per dim: positions [B, k, D0, D1, D2] in padded coordinates
        for dim, base in enumerate(bases):
            pad = 1 if dim == 0 else 0
            size = sizes[:, dim].view(b, 1, 1, 1, 1)
            p = base + offset[:, dim]
            if self.integer_offsets:
                p = torch.where((p < pad) | (p > size + pad - 1), p.floor(), p)
            coords.append(torch.minimum(p.clamp_min(0), size + 2 * pad - 1))
        if self.integer_offsets:
            q = [p.round().long() for p in coords]
            flat = (q[0] * (d1 * d2) + q[1] * d2 + q[2]).flatten(1)  # [B, k · D0 · D1 · D2]
            sampled = padded.flatten(2).gather(2, flat[:, None].expand(-1, c, -1))
        else:  # trilinear; grid_sample wants (x, y, z) = (D2, D1, D0) in [−1, 1]
            grid = torch.stack(
                [coords[d] / max(extents[d] - 1, 1) * 2 - 1 for d in (2, 1, 0)], -1
            ).view(b, 3 * d0, d1, d2, 3)
            sampled = F.grid_sample(
                padded, grid, mode="bilinear", padding_mode="border", align_corners=True
            )
        return self.conv_kernel(sampled.reshape(b, 3 * c, d0, d1, d2))


class DeformableInteraction(nn.Module):
    """One deformable spatial-temporal interaction layer (the original's
    ``AsymmetricConvolution``): ``x [B, H, T, N, N]`` → same shape.

    Sum of three deformable convs with their kernel along time, rows and columns, PReLU,
    plus the identity; ``sizes [B, 3]`` = (T, n, n) per scene, ``keep [B, 1, 1, N, N]`` zeroes
    padded rows and columns of the result.
    """

    def __init__(self, channels: int, integer_offsets: bool = False) -> None:
        super().__init__()
        self.convd3d1 = DeformConv3d(channels, integer_offsets)
        self.convd3d2 = DeformConv3d(channels, integer_offsets)
        self.convd3d3 = DeformConv3d(channels, integer_offsets)
        self.activation = nn.PReLU()

    def forward(self, x: Tensor, sizes: Tensor, keep: Tensor) -> Tensor:
        y = self.convd3d1(x, sizes)
        y = y + self.convd3d2(x.transpose(2, 3), sizes[:, [1, 0, 2]]).transpose(2, 3)
        y = y + self.convd3d3(x.transpose(2, 4), sizes[:, [2, 1, 0]]).transpose(2, 4)
        return (self.activation(y) + x) * keep


class SpatialAttention(nn.Module):
    """Multi-head attention maps ``[B, T, H, N, N]`` of displacements ``v [B, T, N, 2]``; the
    softmax runs over real pedestrians (``mask [B, N]``), padded rows are 0."""

    def __init__(self, d_model: int = 64, heads: int = 4) -> None:
        super().__init__()
        self.heads = heads
        self.embedding = nn.Linear(2, d_model)
        self.query = nn.Linear(d_model, d_model)
        self.key = nn.Linear(d_model, d_model)

    def forward(self, v: Tensor, mask: Tensor) -> Tensor:
        e = self.embedding(v)
        q = self.query(e).unflatten(-1, (self.heads, -1)).transpose(2, 3)  # [B, T, H, N, d]
        k = self.key(e).unflatten(-1, (self.heads, -1)).transpose(2, 3)
        scores = q @ k.transpose(-1, -2) / math.sqrt(e.shape[-1])
        scores = scores.masked_fill(~mask[:, None, None, None, :], -math.inf)
        return scores.softmax(-1) * mask[:, None, None, :, None]


class AdjacencyLearner(nn.Module):
    """Attention → three interaction layers → softmax(out · (sigmoid(out) + I)):
    ``v [B, T, N, 2]``, ``mask [B, N]`` → adjacency ``[B, T, H, N, N]`` (the original's
    ``SparseWeightedAdjacency``)."""

    def __init__(self, heads: int = 4, integer_offsets: bool = False) -> None:
        super().__init__()
        self.spatial_attention = SpatialAttention(heads=heads)
        self.st_convolutions = nn.ModuleList(
            [DeformableInteraction(heads, integer_offsets) for _ in range(3)]
        )

    def forward(self, v: Tensor, mask: Tensor) -> Tensor:
        x = self.spatial_attention(v, mask).transpose(1, 2)  # [B, H, T, N, N]
        t, n = x.shape[2], x.shape[3]
        real = mask.sum(1).to(x.dtype)
        sizes = torch.stack((torch.full_like(real, t), real, real), 1)
        keep = (mask[:, :, None] & mask[:, None, :])[:, None, None].to(x.dtype)
        for layer in self.st_convolutions:
            x = layer(x, sizes, keep)
        x = x.transpose(1, 2)  # [B, T, H, N, N]
        gate = torch.sigmoid(x) + torch.eye(n, device=x.device, dtype=x.dtype)
        logits = (x * gate).masked_fill(~mask[:, None, None, None, :], -math.inf)
        return logits.softmax(-1) * mask[:, None, None, :, None]


class GraphConvolution(nn.Module):
    """PReLU(Linear 2→E, no bias, of A·V): ``v [B, T, N, 2]``, ``adj [B, T, H, N, N]`` →
    ``[B, T, H, N, E]``."""

    def __init__(self, embedding: int = 16) -> None:
        super().__init__()
        self.embedding = nn.Linear(2, embedding, bias=False)
        self.activation = nn.PReLU()

    def forward(self, v: Tensor, adj: Tensor) -> Tensor:
        return self.activation(self.embedding(adj @ v[:, :, None]))


class GraphConvolutions(nn.Module):
    """Holder of the single graph convolution (keeps the original's module names)."""

    def __init__(self, embedding: int = 16) -> None:
        super().__init__()
        self.spatial_temporal_sparse_gcn = nn.ModuleList([GraphConvolution(embedding)])

    def forward(self, v: Tensor, adj: Tensor) -> Tensor:
        return self.spatial_temporal_sparse_gcn[0](v, adj)


class GateTCN(nn.Module):
    """PReLU(Conv2d 3×3) times a channel gate sigmoid(MLP(avgpool + maxpool)):
    ``[M, C_in, H, E]`` → ``[M, C_out, H, E]`` (time steps as channels)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.tcn = nn.Conv2d(in_channels, out_channels, 3, padding=1)
        self.activation1 = nn.PReLU()
        self.linear = nn.Sequential(
            nn.Conv2d(in_channels, out_channels, 1),
            nn.PReLU(),
            nn.Conv2d(out_channels, out_channels, 1),
            nn.Sigmoid(),
        )

    def forward(self, x: Tensor) -> Tensor:
        pooled = x.mean((2, 3), keepdim=True) + x.amax((2, 3), keepdim=True)
        return self.activation1(self.tcn(x)) * self.linear(pooled)


class DSTIGCN(nn.Module):
    """DSTIGCN: ``obs [B, N, 8, 2]``, ``mask [B, N]`` → raw ``[B, N, 12, 5]``.

    Order-dependent (not permutation equivariant): the interaction layers' kernels and
    sampling run along the row and column (pedestrian) index of the attention maps, so
    permuting a scene's pedestrians changes their predictions beyond the permutation, as in
    the original. Padding-invariant in both modes (with dropout off for training-mode
    comparisons): padded slots, wherever they sit, never change a real pedestrian's output.
    """

    def __init__(
        self,
        obs_len: int = OBS_LEN,
        pred_len: int = PRED_LEN,
        integer_offsets: bool = False,
        always_dropout: bool = False,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        self.obs_len = obs_len
        self.always_dropout = always_dropout
        self.dropout = dropout
        self.sparse_weighted_adjacency_matrices = AdjacencyLearner(4, integer_offsets)
        self.stsgcn = GraphConvolutions(16)
        self.tcns = nn.ModuleList(
            [GateTCN(obs_len, pred_len)] + [GateTCN(pred_len, pred_len) for _ in range(4)]
        )
        self.output = nn.Linear(16, 5)

    def forward(self, obs: Tensor, mask: Tensor) -> Tensor:
        """``obs [B, N, 8, 2]`` positions, ``mask [B, N]`` → raw ``[B, N, 12, 5]``."""
        check_scenes(obs, mask, self.obs_len)
        obs, mask, order = real_first(obs, mask)
        v = displacements(obs).transpose(1, 2)  # [B, T, N, 2]
        adj = self.sparse_weighted_adjacency_matrices(v, mask)
        f = self.stsgcn(v, adj)  # [B, T, H, N, E]
        b, t, h, n, e = f.shape
        f = self.tcns[0](f.permute(0, 3, 1, 2, 4).reshape(b * n, t, h, e))
        active = self.training or self.always_dropout
        for tcn in self.tcns[1:]:
            f = F.dropout(tcn(f), self.dropout, training=active) + f
        out = self.output(f).mean(-2).view(b, n, -1, 5)  # [B, N, 12, 5]
        return restore_order(out, order)
