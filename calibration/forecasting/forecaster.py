"""The one LightningModule: any architecture × any loss × either space, chosen by config.

Hyperparameters are plain containers only, so ``Forecaster.load_from_checkpoint(path)``
restores a model under ``torch.load``'s weights-only default.
"""

from __future__ import annotations

import math
import pickle
import random
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch import Tensor
from torchmetrics import MeanMetric

from calibration import PRED_LEN
from calibration.core.gaussian import Gaussian2D
from calibration.data.datamodule import SceneBatch
from calibration.forecasting.loops import (
    check_loop,
    epoch_positions,
    original_loop,
    original_loss,
    scene_ade,
)
from calibration.losses import NLLLoss, build_loss
from calibration.losses.nll import scene_nll
from calibration.metrics import ADE, FDE, DeltaESV
from calibration.metrics.esv import SIGMA_LEVELS
from calibration.models import build_model

SPACES = ("position", "displacement")
ESV_KEYS = (*(f"desv_{k}" for k in SIGMA_LEVELS), "mean_abs_desv")  # DeltaESV's compute()
OPTIMIZERS = {"adam": torch.optim.Adam, "sgd": torch.optim.SGD, "rmsprop": torch.optim.RMSprop}
#: How torch runs the optimiser's update (``trainer.optimizer_impl``): ``foreach`` (multi-tensor
#: kernels, bit-identical to ``loop``, torch's per-parameter loop and its CPU default), or
#: ``fused`` (one kernel: fastest, but float rounding differs, ~1e-7 after 300 steps; adam and
#: sgd only).
OPTIMIZER_IMPLS = {
    "foreach": {"foreach": True},
    "loop": {"foreach": False},
    "fused": {"fused": True},
}


def check_space(space: str) -> str:
    if space not in SPACES:
        raise ValueError(f"unknown space {space!r}; choose one of {list(SPACES)} (space=<name>).")
    return space


