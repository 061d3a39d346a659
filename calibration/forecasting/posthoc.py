"""Post-hoc recalibration: covariance scales fitted to a predictor's validation errors.

Every recalibrator maps position Gaussians ``[..., T]`` (T predicted steps, last axis of the
leading shape) to Σ'_t = s_t · Σ_t, means untouched. Under Σ' = s Σ a squared Mahalanobis
distance becomes d² / s, so a fit needs only the validation distances ``d² [P, T]``.

- ``scale``: one s for all steps, minimising validation mean |ΔESV| (a grid in log s over
  [1/SCALE_BOUND, SCALE_BOUND], refined around its best point);
- ``scale_per_step``: the same, one s_t per step;
- ``isotonic`` (Kuleshov et al., 2018): per step, the monotone map R_t of the confidence level
  u = 1 − exp(−d²/2) onto its empirical validation CDF (the isotonic regression of the
  empirical CDF on u, which is already monotone), kept as quantile knots. The planner needs a
  Gaussian, so the map becomes the per-step scale that matches it at the planner's collision
  probability p_col: the ellipse of confidence 1 − p_col of N(μ, s_t Σ) is the region R_t
  gives confidence 1 − p_col, i.e. s_t = q_t / (−2 ln p_col) with q_t the (1 − p_col)
  quantile of step t's validation d². Its ``transform`` applies these scales.
- ``conformal``: split conformal prediction (:class:`ConformalRecalibrator`): the same per-step
  scales, with the finite-sample order statistic ⌈(n + 1)(1 − p_col)⌉ of the n validation
  distances in place of the empirical quantile, which makes the planner's (1 − p_col) ellipse
  cover with probability ≥ 1 − p_col for exchangeable windows.

Fitted recalibrators are saved as plain JSON (:meth:`Recalibrator.save`, :func:`load`).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor

from calibration.core.gaussian import Gaussian2D
from calibration.metrics.esv import confidence_levels

SCALE_BOUND = 1e3
COARSE_POINTS, FINE_POINTS = 1201, 401


def mean_abs_desv_of_scales(d2: Tensor, scales: Tensor) -> Tensor:
    """Mean |ΔESV| of distances ``d2 [n]`` after Σ' = s Σ, for each of ``scales [G]``: ``[G]``.

    d²/s ≤ q_j ⇔ d² ≤ s q_j, so each scale costs one sorted search of 100 thresholds.
    """
    p = confidence_levels()
    q = -2 * torch.log1p(-p)  # [100] thresholds of the levels in d²
    counts = torch.searchsorted(d2.double().sort().values, scales[:, None] * q, right=True)
    return (counts.double() / d2.numel() - p).abs().mean(1)


def fit_scale(d2: Tensor) -> tuple[float, bool]:
    """The s minimising :func:`mean_abs_desv_of_scales` on ``d2 [n]``, and whether it lies at
    the search bound. Ties (the objective is piecewise constant) go to the smallest s."""
    bound = math.log(SCALE_BOUND)
    coarse = torch.linspace(-bound, bound, COARSE_POINTS, dtype=torch.float64)
    best = int(mean_abs_desv_of_scales(d2, coarse.exp()).argmin())
    step = coarse[1] - coarse[0]
    fine = torch.linspace(
        float(coarse[best] - step), float(coarse[best] + step), FINE_POINTS, dtype=torch.float64
    ).clamp(-bound, bound)
    log_s = fine[int(mean_abs_desv_of_scales(d2, fine.exp()).argmin())]
    return float(log_s.exp()), bool(abs(log_s) >= bound - step)


def warn_at_bound(method: str, scales: list[float], at_bound: list[bool]) -> None:
    hit = [i for i, flag in enumerate(at_bound) if flag]
    if hit:
        warnings.warn(
            f"recalibration {method!r}: the fitted scale {[scales[i] for i in hit]} (step(s) "
            f"{hit}) lies at the search bound [{1 / SCALE_BOUND:g}, {SCALE_BOUND:g}]; the "
            "predictor's covariances are far off and the scale is not a minimum.",
            stacklevel=3,
        )


@dataclass
class Recalibrator:
    """Σ'_t = s_t · Σ_t with ``scales`` (one value, or one per step); ``fit_info`` says where
    and how it was fitted (split, points, validation mean |ΔESV| before and after)."""

    scales: list[float] = field(default_factory=list)
    fit_info: dict = field(default_factory=dict)
    method = ""

    def fit(self, gauss: Gaussian2D, target: Tensor) -> Recalibrator:
        """Fit on validation Gaussians ``[P, T]`` and targets ``[P, T, 2]``; returns self."""
        d2 = gauss.mahalanobis_sq(target).double()  # [P, T]
        if d2.dim() != 2 or d2.numel() == 0:
            raise ValueError(f"fitting needs Gaussians [P, T] with P > 0, got {tuple(d2.shape)}")
        if not torch.isfinite(d2).all():
            raise ValueError("a validation squared Mahalanobis distance is NaN or infinite.")
        self._fit(d2)
        after = self.step_scales(d2.shape[1], d2.dtype)
        self.fit_info |= {
            "points": int(d2.numel()),
            "mean_abs_desv_before": float(mean_abs_desv_of_scales(d2.flatten(), d2.new_ones(1))),
            "mean_abs_desv_after": float(
                mean_abs_desv_of_scales((d2 / after).flatten(), d2.new_ones(1))
            ),
        }
        return self

    def _fit(self, d2: Tensor) -> None:
        raise NotImplementedError

    def step_scales(self, steps: int, dtype: torch.dtype) -> Tensor:
        """The scale of each of ``steps`` steps: ``[steps]``."""
        scales = torch.tensor(self.scales, dtype=dtype)
        if scales.numel() not in (1, steps):
            raise ValueError(
                f"recalibration {self.method!r} has {scales.numel()} scales for {steps} steps."
            )
        return scales.expand(steps)

    def transform(self, gauss: Gaussian2D) -> Gaussian2D:
        """Gaussians ``[..., T]`` → the same means, covariances scaled per step."""
        scales = self.step_scales(gauss.shape[-1], gauss.cov.dtype).to(gauss.cov.device)
        return Gaussian2D(gauss.mean, gauss.cov * scales[:, None, None])

    @property
    def label(self) -> str:
        """The method and its options, as they name params and files."""
        return self.method

    def params(self) -> dict[str, str]:
        """MLflow params: the scales, under ``recal/<label>/<fit split>[-dropout]/``."""
        split = self.fit_info.get("split", "?") + (
            "-dropout" * bool(self.fit_info.get("eval_dropout"))
        )
        return {f"recal/{self.label}/{split}/scales": ",".join(f"{s:.6g}" for s in self.scales)}

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"method": self.method, **asdict(self)}, indent=2) + "\n")
        return path


@dataclass
class ScaleRecalibrator(Recalibrator):
    method = "scale"

    def _fit(self, d2: Tensor) -> None:
        scale, at_bound = fit_scale(d2.flatten())
        self.scales = [scale]
        warn_at_bound(self.method, self.scales, [at_bound])


@dataclass
class PerStepScaleRecalibrator(Recalibrator):
    method = "scale_per_step"

    def _fit(self, d2: Tensor) -> None:
        fits = [fit_scale(column) for column in d2.T]
        self.scales = [s for s, _ in fits]
        warn_at_bound(self.method, self.scales, [b for _, b in fits])


@dataclass
class IsotonicRecalibrator(Recalibrator):
    """``knots [T][K + 1]``: step t's levels u at empirical CDF k / K (the map R_t); ``p_col``:
    the planner's collision probability at which the scales match R_t."""

    p_col: float = 0.2
    knots: list[list[float]] = field(default_factory=list)
    method = "isotonic"
    KNOTS = 100

    def _fit(self, d2: Tensor) -> None:
        if not 0 < self.p_col < 1:
            raise ValueError(f"isotonic recalibration needs 0 < p_col < 1, got {self.p_col}.")
        grid = torch.linspace(0, 1, self.KNOTS + 1, dtype=d2.dtype)
        u = -torch.expm1(-d2 / 2)
        self.knots = torch.quantile(u, grid, dim=0).T.tolist()  # [T, K + 1]
        q = torch.quantile(d2, 1 - self.p_col, dim=0)  # [T]
        scales = (q / (-2 * math.log(self.p_col))).clamp(1 / SCALE_BOUND, SCALE_BOUND)
        self.scales = scales.tolist()
        at_bound = [s in (1 / SCALE_BOUND, SCALE_BOUND) for s in self.scales]
        warn_at_bound(self.method, self.scales, at_bound)

    def calibrated_level(self, u: np.ndarray) -> np.ndarray:
        """R_t(u) for confidence levels ``u [..., T]``: ``[..., T]``."""
        grid = np.linspace(0, 1, len(self.knots[0]))
        return np.stack(
            [np.interp(u[..., t], knots, grid) for t, knots in enumerate(self.knots)], -1
        )

    @property
    def label(self) -> str:
        return f"isotonic-p{self.p_col:g}"


