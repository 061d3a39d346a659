"""Fitting one forecaster: Lightning's loop, MLflow tracking, checkpoints, resume, divergence.

:func:`train` (``python -m calibration.train``) keeps ``best.ckpt`` and ``last.ckpt`` under
``runs/checkpoints/<run_id>/``; ``ckpt_path=…/last.ckpt`` resumes the same run.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from calibration.core.config import differing_keys, refuse, training_errors
from calibration.core.console import model_summary
from calibration.core.tracking import (
    Interrupted,
    artifact_root,
    end_status,
    git_commit,
    machine_tags,
    prepare_experiment,
)


def training_settings(cfg: DictConfig) -> dict:
    """The model's training settings for the loss's regime (``model.train.<regime>``); the
    cell trains :func:`cell_epochs` of their ``epochs``."""
    regime = cfg.loss.regime
    if regime not in cfg.model.train:
        raise ValueError(f"model {cfg.model.name!r} has no training settings for {regime!r}.")
    return OmegaConf.to_container(cfg.model.train[regime], resolve=True)


def cell_epochs(cfg: DictConfig, model_epochs: int) -> tuple[int, str]:
    """(epochs, ``epoch_budget`` tag) of the cell: the model's ``model_epochs``, the profile's
    ``max_epochs``, or a ``profile.epoch_scale`` rule (:mod:`calibration.core.budget`)."""
    from calibration.core.budget import training_epochs

    cell = {
        "arch": cfg.model.name,
        "loss": cfg.loss.name,
        "split": cfg.split.name,
        "dataset": cfg.data.name,
    }
    rules = cfg.profile.get("epoch_scale")
    rules = OmegaConf.to_container(rules) if OmegaConf.is_config(rules) else rules
    return training_epochs(model_epochs, cfg.profile.max_epochs, rules, cell)


def training_loop(cfg: DictConfig) -> str:
    """The config's ``train.loop`` (``ours`` where a config predates it)."""
    return OmegaConf.select(cfg, "train.loop", default="ours")


def validation_mode(cfg: DictConfig) -> str:
    """The config's ``train.validation`` (``best`` where a config predates it): ``best`` holds
    out the split's validation part and keeps the best epoch by ``monitor`` as ``best.ckpt``;
    ``none`` gives those windows to training (a data option: :func:`data_options`), runs no
    validation loop and writes the last epoch as ``best.ckpt``.

    A training option rather than ``split.val_share=0``: that would be another cut (under
    ``split.unit=frames`` it rebuilds the windows across the former train / validation cut),
    whereas ``none`` trains on exactly the default split's train ∪ val windows and scores the
    same test windows; it enters :func:`data_options` (so the checkpoint's ``meta.data`` and
    :func:`cell_key`) only when not ``best``, so today's cells keep their keys."""
    return OmegaConf.select(cfg, "train.validation", default="best")


def module_options(cfg: DictConfig) -> dict:
    """Plain-container arguments of ``Forecaster`` from a composed train config. A loop other
    than ``ours`` is among them (so in :func:`cell_key`), with the network options it implies
    (:data:`~calibration.forecasting.loops.ORIGINAL`); ``ours`` leaves both as they were,
    so today's cell keys stand."""
    from calibration.forecasting.loops import original_loop

    loss = {  # regime and space are the config's, not the loss's (space: cfg.space)
        k: v
        for k, v in OmegaConf.to_container(cfg.loss, resolve=True).items()
        if k not in ("regime", "space")
    }
    net = OmegaConf.to_container(cfg.model.net, resolve=True)
    loop = training_loop(cfg)
    if loop != "ours":
        net |= original_loop(cfg.model.name).net
    options = dict(
        model={"name": cfg.model.name, **net},
        loss=loss,
        optim=training_settings(cfg),
        space=cfg.space,
        meta={
            "dataset": cfg.data.name,
            "split": cfg.split.name,
            "data": data_options(cfg),
            "profile": cfg.profile.name,
            "seed": cfg.seed,
        },
    )
    return options | ({"loop": loop} if loop != "ours" else {})