class Forecaster(L.LightningModule):
    """Wraps ``model`` (``{"name": ..., **options}``) trained with ``loss`` (``{"name": ...}``).

    ``optim``: ``optimizer`` (adam | sgd | rmsprop), ``lr``, ``weight_decay``, ``momentum``
    and ``scheduler`` (null | ``{name: step, step_size, gamma}`` |
    ``{name: multistep, milestones, gamma}``). ``space``: where the loss (and ``val/loss``) is
    computed (position: cumulated Gaussians; displacement: per-step Gaussians); the other
    validation metrics are in position space, as the test metrics, whichever space trains.
    ``meta`` carries run facts (dataset, split, data options) for evaluation and tracking.
    ``optimizer_impl``: how torch runs the update (:data:`OPTIMIZER_IMPLS`); not part of what
    is trained except under ``fused``. ``loop``: ``ours`` or ``original``, the original code
    bases' loss weighting, likelihood and validation (:mod:`calibration.forecasting.loops`).
    """

    def __init__(
        self,
        model: dict,
        loss: dict,
        optim: dict,
        space: str = "position",
        meta: dict | None = None,
        optimizer_impl: str = "foreach",
        loop: str = "ours",
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        check_space(space)
        self.loop = check_loop(loop)
        self.bounded = loop == "ours"  # σ and ρ clamped (ours) or not (the originals)
        self.original = original_loop(model["name"]) if loop == "original" else None
        options = dict(model)
        self.net = build_model(options.pop("name"), **options)
        options = dict(loss)
        self.criterion = build_loss(options.pop("name"), **options)
        self.nll = NLLLoss()
        self.val_esv = DeltaESV()
        self.val_nll = MeanMetric()
        self.val_ade = ADE()
        self.val_fde = FDE()
        self.val_scene_loss = MeanMetric(nan_strategy="disable")  # val/loss of loop=original
        self.val_scene_ade = MeanMetric(nan_strategy="disable")  # its val/scene_ade
        self.val_unusable = False  # loop=original: a validation batch with unusable Gaussians
        self.train_loss_sum: Tensor | None = None  # train/loss of the running epoch
        self.train_loss_scenes = 0

    def forward(self, obs: Tensor, mask: Tensor) -> Gaussian2D:
        """Per-step displacement Gaussians of the horizon, leading shape ``[B, N, 12]``."""
        return Gaussian2D.from_raw(self.net(obs, mask)[:, :, -PRED_LEN:], bounded=self.bounded)

    def distributions(self, batch: SceneBatch) -> tuple[Gaussian2D, Gaussian2D, Tensor]:
        """(displacement, position) Gaussians of the horizon, leading shape ``[B, N, 12]``, and
        the raw outputs for the observed transitions (``[B, N, S, 5]``, S = 0 unless the
        architecture was built with ``score_observed``)."""
        raw = self.net(batch.obs, batch.mask)
        disp = Gaussian2D.from_raw(raw[:, :, -PRED_LEN:], bounded=self.bounded)
        return disp, disp.cumulate(batch.obs[:, :, -1], dim=2), raw[:, :, :-PRED_LEN]

    def observed_terms(self, batch: SceneBatch, raw: Tensor) -> tuple[Gaussian2D, Tensor, Tensor]:
        """Gaussians, targets ``[B, N, S, 2]`` and mask ``[B, N, S]`` of the one-step predictions
        ``raw [B, N, S, 5]`` of observed displacements 2..S+1. One-step predictions start from
        true positions, so position and displacement space coincide up to a shift, which none
        of the losses sees; they are scored as displacements."""
        target = batch.obs.diff(dim=2)[:, :, 1:]
        mask = batch.mask[..., None].expand(*batch.mask.shape, raw.shape[2])
        return Gaussian2D.from_raw(raw, bounded=self.bounded), target, mask

    def observed_loss(self, batch: SceneBatch, raw: Tensor) -> Tensor:
        """Loss on the one-step predictions ``raw [B, N, S, 5]`` (:meth:`observed_terms`)."""
        gauss, target, mask = self.observed_terms(batch, raw)
        return self.criterion(gauss.mean, gauss.cov, target, mask)

    def in_space(
        self, batch: SceneBatch, disp: Gaussian2D, pos: Gaussian2D
    ) -> tuple[Gaussian2D, Tensor]:
        """The Gaussian and target ``[B, N, 12, 2]`` of the configured space."""
        space = self.hparams.space
        return (pos if space == "position" else disp), batch.targets(space)

    def _shared_step(self, batch: SceneBatch, stage: str, batch_idx: int = 0) -> Tensor:
        disp, pos, observed = self.distributions(batch)
        gauss, target = self.in_space(batch, disp, pos)
        step_mask = batch.step_mask
        if self.loop == "original":
            return self._original_step(batch, stage, batch_idx, gauss, target, pos, observed)
        if stage != "train" and not usable(gauss, step_mask):
            raise Diverged(
                f"diverged: non-finite predictions in validation at epoch "
                f"{self.current_epoch}; {DivergenceCheck.HINT}."
            )
        loss = self.criterion(gauss.mean, gauss.cov, target, step_mask)
        if stage == "train" and observed.shape[2]:  # horizon and observation steps weigh alike
            steps = observed.shape[2]
            loss = (PRED_LEN * loss + steps * self.observed_loss(batch, observed)) / (
                PRED_LEN + steps
            )
        self.log_loss(stage, loss, batch.obs.shape[0])
        if stage != "train":
            self.update_val_metrics(batch, pos)
        return loss

    def update_val_metrics(self, batch: SceneBatch, pos: Gaussian2D) -> None:
        """The validation metrics, in position space as test/ (whichever space trains)."""
        step_mask = batch.step_mask
        nll = self.nll(pos.mean, pos.cov, batch.fut, step_mask)
        self.val_nll.update(nll, weight=step_mask.sum())  # per (pedestrian, step), as test/
        self.val_esv.update(pos.mean, pos.cov, batch.fut, step_mask)
        self.val_ade.update(pos.mean, batch.fut, batch.mask)
        self.val_fde.update(pos.mean, batch.fut, batch.mask)

    def scene_losses(
        self, batch: SceneBatch, gauss: Gaussian2D, target: Tensor, observed: Tensor
    ) -> Tensor:
        """Each scene's mean NLL (:func:`~calibration.losses.nll.scene_nll`) over its horizon
        entries (``gauss``, ``target [B, N, 12, 2]``) and its observed transitions'
        (``observed [B, N, S, 5]``, the LSTMs' one-step predictions, S = 0 for the others),
        every entry alike → ``[B]``."""
        terms = (gauss.mean, gauss.cov, target, batch.step_mask)
        if observed.shape[2]:
            seen, seen_target, seen_mask = self.observed_terms(batch, observed)
            terms = tuple(
                torch.cat(pair, dim=2)
                for pair in zip((seen.mean, seen.cov, seen_target, seen_mask), terms, strict=True)
            )
        return scene_nll(*terms)

    def _original_step(
        self,
        batch: SceneBatch,
        stage: str,
        batch_idx: int,
        gauss: Gaussian2D,
        target: Tensor,
        pos: Gaussian2D,
        observed: Tensor,
    ) -> Tensor:
        """``train.loop=original``: the kept scenes' mean NLLs (:meth:`scene_losses`), as
        :func:`original_loss` sums them for a step and ``val/loss`` averages them
        (:mod:`calibration.forecasting.loops`); unusable predictions flag the run instead of
        failing it."""
        per_scene = self.scene_losses(batch, gauss, target, observed)
        optim = self.hparams.optim
        per_forward = optim["batch_size"]
        group = per_forward * optim.get("accumulate", 1)
        if stage == "train":
            last_batch = batch_idx == self.trainer.num_training_batches - 1
            position, last = epoch_positions(batch_idx, per_forward, len(per_scene), last_batch)
        else:
            position, last = batch.scene_index, len(self.trainer.val_dataloaders.dataset) - 1
        keep = self.original.added(position.to(per_scene.device), group, last)
        if stage == "train":
            loss = original_loss(per_scene, keep, per_forward)
            self.log_loss(stage, loss * per_forward / keep.sum().clamp_min(1), int(keep.sum()))
            return loss
        # the kept values, not weights: with nan_strategy="disable" torchmetrics drops weights
        self.val_scene_loss.update(per_scene[keep])
        self.val_scene_ade.update(scene_ade(pos.mean, batch.fut, batch.step_mask))
        if usable(pos, batch.step_mask, nonsingular=True):
            self.update_val_metrics(batch, pos)
        else:
            self.val_unusable = True
        return per_scene

    def log_loss(self, stage: str, loss: Tensor, n_scenes: int) -> None:
        """``val/loss`` through ``self.log``; ``train/loss`` as the epoch's mean over scenes,
        logged once at the epoch's end: a ``self.log`` per training step costs about as much
        as a small model's optimiser step (Lightning's per-call bookkeeping)."""
        if stage != "train":
            self.log(f"{stage}/loss", loss, prog_bar=True, batch_size=n_scenes)
            return
        if self.train_loss_sum is None:
            self.train_loss_sum = loss.new_zeros((), dtype=torch.float64)
        self.train_loss_sum += loss.detach() * n_scenes
        self.train_loss_scenes += n_scenes

    def on_train_epoch_start(self) -> None:
        self.train_loss_sum, self.train_loss_scenes = None, 0

    def on_train_epoch_end(self) -> None:
        if self.train_loss_scenes:
            mean = (self.train_loss_sum / self.train_loss_scenes).float()
            self.log("train/loss", mean, prog_bar=True)

    def training_step(self, batch: SceneBatch, batch_idx: int) -> Tensor:
        return self._shared_step(batch, "train", batch_idx)

    def validation_step(self, batch: SceneBatch, batch_idx: int) -> None:
        self._shared_step(batch, "val", batch_idx)

    def on_validation_epoch_end(self) -> None:
        if self.loop == "original":
            self.log("val/loss", self.val_scene_loss.compute(), prog_bar=True)
            self.log("val/scene_ade", self.val_scene_ade.compute())
            self.val_scene_loss.reset()
            self.val_scene_ade.reset()
        metrics = (self.val_esv, self.val_ade, self.val_fde, self.val_nll)
        if self.val_unusable:  # loop=original: NaN, so the check flags it and it is no best
            values = dict.fromkeys(ESV_KEYS + ("ade", "fde", "nll"), math.nan)
        else:
            values = self.val_esv.compute() | {
                k: m.compute() for k, m in zip(("ade", "fde", "nll"), metrics[1:], strict=True)
            }
        self.log_dict({f"val/{k}": values[k] for k in ESV_KEYS})
        self.log("val/ade", values["ade"], prog_bar=True)
        self.log("val/fde", values["fde"])
        self.log("val/nll", values["nll"])
        for metric in metrics:
            metric.reset()
        self.val_unusable = False

    def configure_optimizers(self):
        optim = self.hparams.optim
        name = optim.get("optimizer", "adam")
        if name not in OPTIMIZERS:
            raise ValueError(
                f"unknown optimizer {name!r}; choose one of {sorted(OPTIMIZERS)} "
                "(model.train.<regime>.optimizer)."
            )
        impl = self.hparams.get("optimizer_impl", "foreach")
        if impl not in OPTIMIZER_IMPLS or (impl == "fused" and name == "rmsprop"):
            raise ValueError(
                f"trainer.optimizer_impl={impl} does not apply to {name}; choose one of "
                f"{[k for k in OPTIMIZER_IMPLS if k != 'fused' or name != 'rmsprop']}."
            )
        kwargs = {"lr": optim["lr"], "weight_decay": optim.get("weight_decay", 0.0)}
        if name in ("sgd", "rmsprop"):
            kwargs["momentum"] = optim.get("momentum", 0.0)
        kwargs |= OPTIMIZER_IMPLS[impl]
        optimizer = OPTIMIZERS[name](self.parameters(), **kwargs)
        sched = optim.get("scheduler")
        if not sched:
            return optimizer
        if sched["name"] == "step":
            scheduler = torch.optim.lr_scheduler.StepLR(
                optimizer, step_size=sched["step_size"], gamma=sched["gamma"]
            )
        elif sched["name"] == "multistep":
            scheduler = torch.optim.lr_scheduler.MultiStepLR(
                optimizer, milestones=list(sched["milestones"]), gamma=sched["gamma"]
            )
        else:
            raise ValueError(f"unknown scheduler {sched['name']!r}; use step or multistep.")
        return {"optimizer": optimizer, "lr_scheduler": scheduler}

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        """Record the MLflow run (so evaluation, planning and resumption find it) and the
        random states (so a resumed training draws what an uninterrupted one would)."""
        logger = self.logger
        if logger is not None and hasattr(logger, "run_id"):
            checkpoint["tracking"] = {
                "run_id": logger.run_id,
                "tracking_uri": getattr(logger, "_tracking_uri", None),
            }
        checkpoint["rng"] = rng_states()

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        if "rng" in checkpoint:
            set_rng_states(checkpoint["rng"])


def rng_states() -> dict:
    """torch (CPU and CUDA), numpy and python random states as weights-only-loadable values."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, gauss],
        "python": random.getstate(),
    }


def set_rng_states(states: dict) -> None:
    """Restore what :func:`rng_states` saved."""
    torch.set_rng_state(states["torch"])
    if states["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])
    kind, keys, pos, has_gauss, gauss = states["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    version, internal, gauss_next = states["python"]
    random.setstate((version, tuple(internal), gauss_next))


class CheckpointError(ValueError):
    """A checkpoint that is missing or was not written by this project's Forecaster."""


def read_checkpoint(path: str | Path) -> dict:
    """A checkpoint's contents (weights-only), or one clear error for an unreadable file."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path} does not exist.") from None
    except Exception as err:  # corrupted file, pickled objects, not a torch file
        # torch's message advises weights_only=False, which would run the file's pickled code
        what = "it holds objects other than tensors and plain values"
        if "Unsupported operand" in str(err) or not isinstance(err, pickle.UnpicklingError):
            what = "truncated, corrupted or not a torch file"
        raise CheckpointError(
            f"{path} is not a readable checkpoint of this project ({what})."
        ) from None


def read_tracking(path: str | Path) -> dict:
    """The ``{"run_id", "tracking_uri"}`` recorded in a checkpoint (empty if none)."""
    ckpt = read_checkpoint(path)
    return dict(ckpt.get("tracking") or {}) if isinstance(ckpt, dict) else {}


def load_forecaster(path: str | Path) -> Forecaster:
    """Restore a :class:`Forecaster` from ``path`` with one clear error for bad input."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist; pass ckpt=<path to a .ckpt>.")
    ckpt = read_checkpoint(path)
    hparams = ckpt.get("hyper_parameters", {}) if isinstance(ckpt, dict) else {}
    if not {"model", "loss", "optim"} <= set(hparams) or "state_dict" not in ckpt:
        raise CheckpointError(
            f"{path} was not written by calibration's Forecaster (no model/loss/optim "
            "hyperparameters); train one with `python -m calibration.train`."
        )
    try:
        module = Forecaster.load_from_checkpoint(path, map_location="cpu")
    except (RuntimeError, ValueError) as err:
        raise CheckpointError(
            f"{path}: its weights do not fit model {hparams['model'].get('name')!r} ({err})."
        ) from None
    return module.eval()


