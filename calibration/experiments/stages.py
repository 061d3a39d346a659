"""The stages of ``make reproduce`` (``python -m calibration.reproduce``): the record imported,
the experiment sweeps, a pool of one-cell sweeps (checks, readings, the profile's stages seed by
seed), the readings' side evaluations, the record exported, the report."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

EXPERIMENTS = ("table3", "table2", "table4", "appendix")
RESUME = "re-run `make reproduce` to resume it."
POLL_S = 1.0  # how often the pool looks for a free slot
#: Each pool slot's sweep folder: its cells' output apart from the other slot's.
SLOT_DIR = "${paths.runs_dir}/hydra/study/slot"


def profile_file(name: str) -> dict:
    """The profile ``configs/profile/<name>.yaml`` as a plain dict (a one-line error when the
    profile does not exist)."""
    from omegaconf import OmegaConf

    from calibration.core.config import CONFIG_DIR

    known = sorted(p.stem for p in (CONFIG_DIR / "profile").glob("*.yaml"))
    if name not in known:
        raise ValueError(f"unknown profile {name!r}; use profile=<one of {', '.join(known)}>.")
    return OmegaConf.to_container(OmegaConf.load(CONFIG_DIR / "profile" / f"{name}.yaml"))


def parse(argv: list[str]) -> tuple[str, str, list[str], frozenset[int] | None]:
    """(profile, seeds, remaining overrides, stages) of the command line; seeds default to the
    profile's own (``reproduce.seeds`` of its file); ``stages=9,10`` runs only those of the
    profile's ``reproduce.stages`` (numbered from 1; None: all)."""
    profile, seeds, stages, rest = "quick", None, None, []
    for arg in argv:
        key, _, value = arg.partition("=")
        if key == "profile":
            profile = value
        elif key == "seeds":
            seeds = value
        elif key == "stages":
            stages = value
        elif arg in ("-v", "--verbose"):
            rest.append("verbose=true")
        else:
            rest.append(arg)
    plan = profile_file(profile)["reproduce"]
    seeds = seeds or str(plan["seeds"])
    if not all(s.strip().isdigit() for s in seeds.split(",")):
        raise ValueError(f"seeds={seeds!r} must be integers separated by commas, e.g. seeds=0,1,2.")
    if stages is None:
        return profile, seeds, rest, None
    count = len(plan.get("stages") or [])
    chosen = {int(s) for s in stages.split(",") if s.strip().isdigit()}
    if (
        not chosen
        or len(chosen) != len(stages.split(","))
        or not chosen <= set(range(1, count + 1))
    ):
        raise ValueError(
            f"stages={stages!r} must be stage numbers of profile {profile!r} (1..{count}) "
            "separated by commas, e.g. stages=1,2."
        )
    return profile, seeds, rest, frozenset(chosen)


def chosen_stages(stages: list, chosen: frozenset[int] | None) -> list:
    """``stages`` with those not ``chosen`` emptied (their numbers kept; None: all)."""
    return [s if chosen is None or n in chosen else [] for n, s in enumerate(stages, 1)]


def paper_cells() -> list[tuple[str, str, str, str]]:
    """The distinct (model, loss, data, split) training cells of the paper's sweeps, from
    ``configs/experiment`` (one seed)."""
    from itertools import product

    from omegaconf import OmegaConf

    from calibration.core.config import CONFIG_DIR

    cells = {}
    for experiment in EXPERIMENTS:
        params = OmegaConf.load(CONFIG_DIR / "experiment" / f"{experiment}.yaml").hydra
        grid = {k: str(v).split(",") for k, v in params.sweeper.params.items()}
        for values in product(*(grid.get(k, [d]) for k, d in CELL_DEFAULTS.items())):
            cells[values] = None
    return list(cells)


#: The sweep keys that make a training cell, with their value when a sweep leaves them out.
CELL_DEFAULTS = {"model": "", "loss": "", "data": "", "split": "in_distribution"}


def cell_training_seconds(arch: str, loss: str, batch_s: float, epoch_batches: int) -> float:
    """Training time of one cell at the paper's epochs: seconds per batch × batches per epoch
    × the model's epochs for the loss's regime."""
    from calibration.core.config import compose_config

    cell = compose_config("train", [f"model={arch}", f"loss={loss}"])
    return batch_s * epoch_batches * cell.model.train[cell.loss.regime].epochs


