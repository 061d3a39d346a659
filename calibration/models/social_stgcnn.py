"""Social-STGCNN (Mohamed et al., CVPR 2020; GitHub abduallahmohamed/Social-STGCNN, later
release), on padded batches of whole scenes.

Graph input per scene: V = per-step displacements of the 8 observed frames (the first step 0,
as the original loader builds it) and, per step, A[i, j] = 1 / ‖V_i − V_j‖ (0 where the norm
is 0), self loops 1, replaced by the normalised Laplacian I − D^-½ A D^-½ (what the original
code does with networkx; its paper says "normalised adjacency").

Network: one ST-GCN block (1×1 conv 2→5, graph product per step, BatchNorm → PReLU →
Conv (3,1) → BatchNorm → Dropout, residual 1×1 conv + BatchNorm, PReLU); its output
``[B, 5, 8, N]`` is *reshaped* (not permuted) to ``[B, 8, 5, N]`` so that time acts as
channels of the time-extrapolator CNN (TXP-CNN: 3×3 convs 8→12, three residual 12→12, an
output 12→12), and reshaped back to ``[B, 5, 12, N]``. The module names are the original's,
so its published state_dicts load with ``strict=True`` (a fifth residual conv ``tpcnns.4`` and
PReLU ``prelus.4`` are registered, as in the original, and unused). 7,596 parameters.

Batching: the original runs one scene graph per forward. Here each scene's real pedestrians
are moved to the front (keeping their order), padded slots are zeroed after every layer (so
the TXP-CNN's 3×3 kernels see what the original's zero padding gives) and are cut out of the
graph, and BatchNorm uses per-scene statistics over real pedestrians in training (with one
running-statistics update per scene, in batch order) and running statistics in eval. Each
scene's output therefore equals the original's on that scene alone, in both modes.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from calibration import OBS_LEN, PRED_LEN
from calibration.models.scenes import check_scenes, displacements, real_first, restore_order


def normalized_laplacian(disp: Tensor, mask: Tensor) -> Tensor:
    """Per-step graphs ``[B, T, N, N]`` from displacements ``disp [B, N, T, 2]``.

    A[i, j] = 1 / ‖Δ_i − Δ_j‖ (0 where the norm is 0), A[i, i] = 1, then
    L = I − D^-½ A D^-½ with D the row sums of A; rows and columns of padded slots are 0.
    """
    d = disp.transpose(1, 2)  # [B, T, N, 2]
    dist = torch.linalg.vector_norm(d[:, :, :, None] - d[:, :, None, :], dim=-1)
    inv = torch.where(dist > 0, 1.0 / torch.where(dist > 0, dist, 1.0), 0.0)
    n = disp.shape[1]
    eye = torch.eye(n, dtype=torch.bool, device=disp.device)
    pair = (mask[:, None, :, None] & mask[:, None, None, :]).to(disp.dtype)
    adj = torch.where(eye, 1.0, inv) * pair
    deg = adj.sum(-1)
    scale = torch.where(deg > 0, deg.clamp_min(1e-30).rsqrt(), 0.0)
    return (eye.to(disp.dtype) - scale[..., :, None] * adj * scale[..., None, :]) * pair


class MaskedBatchNorm2d(nn.BatchNorm2d):
    """BatchNorm over ``x [B, C, T, N]`` whose training statistics are per scene (dim 0) and
    over real pedestrians only (``keep [B, 1, 1, N]``, 1 real / 0 padded); the running
    statistics get one momentum update per scene, in batch order, as B single-scene forwards
    of ``nn.BatchNorm2d`` would give. Eval mode uses the running statistics."""

    def forward(self, x: Tensor, keep: Tensor) -> Tensor:  # type: ignore[override]
        if not self.training:
            return super().forward(x)
        count = keep.sum((2, 3), keepdim=True) * x.shape[2]  # [B, 1, 1, 1]
        mean = (x * keep).sum((2, 3), keepdim=True) / count  # [B, C, 1, 1]
        centred = x - mean
        var = (centred.square() * keep).sum((2, 3), keepdim=True) / count
        scale = torch.rsqrt(var + self.eps) * self.weight[:, None, None]
        y = torch.addcmul(self.bias[:, None, None], centred, scale)
        with torch.no_grad():
            m, b = self.momentum, x.shape[0]
            decay = (1 - m) ** torch.arange(b - 1, -1, -1, device=x.device, dtype=x.dtype)
            unbiased = var * count / (count - 1)
            self.running_mean.mul_((1 - m) ** b).add_(
                (m * decay[:, None] * mean[:, :, 0, 0]).sum(0)
            )
            self.running_var.mul_((1 - m) ** b).add_(
                (m * decay[:, None] * unbiased[:, :, 0, 0]).sum(0)
            )
            self.num_batches_tracked.add_(b)
        return y


class GraphConv(nn.Module):
    """The 1×1 conv 2→5 before the graph product per step (the original's module names);
    :class:`STGCNBlock` applies both."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 1)


class STGCNBlock(nn.Module):
    """The original's ``st_gcn`` block (module names kept): ``[B, 2, T, N]`` → ``[B, 5, T, N]``."""

    def __init__(self, in_channels: int, out_channels: int, kernel: int, dropout: float) -> None:
        super().__init__()
        self.gcn = GraphConv(in_channels, out_channels)
        self.tcn = nn.ModuleList(
            [
                MaskedBatchNorm2d(out_channels),
                nn.PReLU(),
                nn.Conv2d(out_channels, out_channels, (kernel, 1), padding=(kernel // 2, 0)),
                MaskedBatchNorm2d(out_channels),
                nn.Dropout(dropout),
            ]
        )
        self.residual = nn.ModuleList(
            [nn.Conv2d(in_channels, out_channels, 1), MaskedBatchNorm2d(out_channels)]
        )
        self.prelu = nn.PReLU()

    def forward(self, x: Tensor, graph: Tensor, keep: Tensor) -> Tensor:
        """The two 1×1 convs of ``x`` (graph conv, residual) as one product over channels and
        the (k, 1) conv as one over k shifted copies (mkldnn's backward of such tiny convs
        costs more than the products); the arithmetic is the convs'."""
        gcn, residual = self.gcn.conv, self.residual[0]
        weight = torch.cat((gcn.weight, residual.weight)).flatten(1)  # [2 C_out, C_in]
        bias = torch.cat((gcn.bias, residual.bias))[:, None, None]
        g, r = (torch.einsum("oc,bctn->botn", weight, x) + bias).split(gcn.out_channels, 1)
        res = self.residual[1](r, keep)
        bn1, act, conv, bn2, drop = self.tcn
        h = act(bn1(torch.einsum("bctv,btvw->bctw", g, graph), keep))
        k, t = conv.kernel_size[0], h.shape[2]
        padded = F.pad(h, (0, 0, k // 2, k // 2))
        shifted = torch.cat([padded[:, :, i : i + t] for i in range(k)], 1)  # [B, k C, T, N]
        kernel = conv.weight[..., 0].transpose(1, 2).flatten(1)  # [C_out, k C], (k, C) order
        h = torch.einsum("ok,bktn->botn", kernel, shifted) + conv.bias[:, None, None]
        return self.prelu(drop(bn2(h, keep)) + res) * keep


class SocialSTGCNN(nn.Module):
    """Social-STGCNN: ``obs [B, N, 8, 2]``, ``mask [B, N]`` → raw ``[B, N, 12, 5]``.

    Order-dependent (not permutation equivariant): the TXP-CNN's 3×3 kernels run across the
    pedestrian index, so permuting a scene's pedestrians changes their predictions beyond
    the permutation, as in the original. Padding-invariant in eval and in training: padded
    slots, wherever they sit in the mask, never change a real pedestrian's output.
    """

    def __init__(
        self,
        obs_len: int = OBS_LEN,
        pred_len: int = PRED_LEN,
        kernel_size: int = 3,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.obs_len = obs_len
        self.st_gcns = nn.ModuleList([STGCNBlock(2, 5, kernel_size, dropout)])
        self.tpcnns = nn.ModuleList(
            [nn.Conv2d(obs_len, pred_len, 3, padding=1)]
            + [nn.Conv2d(pred_len, pred_len, 3, padding=1) for _ in range(4)]
        )
        self.tpcnn_ouput = nn.Conv2d(pred_len, pred_len, 3, padding=1)
        self.prelus = nn.ModuleList([nn.PReLU() for _ in range(5)])

    def forward(self, obs: Tensor, mask: Tensor) -> Tensor:
        """``obs [B, N, 8, 2]`` positions, ``mask [B, N]`` → raw ``[B, N, 12, 5]``."""
        check_scenes(obs, mask, self.obs_len)
        obs, mask, order = real_first(obs, mask)
        disp = displacements(obs)
        graph = normalized_laplacian(disp, mask)
        keep = mask[:, None, None, :].to(obs.dtype)  # [B, 1, 1, N]
        x = self.st_gcns[0](disp.permute(0, 3, 2, 1), graph, keep)  # [B, 5, T, N]
        b, c, t, n = x.shape
        x = x.reshape(b, t, c, n)  # the original's view: time becomes the channel axis
        x = self.prelus[0](self.tpcnns[0](x)) * keep
        for k in range(1, 4):
            x = self.prelus[k](self.tpcnns[k](x)) * keep + x
        x = self.tpcnn_ouput(x)  # [B, 12, 5, N]
        x = x.reshape(b, c, -1, n).permute(0, 3, 2, 1)  # [B, N, 12, 5]
        return restore_order(x, order)
