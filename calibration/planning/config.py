"""The planner's configuration: Table I, the open choices, the protocol, as Hydra schemas.

The dataclasses are the one source of the defaults. :func:`register` stores
:class:`PlanningConfig` in Hydra's ConfigStore as the config group ``planning`` (option
``default``), so ``planning.planner.<field>`` / ``planning.sim.<field>`` overrides are
type-checked and an unknown key is refused by Hydra; :func:`from_node` turns the composed
node back into the dataclasses, which validate themselves (``ValueError`` with the fix).

Two named protocols (``planning.sim.protocol``, logged as a tag; see ``docs/planning.md``):

- ``paper``: collisions checked at the frames only; an episode replays the recording past
  its 40-frame window until the goal, a collision, a freeze or ``max_time_s``;
- ``strict``: collisions checked continuously between frames; an episode ends with its
  window (or at ``max_time_s``, if that comes first).

Both use Table I's turn-rate bound (``omega_min`` / ``omega_max`` = ∓0.2 rad/s).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from omegaconf import DictConfig, OmegaConf

from calibration import FRAME_STEP_S, OBS_LEN, PRED_LEN
from calibration.planning.aci import SCALE_MAX

#: protocol → (collision check between frames, episode may run past its window)
PROTOCOLS: dict[str, tuple[bool, bool]] = {"paper": (False, True), "strict": (True, False)}
SHORT_HISTORY = ("pad", "skip")
#: Readings of the paper's "the robot freezes" (``planning.sim.freeze``; docs/planning.md).
FREEZE_RULES = ("motion", "standstill", "progress", "infeasible", "none")
ONLINE_CALIBRATIONS = ("none", "aci", "aci_horizon", "quantile")
ACI_MEMORY = ("episode", "dataset")


def online_row(entry: str) -> dict:
    """``planning.sim`` of a ``study.online`` entry, ``<method>[-dataset][-history][-cap<c>]``
    (``-dataset``: with memory across episodes; ``-history``: a per-horizon method's level per
    step and history; ``-cap<c>``: its largest covariance scale, default ``SCALE_MAX``), e.g.
    ``aci_horizon-dataset`` → ``{"calibration": "aci_horizon", "aci_memory": "dataset"}``; the
    entry is the row's ``differs`` (:func:`calibration.planning.closed_loop.online_differs`)."""
    method, *flags = str(entry).split("-")
    cap = flags.pop() if flags and re.fullmatch(r"cap\d+(\.\d+)?", flags[-1]) else None
    if (
        method not in ONLINE_CALIBRATIONS[1:]
        or flags not in ([], ["dataset"], ["history"], ["dataset", "history"])
        or (method == "aci" and ("history" in flags or cap))
        or (cap and float(cap[3:]) == SCALE_MAX)
    ):
        raise ValueError(
            f"study.online entry {entry!r}: choose <method>, <method>-dataset (memory across "
            f"episodes), then for aci_horizon or quantile -history (a level per step and "
            f"history) and -cap<c> (the largest covariance scale if not {SCALE_MAX:g}, e.g. "
            f"-cap400), <method> one of {ONLINE_CALIBRATIONS[1:]}."
        )
    row = {"calibration": method, "aci_memory": "dataset" if "dataset" in flags else "episode"}
    row |= {"online_by_history": True} if "history" in flags else {}
    return row | ({"online_scale_max": float(cap[3:])} if cap else {})


#: The freeze rule of runs planned before ``planning.sim.freeze`` existed (5 steps of 0.4 s).
LEGACY_FREEZE = "motion/2s"


def freeze_label(sim: SimConfig | dict) -> str:
    """``<rule>/<window>s``: the freeze rule a run was planned under (tag ``<prefix>_freeze``);
    a ``planning.json`` ``sim`` dict from before the option gives :data:`LEGACY_FREEZE`."""
    if isinstance(sim, dict):
        if "freeze" not in sim:
            return LEGACY_FREEZE
        return f"{sim['freeze']}/{float(sim['freeze_window_s']):g}s"
    return f"{sim.freeze}/{sim.freeze_window_s:g}s"


def rule_in_force(planning) -> str:
    """:func:`freeze_label` of a composed ``planning`` node (DictConfig or mapping)."""
    return freeze_label(from_node(OmegaConf.create(planning))[1])


def metric_prefix(protocol: str) -> str:
    """MLflow key prefix of a protocol's metrics: ``plan`` (paper, Table III), ``plan_strict``."""
    return "plan" if protocol == "paper" else f"plan_{protocol}"


