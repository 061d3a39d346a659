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

#: The 27 sampling coordinates of one interaction layer, in the order (conv j, kernel point k,
#: dim d); conv j runs its kernel along dim j, the one dim it zero-pads.
_J, _K, _D = (g.flatten() for g in torch.meshgrid(*[torch.arange(3)] * 3, indexing="ij"))
_OWN = (_J == _D).long()  # 1 where d is the conv's kernel (padded) dim
_FRAME = ([0, 1, 2], [1, 0, 2], [2, 1, 0])  # conv j's dim of each dim (it swaps dims 0 and j)


class DeformConv3d(nn.Module):
    """The parameters of one of the original's deformable 3-D convs (kernel (3, 1, 1) along one
    dim, zero padding 1 there, no bias); :class:`DeformableInteraction` runs all three.

    On ``x [B, C, D0, D1, D2]``, with its kernel along dim j: ``offset_conv_kernel`` predicts,
    at every position and for each of the 3 kernel points, an offset in all three dims; the
    input is sampled there and ``conv_kernel`` (1×1×1) mixes the C × 3 samples.

    Sampling grid (the original's, which transposes dim j to the front): coordinates count in
    the input zero-padded along dim j, and start at 1 in *every* dim although only dim j is
    padded, so with zero offsets kernel point k of position i reads i + k − 1 along dim j
    (padded coordinates) and i + 1 along the others, clamped to the scene.
    ``integer_offsets``: as the original, a position outside the valid range is floored, all
    are clamped to the scene's padded extent and rounded. Otherwise positions are clamped to
    the scene's padded extent and the input is interpolated trilinearly.
    """

    def __init__(self, channels: int, integer_offsets: bool = False) -> None:
        super().__init__()
        self.integer_offsets = integer_offsets
        self.conv_kernel = nn.Conv3d(3 * channels, channels, 1, bias=False)
        self.offset_conv_kernel = nn.Conv3d(channels, 9, (3, 1, 1), padding=(1, 0, 0), bias=False)


