"""Per-iteration cost of every planner next to the raw batched rollout it is built on.

For each task and N it times (after compilation, median over repeats):
- ``rollout``: one jitted batched rollout of N + 1 sequences over the horizon, positions only
  (the limit);
- ``evaluate``: what every planner's iteration must do at least: sample N perturbations,
  clip, roll out N + 1 sequences with every field the cost reads, and cost them;
- each planner: a ``plan`` of T iterations (initialisation and the returned plan's cost
  re-simulation included), divided by T;
- with ``--loop``, each planner's ``NAME-loop``: its T iterations alone, ``plan``'s own
  jitted loop over a batch of one initialised state (no initialisation, no re-simulation,
  no progress callback), divided by T. It compiles that loop, so the plan's row after it
  then counts only the rest of the plan's compiles.
The ratio planner / rollout is the SBPC overhead (target <= 1.3).

Example:
    python benchmarks/bench_planners.py --tasks crane --samples 128 1024 --json bench.json
"""

from __future__ import annotations

import argparse
import json
import statistics

import jax
import jax.numpy as jnp
from common import first_call_then_repeats, host_metadata

from sbnc.backends import BACKEND_NAMES, get_backend
from sbnc.io.files import write_json
from sbnc.planners import PLANNER_NAMES, make_planner
from sbnc.planners.base import _steps as steps_of_plan
from sbnc.planners.sbpc import evaluate_candidates
from sbnc.tasks import get_task


def timed(fn, repeats: int) -> tuple[float, float]:
    """(first-call seconds, median seconds of ``repeats`` further calls) of ``fn()``."""
    first, _, runs = first_call_then_repeats(fn, repeats)
    return first, statistics.median(runs)


def iteration_loop(planner, task, backend, iterations: int):
    """``plan``'s iterations alone: its own jitted loop over one initialised state, no bar."""
    init = planner.init(task, None, jax.random.PRNGKey(0), backend=backend, iterations=iterations)
    batch = jax.tree.map(lambda a: a[None], init)
    start = jnp.asarray(0, jnp.int32)
    return lambda: steps_of_plan(planner, iterations, None, batch, start)[1]


def bench_task(
    task_name: str,
    samples: int,
    planners: list[str],
    iterations: int,
    repeats: int,
    backend_name: str,
    loop: bool = False,
) -> list[dict]:
    task = get_task(task_name)
    backend = get_backend(backend_name)
    steps = (samples + 1) * task.horizon_steps
    controls = jnp.broadcast_to(
        task.knots_to_controls(task.nominal_controls()), (samples + 1, task.horizon_steps, task.nu)
    )
    rollout = jax.jit(
        lambda c: backend.rollout(task, task.nominal_params(), task.initial_state(), c).qpos
    )
    compile_s, rollout_s = timed(lambda: rollout(controls), repeats)
    rows = [
        dict(
            task=task_name,
            backend=backend_name,
            samples=samples,
            planner="rollout",
            compile_s=compile_s,
            iteration_s=rollout_s,
            steps_per_s=steps / rollout_s,
            ratio=1.0,
        )
    ]
    state = make_planner("mppi", task_name, num_samples=samples).init(
        task, None, jax.random.PRNGKey(0), backend=backend
    )
    evaluate = jax.jit(lambda st: evaluate_candidates(st, st.x, st.noise_level, st.key, samples)[1])
    compile_s, evaluate_s = timed(lambda: evaluate(state), repeats)
    rows.append(
        dict(
            rows[0],
            planner="evaluate",
            compile_s=compile_s,
            iteration_s=evaluate_s,
            steps_per_s=steps / evaluate_s,
            ratio=evaluate_s / rollout_s,
        )
    )
    for name in planners:
        planner = make_planner(name, task_name, num_samples=samples)
        keys = iter(jax.random.split(jax.random.PRNGKey(0), repeats + 1))

        def run(planner=planner, keys=keys):
            return planner.plan(task, key=next(keys), iterations=iterations, backend=backend).cost

        timings = []
        if loop:
            loop_run = iteration_loop(planner, task, backend, iterations)
            timings.append((f"{name}-loop", timed(loop_run, repeats)))
        timings.append((name, timed(run, repeats)))
        for row_name, (first, total) in timings:
            per_iter = total / iterations
            rows.append(
                dict(
                    task=task_name,
                    backend=backend_name,
                    samples=samples,
                    planner=row_name,
                    compile_s=first - total,
                    iteration_s=per_iter,
                    steps_per_s=steps / per_iter,
                    ratio=per_iter / rollout_s,
                )
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["crane"])
    parser.add_argument("--samples", nargs="+", type=int, default=[128, 1024])
    parser.add_argument("--planners", nargs="+", default=list(PLANNER_NAMES), choices=PLANNER_NAMES)
    parser.add_argument("--iterations", type=int, default=10, help="iterations per timed plan")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--backend", default="mjx", choices=BACKEND_NAMES)
    parser.add_argument(
        "--loop", action="store_true", help="also time each planner's iterations alone"
    )
    parser.add_argument("--json", default=None, help="write the rows and metadata here")
    args = parser.parse_args()

    meta = host_metadata(iterations=args.iterations, repeats=args.repeats, loop=args.loop)
    print(json.dumps(meta))
    print(
        f"{'task':<8} {'N':>5} {'planner':<10} {'compile s':>9} {'ms/iter':>9} "
        f"{'steps/s':>10} {'x rollout':>9}"
    )
    rows = []
    for task_name in args.tasks:
        for n in args.samples:
            for row in bench_task(
                task_name, n, args.planners, args.iterations, args.repeats, args.backend, args.loop
            ):
                rows.append(row)
                print(
                    f"{row['task']:<8} {row['samples']:>5} {row['planner']:<10} "
                    f"{row['compile_s']:>9.1f} {1e3 * row['iteration_s']:>9.2f} "
                    f"{row['steps_per_s']:>10.3g} {row['ratio']:>9.2f}",
                    flush=True,
                )
    if args.json:
        write_json(args.json, dict(meta=meta, rows=rows))


if __name__ == "__main__":
    main()
