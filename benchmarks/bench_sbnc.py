"""Wall-clock of a T-step SBNC plan next to a T-step MPPI plan (equal N, horizon, T).

Both planners spend the same SBPC steps, i.e. the same rollouts, so the ratio
SBNC / MPPI is the cost of the tree search itself (selection, expansion, backup and the
tree's memory traffic). Each (task, batch) pair is compiled ahead of time, so compile
time is reported apart from the run time (median over repeats).

Example:
    python benchmarks/bench_sbnc.py --task crane --batch 1 16 --iterations 20 --json out.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import jax
from common import call_times, host_metadata

from sbnc.backends import BACKEND_NAMES, get_backend
from sbnc.io.files import write_json
from sbnc.planners import make_planner
from sbnc.tasks import TASK_NAMES, get_task

PLANNERS = ("mppi", "sbnc")


def bench(
    task_name: str,
    batch: int,
    iterations: int,
    samples: int | None,
    repeats: int,
    backend_name: str,
) -> list[dict]:
    """Compile and time both planners on one task and batch size; one row per planner."""
    task = get_task(task_name)
    backend = get_backend(backend_name)
    s0 = task.sample_initial_states(jax.random.PRNGKey(0), batch)
    keys = jax.random.split(jax.random.PRNGKey(1), batch)
    rows = []
    for name in PLANNERS:
        overrides = {} if samples is None else {"num_samples": samples}
        planner = make_planner(name, task_name, **overrides)

        def run(s0, keys, planner=planner):
            result = planner.plan(task, s0, keys=keys, iterations=iterations, backend=backend)
            return result.cost, result.cost_history

        start = time.perf_counter()
        compiled = jax.jit(run).lower(s0, keys).compile()
        compile_s = time.perf_counter() - start
        # One untimed warm-up call, which also gives the plan's costs.
        best = jax.block_until_ready(compiled(s0, keys))[0]
        times = call_times(lambda compiled=compiled: compiled(s0, keys), repeats)
        run_s = statistics.median(times)
        rows.append(
            dict(
                task=task_name,
                backend=backend.name,
                batch=batch,
                planner=name,
                samples=planner.num_samples,
                horizon_steps=task.horizon_steps,
                iterations=iterations,
                compile_s=compile_s,
                run_s=run_s,
                ms_per_iteration=1e3 * run_s / iterations,
                runs_s=times,
                mean_cost=float(best.mean()),
            )
        )
    for row in rows:
        row["vs_mppi"] = row["run_s"] / rows[0]["run_s"]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--task",
        nargs="+",
        default=["crane"],
        choices=TASK_NAMES,
        help="tasks to time (never the cube with MJX on a CPU: it deadlocks)",
    )
    parser.add_argument(
        "--batch",
        nargs="+",
        type=int,
        default=[1, 256],
        help="numbers of initial states planned in one call",
    )
    parser.add_argument("--iterations", type=int, default=100, help="T, SBPC steps per plan")
    parser.add_argument(
        "--samples",
        type=int,
        default=None,
        help="N for both planners (default: the task's tuned N)",
    )
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per planner")
    parser.add_argument("--backend", default="auto", choices=BACKEND_NAMES)
    parser.add_argument("--json", default=None, help="write the rows and metadata here")
    args = parser.parse_args()

    meta = host_metadata(repeats=args.repeats)
    print(json.dumps(meta))
    print(
        f"{'task':<7} {'backend':<7} {'batch':>5} {'planner':<7} {'N':>4} {'T':>4} "
        f"{'compile s':>9} {'run s':>8} {'ms/iter':>8} {'x mppi':>6}"
    )
    rows = []
    for task_name in args.task:
        for batch in args.batch:
            for row in bench(
                task_name, batch, args.iterations, args.samples, args.repeats, args.backend
            ):
                rows.append(row)
                print(
                    f"{row['task']:<7} {row['backend']:<7} {row['batch']:>5} "
                    f"{row['planner']:<7} {row['samples']:>4} {row['iterations']:>4} "
                    f"{row['compile_s']:>9.2f} {row['run_s']:>8.3f} "
                    f"{row['ms_per_iteration']:>8.2f} {row['vs_mppi']:>6.2f}",
                    flush=True,
                )
    if args.json:
        write_json(args.json, dict(meta=meta, rows=rows))


if __name__ == "__main__":
    main()