def conformal_rank(n: int, p_col: float) -> int:
    """The split-conformal order statistic ⌈(n + 1)(1 − p_col)⌉ of ``n`` calibration scores;
    refuses ``n`` below ⌈1 / p_col⌉ (the rank would pass the largest score)."""
    if not 0 < p_col < 1:
        raise ValueError(f"conformal recalibration needs 0 < p_col < 1, got p_col={p_col}.")
    need = math.ceil(1 / p_col - 1e-12)
    if n < need:
        raise ValueError(
            f"conformal recalibration at p_col={p_col:g} needs at least {need} validation "
            f"windows per step, got {n}; fit on more (fit_split=train) or raise p_col."
        )
    return math.ceil((n + 1) * (1 - p_col) - 1e-9)


@dataclass
class ConformalRecalibrator(Recalibrator):
    """Split conformal prediction of the planner's region (docs/conformal.md): per step t,
    s_t = (the ⌈(n+1)(1 − p_col)⌉-th smallest validation d²) / χ²₂'s (1 − p_col) quantile
    (−2 ln p_col), so the scaled Gaussian's (1 − p_col) ellipse is the conformal region and
    covers a new exchangeable window's position with probability ≥ 1 − p_col."""

    p_col: float = 0.2
    method = "conformal"

    def _fit(self, d2: Tensor) -> None:
        n = d2.shape[0]
        k = conformal_rank(n, self.p_col)
        q = d2.sort(dim=0).values[k - 1]  # [T]
        scales = (q / (-2 * math.log(self.p_col))).clamp(1 / SCALE_BOUND, SCALE_BOUND)
        self.scales = scales.tolist()
        self.fit_info |= {"rank": k, "windows_per_step": n}
        warn_at_bound(
            self.method, self.scales, [s in (1 / SCALE_BOUND, SCALE_BOUND) for s in self.scales]
        )

    @property
    def label(self) -> str:
        return f"conformal-p{self.p_col:g}"


