"""A checkpoint's (or published weights') scores on a test split, tracked: :func:`evaluate`
(``python -m calibration.evaluate``, a study cell, the readings' side evaluations).

The cell's own evaluation writes ``metrics.json`` and ``predictions.npz`` (default
``<checkpoint folder>/eval``) and logs ``test/*`` to the training's run. Anything else is a
*side evaluation* in a child run tagged ``side_of`` and ``differs``, under
``<checkpoint folder>/eval/<what differs>``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from calibration.core.config import CONFIG_DIR, evaluation_errors, refuse, user_errors_exit
from calibration.core.console import route_logging
from calibration.metrics.scoring_reading import ScoringReading

PAPER_SAMPLES = 20  # best-of-N of a cell's own evaluation (the paper's N)
#: The config option behind each ``build_split`` argument (how a side run names a change).
OPTION = {
    "dataset": "dataset",
    "split": "split",
    "cut": "split.cut",
    "val_share": "split.val_share",
    "use_extras": "split.use_extras",
    "unit": "split.unit",
    "min_peds": "windows.min_peds",
}


@dataclass
class Source:
    """What to score and where its results go: ``predict`` (see ``scoring.PredictFn``), the
    ``build_split`` options, the scoring reading, N, the seed, the output folder, and ``open_run``
    (after scoring) → a context yielding the MLflow (uri, run id) to log to, or None."""

    predict: Callable
    data: dict
    reading: ScoringReading
    samples: int
    seed: int
    out_dir: Path
    open_run: Callable[[], AbstractContextManager]
    tags: dict = field(default_factory=dict)
    dropout: bool = False
    parent: str | None = None  # the training run (its recalibration params go there)


def split_options(cfg: DictConfig) -> dict:
    """``build_split`` options of the config's split (leave_one_out without one), as
    ``train.data_options`` (:func:`calibration.data.splits.split_args`)."""
    from calibration.data.splits import split_args

    split = cfg.split if "split" in cfg else OmegaConf.load(CONFIG_DIR / "split/leave_one_out.yaml")
    return dict(**split_args(split), use_extras=split.use_extras)


def side_folder(differs: dict) -> str:
    """A folder name for a side evaluation: ``samples-5_space-displacement``."""
    return "_".join(f"{k}-{v}" for k, v in sorted(differs.items())).replace("/", "-")


def _from_checkpoint(cfg: DictConfig) -> Source:
    """A Forecaster checkpoint: its own evaluation, or a side evaluation (see module)."""
    from calibration.core.tracking import side_run
    from calibration.forecasting.forecaster import load_forecaster, read_checkpoint

    if "model" in cfg:
        raise ValueError(
            "model= does not apply with ckpt= (the checkpoint holds its architecture); drop "
            "model=, or score published weights with weights=<file.pth> model=<arch>."
        )
    module = load_forecaster(cfg.ckpt)
    hp = module.hparams
    own = dict(hp.meta["data"])
    data = dict(own)
    if "data" in cfg:
        data["dataset"] = cfg.data.name
    if "split" in cfg:
        kept = ("dataset", "min_peds", "validation")  # what the checkpoint trained on stays
        data = {k: data[k] for k in kept if k in data} | split_options(cfg)
    if cfg.windows.min_peds is not None:
        data["min_peds"] = cfg.windows.min_peds
    differs = {OPTION[k]: v for k, v in data.items() if own.get(k) != v}  # split= implies its cut
    differs |= {"split.unit": "frames"} if "unit" in own and "unit" not in data else {}
    samples = cfg.samples or PAPER_SAMPLES
    reading = scoring_reading(cfg, samples)  # a cell is scored in position space
    seed = hp.meta["seed"] if cfg.seed is None else cfg.seed
    differs |= reading.differs()
    differs |= {"samples": samples} if samples != PAPER_SAMPLES else {}
    differs |= {"eval_seed": seed} if seed != hp.meta["seed"] else {}
    differs |= scoring_differs(cfg)
    ckpt = read_checkpoint(cfg.ckpt)
    tracking = dict(ckpt.get("tracking") or {})
    uri = tracking.get("tracking_uri") or cfg.paths.tracking_uri
    run_id = tracking.get("run_id")
    best = _best_of(uri, run_id)
    if best and Path(best).resolve() != Path(cfg.ckpt).resolve():  # e.g. last.ckpt
        differs["ckpt"] = Path(cfg.ckpt).name
    eval_dir = Path(cfg.ckpt).parent / "eval"
    out_dir = Path(cfg.out_dir or (eval_dir / side_folder(differs) if differs else eval_dir))

    def open_run():
        if not run_id:
            return nullcontext(None)
        if differs:
            return _with_uri(uri, side_run(uri, run_id, differs))
        return nullcontext((uri, run_id))

    dropout = bool(cfg.eval_dropout)
    tags = {
        "eval_space": reading.space,
        "eval_samples": samples,
        "eval_step": ckpt.get("global_step"),
    }
    tags |= {"eval_dropout": str(dropout).lower()}
    tags |= {"base_loss": hp.loss["name"]} if cfg.recalibration else {}
    return Source(module, data, reading, samples, seed, out_dir, open_run, tags, dropout, run_id)


def scoring_reading(cfg: DictConfig, samples: int) -> ScoringReading:
    """The ``score`` options as a :class:`ScoringReading` (``samples`` trajectories)."""
    return ScoringReading(**OmegaConf.to_container(cfg.score), samples=samples)


def scoring_differs(cfg: DictConfig) -> dict:
    """What a side evaluation changes in the scoring itself: dropout, a recalibration."""
    from calibration.forecasting.posthoc import recalibration_differs

    return ({"eval_dropout": "true"} if cfg.eval_dropout else {}) | recalibration_differs(cfg)


def _best_of(uri: str, run_id: str | None) -> str | None:
    """The ``ckpt_best`` tag of the training run (None without a run or a tag)."""
    if not run_id:
        return None
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    try:
        return MlflowClient(tracking_uri=uri).get_run(run_id).data.tags.get("ckpt_best")
    except MlflowException:
        return None


@contextmanager
def _with_uri(uri: str, run: AbstractContextManager) -> Iterator[tuple[str, str]]:
    """``run`` (a context yielding a run id) as a context yielding (uri, run id)."""
    with run as run_id:
        yield uri, run_id


def _from_weights(cfg: DictConfig) -> Source:
    """A published state_dict of ``model=`` scored on ``data=`` (a new run)."""
    from calibration.core.tracking import new_run
    from calibration.forecasting.scoring import RawPredictor
    from calibration.models import build_model
    from calibration.models.weights import load_published_weights

    if "model" not in cfg or "data" not in cfg:
        raise ValueError("weights= needs model=<architecture> and data=<dataset> as well.")
    arch, dataset = cfg.model.name, cfg.data.name
    net = load_published_weights(
        build_model(arch, **OmegaConf.to_container(cfg.model.net, resolve=True)), cfg.weights
    ).eval()
    samples = cfg.samples or PAPER_SAMPLES
    reading = scoring_reading(cfg, samples)
    data = dict(dataset=dataset, **split_options(cfg), min_peds=cfg.windows.min_peds or 2)
    seed = cfg.seed or 0
    tags = {
        "arch": arch,
        "loss": "published",
        "dataset": dataset,
        "split": data["split"],
        "space": reading.space,
        "seed": str(seed),
        "profile": "published",
        "weights": str(Path(cfg.weights).resolve()),
        "eval_dropout": str(bool(cfg.eval_dropout)).lower(),
    }
    if cfg.recalibration:
        tags |= {"recalibration": cfg.recalibration, "base_loss": "published"}
    uri = cfg.paths.tracking_uri
    out_dir = Path(cfg.out_dir or Path(cfg.paths.runs_dir) / "eval" / f"{arch}-{dataset}")

    def open_run():
        name = f"{arch}-weights-{dataset}"
        return _with_uri(uri, new_run(uri, cfg.paths.mlflow_experiment, tags, name))

    dropout = bool(cfg.eval_dropout)
    return Source(RawPredictor(net), data, reading, samples, seed, out_dir, open_run, {}, dropout)


def evaluate(cfg: DictConfig) -> dict[str, float]:
    """Score; write ``metrics.json`` / ``predictions.npz``; log them (see module)."""
    from calibration.core.tracking import log_to_run
    from calibration.data.splits import build_split
    from calibration.forecasting.posthoc import fit_errors
    from calibration.forecasting.scoring import save_predictions, score

    refuse(evaluation_errors(cfg))
    if cfg.ckpt and cfg.weights:
        raise ValueError("pass either ckpt=<checkpoint> or weights=<state_dict>, not both.")
    if not cfg.ckpt and not cfg.weights:
        raise ValueError(
            "no checkpoint given; pass ckpt=<path to best.ckpt or last.ckpt> "
            "(or weights=<file.pth> model=<arch> data=<dataset>)."
        )
    source = _from_checkpoint(cfg) if cfg.ckpt else _from_weights(cfg)
    refuse(fit_errors(cfg, source.data))  # before any run or split
    splits = build_split(str(cfg.paths.data_dir), **source.data)
    scenes = splits["test"]
    if len(scenes) == 0:
        raise ValueError(
            f"the test part of {source.data['dataset']} ({source.data['split']}) holds no "
            "window; lower windows.min_peds or choose another split."
        )
    recalibrator = None
    if cfg.recalibration:
        from calibration.forecasting.posthoc import log_params, prepare

        recalibrator, path = prepare(cfg, source.predict, splits, source.out_dir, cfg.ckpt)
        source.tags |= {"recalibration": cfg.recalibration, "recalibration_file": str(path)}
    metrics, predictions = score(
        source.predict,
        scenes,
        source.reading,
        cfg.batch_size,
        source.samples,
        source.seed,
        source.dropout,
        recalibrator,
    )
    if recalibrator is not None and hasattr(recalibrator, "p_col"):
        from calibration.forecasting.posthoc import region_coverage_metrics

        metrics |= region_coverage_metrics(predictions, recalibrator.p_col)
    source.out_dir.mkdir(parents=True, exist_ok=True)
    pred_path = save_predictions(
        source.out_dir / "predictions.npz", predictions, source.reading.space
    )
    metrics_path = source.out_dir / "metrics.json"
    metrics_path.write_text(json.dumps(metrics, indent=2) + "\n")
    with source.open_run() as run:
        if run is not None:
            uri, run_id = run
            tags = source.tags | {"predictions": str(pred_path.resolve())}
            log_to_run(uri, run_id, metrics, [metrics_path, pred_path], tags=tags)
            if recalibrator is not None:
                log_params(uri, source.parent or run_id, recalibrator.params())
    for key, value in metrics.items():
        print(f"{key:>20s}  {value: .4f}")
    where = f"; logged to run {run_id}" if run is not None else ""
    print(f"wrote {metrics_path} and {pred_path}{where}")
    return metrics


def run(cfg: DictConfig) -> None:
    """The command line's body (``evaluate`` and ``recalibrate``): logging, then one clear
    error line on bad input."""
    route_logging(cfg)
    with user_errors_exit():
        evaluate(cfg)