def projected_paper_hours(tracking_uri: str, experiment: str, profile: str) -> str:
    """Project the ``paper`` profile's training time from this profile's measured batch times,
    one run per paper cell (:func:`paper_cells`)."""
    import mlflow

    client = mlflow.MlflowClient(tracking_uri=tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return "no runs to project from"
    runs = client.search_runs([exp.experiment_id], filter_string=f"tags.profile = '{profile}'")
    paper, timed = set(paper_cells()), {}
    for run in runs:  # one run per paper cell: variants and checks of a cell cost the same
        m, tags = run.data.metrics, run.data.tags
        if "time/batch_s" not in m or "cell_key" not in tags:
            continue
        cell = (tags["arch"], tags["loss"], tags["dataset"], tags["split"])
        if cell in paper:
            timed.setdefault(cell, (m["time/batch_s"], m["time/full_epoch_batches"]))
    counted = len(timed)
    if not counted:
        return "no timed runs to project from"
    total_s = sum(cell_training_seconds(c[0], c[1], *t) for c, t in timed.items())
    seeds = len(str(profile_file("paper")["reproduce"]["seeds"]).split(","))
    jobs = int(os.environ.get("CALIBRATION_JOBS", "2"))
    hours = total_s * seeds / 3600
    return (
        f"about {hours / jobs:,.0f} h wall on {jobs} parallel jobs ({hours:,.0f} job-hours) of "
        f"training: {counted} cells × {seeds} seeds at the paper's epochs, from the batch times "
        "measured in this run; planning every scenario comes on top"
    )


#: The measured cost of stages not yet run (``benchmarks/stage_cost.py``), which
#: :func:`projected_stages` reads.
STAGE_COST = Path(__file__).resolve().parents[2] / "docs" / "tables" / "stage_cost.csv"


def pool_wall_s(durations: list[float], jobs: int) -> float:
    """Wall seconds of jobs of ``durations`` taken in order by the first free of ``jobs``
    slots (as :func:`run_pool` takes them)."""
    import heapq

    free = [0.0] * jobs
    for seconds in durations:
        heapq.heappush(free, heapq.heappop(free) + seconds)
    return max(free)


def measured_costs(path: Path = STAGE_COST) -> dict[tuple[str, str, str], dict[str, float]]:
    """``(dataset, architecture, loss) → {"train": s, <protocol>: s}`` of ``path``: a cell's
    training (its epochs, evaluation and side evaluations) and one planned row per protocol, in
    job-seconds; empty when ``path`` does not exist."""
    import pandas as pd

    if not path.is_file():
        return {}
    table = pd.read_csv(path)
    table = table[table["architecture"] != "seed"]
    return {
        (r.dataset, r.architecture, r.loss): {
            "train": r.train_job_h * 3600,
            "paper": r.plan_paper_s,
            "strict": r.plan_strict_s,
        }
        for r in table.itertuples()
    }


def projected_stages(
    stages: list[list[list[str]]],
    seeds: str,
    open_cells: list[list[str]],
    common: list[str],
    costs: dict[tuple[str, str, str], dict[str, float]],
    jobs: int,
) -> list[str]:
    """Lines: per stage, the projected cost of its open cells (of ``open_cells``) whose dataset,
    model and loss ``costs`` measured (:func:`measured_costs`): what each still does
    (:func:`calibration.experiments.cells.remaining_work`; an item two stages share counted in
    the first) in job-hours, and in wall hours on ``jobs`` (:func:`pool_wall_s`); then how many
    open cells have no measured cost."""
    from collections import Counter

    from calibration.core.config import compose_config, composing
    from calibration.experiments.cells import remaining_work
    from calibration.forecasting.fitting import cell_key

    overrides = [o for o in common if not o.startswith("hydra")]
    todo, seen, unmeasured, lines = {tuple(c) for c in open_cells}, set(), Counter(), []
    with composing():
        for number, stage in enumerate(stages, 1):
            durations = []
            for cell in (c for c in staged_cells([stage], seeds) if tuple(c) in todo):
                chosen = dict(o.split("=", 1) for o in cell if "=" in o)
                what = tuple(chosen.get(k, "") for k in ("data", "model", "loss"))
                if what not in costs:
                    unmeasured[what[0]] += 1
                    continue
                cfg = compose_config("study", [*cell, *overrides])
                key = cell_key(cfg)
                items = [i for i in remaining_work(cfg) if (key, i) not in seen]
                seen |= {(key, i) for i in items}
                durations.append(sum(costs[what][i.rsplit("/", 1)[-1]] for i in items))
            if durations:
                hours = sum(durations) / 3600
                wall = pool_wall_s(durations, jobs) / 3600
                lines.append(
                    f"stage {number}: {len(durations)} open cells projected at {hours:.1f} "
                    f"job-hours, about {wall:.1f} h wall on {jobs} jobs ({STAGE_COST.name})"
                )
    if unmeasured:
        where = ", ".join(f"{n} on {data}" for data, n in sorted(unmeasured.items()))
        lines.append(f"not projected (no measured cost in {STAGE_COST.name}): {where}")
    return lines


def study_command(sweep: list[str], common: list[str], *hydra: str) -> list[str]:
    """The command of one study sweep (printed as it starts)."""
    cmd = [sys.executable, "-m", "calibration.study", "-m", *sweep, *common, *hydra]
    print(f"== {' '.join(cmd[2:])}", flush=True)
    return cmd


def run_sweep(sweep: list[str], common: list[str]) -> None:
    """Run one study sweep (with the overrides ``common``); exit when it fails."""
    if subprocess.run(study_command(sweep, common)).returncode != 0:
        print(f"error: the sweep {' '.join(sweep)} failed; {RESUME}", file=sys.stderr)
        sys.exit(1)


def cells_of(sweep: list[str]) -> list[list[str]]:
    """The single cells of a sweep's overrides, its comma-separated values expanded as Hydra
    reads them (``["model=a,b", "loss=cdf"]`` → ``[["model=a", "loss=cdf"], ["model=b", ...]]``)."""
    from itertools import product

    from hydra.core.override_parser.overrides_parser import OverridesParser

    choices = [
        [f"{o.get_key_element()}={v}" for v in o.sweep_string_iterator()]
        if o.is_sweep_override()
        else [o.input_line]
        for o in OverridesParser.create().parse_overrides(sweep)
    ]
    return [list(cell) for cell in product(*choices)]


def run_pool(sweeps: list[list[str]], common: list[str], jobs: int) -> None:
    """Run sweeps as one-job sweeps, at most ``jobs`` at a time in the order given (a slot takes
    the next as soon as it is free, so one long cell does not hold the others back); after a
    failure start no more, let the running ones end, and exit."""
    queue, running, failed = list(sweeps), {}, []
    while running or (queue and not failed):
        for slot in range(jobs):
            if slot in running or not queue or failed:
                continue
            sweep = queue.pop(0)
            one_job = ["hydra.launcher.n_jobs=1", f"hydra.sweep.dir={SLOT_DIR}-{slot}"]
            running[slot] = (sweep, subprocess.Popen(study_command(sweep, common, *one_job)))
        time.sleep(POLL_S)
        for slot, (sweep, proc) in list(running.items()):
            if proc.poll() is not None:
                del running[slot]
                if proc.returncode != 0:
                    failed.append(sweep)
    if failed:
        names = "; ".join(" ".join(sweep) for sweep in failed)
        print(f"error: the sweeps {names} failed; {RESUME}", file=sys.stderr)
        sys.exit(1)


def staged_cells(stages: list[list[list[str]]], seeds: str) -> list[list[str]]:
    """One-cell overrides of a profile's ``reproduce.stages``: stage after stage, within a
    stage seed by seed, each seed's cells in the order of the stage's sweeps. A sweep that
    names its own seeds (``seed=0,1,2``) runs those of ``seeds`` only."""
    out = []
    for stage in stages:
        for seed in seeds.split(","):
            for sweep in stage:
                for cell in cells_of(sweep):
                    own = [o for o in cell if o.startswith("seed=")]
                    if own in ([], [f"seed={seed}"]):
                        out.append([*(o for o in cell if o not in own), f"seed={seed}"])
    return out


def unsettled(cells: list[list[str]], common: list[str]) -> list[list[str]]:
    """The one-cell overrides whose cell is open (:func:`calibration.experiments.cells.cell_state`:
    neither done nor diverged), so a study that loaded its record starts no job for a finished
    or diverged cell; a cell whose config does not compose is kept (its job names the error)."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from calibration.core.config import compose_config, composing
    from calibration.experiments.cells import cell_state

    overrides = [o for o in common if not o.startswith("hydra")]  # the launcher's, not the cell's
    left = []
    with composing():
        for cell in cells:
            try:
                state = cell_state(compose_config("study", [*cell, *overrides]))
            except (HydraException, OmegaConfBaseException):
                state = "open"
            if state == "open":
                left.append(cell)
    print(
        f"{len(cells) - len(left)} of the profile's {len(cells)} cells done or diverged; "
        f"{len(left)} to run"
    )
    return left


def stage_progress(cfg) -> list[str]:
    """Markdown lines: per stage of the profile's ``reproduce.stages``, its cells (× seeds),
    how many are done, how many diverged (never trained again) and how many a study would
    still run (:func:`calibration.experiments.cells.cell_state`), in the store and record of
    ``cfg.paths`` (the report's); empty for a profile without stages."""
    from collections import Counter

    from calibration.core.config import compose_config, composing
    from calibration.experiments.cells import cell_state

    plan = cfg["reproduce"]
    stages, seeds, profile = plan.get("stages") or [], str(plan["seeds"]), cfg["profile"]["name"]
    if not stages:
        return []
    overrides = [f"paths.{key}={value}" for key, value in cfg["paths"].items()]
    rows = []
    with composing():
        for number, stage in enumerate(stages, 1):
            states = Counter(
                cell_state(compose_config("study", [*cell, f"profile={profile}", *overrides]))
                for cell in staged_cells([stage], seeds)
            )
            what = " + ".join(
                " ".join(o for o in sweep if not o.startswith("experiment=")) for sweep in stage
            )
            total = sum(states.values())
            rows.append(
                f"| {number} | {what} | {total} | {states['done']} | {states['diverged']} "
                f"| {states['open']} |"
            )
    return [
        f"## The study's stages (`reproduce.stages` of profile `{profile}`, seeds {seeds})",
        "",
        "What the record holds of each stage, and what `make reproduce "
        f"ARGS=profile={profile}` would still run (a diverged cell is not trained again).",
        "",
        "| stage | cells | cells × seeds | done | diverged | still to run |",
        "|---:|---|---:|---:|---:|---:|",
        *rows,
        "",
    ]


class Laps:
    """The wall time of each stage of a run, for the line ``reproduce`` ends with."""

    def __init__(self) -> None:
        self.start = self.last = time.monotonic()
        self.laps: list[tuple[str, float]] = []

    def lap(self, stage: str) -> None:
        now = time.monotonic()
        self.laps.append((stage, now - self.last))
        self.last = now

    def __str__(self) -> str:
        laps = [f"{stage} {seconds / 60:.0f} min" for stage, seconds in self.laps]
        return f"{', '.join(laps)}; {(self.last - self.start) / 60:.0f} min in all"


def reproduce(argv: list[str]) -> None:
    """The whole study of ``argv`` (``[profile=…] [seeds=…] [stages=…] [-v] [<override> …]``),
    then the report; exits with the report's code."""
    from calibration.core.config import compose_config
    from calibration.experiments.record import export_profile, load_into_store, results_dir

    try:
        profile, seeds, rest, chosen = parse(argv)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    plan = profile_file(profile)["reproduce"]
    stages = chosen_stages(plan.get("stages", []), chosen)
    cfg = compose_config("study", [f"profile={profile}"])
    for line in load_into_store(cfg):  # the committed results record first
        print(line, flush=True)
    experiments = [[f"experiment={e}"] for e in plan.get("experiments", EXPERIMENTS)]
    checks = [[*check, "profile.epoch_scale=[]"] for check in plan["budget_checks"]]
    common = [f"profile={profile}", *rest]
    every_seed = [f"seed={seeds}"]
    laps = Laps()
    if experiments:
        run_sweep([*experiments[0], *every_seed], common)  # Table III: the later tables' cells
        laps.lap(" ".join(experiments[0]))
    # then one-job sweeps on a pool of the launcher's jobs: each check and reading cell alone,
    # the later tables whole (their new cells are few), the profile's own cells seed by seed
    reading_cells = [cell for sweep in plan["readings"] for cell in cells_of(sweep)]
    own_cells = unsettled(staged_cells(stages, seeds), common)
    jobs = int(os.environ.get("CALIBRATION_JOBS", "2"))
    costs = measured_costs()
    for line in projected_stages(stages, seeds, own_cells, common, costs, jobs):
        print(line, flush=True)
    pool = [
        [*sweep, *every_seed] for sweep in [*checks, *experiments[1:], *reading_cells]
    ] + own_cells
    run_pool(pool, common, jobs)
    laps.lap("the pool (the later tables, checks, readings and cells)")
    if plan["side_readings"]:
        readings = [sys.executable, "-m", "calibration.readings", f"profile={profile}"]
        if subprocess.run(readings).returncode != 0:
            print(
                "error: the readings' side evaluations failed; re-run to resume.", file=sys.stderr
            )
            sys.exit(1)
        laps.lap("side evaluations")
    out = results_dir(cfg, profile)
    written = export_profile(cfg.paths.tracking_uri, cfg.paths.mlflow_experiment, profile, out)
    print(f"results record {out}: {len(written)} cell(s) written", flush=True)
    report = subprocess.run([sys.executable, "-m", "calibration.report", f"profile={profile}"])
    laps.lap("report")
    print(
        f"projected paper profile on this machine: "
        f"{projected_paper_hours(cfg.paths.tracking_uri, cfg.paths.mlflow_experiment, profile)}"
    )
    print(f"wall time: {laps}")
    sys.exit(report.returncode)