RECALIBRATORS: dict[str, type[Recalibrator]] = {
    cls.method: cls
    for cls in (
        ScaleRecalibrator,
        PerStepScaleRecalibrator,
        IsotonicRecalibrator,
        ConformalRecalibrator,
    )
}
#: The methods that match the planner's collision probability (option ``p_col``).
AT_P_COL = ("isotonic", "conformal")
METHODS = tuple(RECALIBRATORS)


def build(method: str, **options) -> Recalibrator:
    """A fresh recalibrator ``method`` (``scale | scale_per_step | isotonic | conformal``)."""
    if method not in RECALIBRATORS:
        raise ValueError(
            f"unknown recalibration {method!r}; choose one of {list(METHODS)} "
            "(recalibration=<method>; method=<method> for calibration.recalibrate)."
        )
    return RECALIBRATORS[method](**options)


def load(path: str | Path) -> Recalibrator:
    """A recalibrator saved by :meth:`Recalibrator.save`."""
    data = json.loads(Path(path).read_text())
    return build(data.pop("method"), **data)


def inside_region(gt: np.ndarray, mean: np.ndarray, cov: np.ndarray, p_col: float) -> np.ndarray:
    """Whether each position ``gt [N, T, 2]`` lies inside the (1 − p_col) ellipse of its
    Gaussian ``mean [N, T, 2]``, ``cov [N, T, 2, 2]`` (the planner's region): ``[N, T]``."""
    d = gt.astype(np.float64) - mean
    d2 = np.einsum("nti,ntij,ntj->nt", d, np.linalg.inv(cov.astype(np.float64)), d)
    return d2 <= -2 * math.log(p_col)