@dataclass(unsafe_hash=True)
class PlannerConfig:
    """Every weight and bound of the MPC. Table I / Sec. IV defaults unless marked *open*."""

    horizon: int = PRED_LEN
    dt: float = FRAME_STEP_S  # open: the data's own rate
    q_u: tuple[float, float] = (1.0, 1.0)  # diag of Q_u = I
    q_h: float = 1e3
    q_p: float = 1e3
    q_md: float = 1e3
    r_rob: float = 0.2
    r_ped: float = 0.2
    d_safe: float = 0.4
    p_col: float = 0.2
    v_min: float = 0.0
    v_max: float = 3.0
    omega_min: float = -0.2
    omega_max: float = 0.2
    v_start: float = 1.0  # start speed, heading at the goal
    sensing_range: float = 5.0  # open: farther pedestrians enter neither cost nor constraints
    max_slots: int = 20  # open: the nearest pedestrians in range beyond this are dropped
    slot_bucket: int = 5  # open: slot counts are rounded up to a multiple of this
    slack_penalty: float = 1e5  # open
    scp_iterations: int = 3  # open
    scp_tol: float = 1e-2  # open: stop once an accepted step improves the merit less
    trust_theta: float = 0.5  # open: initial trust radius on θ, rad
    trust_v: float = 1.0  # open: initial trust radius on v, m/s
    trust_shrink: float = 0.5  # open
    v_floor: float = 0.2  # open: floor on v̄ in the heading Jacobian
    md_cost: str = "majorise"  # open: or "linearise" (first-order, a QP; see mpc.py)
    turn_seeds: bool = True  # open: also seed with ±ω_max arcs and a brake (see mpc.py)
    ed_substeps: int = 2  # open: Euclidean constraint at this many points per step (1 = Eq. 6)
    neutral_offset: float = 10.0  # open: ℓ of an unused slot
    goal_distance_floor: float = 0.3  # open: floor of ‖p_0 − g‖ in the goal normalisation

    def __post_init__(self) -> None:
        self.q_u = tuple(float(q) for q in self.q_u)  # a list when it comes from Hydra
        checks = {
            "horizon >= 1": self.horizon >= 1,
            "dt > 0": self.dt > 0,
            "v_min <= v_max": self.v_min <= self.v_max,
            "omega_min <= omega_max": self.omega_min <= self.omega_max,
            "0 < p_col < 1": 0 < self.p_col < 1,
            "max_slots >= 1 and slot_bucket >= 1": self.max_slots >= 1 and self.slot_bucket >= 1,
            "scp_iterations >= 1": self.scp_iterations >= 1,
            "ed_substeps >= 1": self.ed_substeps >= 1,
            "md_cost in (majorise, linearise)": self.md_cost in ("majorise", "linearise"),
            "0 < trust_shrink < 1": 0 < self.trust_shrink < 1,
            "weights >= 0": min(*self.q_u, self.q_h, self.q_p, self.q_md, self.slack_penalty) >= 0,
        }
        failed = [name for name, ok in checks.items() if not ok]
        if failed:
            raise ValueError(f"planning.planner violates {failed}: {self}.")

    @property
    def collision_radius(self) -> float:
        """r_rob + r_ped: centre distance below which robot and pedestrian touch."""
        return self.r_rob + self.r_ped

    @property
    def safe_radius(self) -> float:
        """R = r_rob + r_ped + d_safe of the Euclidean constraint."""
        return self.r_rob + self.r_ped + self.d_safe

    def slots_for(self, n_pedestrians: int) -> int:
        """Slot count for up to ``n_pedestrians`` at once: bucketed, ≥ 1, ≤ ``max_slots``."""
        bucket = self.slot_bucket * math.ceil(max(1, n_pedestrians) / self.slot_bucket)
        return min(self.max_slots, bucket)


