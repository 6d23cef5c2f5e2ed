"""MPC real-time factor: the task's control period over the wall time of one replan.

One replan is what the closed loop (``sbnc.mpc.run_mpc``) runs every control step: init,
``iterations`` SBPC steps, and one control period on the executed model. A factor above 1
means the planner keeps up with the robot. ``--backend auto`` picks per task the faster
engine for one state's N + 1 sequences (``sbnc.backends.choose_backend``: timed on an
accelerator, cached; the C engine on a CPU) and reports why.

Example:
    python benchmarks/bench_mpc.py --tasks crane cube --planner sbnc --iterations 5 \\
        --repeats 5 --json bench_mpc.json
"""

from __future__ import annotations

import argparse

import jax
import numpy as np
from common import call_times, host_metadata

from sbnc.backends import choose_backend, get_backend
from sbnc.io.files import write_json
from sbnc.mpc import control_steps
from sbnc.planners import PLANNER_NAMES, make_planner
from sbnc.tasks import get_task
from sbnc_cli.argtypes import positive_int


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["crane"])
    parser.add_argument("--planner", default="sbnc", choices=PLANNER_NAMES)
    parser.add_argument("--iterations", type=positive_int, default=5)
    parser.add_argument("--samples", type=positive_int, default=None)
    parser.add_argument("--repeats", type=positive_int, default=5)
    parser.add_argument("--backend", default="auto", choices=("auto", "mjx", "warp", "c"))
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    rows = []
    for name in args.tasks:
        task = get_task(name)
        fields = {} if args.samples is None else {"num_samples": args.samples}
        planner = make_planner(args.planner, name, **fields)
        reason = "given"
        if args.backend == "auto":
            choice = choose_backend(task, 1, planner.num_samples + 1)
            backend, reason = get_backend(choice.name), choice.reason
        else:
            backend = get_backend(args.backend)
        one = jax.tree.map(lambda a: a[None], task.initial_state())
        params = jax.tree.map(lambda a: a[None], task.nominal_params())
        plans = task.nominal_controls()[None]
        keys = jax.random.split(jax.random.PRNGKey(0), 1)

        def replan(
            one=one, params=params, plans=plans, keys=keys, planner=planner, task=task, b=backend
        ):
            return control_steps(
                planner, task, b, args.iterations, params, params, one, one, plans, keys
            )

        jax.block_until_ready(replan())  # compile
        wall = float(np.median(call_times(replan, args.repeats)))
        period = task.steps_per_knot * task.dt
        row = dict(
            task=name,
            planner=args.planner,
            backend=backend.name,
            backend_reason=reason,
            iterations=args.iterations,
            samples=planner.num_samples,
            replan_ms=1e3 * wall,
            control_period_ms=1e3 * period,
            real_time_factor=period / wall,
        )
        rows.append(row)
        print(
            f"{name}: {args.planner} x {args.iterations} iterations, N = {planner.num_samples}, "
            f"{backend.name} ({reason}): replan {1e3 * wall:.1f} ms, control period "
            f"{1e3 * period:.0f} ms, "
            f"real-time factor {period / wall:.2f}",
            flush=True,
        )
    if args.json:
        write_json(args.json, dict(host_metadata(), command="bench_mpc", rows=rows))


if __name__ == "__main__":
    main()
