"""MPC speed: per-control-step time with Parameters (DPP) vs a problem rebuilt every step,
and whole-dataset planning under each protocol (episodes per second per core); optionally the
turn-rate-bound study and the protocol's choices one at a time, on real scenarios.

    python benchmarks/bench_mpc.py                 # solve times; dataset part if CALIBRATION_DATA
    python benchmarks/bench_mpc.py --omega-study   # ±0.2 vs ±2 rad/s on eth (CV predictor)
    python benchmarks/bench_mpc.py --choices       # each protocol choice alone (CV predictor)

Targets: ≤ 15 ms median per control step at 10 pedestrians on one core, ≥ 4× faster than
rebuilding the problem each step; planning ≤ 30 % of a study's wall time (size the profile's
``plan_max_scenarios`` from the episodes/s printed here). Timings never gate a test.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core per process

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from calibration.planning import config as planning_config  # noqa: E402
from calibration.planning.config import PlannerConfig, SimConfig  # noqa: E402
from calibration.planning.geometry import rollout  # noqa: E402
from calibration.planning.metrics import summarise  # noqa: E402
from calibration.planning.mpc import MPC  # noqa: E402
from calibration.planning.predictors import ConstantVelocityPredictor, PredictorSpec  # noqa: E402
from calibration.planning.runner import run_dataset  # noqa: E402

TARGET_MEDIAN_MS, TARGET_SPEEDUP = 15.0, 4.0


def _crowd(n: int, steps: int, seed: int) -> np.ndarray:
    """``[steps + 8, n, 2]``: pedestrians walking straight at 0.5–1.5 m/s across a 20 m corridor."""
    rng = np.random.default_rng(seed)
    start = np.column_stack([rng.uniform(2, 18, n), rng.uniform(-4, 4, n)])
    heading = rng.uniform(0, 2 * np.pi, n)
    velocity = rng.uniform(0.5, 1.5, (n, 1)) * np.column_stack([np.cos(heading), np.sin(heading)])
    t = np.arange(-7, steps + 1)[:, None, None] * 0.4
    return start + t * velocity


def _timed_plan(mpc: MPC, args: tuple):
    """``(plan, wall ms, CPU ms of this thread)`` of one control step."""
    wall, cpu = time.perf_counter(), time.thread_time()
    plan = mpc.plan(*args)
    return plan, 1e3 * (time.perf_counter() - wall), 1e3 * (time.thread_time() - cpu)


def _closed_loop(n: int, steps: int, cfg: PlannerConfig, seed: int = 0):
    """Drive through a crowd of ``n`` (all in the MPC's slots): per-step inputs, wall and CPU
    ms, mean convex solves per step."""
    crowd = _crowd(n, steps, seed)
    predictor, mpc = ConstantVelocityPredictor(), MPC(cfg, n)
    state, goal = np.zeros(3), np.array([20.0, 0.0])
    previous = np.tile([cfg.v_start, 0.0], (cfg.horizon, 1))
    inputs, wall, cpu, solves = [], [], [], []
    for k in range(steps):
        obs = crowd[k : k + 8].transpose(1, 0, 2)
        mean, cov = predictor.predict(obs)
        inputs.append((state, goal, obs[:, -1], mean, cov, previous))
        plan, w, c = _timed_plan(mpc, inputs[-1])
        wall.append(w)
        cpu.append(c)
        solves.append(plan.solves)
        state, previous = rollout(state, plan.controls[:1], cfg.dt)[1], plan.controls
        if np.linalg.norm(state[:2] - goal) < 0.3:
            break
    # the first step also compiles: leave it out
    return inputs, np.array(wall[1:]), np.array(cpu[1:]), float(np.mean(solves))


def _rebuilt(inputs: list, cfg: PlannerConfig) -> tuple[np.ndarray, np.ndarray]:
    """Wall and CPU ms of each step when the MPC is constructed and compiled afresh for it."""
    times = [_timed_plan(MPC(cfg, len(args[3])), args)[1:] for args in inputs]
    wall, cpu = np.array(times).T
    return wall, cpu


def bench_solves(sizes: list[int], steps: int, rebuild_steps: int) -> None:
    print("per control step (≤ 3 SCP iterations, Clarabel, 1 thread); wall ms, CPU ms in ()")
    print(
        f"{'peds':>4} {'md cost':>9} {'DPP median':>16} {'DPP p95':>16} "
        f"{'rebuild median':>16} {'speed-up':>9} {'solves':>6}"
    )
    for n in sizes:
        for md_cost in ("majorise", "linearise"):
            cfg = PlannerConfig(md_cost=md_cost)
            inputs, wall, cpu, solves = _closed_loop(n, steps, cfg)
            r_wall, r_cpu = _rebuilt(inputs[1 : 1 + rebuild_steps], cfg)
            print(
                f"{n:>4} {md_cost:>9} {np.median(wall):>7.1f} ({np.median(cpu):>5.1f}) "
                f"{np.percentile(wall, 95):>7.1f} ({np.percentile(cpu, 95):>5.1f}) "
                f"{np.median(r_wall):>7.1f} ({np.median(r_cpu):>5.1f}) "
                f"{np.median(r_cpu) / np.median(cpu):>8.1f}x {solves:>6.1f}"
            )
    print(
        f"targets: ≤ {TARGET_MEDIAN_MS:.0f} ms median at 10 pedestrians; "
        f"≥ {TARGET_SPEEDUP:.0f}× faster than rebuilding (speed-up on CPU time)"
    )


CUT = 0.7  # the in-distribution split's temporal cut


def _rates(s: dict) -> str:
    return (
        f"SR/CR/TR {s['plan/success_rate']:.2f}/{s['plan/collision_rate']:.2f}/"
        f"{s['plan/timeout_rate']:.2f}"
    )


def bench_dataset(
    data_dir: str, dataset: str, workers: list[int], checkpoint: str | None = None
) -> None:
    spec = PredictorSpec("checkpoint", checkpoint) if checkpoint else PredictorSpec()
    print(f"\nwhole-dataset planning, {dataset}, {checkpoint or 'constant-velocity predictor'}")
    for protocol in planning_config.PROTOCOLS:
        for w in workers:
            started, cpu = time.perf_counter(), time.process_time()
            episodes = run_dataset(
                dataset,
                data_dir,
                CUT,
                spec,
                sim_cfg=SimConfig(protocol),
                workers=w,
                progress=False,
            )
            wall, cpu = time.perf_counter() - started, time.process_time() - cpu
            s = summarise(episodes)
            per_cpu = f", {len(episodes) / cpu:5.2f} per CPU-second" if w == 1 else ""
            print(
                f"  {protocol:>6} {w} worker(s): {wall:6.1f} s for {len(episodes)} episodes, "
                f"{len(episodes) / wall:5.2f} episodes/s, {len(episodes) / wall / w:5.2f} per "
                f"core{per_cpu} ({episodes['steps'].sum() / wall / w:4.0f} steps/s per core; "
                f"median step {s['plan/median_solve_ms']:.1f} ms; {_rates(s)})"
            )


def omega_study(data_dir: str, dataset: str, workers: int | None) -> None:
    print(f"\nturn-rate bound on {dataset} (constant-velocity predictor, protocol paper)")
    print(
        f"{'omega':>9} {'SR':>5} {'CR':>5} {'TR':>5} {'short of goal (timeouts)':>25} "
        f"{'path (succ.)':>13} {'time (succ.)':>13}"
    )
    for bound in (0.2, 2.0):
        cfg = PlannerConfig(omega_min=-bound, omega_max=bound)
        episodes = run_dataset(
            dataset, data_dir, CUT, PredictorSpec(), cfg, workers=workers, progress=False
        )
        s = summarise(episodes)
        timeouts = episodes[episodes["outcome"] == "timeout"]["goal_distance_m"]
        short = f"{timeouts.mean():.2f} m (n={len(timeouts)})" if len(timeouts) else "-"
        print(
            f"±{bound:<8} {s['plan/success_rate']:>5.2f} {s['plan/collision_rate']:>5.2f} "
            f"{s['plan/timeout_rate']:>5.2f} {short:>25} "
            f"{s['plan/path_length_m_mean']:>11.1f} m {s['plan/nav_time_s_mean']:>11.1f} s"
        )


def choices_study(data_dir: str, datasets: list[str]) -> None:
    """SR / CR / TR with each of the paper protocol's two choices alone (one process: the two
    mixed protocols exist only here)."""
    planning_config.PROTOCOLS.update(
        {"frames+window": (False, False), "continuous+replay": (True, True)}
    )
    order = ("strict", "frames+window", "continuous+replay", "paper")
    print("\nprotocol choices one at a time (constant-velocity predictor, 1 process)")
    print(f"{'dataset':>8} " + " ".join(f"{name:>20}" for name in order))
    for dataset in datasets:
        shown = []
        for protocol in order:
            episodes = run_dataset(
                dataset,
                data_dir,
                CUT,
                PredictorSpec(),
                sim_cfg=SimConfig(protocol),
                workers=1,
                progress=False,
            )
            s = summarise(episodes)
            shown.append(
                f"{s['plan/success_rate']:.2f}/{s['plan/collision_rate']:.2f}/"
                f"{s['plan/timeout_rate']:.2f}"
            )
        print(f"{dataset:>8} " + " ".join(f"{x:>20}" for x in shown))
    print("(SR/CR/TR; frames = frame-only collision checks, replay = past the window)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 10, 20])
    parser.add_argument("--steps", type=int, default=30, help="closed-loop steps per size")
    parser.add_argument("--rebuild-steps", type=int, default=10)
    parser.add_argument("--dataset", default="eth")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--checkpoint", help="plan the dataset with this predictor instead")
    parser.add_argument("--omega-study", action="store_true")
    parser.add_argument("--choices", nargs="*", metavar="DATASET", help="default: eth hotel")
    args = parser.parse_args()
    data_dir = os.environ.get("CALIBRATION_DATA")
    if (args.omega_study or args.choices is not None) and not data_dir:
        raise SystemExit("--omega-study / --choices need CALIBRATION_DATA (the ETH/UCY folder).")
    if args.omega_study:
        omega_study(data_dir, args.dataset, max(args.workers))
        return
    if args.choices is not None:
        choices_study(data_dir, args.choices or ["eth", "hotel"])
        return
    bench_solves(args.sizes, args.steps, args.rebuild_steps)
    if data_dir:
        bench_dataset(data_dir, args.dataset, args.workers, args.checkpoint)
    else:
        print("\n(dataset part skipped: set CALIBRATION_DATA to the ETH/UCY folder)")


if __name__ == "__main__":
    main()