@dataclass(unsafe_hash=True)
class SimConfig:
    """Scenario extraction and closed-loop rules (the choices the paper leaves open)."""

    protocol: str = "paper"  # paper | strict (module docstring)
    max_time_s: float = 30.0  # an episode never runs longer (both protocols)
    goal_tolerance: float = 0.3
    intrusion_radius: float = 0.6
    freeze: str = "standstill"  # FREEZE_RULES (docs/planning.md: why standstill over 5 s)
    freeze_window_s: float = 5.0  # the freeze rule looks back this long (s; whole steps)
    freeze_distance: float = 0.1  # motion / standstill / progress: less in the window (m)
    freeze_turn: float = 0.1  # standstill: and turned less than this in the window (rad)
    obs_len: int = OBS_LEN
    short_history: str = "pad"  # pad: repeat the first position seen; skip: leave out
    window_frames: int = 40
    window_stride: int = 20
    scene_margin: float = 1.0  # a user's start / goal farther outside the scene gets a note
    calibration: str = "none"  # none | aci | aci_horizon | quantile: online, in the loop (aci.py)
    aci_gamma: float = 0.05  # ACI step size per frame (calibration=aci; episodes: 30-75 frames)
    aci_memory: str = "episode"  # episode: restart each episode; dataset: carried (memory.py)
    tracker_eta: float = 0.05  # quantile tracker's relative step (calibration=quantile)
    tracker_ki: float = 1.0  # its integrator gain, in units of the starting quantile (0: off)
    tracker_csat: float = 5.0  # its integrator's saturation constant
    online_scale_max: float = SCALE_MAX  # aci_horizon / quantile: the largest covariance scale
    online_by_history: bool = False  # aci_horizon / quantile: a level per step and history

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise ValueError(
                f"planning.sim.protocol={self.protocol!r} is unknown; choose one of "
                f"{sorted(PROTOCOLS)}."
            )
        if not self.max_time_s > 0:
            raise ValueError(
                f"planning.sim.max_time_s={self.max_time_s} must be > 0 (seconds, e.g. 30)."
            )
        if self.calibration not in ONLINE_CALIBRATIONS:
            raise ValueError(
                f"planning.sim.calibration={self.calibration!r}; choose one of "
                f"{ONLINE_CALIBRATIONS}."
            )
        if self.calibration in ("aci", "aci_horizon") and not 0 < self.aci_gamma < 1:
            raise ValueError(f"planning.sim.aci_gamma={self.aci_gamma} must be in (0, 1).")
        if self.aci_memory not in ACI_MEMORY:
            raise ValueError(
                f"planning.sim.aci_memory={self.aci_memory!r} is unknown; choose one of "
                f"{ACI_MEMORY}."
            )
        if self.calibration == "quantile" and not (
            0 < self.tracker_eta < 1 and self.tracker_ki >= 0 and self.tracker_csat > 0
        ):
            raise ValueError(
                f"planning.sim.calibration=quantile needs 0 < tracker_eta < 1 (got "
                f"{self.tracker_eta}), tracker_ki >= 0 ({self.tracker_ki}) and tracker_csat > 0 "
                f"({self.tracker_csat})."
            )
        if self.calibration in ("aci_horizon", "quantile") and not self.online_scale_max > 1:
            raise ValueError(
                f"planning.sim.online_scale_max={self.online_scale_max} must be > 1 (the largest "
                "covariance scale of the online calibration, e.g. 25 for regions up to 5σ)."
            )
        if self.online_by_history and self.calibration not in ("aci_horizon", "quantile"):
            raise ValueError(
                f"planning.sim.online_by_history=true needs a level per step; "
                f"planning.sim.calibration={self.calibration!r} has none: choose aci_horizon "
                "or quantile."
            )
        if self.short_history not in SHORT_HISTORY:
            raise ValueError(
                f"planning.sim.short_history={self.short_history!r}; choose one of {SHORT_HISTORY}."
            )
        if self.freeze not in FREEZE_RULES:
            raise ValueError(
                f"planning.sim.freeze={self.freeze!r} is unknown; choose one of {FREEZE_RULES}."
            )
        if not (self.freeze_distance > 0 and self.freeze_turn >= 0):
            raise ValueError(
                f"planning.sim.freeze_distance={self.freeze_distance} must be > 0 (m) and "
                f"planning.sim.freeze_turn={self.freeze_turn} >= 0 (rad)."
            )
        if not self.freeze_window_s > 0:
            raise ValueError(
                f"planning.sim.freeze_window_s={self.freeze_window_s} must be > 0 seconds "
                f"(the window of planning.sim.freeze, one of {FREEZE_RULES})."
            )
        if self.obs_len < 2 or self.goal_tolerance <= 0:
            raise ValueError(f"planning.sim needs obs_len >= 2 and goal_tolerance > 0: {self}.")

    def time_steps(self, dt: float) -> int:
        """Control steps of dt seconds within ``max_time_s``."""
        return math.floor(self.max_time_s / dt + 1e-9)

    def freeze_steps(self, dt: float) -> int:
        """Control steps of dt seconds in the freeze window (at least 1)."""
        return max(1, round(self.freeze_window_s / dt))

    @property
    def continuous_collision(self) -> bool:
        """Whether collisions are checked between frames (else at the frames only)."""
        return PROTOCOLS[self.protocol][0]

    @property
    def past_window(self) -> bool:
        """Whether an episode replays the recording past its window."""
        return PROTOCOLS[self.protocol][1]


@dataclass
class FiguresConfig:
    """Rollout figures like the paper's Fig. 6: these scenario indices × pairs."""

    scenarios: list[int] = field(default_factory=lambda: [0])
    pairs: list[str] = field(default_factory=lambda: ["bottom_top", "bottomleft_topright"])


@dataclass
class PlanningConfig:
    """The config group ``planning``: planner, simulator, episode processes, figures."""

    planner: PlannerConfig = field(default_factory=PlannerConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    workers: int | None = None  # episode processes (None: all cores)
    record_steps: bool = False  # true: steps.csv, one row per control step of every episode
    record_checks: bool = False  # true: checks.csv, one row per check of a planned region
    figures: FiguresConfig = field(default_factory=FiguresConfig)


def register() -> None:
    """Store :class:`PlanningConfig` as ``planning/default`` in Hydra's ConfigStore."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group="planning", name="default", node=PlanningConfig)


def from_node(planning: DictConfig, protocol: str | None = None) -> tuple[PlannerConfig, SimConfig]:
    """The dataclasses of a composed ``planning`` node, under ``protocol`` if given."""
    sim = OmegaConf.to_container(planning.sim, resolve=True)
    if protocol is not None:
        sim["protocol"] = protocol
    planner = OmegaConf.to_container(planning.planner, resolve=True)
    return PlannerConfig(**planner), SimConfig(**sim)


register()
