"""Planner time per iteration on each rollout backend (MuJoCo's C engine vs MJX).

For each task, backend and planner it reports the first ``plan`` call's wall time
(compilation included: what a user waits for) and, after that, the median wall and
process CPU time of a plan of T iterations divided by T. On a shared machine the CPU time
shows the work done whatever the other processes take: CPU time above wall time means
the process ran on several cores at once. Vmapped MJX rollouts of the contact-rich cube
deadlock XLA's CPU runtime, so that pair is not run on a CPU (a row says so). The SBNC
planner is timed when ``sbnc.planners.sbnc`` imports, and skipped otherwise.

Targets: on a CPU the C backend is >= 2.5x faster than MJX on the crane, and the
cube's first plan, compilation included, takes under 30 s.

Example:
    python benchmarks/bench_backends.py --tasks crane cube --json bench_backends.json
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import time

import jax
from common import host_metadata

from sbnc.backends import CBackend, MJXBackend
from sbnc.io.files import write_json
from sbnc.planners import make_planner
from sbnc.tasks import get_task

PLANNERS = ("mppi", "sbnc")
BACKENDS = ("c", "mjx")
CRANE_SPEEDUP_TARGET = 2.5
CUBE_FIRST_PLAN_TARGET_S = 30.0


def skip_reason(task_name: str, backend_name: str, planner_name: str) -> str | None:
    """Why a combination is not run, or None to run it."""
    if task_name == "cube" and backend_name == "mjx" and jax.default_backend() == "cpu":
        return "not run: vmapped MJX rollouts of the cube deadlock XLA's CPU runtime"
    if planner_name == "sbnc":
        try:
            importlib.import_module("sbnc.planners.sbnc")
        except Exception as err:  # any failure to import means there is nothing to time
            return f"not run: sbnc.planners.sbnc does not import ({type(err).__name__})"
    return None


def bench(
    task_name: str,
    backend_name: str,
    planner_name: str,
    samples: int | None,
    states: int,
    iterations: int,
    repeats: int,
    threads: int,
) -> dict:
    """Time one (task, backend, planner); returns a result row."""
    row = dict(task=task_name, backend=backend_name, planner=planner_name)
    reason = skip_reason(task_name, backend_name, planner_name)
    if reason is not None:
        return {**row, "skipped": reason}
    task = get_task(task_name)
    backend = CBackend(threads=threads) if backend_name == "c" else MJXBackend()
    overrides = {} if samples is None else {"num_samples": samples}
    planner = make_planner(planner_name, task_name, **overrides)
    s0 = task.sample_initial_states(jax.random.PRNGKey(0), states)
    keys = jax.random.split(jax.random.PRNGKey(1), repeats + 1)

    def run(key: jax.Array) -> jax.Array:
        return planner.plan(task, s0, key=key, iterations=iterations, backend=backend).cost

    start = time.perf_counter()
    jax.block_until_ready(run(keys[0]))
    first = time.perf_counter() - start
    walls, cpus = [], []
    for key in keys[1:]:
        start, cpu_start = time.perf_counter(), time.process_time()
        jax.block_until_ready(run(key))
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - cpu_start)
    per_iteration = statistics.median(walls) / iterations
    steps = states * (planner.num_samples + 1) * task.horizon_steps
    return {
        **row,
        "samples": planner.num_samples,
        "states": states,
        "first_plan_s": first,
        "iteration_s": per_iteration,
        "iteration_cpu_s": statistics.median(cpus) / iterations,
        "steps_per_s": steps / per_iteration,
    }


def verdicts(rows: list[dict]) -> list[str]:
    """The targets, checked on the rows that were run."""
    by_key = {(r["task"], r["backend"], r["planner"]): r for r in rows if "skipped" not in r}
    lines = []
    for planner in PLANNERS:
        c, mjx = by_key.get(("crane", "c", planner)), by_key.get(("crane", "mjx", planner))
        if c and mjx:
            speedup = mjx["iteration_s"] / c["iteration_s"]
            ok = "met" if speedup >= CRANE_SPEEDUP_TARGET else "MISSED"
            lines.append(
                f"crane {planner}: C is {speedup:.2f}x faster per iteration than MJX "
                f"(target >= {CRANE_SPEEDUP_TARGET}x: {ok})"
            )
        cube = by_key.get(("cube", "c", planner))
        if cube:
            ok = "met" if cube["first_plan_s"] < CUBE_FIRST_PLAN_TARGET_S else "MISSED"
            lines.append(
                f"cube {planner}: first plan {cube['first_plan_s']:.1f} s with C "
                f"(target < {CUBE_FIRST_PLAN_TARGET_S:.0f} s: {ok})"
            )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=["crane", "cube"],
        choices=["crane", "cube", "pendulum", "point_mass"],
    )
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    parser.add_argument(
        "--planners", nargs="+", default=list(PLANNERS), help="planner names (default: mppi sbnc)"
    )
    parser.add_argument(
        "--samples", type=int, default=None, help="N per iteration (default: the task's tuned N)"
    )
    parser.add_argument(
        "--states", type=int, default=1, help="initial states planned in one vmapped call"
    )
    parser.add_argument("--iterations", type=int, default=10, help="iterations per timed plan")
    parser.add_argument("--repeats", type=int, default=5, help="timed plans after the first")
    parser.add_argument(
        "--threads", type=int, default=os.cpu_count() or 1, help="worker threads of the C backend"
    )
    parser.add_argument("--json", default=None, help="write the rows and metadata here")
    args = parser.parse_args()

    meta = host_metadata(
        threads=args.threads,
        iterations=args.iterations,
        repeats=args.repeats,
        states=args.states,
        load_average_start=os.getloadavg(),
    )
    print(json.dumps(meta))
    print(
        f"{'task':<6} {'backend':<7} {'planner':<7} {'N':>5} {'first plan s':>12} "
        f"{'ms/iter':>9} {'cpu ms/iter':>11} {'steps/s':>9}"
    )
    rows = []
    for task_name in args.tasks:
        for planner_name in args.planners:
            for backend_name in args.backends:
                row = bench(
                    task_name,
                    backend_name,
                    planner_name,
                    args.samples,
                    args.states,
                    args.iterations,
                    args.repeats,
                    args.threads,
                )
                rows.append(row)
                head = f"{task_name:<6} {backend_name:<7} {planner_name:<7}"
                if "skipped" in row:
                    print(f"{head} {row['skipped']}", flush=True)
                else:
                    print(
                        f"{head} {row['samples']:>5} {row['first_plan_s']:>12.1f} "
                        f"{1e3 * row['iteration_s']:>9.1f} "
                        f"{1e3 * row['iteration_cpu_s']:>11.1f} {row['steps_per_s']:>9.3g}",
                        flush=True,
                    )
    meta["load_average_end"] = os.getloadavg()
    checks = verdicts(rows)
    print("\n".join(checks))
    print(
        f"load average (1, 5, 15 min): start {meta['load_average_start']}, "
        f"end {meta['load_average_end']}"
    )
    if args.json:
        write_json(args.json, dict(meta=meta, rows=rows, checks=checks))


if __name__ == "__main__":
    main()
