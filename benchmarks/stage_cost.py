"""The cost of a ZARA / UNIV stage of ``profile=fidelity`` (issue 32), measured before it runs.

``python benchmarks/stage_cost.py --datasets zara univ [--epochs 2]
[--out docs/tables/stage_cost.csv]`` (reads CALIBRATION_DATA). The stage is the profile's
paper cells and shift rows (``reproduce.stages`` 1 and 4, :data:`STAGES`) with
``data=<dataset>``. It measures, two jobs side by side as the study runs them
(``CALIBRATION_JOBS=2``), each in its own process at the profile's settings
(``trainer.threads=1``, every batch):

- per cell: ``--epochs`` real epochs (every training batch, then validation), the last one
  kept; the best checkpoint's evaluation on the test windows and the readings' side
  evaluations (``eval_s``; a recalibration row's scoring, seconds, is left out); the process's
  peak resident memory (``ru_maxrss``: training and evaluation);
- per protocol: one planned row on every scenario of the test part with the constant-velocity
  predictor (``planning.workers=1``, the study's; the planner's default freeze rule).

Times are CPU seconds of the job's process (``epoch_s``, ``eval_s``, ``plan_<protocol>_s``; one
torch thread: its wall time when two jobs have the two cores to themselves), beside the wall
seconds measured and the 1-minute load average as each job ended (other work on the machine
stretches the wall times, not the CPU times). It projects from the CPU seconds each cell at the
model's own epochs (``epoch_s × epochs + eval_s``), its plannings
(the rows × protocols the study would plan: :func:`calibration.experiments.cells.remaining_work`
on an empty store) at the measured row times, and a seed of the stage in job-hours and in wall
time on two jobs (the seed's jobs in the pool's order, each slot taking the next when free),
with DSTIGCN and without. Rows of the datasets not measured in this call are kept from ``--out``;
``--cache DIR`` keeps each measurement there and reuses it (a run cut short resumes).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from calibration.core.config import compose_config, composing
from calibration.experiments.stages import pool_wall_s

#: The fidelity profile's stages the ZARA / UNIV stage runs: the paper cells, the shift rows.
STAGES = (0, 3)
PROTOCOLS = ("paper", "strict")
COLUMNS = [
    "dataset", "architecture", "loss", "epoch_s", "epoch_wall_s", "first_epoch_s",
    "train_batches", "eval_s", "epochs", "train_job_h", "plan_paper_s", "plan_strict_s",
    "plan_paper_wall_s", "plan_strict_wall_s", "plannings", "plan_job_h", "job_h",
    "wall_h_2_jobs", "peak_rss_mib", "load",
]  # fmt: skip


def clocks() -> tuple[float, float]:
    """(wall, this process's CPU) seconds now."""
    return time.perf_counter(), time.process_time()


def since(start: tuple[float, float]) -> tuple[float, float]:
    """(wall, CPU) seconds since ``start`` (:func:`clocks`)."""
    return tuple(now - then for now, then in zip(clocks(), start, strict=True))


def tmp_paths(root: str) -> list[str]:
    """Overrides that keep a measurement's runs, checkpoints and store under ``root``."""
    return [f"paths.runs_dir={root}", f"paths.tracking_uri=sqlite:///{root}/mlflow.db"]


def stage_cells(dataset: str) -> list[tuple[int, list[str]]]:
    """``(stage, one-cell overrides)`` of the stage on ``dataset`` (seed 0), in the pool's order."""
    from calibration.experiments.stages import cells_of, profile_file

    stages = profile_file("fidelity")["reproduce"]["stages"]
    out = []
    for number in STAGES:
        for sweep in stages[number]:
            cells = cells_of([o for o in sweep if not o.startswith("data=")])
            out += [(number + 1, [*cell, f"data={dataset}", "seed=0"]) for cell in cells]
    return out


def cell_config(overrides: list[str], root: str, *more: str):
    return compose_config("study", [*overrides, "profile=fidelity", *tmp_paths(root), *more])


def time_cell(overrides: list[str], epochs: int, root: str) -> dict:
    """One cell's epochs and evaluation, timed (this process)."""
    from lightning.pytorch.callbacks import Callback

    from calibration.experiments.cells import evaluation_config, side_readings
    from calibration.forecasting.fitting import train
    from calibration.forecasting.scorecard import evaluate

    class EpochClock(Callback):
        """(wall, CPU) seconds of each epoch: its training batches, then validation."""

        seconds: list = []

        def on_train_epoch_start(self, trainer, pl_module) -> None:
            self.start = clocks()

        def on_train_epoch_end(self, trainer, pl_module) -> None:
            self.seconds = [*self.seconds, since(self.start)]
            self.batches = trainer.num_training_batches

    # a barely trained model is not judged: its cost is what is measured
    cfg = cell_config(
        overrides, root, f"profile.max_epochs={epochs}", "divergence.max_ade_ratio=1e9"
    )
    clock = EpochClock()
    trained = train(cfg, callbacks=[clock])
    start = clocks()
    evaluate(evaluation_config(cfg, trained["ckpt_best"]))
    side_readings(cfg, cfg.paths.tracking_uri, trained["run_id"])
    (epoch_wall, epoch_cpu), (eval_wall, eval_cpu) = clock.seconds[-1], since(start)
    return {
        "epoch_s": epoch_cpu,
        "epoch_wall_s": epoch_wall,
        "first_epoch_s": clock.seconds[0][1],
        "train_batches": clock.batches,
        "eval_s": eval_cpu,
        "eval_wall_s": eval_wall,
        "load": os.getloadavg()[0],
    }


def time_plan(dataset: str, protocol: str, root: str) -> dict:
    """One constant-velocity row of ``dataset`` under ``protocol``, timed (this process)."""
    from calibration.planning.closed_loop import plan

    cfg = compose_config(
        "plan",
        [
            f"data={dataset}",
            "predictor=constant_velocity",
            f"planning.sim.protocol={protocol}",
            "planning.workers=1",
            f"out_dir={root}/plan-{dataset}-{protocol}",
            *tmp_paths(root),
        ],
    )
    start = clocks()
    plan(cfg)
    wall, cpu = since(start)
    return {"row_s": cpu, "row_wall_s": wall, "load": os.getloadavg()[0]}


def run_pair(jobs: list[list[str]], root: str, cache: Path | None, slots: int = 2) -> list[dict]:
    """Run each job (this script's ``--time-*`` arguments, ``root`` inserted after the first) in
    its own process, ``slots`` at a time; each result is the job's last stdout line (JSON) with
    ``peak_rss_mib`` of the process. With ``cache``, a job measured before (its arguments'
    file there) is not run again, and each new result is written there."""
    from hashlib import sha1

    def cached(job: list[str]) -> Path | None:
        return cache / f"{sha1(' '.join(job).encode()).hexdigest()[:16]}.json" if cache else None

    results = [
        json.loads(cached(j).read_text()) if cached(j) and cached(j).is_file() else None
        for j in jobs
    ]
    queue = [(i, job) for i, job in enumerate(jobs) if results[i] is None]
    running, logs = {}, tempfile.mkdtemp(prefix="stage_cost_")
    while queue or running:
        while queue and len(running) < slots:
            i, job = queue.pop(0)
            log = Path(logs) / f"{i}.log"
            with log.open("w") as out:
                cmd = [sys.executable, __file__, job[0], root, *job[1:]]
                proc = subprocess.Popen(cmd, stdout=out, stderr=out)
            running[proc.pid] = (i, job, log)
            print(f"started {' '.join(job)}", flush=True)
        pid, status, usage = os.wait4(-1, 0)
        if pid not in running:
            continue
        i, job, log = running.pop(pid)
        lines = log.read_text().splitlines()
        if status != 0 or not lines:
            raise RuntimeError(f"{' '.join(job)} failed; its log: {log}")
        results[i] = json.loads(lines[-1]) | {"peak_rss_mib": usage.ru_maxrss / 1024}
        if cache:
            cache.mkdir(parents=True, exist_ok=True)
            cached(job).write_text(json.dumps(results[i] | {"job": job}))
        print(f"{' '.join(job)}: {results[i]}", flush=True)
    return results


def stage_jobs(dataset: str, root: str) -> list[tuple[int, list[str], str, list[str]]]:
    """``(stage, overrides, cell key, its new work items)`` of each job of a seed of the stage
    on an empty store (:func:`calibration.experiments.cells.remaining_work`), each item counted
    in the first job that does it (a shift row's job does not train its cell again)."""
    from calibration.experiments.cells import remaining_work
    from calibration.forecasting.fitting import cell_key

    seen, jobs = set(), []
    with composing():
        for stage, overrides in stage_cells(dataset):
            cfg = cell_config(overrides, root)
            key = cell_key(cfg)
            items = [item for item in remaining_work(cfg) if (key, item) not in seen]
            seen |= {(key, item) for item in items}
            jobs.append((stage, overrides, key, items))
    return jobs


def option(overrides: list[str], key: str) -> str:
    return next(o.split("=", 1)[1] for o in overrides if o.startswith(f"{key}="))


def dataset_rows(dataset: str, epochs: int, cache: Path | None) -> list[dict]:
    """Measure ``dataset``'s cells and rows; one CSV row per cell, then the seed's."""
    from calibration.forecasting.fitting import cell_epochs, training_settings

    root = tempfile.mkdtemp(prefix=f"stage_cost_{dataset}_")
    jobs = stage_jobs(dataset, root)
    trained = [(overrides, key) for _, overrides, key, items in jobs if "train" in items]
    plan_jobs = [["--time-plan", dataset, protocol] for protocol in PROTOCOLS]
    cell_jobs = [["--time-cell", str(epochs), *o] for o, _ in trained]
    measured = run_pair(
        plan_jobs + cell_jobs, root, cache
    )  # planning first: the last may run alone
    planned = list(zip(PROTOCOLS, measured[: len(PROTOCOLS)], strict=True))
    plan_s = {p: m["row_s"] for p, m in planned}
    plan_wall = {f"plan_{p}_wall_s": m["row_wall_s"] for p, m in planned}
    plan_rss = max(m["peak_rss_mib"] for _, m in planned)
    rows, by_key = [], {}
    for (overrides, key), m in zip(trained, measured[len(PROTOCOLS) :], strict=True):
        cfg = cell_config(overrides, root)
        n_epochs = cell_epochs(cfg, training_settings(cfg)["epochs"])[0]
        plannings = [i for _, _, k, items in jobs if k == key for i in items if i != "train"]
        plan_h = sum(plan_s[i.split("/")[1]] for i in plannings) / 3600
        train_h = (m["epoch_s"] * n_epochs + m["eval_s"]) / 3600
        by_key[key] = option(overrides, "model")
        rows.append(
            {
                "dataset": dataset,
                "architecture": by_key[key],
                "loss": option(overrides, "loss"),
                **{k: m[k] for k in ("epoch_s", "epoch_wall_s", "first_epoch_s")},
                **{k: m[k] for k in ("train_batches", "eval_s")},
                "epochs": n_epochs,
                "train_job_h": train_h,
                "plan_paper_s": plan_s["paper"],
                "plan_strict_s": plan_s["strict"],
                **plan_wall,
                "plannings": len(plannings),
                "plan_job_h": plan_h,
                "job_h": train_h + plan_h,
                "peak_rss_mib": max(m["peak_rss_mib"], plan_rss),
                "load": m["load"],
            }
        )
    cost = {r["architecture"] + "/" + r["loss"]: r for r in rows}

    def job_s(overrides: list[str], items: list[str]) -> float:
        cell = cost[f"{option(overrides, 'model')}/{option(overrides, 'loss')}"]
        planning = sum(plan_s[i.split("/")[1]] for i in items if i != "train")
        return planning + ("train" in items) * cell["train_job_h"] * 3600

    seeds = []
    for label, keep in (("all", lambda arch: True), ("without dstigcn", lambda a: a != "dstigcn")):
        mine = [(o, items) for _, o, _, items in jobs if keep(option(o, "model"))]
        cells = [r for r in rows if keep(r["architecture"])]
        seeds.append(
            {
                "dataset": dataset,
                "architecture": "seed",
                "loss": label,
                "plan_paper_s": plan_s["paper"],
                "plan_strict_s": plan_s["strict"],
                **plan_wall,
                **{k: sum(r[k] for r in cells) for k in ("train_job_h", "plannings")},
                **{k: sum(r[k] for r in cells) for k in ("plan_job_h", "job_h")},
                "wall_h_2_jobs": pool_wall_s([job_s(o, items) for o, items in mine], 2) / 3600,
                "peak_rss_mib": max(r["peak_rss_mib"] for r in cells),
            }
        )
    return rows + seeds


def main() -> None:
    if sys.argv[1:2] == ["--time-cell"]:
        root, epochs, *overrides = sys.argv[2:]
        print(json.dumps(time_cell(overrides, int(epochs), root)))
        return
    if sys.argv[1:2] == ["--time-plan"]:
        root, dataset, protocol = sys.argv[2:5]
        print(json.dumps(time_plan(dataset, protocol, root)))
        return
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--datasets", nargs="+", default=["zara", "univ"])
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("docs/tables/stage_cost.csv"))
    parser.add_argument("--cache", type=Path, help="keep each measurement here; reuse it")
    args = parser.parse_args()
    rows = [r for d in args.datasets for r in dataset_rows(d, args.epochs, args.cache)]
    table = pd.DataFrame(rows, columns=COLUMNS)
    if args.out.is_file():
        kept = pd.read_csv(args.out)
        table = pd.concat([kept[~kept["dataset"].isin(args.datasets)], table])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out, index=False, float_format="%.4g")
    print(table.to_string(index=False))


if __name__ == "__main__":
    main()