def region_coverage_metrics(predictions: dict[str, np.ndarray], p_col: float) -> dict:
    """The test coverage of the (1 − p_col) region of a recalibration at p_col: averaged over
    every (pedestrian, step), ``recal/region_coverage``, and per step 1..T,
    ``recal/region_coverage_stepNN`` (target 1 − p_col; not in the registry's ``test`` group,
    which every scoring logs)."""
    inside = inside_region(
        predictions["gt"], predictions["pos_mean"], predictions["pos_cov"], p_col
    )
    per_step = {
        f"recal/region_coverage_step{t + 1:02d}": float(v) for t, v in enumerate(inside.mean(0))
    }
    return {"recal/region_coverage": float(inside.mean())} | per_step


# Fitting a recalibrator for a checkpoint (``python -m calibration.recalibrate``; ``evaluate`` and
# ``plan`` with ``recalibration=<method>``).

FIT_SPLITS = ("val", "train")


def planner_p_col(cfg: DictConfig) -> float:
    """The planner's collision probability: ``planning.planner.p_col``, or its default."""
    from calibration.planning.config import PlannerConfig

    return float(OmegaConf.select(cfg, "planning.planner.p_col", default=PlannerConfig.p_col))


def fit_split(cfg: DictConfig) -> str:
    """The split a recalibrator is fitted on; never test, explicit for published weights."""
    split = cfg.get("fit_split")
    if split is None and cfg.get("weights"):
        raise ValueError(
            "published weights come without a validation split of their own: pass "
            "fit_split=val (the validation part of this split=) or fit_split=train."
        )
    split = split or "val"
    if split not in FIT_SPLITS:
        raise ValueError(
            f"fit_split={split!r}: a recalibrator is fitted on one of {list(FIT_SPLITS)}, "
            "never on the test windows it is scored on."
        )
    return split


def fit(
    method: str,
    predict,
    scenes,
    split: str,
    batch_size: int = 64,
    seed: int = 0,
    dropout: bool = False,
    **options,
):
    """A recalibrator ``method`` fitted on ``scenes`` (the ``split`` windows) through
    ``predict`` in position space, under the same dropout mode as the scoring; ``options``
    go to the recalibrator (``p_col`` for isotonic)."""
    from calibration.core.gaussian import Gaussian2D
    from calibration.forecasting.scoring import score

    recalibrator = build(method, **options)
    if len(scenes) == 0:
        raise ValueError(
            f"the {split} split has no windows to fit recalibration={method} on; pass "
            f"fit_split={'train' if split == 'val' else 'val'}."
        )
    _, pred = score(predict, scenes, "position", batch_size, 1, seed, dropout)
    gauss = Gaussian2D(*(torch.from_numpy(pred[k]).double() for k in ("pos_mean", "pos_cov")))
    recalibrator.fit_info = {"split": split, "eval_dropout": dropout}
    return recalibrator.fit(gauss, torch.from_numpy(pred["gt"]).double())


def method_options(method: str, cfg: DictConfig) -> dict:
    """The recalibrator's options from ``cfg``: the planner's p_col for ``isotonic`` and
    ``conformal``."""
    return {"p_col": planner_p_col(cfg)} if method in AT_P_COL else {}


def recalibrator_path(
    cfg: DictConfig, ckpt: str | None, out_dir: Path, method: str, split: str
) -> Path:
    """Beside the checkpoint ``ckpt`` (in ``out_dir`` for published weights), named after it,
    the method, the isotonic match level, the fit split and the dropout mode."""
    label = build(method, **method_options(method, cfg)).label
    tail = f"{label}-{split}" + ("-dropout" if cfg.get("eval_dropout") else "")
    if ckpt:
        return Path(ckpt).parent / f"{Path(ckpt).stem}.recal-{tail}.json"
    return out_dir / f"{Path(cfg.weights).stem}.recal-{tail}.json"