class CheckpointPredictor:
    """A trained checkpoint as the planner's predictor (position space, numpy in and out)."""

    def __init__(self, path: str | Path) -> None:
        self.module = load_forecaster(path)
        self.tracking = read_tracking(path)

    @torch.no_grad()
    def predict(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``obs [N, 8, 2]`` → position ``mean [N, 12, 2]`` and ``cov [N, 12, 2, 2]``."""
        if len(obs) == 0:
            return np.zeros((0, 12, 2)), np.zeros((0, 12, 2, 2))
        x = torch.as_tensor(obs, dtype=torch.float32)[None]
        mask = torch.ones(1, len(obs), dtype=torch.bool)
        pos = self.module(x, mask).cumulate(x[:, :, -1], dim=2)
        return pos.mean[0].double().numpy(), pos.cov[0].double().numpy()


def load_predictor(path: str | Path) -> CheckpointPredictor:
    """The planner's one entry to the training side: a checkpoint → a predictor."""
    return CheckpointPredictor(path)


def usable(gauss: Gaussian2D, step_mask: Tensor, nonsingular: bool = False) -> bool:
    """Whether every valid entry of ``step_mask [B, N, T]`` has a finite mean and covariance,
    and with ``nonsingular`` a positive determinant (the unbounded Gaussians of
    ``train.loop=original`` may be singular; ours never are)."""
    ok = torch.isfinite(gauss.mean).all(-1) & torch.isfinite(gauss.cov).flatten(-2).all(-1)
    if nonsingular:
        ok &= gauss.det() > 0
    return bool(ok[step_mask].all())


class Diverged(ValueError):
    """Training produced non-finite values or errors far beyond a trivial predictor's."""


@torch.no_grad()
def constant_velocity_ade(scenes) -> float:
    """ADE of extrapolating each pedestrian's last observed step over the horizon, on a
    :class:`~calibration.data.windows.SceneSet` (the divergence check's yardstick)."""
    from calibration.data.datamodule import scene_loader

    ade = ADE()
    steps = torch.arange(1, PRED_LEN + 1, dtype=torch.float32)[:, None]
    for batch in scene_loader(scenes, 256, shuffle=False):
        velocity = batch.obs[:, :, -1] - batch.obs[:, :, -2]
        ade.update(batch.obs[:, :, -1, None] + steps * velocity[:, :, None], batch.fut, batch.mask)
    return float(ade.compute())


class DivergenceCheck(L.Callback):
    """Fail a training that diverged: a non-finite training loss or validation metric (at
    once), or, when training ends, a validation ADE of the best epoch by ``monitor`` (the
    checkpoint the cell scores) above ``max_ratio`` × ``reference_ade`` (the constant-velocity
    predictor's on the same split). Raises :class:`Diverged` with the reason; with
    ``fail=False`` (``train.loop=original``) it keeps the first reason as :attr:`flag` and
    training goes on, as the originals' loops do.

    The best epoch, not the last, is judged: a run whose last epochs wander off while its best
    checkpoint is sound is what checkpoint selection is for, and dropping it would keep only
    the seeds whose last epoch happened to be good (Social-STGCNN on ETH: three of six).
    """

    HINT = "lower the learning rate (model.train.<regime>.lr) or clip gradients"

    def __init__(
        self,
        reference_ade: float,
        max_ratio: float,
        monitor: str = "val/loss",
        fail: bool = True,
    ) -> None:
        self.reference_ade = reference_ade
        self.max_ratio = max_ratio
        self.monitor = monitor
        self.fail = fail
        self.best = {"score": math.inf, "ade": None, "epoch": None}  # kept in the checkpoint
        self.flag: str | None = None  # fail=False: the first reason, the run trains on

    def diverged(self, reason: str) -> None:
        """Raise :class:`Diverged` (``fail``), or keep the first reason as :attr:`flag`."""
        if self.fail:
            raise Diverged(reason)
        self.flag = self.flag or reason

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        loss = outputs["loss"] if isinstance(outputs, dict) else outputs
        if loss is not None and not torch.isfinite(loss):
            self.diverged(
                f"diverged: training loss {float(loss)} at epoch {trainer.current_epoch}, "
                f"step {trainer.global_step}; {self.HINT}."
            )

    def on_validation_end(self, trainer, pl_module) -> None:
        metrics = self._val_metrics(trainer)
        bad = sorted(k for k, v in metrics.items() if not np.isfinite(v))
        if bad:
            self.diverged(
                f"diverged: non-finite {', '.join(bad)} at epoch {trainer.current_epoch}; "
                f"{self.HINT}."
            )
        score = metrics.get(self.monitor)
        if score is not None and score < self.best["score"]:  # as ModelCheckpoint(mode="min")
            epoch = trainer.current_epoch
            self.best = {"score": score, "ade": metrics.get("val/ade"), "epoch": epoch}

    def on_train_end(self, trainer, pl_module) -> None:
        """The ADE test judges the trained model (early epochs may lag any yardstick). A
        flagged run without one finite epoch by ``monitor`` has nothing to score: it fails."""
        if self.flag and self.best["epoch"] is None:
            raise Diverged(f"{self.flag} (and no epoch had a finite {self.monitor})")
        ade, epoch = self.best["ade"], self.best["epoch"]
        if ade is None:  # no validation by the monitor: the last one
            ade, epoch = self._val_metrics(trainer).get("val/ade"), trainer.current_epoch - 1
        if ade is not None and ade > self.max_ratio * self.reference_ade:
            self.diverged(
                f"diverged: val ADE {ade:.3g} m > {self.max_ratio:g} × the constant-velocity "
                f"predictor's {self.reference_ade:.3g} m at the best epoch by {self.monitor} "
                f"({epoch + 1} of {trainer.current_epoch}); {self.HINT}."
            )

    def state_dict(self) -> dict:
        return dict(self.best, flag=self.flag)

    def load_state_dict(self, state_dict: dict) -> None:
        state = dict(state_dict)
        self.flag = state.pop("flag", None)
        self.best = state

    @staticmethod
    def _val_metrics(trainer) -> dict[str, float]:
        return {k: float(v) for k, v in trainer.callback_metrics.items() if k[:4] == "val/"}
