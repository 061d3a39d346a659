"""Helpers shared by the architectures for padded batches of whole scenes."""

from __future__ import annotations

import torch
from torch import Tensor


def check_scenes(obs: Tensor, mask: Tensor, obs_len: int | None = None) -> None:
    """Raise one clear ``ValueError`` unless ``obs [B, N, T, 2]`` / ``mask [B, N]`` hold whole
    scenes with at least one real pedestrian each (and ``T == obs_len`` when given)."""
    if obs.dim() != 4 or obs.shape[-1] != 2 or mask.shape != obs.shape[:2]:
        raise ValueError(
            f"expected obs [B, N, T, 2] and mask [B, N], got obs {tuple(obs.shape)} and "
            f"mask {tuple(mask.shape)}."
        )
    if obs_len is not None and obs.shape[2] != obs_len:
        raise ValueError(f"this model observes {obs_len} frames, got {obs.shape[2]} (obs dim 2).")
    if obs.shape[0] == 0 or obs.shape[1] == 0:
        raise ValueError(
            f"empty batch: obs has shape {tuple(obs.shape)}; every scene needs at least one "
            "pedestrian (N ≥ 1)."
        )
    empty = (~mask.bool().any(1)).nonzero().flatten().tolist()
    if empty:
        raise ValueError(
            f"scene(s) {empty} of the batch have no pedestrians (mask all False); drop empty "
            "scenes before calling the model."
        )


def real_first(obs: Tensor, mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Move each scene's real pedestrians to the front, keeping their order, and zero the
    padded slots. Returns ``obs [B, N, T, 2]``, ``mask [B, N]`` and ``order [B, N]``
    (new slot k holds old slot ``order[b, k]``; undo with :func:`restore_order`)."""
    mask = mask.bool()
    order = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)
    obs = obs.gather(1, order[:, :, None, None].expand_as(obs))
    mask = mask.gather(1, order)
    return torch.where(mask[:, :, None, None], obs, 0.0), mask, order


def restore_order(x: Tensor, order: Tensor) -> Tensor:
    """Inverse of :func:`real_first` for a per-pedestrian tensor ``x [B, N, ...]``."""
    index = order.reshape(*order.shape, *[1] * (x.dim() - 2)).expand_as(x)
    return torch.empty_like(x).scatter_(1, index, x)


def displacements(obs: Tensor) -> Tensor:
    """Per-step displacements ``[B, N, T, 2]`` of positions ``obs [B, N, T, 2]``, the first 0."""
    return torch.cat((torch.zeros_like(obs[:, :, :1]), obs.diff(dim=2)), 2)
