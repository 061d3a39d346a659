"""``python -m calibration.train model=vlstm loss=cdf data=zara split=in_distribution``.

Trains one Forecaster, tracked in MLflow (params, metrics, tags, checkpoint paths); keeps
``best.ckpt`` and ``last.ckpt`` under ``runs/checkpoints/<run_id>/``; ``ckpt_path=…/last.ckpt``
resumes the same run.
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from calibration.config import user_errors_exit
from calibration.console import model_summary, route_logging
from calibration.tracking import git_commit, prepare_tracking_uri


def training_settings(cfg: DictConfig) -> dict:
    """The model's training settings for the loss's regime (``model.train.<regime>``)."""
    regime = cfg.loss.regime
    if regime not in cfg.model.train:
        raise ValueError(f"model {cfg.model.name!r} has no training settings for {regime!r}.")
    return OmegaConf.to_container(cfg.model.train[regime], resolve=True)


def module_options(cfg: DictConfig) -> dict:
    """Plain-container arguments of ``Forecaster`` from a composed train config."""
    loss = {
        k: v for k, v in OmegaConf.to_container(cfg.loss, resolve=True).items() if k != "regime"
    }
    return dict(
        model={"name": cfg.model.name, **OmegaConf.to_container(cfg.model.net, resolve=True)},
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


def data_options(cfg: DictConfig) -> dict:
    """``build_split`` arguments; the temporal cut only where the split has one."""
    cut = {k: cfg.split[k] for k in ("cut", "val_share") if k in cfg.split}
    return dict(
        dataset=cfg.data.name,
        split=cfg.split.name,
        **cut,
        use_extras=cfg.split.use_extras,
        min_peds=cfg.windows.min_peds,
    )


def run_tags(cfg: DictConfig) -> dict[str, str]:
    return {
        "arch": cfg.model.name,
        "loss": cfg.loss.name,
        "dataset": cfg.data.name,
        "split": cfg.split.name,
        "space": cfg.space,
        "seed": str(cfg.seed),
        "profile": cfg.profile.name,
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


def train(cfg: DictConfig, extra_tags: dict[str, str] | None = None) -> dict[str, str]:
    """Train one model; returns the MLflow run id and checkpoint paths.

    ``extra_tags`` are added to the run (the study driver's cell key).
    """
    import lightning as L
    import torch
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.loggers import MLFlowLogger

    from calibration.data.datamodule import TrajectoryDataModule
    from calibration.forecaster import Forecaster, check_space, read_tracking

    check_space(cfg.space)
    if cfg.trainer.threads:
        torch.set_num_threads(cfg.trainer.threads)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    options = module_options(cfg)
    optim = options["optim"]
    datamodule = TrajectoryDataModule(
        data_dir=str(cfg.paths.data_dir),
        **data_options(cfg),
        batch_size=optim["batch_size"],
        bucket_pool=optim.get("bucket_pool", 20),
        num_workers=cfg.trainer.num_workers,
        seed=cfg.seed,
    )
    datamodule.setup()  # fail on bad data before a run is opened

    resume_run = None
    if cfg.ckpt_path:
        if not Path(cfg.ckpt_path).is_file():
            raise FileNotFoundError(f"ckpt_path={cfg.ckpt_path} does not exist.")
        resume_run = read_tracking(cfg.ckpt_path).get("run_id")
    tags = run_tags(cfg) | (extra_tags or {})
    logger = MLFlowLogger(
        experiment_name=cfg.paths.mlflow_experiment,
        tracking_uri=prepare_tracking_uri(cfg.paths.tracking_uri),
        run_name=f"{tags['arch']}-{tags['loss']}-{tags['dataset']}-{tags['split']}-s{cfg.seed}",
        tags=tags,
        run_id=resume_run,
    )
    ckpt_dir = Path(cfg.paths.checkpoints_dir) / logger.run_id
    logger.experiment.set_tag(logger.run_id, "ckpt_dir", str(ckpt_dir))
    if resume_run is None:
        logger.log_hyperparams(OmegaConf.to_container(cfg, resolve=True))
    checkpoint = ModelCheckpoint(
        dirpath=ckpt_dir,
        filename="best",
        monitor=cfg.monitor,
        mode="min",
        save_top_k=1,
        save_last=True,
        enable_version_counter=False,
    )
    trainer = L.Trainer(
        max_epochs=cfg.profile.max_epochs or optim["epochs"],
        limit_train_batches=cfg.profile.limit_train_batches,
        limit_val_batches=cfg.profile.limit_val_batches,
        gradient_clip_val=optim.get("gradient_clip"),
        accumulate_grad_batches=optim.get("accumulate", 1),
        accelerator=cfg.trainer.accelerator,
        devices=cfg.trainer.devices,
        precision=cfg.trainer.precision,
        logger=logger,
        callbacks=[checkpoint, epoch_timer(), model_summary()],
        default_root_dir=cfg.paths.runs_dir,
        deterministic=True,
        log_every_n_steps=10,
        num_sanity_val_steps=0,
    )
    module = Forecaster(**options)
    trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.ckpt_path or None)
    paths = {
        "ckpt_best": str(Path(checkpoint.best_model_path).resolve()),
        "ckpt_last": str((ckpt_dir / "last.ckpt").resolve()),
    }
    for key, value in paths.items():
        logger.experiment.set_tag(logger.run_id, key, value)
    print(f"run {logger.run_id}: best {paths['ckpt_best']}, last {paths['ckpt_last']}")
    return {"run_id": logger.run_id, **paths}


@hydra.main(config_path="../configs", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    route_logging(cfg)
    with user_errors_exit():
        train(cfg)


if __name__ == "__main__":
    main()