def cell_key(cfg: DictConfig) -> str:
    """Hash of the cell's model options, loss, training settings, data, space, seed, profile."""
    options = module_options(cfg)
    options["profile"] = OmegaConf.to_container(cfg.profile, resolve=True)
    blob = json.dumps(options, sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def data_options(cfg: DictConfig) -> dict:
    """``build_split`` arguments (:func:`calibration.data.splits.split_args`), with
    ``validation`` when not ``best`` (:func:`validation_mode`)."""
    from calibration.data.splits import split_args

    held_out = validation_mode(cfg)
    return dict(
        dataset=cfg.data.name,
        **split_args(cfg.split),
        use_extras=cfg.split.use_extras,
        min_peds=cfg.windows.min_peds,
        **({"validation": held_out} if held_out != "best" else {}),
    )


def run_tags(cfg: DictConfig) -> dict[str, str]:
    return {
        "arch": cfg.model.name,
        "loss": cfg.loss.name,
        "dataset": cfg.data.name,
        "split": cfg.split.name,
        "space": cfg.space,
        "loop": training_loop(cfg),
        "seed": str(cfg.seed),
        "profile": cfg.profile.name,
        "epoch_budget": cell_epochs(cfg, training_settings(cfg)["epochs"])[1],
        "git_commit": git_commit(),
    }


def epoch_timer():
    """A callback logging ``time/epoch_s``, ``time/batch_s`` and ``time/full_epoch_batches``
    (the batches of an unlimited epoch), from which paper-profile wall times are projected."""
    import time

    from lightning.pytorch.callbacks import Callback

    class EpochTimer(Callback):
        def on_train_epoch_start(self, trainer, pl_module) -> None:
            self.start = time.perf_counter()

        def on_train_epoch_end(self, trainer, pl_module) -> None:
            elapsed = time.perf_counter() - self.start
            pl_module.log_dict(
                {
                    "time/epoch_s": elapsed,
                    "time/batch_s": elapsed / max(trainer.num_training_batches, 1),
                    "time/full_epoch_batches": float(len(trainer.train_dataloader)),
                }
            )

    return EpochTimer()


def resume_point(cfg: DictConfig, options: dict) -> dict:
    """The ``{"run_id", "tracking_uri"}`` of ``ckpt_path`` after checking that the checkpoint
    was trained with this config (training longer is allowed); empty without ``ckpt_path``."""
    from calibration.forecasting.forecaster import CheckpointError, read_checkpoint

    if not cfg.ckpt_path:
        return {}
    path = Path(cfg.ckpt_path)
    if not path.is_file():
        raise FileNotFoundError(f"ckpt_path={path} does not exist.")
    ckpt = read_checkpoint(path)
    saved = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    if not saved or not {"model", "loss", "optim"} <= set(saved):
        raise CheckpointError(f"ckpt_path={path} was not written by `python -m calibration.train`.")

    def identity(opts: dict) -> dict:
        optim = {k: v for k, v in opts["optim"].items() if k != "epochs"}
        same = {k: opts.get(k) for k in ("model", "loss", "space", "meta")}
        return same | {"optim": optim, "loop": opts.get("loop", "ours")}

    diffs = differing_keys(identity(saved), identity(options))
    if diffs:
        raise ValueError(
            f"ckpt_path={path} was trained with another config ({'; '.join(diffs)}: checkpoint "
            "vs now); pass the checkpoint's own options, or drop ckpt_path to train anew."
        )
    return dict(ckpt.get("tracking") or {})


#: Seconds between a training's metric writes (each an MLflow commit, ~8 ms of CPU on sqlite).
METRIC_FLUSH_S = 10.0


def run_logger(cfg: DictConfig, tags: dict[str, str], run_id: str | None):
    """Lightning's MLflow logger that buffers metrics (one write at most every
    :data:`METRIC_FLUSH_S` seconds and when the fit ends, however it ends: each entry keeps
    its own step and timestamp) and leaves a failed run's status to :func:`train`."""
    import time

    from lightning.pytorch.loggers import MLFlowLogger
    from mlflow.entities import Metric

    class RunLogger(MLFlowLogger):
        pending: list = []
        flushed = 0.0

        def log_metrics(self, metrics, step: int | None = None) -> None:
            stamp = int(time.time() * 1000)
            self.pending = self.pending + [
                Metric(key=k, value=float(v), timestamp=stamp, step=step or 0)
                for k, v in metrics.items()
            ]
            if time.monotonic() - self.flushed >= METRIC_FLUSH_S:
                self.flush()

        def flush(self) -> None:
            for i in range(0, len(self.pending), 1000):  # MLflow's most metrics per batch
                self.experiment.log_batch(run_id=self.run_id, metrics=self.pending[i : i + 1000])
            self.pending, self.flushed = [], time.monotonic()

        def finalize(self, status: str = "success") -> None:
            self.flush()
            if status == "success":
                super().finalize(status)

    return RunLogger(
        experiment_name=cfg.paths.mlflow_experiment,
        tracking_uri=cfg.paths.tracking_uri,
        artifact_location=artifact_root(cfg.paths.tracking_uri),
        run_name=f"{tags['arch']}-{tags['loss']}-{tags['dataset']}-{tags['split']}-s{cfg.seed}",
        tags=tags,
        run_id=run_id,
    )


def close_run(client, run_id: str, error: BaseException, was: str | None) -> str:
    """End ``run_id`` after ``error``: KILLED / FAILED with the reason as tag ``failure``, but a
    run that was FINISHED before this command stays FINISHED (tag ``resume_error``)."""
    from calibration.forecasting.forecaster import Diverged

    reason = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
    if was == "FINISHED":
        client.set_tag(run_id, "resume_error", reason)
        client.set_terminated(run_id, "FINISHED")
        return f"run {run_id} keeps its earlier FINISHED results"
    status = end_status(error)
    client.set_tag(run_id, "failure", str(error) if isinstance(error, Diverged) else reason)
    client.set_terminated(run_id, status)
    return f"run {run_id} marked {status}"


def train(
    cfg: DictConfig, extra_tags: dict[str, str] | None = None, callbacks: list | None = None
) -> dict[str, str]:
    """Train one model; returns the MLflow run id and checkpoint paths.

    Config, checkpoint and data are checked before a run is opened or touched. ``extra_tags``
    are added to the run (the study driver's cell key); ``callbacks`` are more Lightning
    callbacks (a benchmark's timer).
    """
    import lightning as L
    import torch
    from lightning.pytorch.callbacks import ModelCheckpoint

    from calibration.data.datamodule import TrajectoryDataModule
    from calibration.forecasting.forecaster import (
        Diverged,
        DivergenceCheck,
        Forecaster,
        check_space,
        constant_velocity_ade,
        read_checkpoint,
    )
    from calibration.forecasting.loops import loop_errors

    check_space(cfg.space)
    refuse(training_errors(cfg) + loop_errors(training_loop(cfg), cfg.model.name, cfg.loss.name))
    options = module_options(cfg)
    tracking = resume_point(cfg, options)
    if cfg.trainer.threads:
        torch.set_num_threads(cfg.trainer.threads)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    optim = options["optim"]
    # bad model / loss options fail here, before any run; trainer.optimizer_impl is how the
    # update runs, not part of the cell (module_options, hence cell_key, leave it out)
    module = Forecaster(**options, optimizer_impl=cfg.trainer.get("optimizer_impl", "foreach"))
    module.configure_optimizers()
    datamodule = TrajectoryDataModule(
        data_dir=str(cfg.paths.data_dir),
        **data_options(cfg),
        batch_size=optim["batch_size"],
        bucket_pool=optim.get("bucket_pool", 20),
        num_workers=cfg.trainer.num_workers,
        seed=cfg.seed,
        uniform=module.loop == "original",
        drop_last=bool(module.original and module.original.drop_last),
    )
    datamodule.setup()  # fail on bad data before a run is opened
    validated = validation_mode(cfg) == "best"  # none: no validation loop, the last epoch is best
    # the checkpoint kept: the best by cfg.monitor, or by the original loop's own measure
    monitor = (module.original and module.original.monitor) or cfg.monitor
    divergence = DivergenceCheck(
        # without validation only a non-finite training loss fails the run (no val ADE)
        constant_velocity_ade(datamodule.parts["val"]) if validated else math.nan,
        cfg.divergence.max_ade_ratio,
        monitor,
        fail=module.loop == "ours",  # the originals train on: the run is flagged instead
    )

    from mlflow.tracking import MlflowClient

    uri = cfg.paths.tracking_uri
    prepare_experiment(uri, cfg.paths.mlflow_experiment)
    client = MlflowClient(tracking_uri=uri)
    was = None
    if tracking.get("run_id"):
        from mlflow.exceptions import MlflowException

        try:
            resumed = client.get_run(tracking["run_id"])
        except MlflowException:
            raise ValueError(
                f"ckpt_path={cfg.ckpt_path} belongs to run {tracking['run_id']}, which is not "
                f"in the store {uri}; pass paths.tracking_uri={tracking.get('tracking_uri')}."
            ) from None
        was, failure = resumed.info.status, resumed.data.tags.get("failure", "")
        if failure.startswith("diverged"):
            raise Diverged(
                f"run {tracking['run_id']} of ckpt_path={cfg.ckpt_path} {failure}; resuming "
                "would only repeat it: train anew with other settings."
            )
    tags = run_tags(cfg) | machine_tags(cfg.trainer.accelerator) | (extra_tags or {})
    logger = run_logger(cfg, tags, tracking.get("run_id"))
    try:
        ckpt_dir = Path(cfg.paths.checkpoints_dir) / logger.run_id
        logger.experiment.set_tag(logger.run_id, "ckpt_dir", str(ckpt_dir))
        if was is None:
            logger.log_hyperparams(OmegaConf.to_container(cfg, resolve=True))
        # train.validation=none: "best" is the latest epoch (ModelCheckpoint offers "epoch")
        best_by, mode = (monitor, "min") if validated else ("epoch", "max")
        checkpoint = ModelCheckpoint(
            dirpath=ckpt_dir,
            filename="best",
            monitor=best_by,
            mode=mode,
            save_top_k=1,
            enable_version_counter=False,
        )
        # every epoch's end (Lightning's save_last only copies a top-k save, so it would stay
        # at the best epoch): what a resume continues from and the last-epoch reading scores
        latest = ModelCheckpoint(
            dirpath=ckpt_dir, filename="last", save_top_k=1, enable_version_counter=False
        )
        trainer = L.Trainer(
            max_epochs=cell_epochs(cfg, optim["epochs"])[0],
            limit_train_batches=cfg.profile.limit_train_batches,
            limit_val_batches=cfg.profile.limit_val_batches if validated else 0,
            gradient_clip_val=optim.get("gradient_clip"),
            accumulate_grad_batches=optim.get("accumulate", 1),
            accelerator=cfg.trainer.accelerator,
            devices=cfg.trainer.devices,
            precision=cfg.trainer.precision,
            logger=logger,
            callbacks=[divergence, checkpoint, latest, epoch_timer(), model_summary()]
            + list(callbacks or ()),
            default_root_dir=cfg.paths.runs_dir,
            deterministic=True,
            log_every_n_steps=10,
            num_sanity_val_steps=0,
        )
        trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.ckpt_path or None)
        paths = {
            "ckpt_best": str(Path(checkpoint.best_model_path).resolve()),
            "ckpt_last": str((ckpt_dir / "last.ckpt").resolve()),
        }
        best = read_checkpoint(paths["ckpt_best"])
        chosen = {"best_step": best["global_step"], "best_epoch": best["epoch"]}
        flagged = {"diverged": divergence.flag} if divergence.flag else {}
        for key, value in (paths | chosen | flagged).items():
            logger.experiment.set_tag(logger.run_id, key, value)
    except BaseException as err:
        if logger._run_id is None:  # stopped before the run was created
            raise
        note = close_run(client, logger.run_id, err, was)
        if isinstance(err, Interrupted):
            last = Path(cfg.paths.checkpoints_dir) / logger.run_id / "last.ckpt"
            err.note = f"{note}; resume with ckpt_path={last}"
        elif isinstance(err, Diverged):
            raise Diverged(f"{err} ({note})") from None
        raise
    print(f"run {logger.run_id}: best {paths['ckpt_best']}, last {paths['ckpt_last']}")
    return {"run_id": logger.run_id, **paths}