def recalibration_differs(cfg: DictConfig) -> dict[str, str]:
    """What a recalibrated evaluation or planning changes (a side run's ``differs``):
    ``recalibration``, and ``fit_split`` where it is not ``val``; empty without one."""
    if not cfg.get("recalibration"):
        return {}
    method, split = check_options(cfg)
    return {"recalibration": method} | ({"fit_split": split} if split != "val" else {})


def check_options(cfg: DictConfig) -> tuple[str, str]:
    """``(method, fit split)`` of ``cfg``, refusing bad ones before any work."""
    build(cfg.recalibration)
    return cfg.recalibration, fit_split(cfg)


def fit_errors(cfg: DictConfig, data: dict) -> list[str]:
    """A recalibration to fit on the validation windows of a checkpoint whose ``build_split``
    options ``data`` say it trained on them (``train.validation=none``): refused, one line."""
    if not cfg.get("recalibration") or data.get("validation", "best") == "best":
        return []
    method, split = check_options(cfg)
    if split != "val":
        return []
    return [
        f"recalibration={method} fits on the validation windows, which this checkpoint trained "
        "on (train.validation=none); pass fit_split=train or a train.validation=best checkpoint."
    ]


def prepare(cfg: DictConfig, predict, splits: dict, out_dir: Path, ckpt: str | None):
    """``(recalibrator, its file)`` of ``cfg.recalibration`` for checkpoint ``ckpt`` (None:
    ``cfg.weights``, saved in ``out_dir``): loaded, or fitted on ``splits[fit split]`` and
    saved."""
    method, split = check_options(cfg)
    path = recalibrator_path(cfg, ckpt, out_dir, method, split).resolve()
    if path.is_file():
        print(f"recalibration {method}: loaded {path}")
        return load(path), path
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        recalibrator = fit(
            method,
            predict,
            splits[split],
            split,
            cfg.get("batch_size", 64),
            cfg.get("seed") or 0,
            bool(cfg.get("eval_dropout")),
            **method_options(method, cfg),
        )
    for warning in caught:
        print(f"warning: {warning.message}")
    path.parent.mkdir(parents=True, exist_ok=True)
    recalibrator.save(path)
    info = recalibrator.fit_info
    print(
        f"recalibration {method} fitted on {info['points']} {split} points: scales "
        f"{[round(s, 4) for s in recalibrator.scales]}, {split} mean |ΔESV| "
        f"{info['mean_abs_desv_before']:.4f} → {info['mean_abs_desv_after']:.4f}; wrote {path}"
    )
    return recalibrator, path


def planning_spec(cfg: DictConfig, spec):
    """``plan``'s hook: ``spec`` (a checkpoint's) with the per-step covariance scales of
    ``cfg.recalibration`` (the fit of the checkpoint's evaluation, or a new one)."""
    from dataclasses import replace

    from calibration import PRED_LEN
    from calibration.core.config import refuse
    from calibration.data.splits import build_split
    from calibration.forecasting.forecaster import load_forecaster

    check_options(cfg)
    if spec.kind != "checkpoint":
        raise ValueError("recalibration= plans a trained predictor: pass ckpt=<checkpoint>.")
    module = load_forecaster(spec.checkpoint)
    refuse(fit_errors(cfg, module.hparams.meta["data"]))
    splits = build_split(str(cfg.paths.data_dir), **module.hparams.meta["data"])
    recalibrator, _ = prepare(cfg, module, splits, Path(spec.checkpoint).parent, spec.checkpoint)
    scales = recalibrator.step_scales(PRED_LEN, torch.float64).tolist()
    return replace(spec, cov_scales=tuple(scales))


def log_params(tracking_uri: str, run_id: str, params: dict[str, str]) -> None:
    """Params once per key: one that cannot be logged (a refit that disagrees with a logged
    value) is reported, not fatal."""
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    for key, value in params.items():
        try:
            client.log_param(run_id, key, value)
        except MlflowException as err:  # e.g. logged before with another value
            print(f"note: param {key} not logged to run {run_id}: {err}")
