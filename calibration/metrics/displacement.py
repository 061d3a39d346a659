"""Displacement errors: ADE / FDE of the mean trajectory and best-of-N ADE / FDE of samples.

Trajectories are ``[B, N, T, 2]`` positions (any leading shape may stand for ``[B, N]``)
with a pedestrian mask ``[B, N]`` (True = valid; None = all valid). Invalid pedestrians are
dropped before any arithmetic, so their entries may hold anything (NaN included). Every
metric averages over valid pedestrians and keeps only a sum and a count.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchmetrics import Metric

from calibration.core.gaussian import Gaussian2D


def _check_mask(mask: Tensor | None, lead: torch.Size, name: str) -> None:
    if mask is not None and (mask.dtype != torch.bool or mask.shape != lead):
        raise ValueError(
            f"{name} mask must be a bool tensor of the pedestrian shape {tuple(lead)}; got "
            f"{mask.dtype} {tuple(mask.shape)}."
        )


def _select(mask: Tensor | None, lead_ndim: int, *tensors: Tensor) -> tuple[Tensor, ...]:
    """Valid pedestrians of each tensor, flattened: ``[..., *rest]`` → ``[M, *rest]``."""
    if mask is None:
        return tuple(t.reshape(-1, *t.shape[lead_ndim:]) for t in tensors)
    return tuple(t[mask] for t in tensors)


def _errors(pred_pos: Tensor, target: Tensor, mask: Tensor | None) -> Tensor:
    """Euclidean errors ``[M, T]`` of the valid pedestrians of ``pred_pos, target [..., T, 2]``."""
    if pred_pos.shape != target.shape or pred_pos.ndim < 3 or pred_pos.shape[-1] != 2:
        raise ValueError(
            "ADE / FDE need pred_pos and target of one shape [B, N, T, 2]; got "
            f"{tuple(pred_pos.shape)} and {tuple(target.shape)}."
        )
    _check_mask(mask, pred_pos.shape[:-2], "ADE / FDE")
    pred_pos, target = _select(mask, pred_pos.ndim - 2, pred_pos, target)
    return torch.linalg.vector_norm(pred_pos - target, dim=-1)


def _ade_update(pred_pos: Tensor, target: Tensor, mask: Tensor | None) -> tuple[Tensor, int]:
    """Sum over valid pedestrians of the mean-over-T error, and their count."""
    err = _errors(pred_pos, target, mask)
    return err.mean(-1).sum(), err.shape[0]


def _fde_update(pred_pos: Tensor, target: Tensor, mask: Tensor | None) -> tuple[Tensor, int]:
    """Sum over valid pedestrians of the last-step error, and their count."""
    err = _errors(pred_pos, target, mask)
    return err[:, -1].sum(), err.shape[0]


def _mean_compute(total: Tensor, count: Tensor | int, name: str) -> Tensor:
    if int(count) == 0:
        raise RuntimeError(
            f"{name} has no valid pedestrians to score: call update() with at least one "
            "unmasked pedestrian before compute()."
        )
    return total / count


def ade(pred_pos: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """Average displacement error of ``pred_pos [B, N, T, 2]`` over valid pedestrians."""
    total, count = _ade_update(pred_pos, target, mask)
    return _mean_compute(total, count, "ADE")


def fde(pred_pos: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """Final displacement error of ``pred_pos [B, N, T, 2]`` over valid pedestrians."""
    total, count = _fde_update(pred_pos, target, mask)
    return _mean_compute(total, count, "FDE")


def _best_of_n_update(
    disp_mean: Tensor,
    disp_cov: Tensor,
    origin: Tensor,
    target: Tensor,
    mask: Tensor | None = None,
    n: int = 20,
    generator: torch.Generator | None = None,
    chunk_size: int = 4096,
) -> tuple[Tensor, Tensor, int]:
    """Best-of-``n`` sums of one batch.

    Args:
        disp_mean: per-step displacement means ``[B, N, T, 2]``.
        disp_cov: per-step displacement covariances ``[B, N, T, 2, 2]``.
        origin: last observed positions ``[B, N, 2]``.
        target: ground-truth positions ``[B, N, T, 2]``.
        mask: bool ``[B, N]``, True = valid; None = all valid.
        n: samples per pedestrian, i.i.d. over steps and pedestrians.
        generator: random source on the data's device (None = torch's global one).
        chunk_size: pedestrians sampled at once; memory ∝ ``n · chunk_size · T``.

    Returns:
        Sum over valid pedestrians of the minimum-over-samples ADE, the same of FDE
        (minimised separately), and the pedestrian count.
    """
    lead = disp_mean.shape[:-2]
    if (
        disp_mean.ndim < 3
        or disp_mean.shape[-1] != 2
        or target.shape != disp_mean.shape
        or disp_cov.shape != (*disp_mean.shape, 2)
        or origin.shape != (*lead, 2)
    ):
        raise ValueError(
            "BestOfN needs disp_mean [B, N, T, 2], disp_cov [B, N, T, 2, 2], origin [B, N, 2] "
            f"and target [B, N, T, 2]; got {tuple(disp_mean.shape)}, {tuple(disp_cov.shape)}, "
            f"{tuple(origin.shape)} and {tuple(target.shape)}."
        )
    _check_mask(mask, lead, "BestOfN")
    if generator is not None and generator.device.type != disp_mean.device.type:
        raise ValueError(
            f"BestOfN's generator is on {generator.device} but the data is on "
            f"{disp_mean.device}: pass a generator on the data's device, or an int seed."
        )
    mean, cov, origin, target = _select(mask, len(lead), disp_mean, disp_cov, origin, target)
    ade_sum = disp_mean.new_zeros(())
    fde_sum = disp_mean.new_zeros(())
    for start in range(0, mean.shape[0], chunk_size):
        part = slice(start, start + chunk_size)
        disp = Gaussian2D(mean[part], cov[part]).sample(n, generator)  # [n, m, T, 2]
        pos = origin[part, None] + disp.cumsum(-2)
        err = torch.linalg.vector_norm(pos - target[part], dim=-1)  # [n, m, T]
        ade_sum += err.mean(-1).amin(0).sum()
        fde_sum += err[..., -1].amin(0).sum()
    return ade_sum, fde_sum, mean.shape[0]


def best_of_n(
    disp_mean: Tensor,
    disp_cov: Tensor,
    origin: Tensor,
    target: Tensor,
    mask: Tensor | None = None,
    n: int = 20,
    generator: torch.Generator | None = None,
    chunk_size: int = 4096,
) -> dict[str, Tensor]:
    """Best-of-``n`` ADE / FDE → ``{"bon_ade", "bon_fde"}``; arguments as
    :func:`_best_of_n_update`."""
    ade_sum, fde_sum, count = _best_of_n_update(
        disp_mean, disp_cov, origin, target, mask, n, generator, chunk_size
    )
    return {
        "bon_ade": _mean_compute(ade_sum, count, "BestOfN"),
        "bon_fde": _mean_compute(fde_sum, count, "BestOfN"),
    }


class _MeanError(Metric):
    """Sum + count state of a per-pedestrian error."""

    is_differentiable = True
    higher_is_better = False
    full_state_update = False

    total: Tensor
    count: Tensor

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_state("total", torch.tensor(0.0), "sum")
        self.add_state("count", torch.tensor(0, dtype=torch.long), "sum")

    def compute(self) -> Tensor:
        return _mean_compute(self.total, self.count, type(self).__name__)


class ADE(_MeanError):
    """Average displacement error of the mean trajectory.

    ``update(pred_pos [B, N, T, 2], target [B, N, T, 2], mask [B, N] | None)``.
    """

    _error_sums = staticmethod(_ade_update)

    def update(self, pred_pos: Tensor, target: Tensor, mask: Tensor | None = None) -> None:
        total, count = self._error_sums(pred_pos, target, mask)
        self.total += total
        self.count += count


class FDE(ADE):
    """Final displacement error of the mean trajectory (same ``update`` as :class:`ADE`)."""

    _error_sums = staticmethod(_fde_update)


class BestOfN(Metric):
    """Best-of-``n`` ADE and FDE of trajectories sampled from displacement Gaussians.

    ``update(disp_mean [B, N, T, 2], disp_cov [B, N, T, 2, 2], origin [B, N, 2],
    target [B, N, T, 2], mask [B, N] | None)``; ``compute()`` → ``{"bon_ade", "bon_fde"}``.

    Args:
        n: samples per pedestrian.
        generator: a ``torch.Generator`` on the data's device, or an int seed (a generator is
            then made on the data's device at the first update), or None for torch's global
            random source. The same seed, batches and ``chunk_size`` give the same numbers.
        chunk_size: pedestrians sampled at once (bounds memory).
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    ade_total: Tensor
    fde_total: Tensor
    count: Tensor

    def __init__(
        self,
        n: int = 20,
        generator: torch.Generator | int | None = None,
        chunk_size: int = 4096,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        if n < 1 or chunk_size < 1:
            raise ValueError(f"BestOfN needs n ≥ 1 and chunk_size ≥ 1; got {n} and {chunk_size}.")
        self.n = n
        self.chunk_size = chunk_size
        self._seed = generator if isinstance(generator, int) else None
        self._generator = generator if isinstance(generator, torch.Generator) else None
        self.add_state("ade_total", torch.tensor(0.0), "sum")
        self.add_state("fde_total", torch.tensor(0.0), "sum")
        self.add_state("count", torch.tensor(0, dtype=torch.long), "sum")

    def _rng(self, device: torch.device) -> torch.Generator | None:
        if self._generator is None and self._seed is not None:
            self._generator = torch.Generator(device).manual_seed(self._seed)
        return self._generator

    def update(
        self,
        disp_mean: Tensor,
        disp_cov: Tensor,
        origin: Tensor,
        target: Tensor,
        mask: Tensor | None = None,
    ) -> None:
        ade_sum, fde_sum, count = _best_of_n_update(
            disp_mean,
            disp_cov,
            origin,
            target,
            mask,
            self.n,
            self._rng(disp_mean.device),
            self.chunk_size,
        )
        self.ade_total += ade_sum
        self.fde_total += fde_sum
        self.count += count

    def compute(self) -> dict[str, Tensor]:
        return {
            "bon_ade": _mean_compute(self.ade_total, self.count, "BestOfN"),
            "bon_fde": _mean_compute(self.fde_total, self.count, "BestOfN"),
        }