class DeformableInteraction(nn.Module):
    """One deformable spatial-temporal interaction layer (the original's
    ``AsymmetricConvolution``): ``x [B, C, T, N, N]`` → same shape.

    Sum of three deformable convs with their kernel along time, rows and columns (see
    :class:`DeformConv3d`), PReLU, plus the identity; ``sizes [B, 3]`` = (T, n, n) per scene,
    ``keep [B, 1, 1, N, N]`` zeroes padded rows and columns of the result.

    All three convs run at once, without transposes: their offset convs are one matmul over
    the seven shifted copies of the zero-padded input, their 27 sampling positions are
    computed in that input's coordinates, and their 1×1×1 convs are one matmul. Trilinear
    sampling is two bilinear samples (``grid_sample`` 2-D, vectorised on CPU, unlike its 3-D
    kernel) of the input with dims 0 and 1 stacked as rows, in the two slices along dim 0
    around the position, blended by its fraction along dim 0.
    """

    def __init__(self, channels: int, integer_offsets: bool = False) -> None:
        super().__init__()
        self.integer_offsets = integer_offsets
        self.convd3d1 = DeformConv3d(channels, integer_offsets)
        self.convd3d2 = DeformConv3d(channels, integer_offsets)
        self.convd3d3 = DeformConv3d(channels, integer_offsets)
        self.activation = nn.PReLU()

    def convs(self) -> tuple[DeformConv3d, DeformConv3d, DeformConv3d]:
        return self.convd3d1, self.convd3d2, self.convd3d3

    def offset_weight(self) -> Tensor:
        """``[27, 7 C]``: offsets (j, k, d) from the input's 7 shifted copies (see ``forward``)."""
        blocks = []
        for j, conv in enumerate(self.convs()):
            w = conv.offset_conv_kernel.weight  # [3 (dim in j's frame), 3 (k), C, 3 (tap)]
            w = w.view(3, 3, w.shape[1], 3)[_FRAME[j]]  # [3 (dim d), 3 (k), C, 3 (tap)]
            w = w.permute(1, 0, 3, 2).reshape(9, 3, -1)  # [(k, d), tap, C]
            zero = torch.zeros_like(w[:, 0])
            taps = [w[:, 1]] + [zero] * 6  # the unshifted copy, then −1 / +1 along each dim
            taps[1 + 2 * j], taps[2 + 2 * j] = w[:, 0], w[:, 2]
            blocks.append(torch.cat(taps, 1))
        return torch.cat(blocks, 0)

    def mix_weight(self) -> Tensor:
        """``[C, C · 9]``: the three 1×1×1 convs, over samples ordered (channel, j, k)."""
        w = torch.stack([conv.conv_kernel.weight.flatten(1) for conv in self.convs()], 1)
        return w.view(w.shape[0], 3, -1, 3).transpose(1, 2).flatten(1)  # [o, c, j, k]

    def forward(self, x: Tensor, sizes: Tensor, keep: Tensor) -> Tensor:
        b, c, *dims = x.shape
        padded = F.pad(x, (1, 1, 1, 1, 1, 1))  # [B, C, D0 + 2, D1 + 2, D2 + 2]
        extents = padded.shape[2:]
        copies = [x]  # and x shifted by −1 / +1 along each dim, zero-filled
        for d, n in enumerate(dims):
            along = F.pad(x, (0, 0) * (2 - d) + (1, 1))
            copies += [along.narrow(2 + d, 0, n), along.narrow(2 + d, 2, n)]
        copies = torch.cat(copies, 1).view(b, 7 * c, -1)
        offsets = torch.bmm(self.offset_weight().expand(b, -1, -1), copies)  # [B, 27, P]

        ramps = torch.meshgrid(*[torch.arange(n, device=x.device) for n in dims], indexing="ij")
        ramps = torch.stack(ramps).view(3, 1, -1).to(x.dtype)  # [3, 1, P]
        own, dim = _OWN.to(x.device), _D.to(x.device)
        # Positions in the coordinates of `padded` (conv j's, shifted by 1 along its other dims)
        base = ramps[dim, 0] + torch.where(own == 1, _K.to(x.device), 2)[:, None]  # [27, P]
        p = base + offsets
        if self.integer_offsets:  # outside conv j's valid range [own, size + own − 1], shifted
            outside = (p < 1) | (p > sizes[:, dim, None])
            p = torch.where(outside, p.floor(), p)
        p = p.clamp((1 - own)[:, None].to(x.dtype), (sizes[:, dim] + own)[:, :, None])
        p = p.view(b, 9, 3, -1)
        if self.integer_offsets:
            q = p.round().long()
            flat = (q[:, :, 0] * extents[1] + q[:, :, 1]) * extents[2] + q[:, :, 2]
            sampled = padded.flatten(2).gather(2, flat.view(b, 1, -1).expand(-1, c, -1))
        else:  # trilinear: grid_sample's (x, y) in [−1, 1] of the [D0 · D1, D2] image
            sy, sx = 2 / (extents[0] * extents[1] - 1), 2 / (extents[2] - 1)
            p0, p1, p2 = p.unbind(2)  # [B, 9, P] each
            low = p0.detach().floor().clamp_max(extents[0] - 2)
            # (x, row) in slice `low`, then in the next slice (a block of rows lower), scaled
            at = torch.stack((p2, torch.add(p1, low, alpha=extents[1])), -1)  # [B, 9, P, 2]
            shift = at.new_tensor([[-1.0, -1.0], [-1.0, extents[1] * sy - 1]]).view(2, 1, 1, 2)
            grid = torch.addcmul(shift, at[:, None], at.new_tensor([sx, sy]))
            slices = F.grid_sample(
                padded.view(b, c, extents[0] * extents[1], extents[2]),
                grid.view(b, 18, -1, 2),
                mode="bilinear",
                padding_mode="border",
                align_corners=True,
            ).view(b, c, 2, 9, -1)
            sampled = torch.lerp(*slices.unbind(2), (p0 - low)[:, None])
        y = torch.bmm(self.mix_weight().expand(b, -1, -1), sampled.reshape(b, 9 * c, -1))
        y = y.view_as(x)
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
        flat = x.flatten(2)
        gate = flat.mean(2) + flat.amax(2)  # [M, C_in]; the 1×1 convs as linear maps
        for layer in self.linear:
            if isinstance(layer, nn.Conv2d):
                gate = F.linear(gate, layer.weight.flatten(1), layer.bias)
            else:
                gate = layer(gate)
        return self.activation1(self.tcn(x)) * gate[:, :, None, None]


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
        f = f.permute(0, 3, 1, 2, 4).reshape(b * n, t, h, e)
        f = f.contiguous(memory_format=torch.channels_last)  # mkldnn's faster conv backward
        f = self.tcns[0](f)
        active = self.training or self.always_dropout
        for tcn in self.tcns[1:]:
            f = F.dropout(tcn(f), self.dropout, training=active) + f
        out = self.output(f).mean(-2).view(b, n, -1, 5)  # [B, N, 12, 5]
        return restore_order(out, order)
