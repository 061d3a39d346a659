"""Every metric the project logs, in one table: scoring, planning, the reports and the console
read their keys, units, directions and paper columns from here.

A metric's MLflow key is ``<group>/<name>``: ``test/`` from
:func:`calibration.forecasting.scoring.score`,
``plan/`` from :func:`calibration.planning.metrics.summarise` (``plan_strict/`` under the
strict planning protocol: same names; a prefix is ``<group>[_<variant>]``). Both emit through
:func:`record`, so they log exactly the registered names of their group. ``direction`` says
which value is better (``lower``, ``higher``, ``zero`` = closest to zero, ``none`` for counts
and standard errors); ``may_be_undefined`` marks statistics that are NaN by construction when
no episode qualifies (no success, no intrusion), which the reports print as gaps instead of
refusing the run; ``paper`` is the metric's name in the paper's tables
(``reporting/paper/*.csv``); ``diagnostic`` metrics are logged for inspection but not read
into the reports.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class Metric:
    name: str
    group: str  # test | plan
    unit: str  # m, s, steps, %, share, nats, count, ms, '' (dimensionless)
    direction: str  # lower | higher | zero | none
    may_be_undefined: bool = False
    paper: str | None = None
    diagnostic: bool = False

    @property
    def key(self) -> str:
        """The MLflow key."""
        return f"{self.group}/{self.name}"


def _mean_se(name, unit, direction, paper=None, undefined=False, se=True) -> tuple[Metric, ...]:
    """A mean over episodes and its standard error (the paper's ``_mean`` / ``_pm`` columns)."""
    mean = Metric(f"{name}_mean", "plan", unit, direction, undefined, paper and f"{paper}_mean")
    if not se:
        return (mean,)
    return mean, Metric(f"{name}_se", "plan", unit, "none", undefined, paper and f"{paper}_pm")


METRICS: tuple[Metric, ...] = (
    Metric("ade", "test", "m", "lower", paper="ADE"),
    Metric("fde", "test", "m", "lower", paper="FDE"),
    Metric("bon_ade", "test", "m", "lower", paper="bon_ADE"),
    Metric("bon_fde", "test", "m", "lower", paper="bon_FDE"),
    *(Metric(f"desv_{k}", "test", "", "zero", paper=f"dESV{k}") for k in (1, 2, 3)),
    Metric("mean_abs_desv", "test", "", "lower", paper="mean_abs_dESV"),
    Metric("nll", "test", "nats", "lower"),
    Metric("success_rate", "plan", "share", "higher", paper="SR"),
    Metric("collision_rate", "plan", "share", "lower", paper="CR"),
    Metric("timeout_rate", "plan", "share", "lower", paper="TR"),
    Metric("predictor_failure_rate", "plan", "share", "lower"),
    *_mean_se("nav_time_s", "s", "lower", "nav_time", undefined=True),
    *_mean_se("nav_steps", "steps", "lower", "nav_steps", undefined=True),  # CSV only
    *_mean_se("path_length_m", "m", "lower", "path_len", undefined=True),
    *_mean_se("intrusion_ratio_pct", "%", "lower", "intr_ratio"),
    *_mean_se("min_intrusion_m", "m", "higher", "min_intr_dist", undefined=True),
    # the share of predicted positions inside the planned (1 − p_col) ellipse (target 1 − p_col)
    Metric("region_coverage", "plan", "share", "none", may_be_undefined=True, paper="coverage"),
    Metric("region_checks", "plan", "count", "none", diagnostic=True),
    Metric("aci_alpha_mean", "plan", "share", "none", may_be_undefined=True, diagnostic=True),
    Metric("episodes", "plan", "count", "none", diagnostic=True),
    *(
        Metric(f"{name}_mean", "plan", "m", direction, diagnostic=True)
        for name, direction in (("min_distance_m", "higher"), ("goal_distance_m", "lower"))
    ),
    *(
        Metric(name, "plan", unit, "lower", diagnostic=True)
        for name, unit in (
            ("solver_failures", "count"),
            ("solver_failure_step_share", "share"),
            ("failed_solves", "count"),
            ("solves_per_step", "count"),
            ("median_solve_ms", "ms"),
            ("kappa_zero_share", "share"),
            ("freeze_count", "count"),
            ("errors", "count"),
        )
    ),
    # the timeout rate split by cause (calibration.planning.simulator.TIMEOUT_CAUSES)
    *(
        Metric(f"timeout_{cause}_rate", "plan", "share", "lower", diagnostic=True)
        for cause in ("frozen", "window_end", "recording_end", "time_limit", "error")
    ),
)
BY_KEY: dict[str, Metric] = {m.key: m for m in METRICS}
BY_PAPER: dict[str, Metric] = {m.paper: m for m in METRICS if m.paper}


def names(group: str, reported_only: bool = False) -> tuple[str, ...]:
    """Names (keys less ``<group>/``) of ``group``, without diagnostics if ``reported_only``."""
    return tuple(k.removeprefix(f"{group}/") for k in keys(group, reported_only))


def keys(group: str, reported_only: bool = False) -> tuple[str, ...]:
    """MLflow keys of ``group`` (``test`` | ``plan``), without diagnostics if ``reported_only``."""
    return tuple(
        m.key for m in METRICS if m.group == group and not (reported_only and m.diagnostic)
    )


def record(group: str, values: Mapping[str, float], prefix: str | None = None) -> dict[str, float]:
    """``values`` by name → ``{"<prefix>/<name>": float}`` (``prefix`` defaults to ``group``)
    for exactly the registered names of ``group``: a name it lacks, or lacks a value for, raises."""
    registered = names(group)
    unknown, missing = sorted(set(values) - set(registered)), sorted(set(registered) - set(values))
    if unknown or missing:
        raise KeyError(
            f"{group} metrics out of step with calibration.core.registry: "
            f"unregistered {unknown}, not computed {missing}"
        )
    return {f"{prefix or group}/{name}": float(values[name]) for name in registered}


def metric(key: str) -> Metric:
    """The metric of an MLflow key ``<group>[_<variant>]/<name>`` (e.g. ``plan_strict/…``)."""
    prefix, _, name = key.partition("/")
    return BY_KEY[f"{prefix.partition('_')[0]}/{name}"]


def label(key: str) -> str:
    """A short name for a key: the paper's column, else the metric's name."""
    found = metric(key)
    return found.paper or found.name
