"""The project's Hydra configs (``configs/``): composing them outside ``@hydra.main`` (tests,
drivers), checking their values before anything starts, and the entry points' handling of
user errors and signals."""

from __future__ import annotations

import math
import signal
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from calibration.core.tracking import Interrupted

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


@contextmanager
def composing() -> Iterator[None]:
    """Hydra initialized on ``configs/`` for the :func:`compose_config` calls inside (once for
    many: a loop over cells); a no-op inside one of our ``@hydra.main`` entry points."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        yield
        return
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        yield


def compose_config(name: str, overrides: list[str] = ()) -> DictConfig:
    """The composed config ``name`` (train | evaluate | ...) with Hydra command-line overrides."""
    from hydra import compose

    import calibration.planning.config  # noqa: F401 - registers the config group ``planning``

    with composing():
        return compose(name, overrides=list(overrides))


def _number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _check(errors: list[str], key: str, value, ok: bool, want: str) -> None:
    if not ok:
        errors.append(f"{key}={value} must be {want}.")


def positive_int(errors: list[str], key: str, value, allow_none: bool = False) -> None:
    ok = (allow_none and value is None) or (
        isinstance(value, int) and not isinstance(value, bool) and value >= 1
    )
    _check(errors, key, value, ok, "an integer >= 1" + (" (or null)" * allow_none))


def positive(errors: list[str], key: str, value, zero_ok: bool = False) -> None:
    ok = _number(value) and (value >= 0 if zero_ok else value > 0)
    _check(errors, key, value, ok, "a finite number " + (">= 0" if zero_ok else "> 0"))


def one_of(errors: list[str], key: str, value, choices: tuple[str, ...]) -> None:
    _check(errors, key, value, value in choices, f"one of {' | '.join(choices)}")


def _batches(errors: list[str], key: str, value) -> None:
    """A Lightning ``limit_*_batches``: a share in (0, 1] or a whole count >= 1."""
    ok = _number(value) and (0 < value <= 1 or (float(value).is_integer() and value >= 1))
    _check(errors, key, value, ok, "a share in (0, 1] or a batch count >= 1")


def training_errors(cfg: DictConfig) -> list[str]:
    """One line per invalid training value of a composed train / study config."""
    errors: list[str] = []
    regime = cfg.loss.regime
    if regime not in cfg.model.train:
        return [f"model {cfg.model.name!r} has no training settings for {regime!r} (loss.regime)."]
    optim = cfg.model.train[regime]
    prefix = f"model.train.{regime}"
    positive_int(errors, "profile.max_epochs", cfg.profile.max_epochs, allow_none=True)
    if cfg.profile.get("epoch_scale"):
        from calibration.core.budget import check_rules

        errors += check_rules(OmegaConf.to_container(cfg.profile.epoch_scale))
    positive_int(errors, f"{prefix}.epochs", optim.epochs)
    positive_int(errors, f"{prefix}.batch_size", optim.batch_size)
    positive_int(errors, f"{prefix}.accumulate", optim.get("accumulate", 1))
    positive(errors, f"{prefix}.lr", optim.lr)
    positive(errors, f"{prefix}.weight_decay", optim.get("weight_decay", 0.0), zero_ok=True)
    if optim.get("gradient_clip") is not None:
        positive(errors, f"{prefix}.gradient_clip", optim.gradient_clip)
    _batches(errors, "profile.limit_train_batches", cfg.profile.limit_train_batches)
    _batches(errors, "profile.limit_val_batches", cfg.profile.limit_val_batches)
    for key in ("beta", "weight"):
        if key in cfg.loss:
            positive(errors, f"loss.{key}", cfg.loss[key], zero_ok=True)
    for key in ("bin_step", "temperature", "level_width"):
        if key in cfg.loss:
            positive(errors, f"loss.{key}", cfg.loss[key])
    if "levels" in cfg.loss:
        positive_int(errors, "loss.levels", cfg.loss.levels)
    from calibration.losses.cdf import GRIDS, POOLINGS

    for key, choices in (("grid", GRIDS), ("pooling", POOLINGS)):
        if key in cfg.loss:
            one_of(errors, f"loss.{key}", cfg.loss[key], choices)
    positive_int(errors, "windows.min_peds", cfg.windows.min_peds)
    positive(errors, "divergence.max_ade_ratio", cfg.divergence.max_ade_ratio)
    from calibration.data.splits import UNITS

    if "study" in cfg:
        from calibration.planning.config import online_row

        for entry in cfg.study.online:
            try:
                online_row(entry)
            except ValueError as err:
                errors.append(str(err))
    unit = cfg.split.get("unit", "frames")
    one_of(errors, "split.unit", unit, UNITS)
    if unit != "frames" and "study" in cfg and cfg.study.plan:
        errors.append(
            f"split.unit={unit}: its test part is not the frames the planner's scenarios "
            "follow; pass study.plan=false (or split.unit=frames)."
        )
    from calibration.data.splits import VALIDATIONS

    held_out = OmegaConf.select(cfg, "train.validation", default="best")
    one_of(errors, "train.validation", held_out, VALIDATIONS)
    recalibrated = "study" in cfg and cfg.loss.name in cfg.study.recalibrate_losses
    if held_out == "none" and recalibrated and cfg.study.recalibrations:
        errors.append(
            f"study.recalibrations={list(cfg.study.recalibrations)} fit on the validation "
            "windows, which train.validation=none trains on; pass study.recalibrations=[]."
        )
    return errors


def evaluation_errors(cfg: DictConfig) -> list[str]:
    """One line per invalid value of a composed evaluate config."""
    errors: list[str] = []
    positive_int(errors, "batch_size", cfg.batch_size)
    positive_int(errors, "samples", cfg.samples, allow_none=True)
    return errors


def refuse(errors: list[str]) -> None:
    """Raise the collected config errors as one ``ValueError`` (one line each)."""
    if errors:
        raise ValueError("\n       ".join(errors))


def flat(tree: Mapping, prefix: str = "") -> dict[str, object]:
    """``{"a.b": leaf}`` of a nested mapping (lists stay leaves)."""
    out: dict[str, object] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out |= flat(value, f"{name}.")
        else:
            out[name] = value
    return out


def differing_keys(ours: Mapping, theirs: Mapping) -> list[str]:
    """Keys (dotted) whose leaves differ between two nested mappings, as ``key: a vs b``."""
    a, b = flat(ours), flat(theirs)
    return [
        f"{k}: {a.get(k)!r} vs {b.get(k)!r}"
        for k in sorted(a.keys() | b.keys())
        if a.get(k) != b.get(k)
    ]


def _raise_interrupted(signum: int, frame) -> None:
    raise Interrupted(signum)


@contextmanager
def user_errors_exit() -> Iterator[None]:
    """A user error (bad option, file, checkpoint) ends the command as one line, exit code 1;
    SIGTERM / SIGINT end it as one line with exit code 128 + the signal's number (the code
    that opened a run marks it KILLED on the way out), and so does SIGUSR2: the signal
    submitit's SLURM jobs receive ``signal_delay_s`` before their time limit, so a job that
    runs out of time leaves its run KILLED and resumable, as one that SLURM cancels."""
    stops = (signal.SIGTERM, signal.SIGINT, signal.SIGUSR2)
    previous = {s: signal.signal(s, _raise_interrupted) for s in stops}
    try:
        yield
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    except Interrupted as err:
        note = getattr(err, "note", "")
        print(f"error: stopped by {err}{'; ' + note if note else ''}.", file=sys.stderr)
        sys.exit(128 + err.signum)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
