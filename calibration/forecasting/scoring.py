"""Score a predictor on a split's scenes and collect its predictions for export.

Metrics (flat keys, exactly the ``test`` group of :mod:`calibration.core.registry`): ``test/ade``,
``test/fde`` (mean trajectory), ``test/bon_ade``, ``test/bon_fde`` (best of ``n_samples``),
``test/desv_{1,2,3}``, ``test/mean_abs_desv`` and ``test/nll`` (as the scoring reading says:
:class:`~calibration.metrics.scoring_reading.ScoringReading`, by default in position space,
pooled; a plain string names its space).

Dropout at scoring (``dropout=True``, the ``eval_dropout`` option): the predictor's dropout
layers (``nn.Dropout*``, and DSTIGCN's ``always_dropout`` flag) stay active while every other
layer (BatchNorm) is in eval mode, as the original DSTIGCN scores; the dropout masks are drawn
from ``seed``. A ``recalibrator`` rescales the position Gaussians' covariances before scoring
(the planner's space; :mod:`calibration.forecasting.posthoc`); means, ADE / FDE and the best-of-N
samples (drawn from the model's displacement Gaussians) are unchanged.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from torch import Tensor, nn
from torchmetrics import MeanMetric

from calibration import PRED_LEN
from calibration.core import registry
from calibration.core.gaussian import Gaussian2D
from calibration.data.datamodule import scene_loader
from calibration.data.windows import SceneSet
from calibration.losses import NLLLoss
from calibration.metrics import ADE, FDE, BestOfN
from calibration.metrics.esv import StepDeltaESV
from calibration.metrics.scoring_reading import ScoringReading


class Rescaling(Protocol):
    """What scoring needs of a recalibrator (:mod:`calibration.forecasting.posthoc`)."""

    def transform(self, pos: Gaussian2D) -> Gaussian2D:
        """Position Gaussians ``[..., T]`` with rescaled covariances."""


#: ``(obs [B, N, 8, 2], mask [B, N]) -> displacement Gaussians [B, N, 12]``
PredictFn = Callable[[Tensor, Tensor], Gaussian2D]


class RawPredictor(nn.Module):
    """A network emitting raw Gaussian parameters ``[B, N, 12, 5]`` as a :data:`PredictFn`."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, obs: Tensor, mask: Tensor) -> Gaussian2D:
        return Gaussian2D.from_raw(self.net(obs, mask))


@contextmanager
def dropout_active(module: nn.Module, active: bool = True) -> Iterator[None]:
    """Inside the block, ``module``'s dropout is on (``active``) or off; restored after."""
    layers = [m for m in module.modules() if isinstance(m, nn.modules.dropout._DropoutNd)]
    flagged = [m for m in module.modules() if hasattr(m, "always_dropout")]
    saved = [m.training for m in layers], [m.always_dropout for m in flagged]
    for m in layers:
        m.train(active)
    for m in flagged:
        m.always_dropout = active or m.always_dropout
    try:
        yield
    finally:
        for m, training in zip(layers, saved[0], strict=True):
            m.train(training)
        for m, flag in zip(flagged, saved[1], strict=True):
            m.always_dropout = flag


@torch.no_grad()
def score(
    predict: PredictFn,
    scenes: SceneSet,
    reading: ScoringReading | str = "position",
    batch_size: int = 64,
    n_samples: int = 20,
    seed: int = 0,
    dropout: bool = False,
    recalibrator: Rescaling | None = None,
) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """Metrics over every (pedestrian, step) of ``scenes`` and the per-pedestrian predictions
    (``dropout`` and ``recalibrator``: see the module docstring)."""
    if dropout and not isinstance(predict, nn.Module):
        raise ValueError("eval_dropout=true needs a network predictor (a checkpoint or weights).")
    if isinstance(reading, str):
        reading = ScoringReading(space=reading, samples=n_samples)
    if recalibrator is not None and reading.space != "position":
        raise ValueError(
            "a recalibration rescales position Gaussians; score it with score.space=position."
        )
    with torch.random.fork_rng(devices=[]), dropout_active(predict) if dropout else nullcontext():
        torch.manual_seed(seed)
        return _score(predict, scenes, reading, batch_size, n_samples, seed, recalibrator)


def _score(predict, scenes, reading, batch_size, n_samples, seed, recalibrator):
    loader = scene_loader(scenes, batch_size, shuffle=False)
    esv = StepDeltaESV(PRED_LEN, reading.pooling)
    ade, fde = ADE(), FDE()
    draws = torch.Generator().manual_seed(seed)  # the trajectories of score.space=sampled
    bon = BestOfN(n=n_samples, generator=seed)
    nll, nll_mean = NLLLoss(), MeanMetric()
    rows: dict[str, list[np.ndarray]] = {
        k: []
        for k in ("obs", "gt", "pos_mean", "pos_cov", "disp_mean", "disp_cov", "scene", "ped_id")
    }
    for batch in loader:
        disp = predict(batch.obs, batch.mask)
        pos = disp.cumulate(batch.obs[:, :, -1], dim=2)
        gauss, target = reading.gaussians(disp, batch.obs[:, :, -1], batch.fut, draws)
        if recalibrator is not None:
            pos, gauss = recalibrator.transform(pos), recalibrator.transform(gauss)
        step_mask = batch.step_mask
        esv.update(gauss.mean, gauss.cov, target, step_mask)
        ade.update(pos.mean, batch.fut, batch.mask)
        fde.update(pos.mean, batch.fut, batch.mask)
        bon.update(disp.mean, disp.cov, batch.obs[:, :, -1], batch.fut, batch.mask)
        nll_mean.update(nll(gauss.mean, gauss.cov, target, step_mask), weight=step_mask.sum())
        m = batch.mask
        for key, value in (
            ("obs", batch.obs),
            ("gt", batch.fut),
            ("pos_mean", pos.mean),
            ("pos_cov", pos.cov),
            ("disp_mean", disp.mean),
            ("disp_cov", disp.cov),
            ("ped_id", batch.ped_ids),
        ):
            rows[key].append(value[m].numpy())
        rows["scene"].append(batch.scene_index[:, None].expand_as(m)[m].numpy())
    metrics = registry.record(
        "test",
        {
            **esv.compute(),
            **bon.compute(),
            "ade": ade.compute(),
            "fde": fde.compute(),
            "nll": nll_mean.compute(),  # per (pedestrian, step), as val/nll
        },
    )
    predictions = {k: np.concatenate(v) for k, v in rows.items()}
    predictions["scene_source"] = scenes.sources[predictions["scene"]]
    predictions["scene_start_frame"] = scenes.start_frames[predictions["scene"]]
    return metrics, predictions


def save_predictions(path: Path, predictions: dict[str, np.ndarray], space: str) -> Path:
    """Write the export the planner and the reports read (one ``.npz``, one row per pedestrian).

    Arrays: obs [P, 8, 2], gt [P, 12, 2], pos_mean [P, 12, 2], pos_cov [P, 12, 2, 2],
    disp_mean, disp_cov (same shapes), scene [P] (window index), ped_id [P],
    scene_source [P], scene_start_frame [P]; plus ``space`` (the scored space).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, space=np.array(space), **predictions)
    tmp.replace(path)
    return path
