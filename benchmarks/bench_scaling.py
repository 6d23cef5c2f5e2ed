"""Planning throughput against device count: planned states per second on 1, 2, 4, 8 devices.

For each device count d (those of 1, 2, 4, 8 the host has, or ``--device-counts``), a batch
of initial states is planned with ``Planner.plan(..., devices=jax.local_devices()[:d])``,
which shards the batch over a mesh of the first d devices. Each count is timed after a
warm-up call (its compile) as the median of ``--repeats`` calls. Strong scaling (default)
plans the same ``--states`` states on every count; weak scaling plans ``--states`` per
device. Every state has its own key, so the first ``--states`` plans must not depend on d:
the largest difference of their best costs from the one-device run is reported.

On a CPU JAX sees one device; ``--host-devices N`` makes XLA split the host into N
devices for this run (a functional check: they share the same cores, so expect no speed-up).

Examples:
    python benchmarks/bench_scaling.py --task crane --states 4096 --iterations 50 --json s.json
    python benchmarks/bench_scaling.py --host-devices 4 --task point_mass --states 8 \\
        --iterations 3 --samples 8
"""

from __future__ import annotations

import argparse
import os
import statistics

import jax
import numpy as np
from common import first_call_then_repeats, host_metadata

from sbnc.backends import BACKEND_NAMES, default_backend, get_backend
from sbnc.io.files import write_json
from sbnc.planners import PLANNER_NAMES, make_planner
from sbnc.tasks import TASK_NAMES, get_task
from sbnc_cli.argtypes import positive_int


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="crane", choices=TASK_NAMES)
    parser.add_argument("--planner", default="sbnc", choices=PLANNER_NAMES)
    parser.add_argument(
        "--states",
        type=positive_int,
        default=1024,
        help="states per call (strong scaling) or per device (weak)",
    )
    parser.add_argument("--scaling", default="strong", choices=("strong", "weak"))
    parser.add_argument(
        "--iterations", type=positive_int, default=50, help="planner iterations T per state"
    )
    parser.add_argument(
        "--samples",
        type=positive_int,
        default=None,
        help="planner samples N (the task's tuned value if omitted)",
    )
    parser.add_argument(
        "--backend",
        default=None,
        choices=BACKEND_NAMES,
        help="rollout backend (the planners' default if omitted)",
    )
    parser.add_argument(
        "--device-counts",
        type=positive_int,
        nargs="+",
        default=None,
        help="device counts to time (default: 1, 2, 4, 8 as available)",
    )
    parser.add_argument(
        "--host-devices",
        type=positive_int,
        default=None,
        help="split the CPU into this many XLA devices (CPU runs only)",
    )
    parser.add_argument("--repeats", type=positive_int, default=3)
    parser.add_argument("--json", default=None, help="write the results and metadata here")
    args = parser.parse_args()

    if args.host_devices is not None:
        # XLA reads this when JAX first touches a device, which none of the imports do.
        flag = f"--xla_force_host_platform_device_count={args.host_devices}"
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flag}".strip()
    devices = jax.local_devices()
    if args.host_devices is not None and len(devices) < args.host_devices:
        parser.error(
            f"--host-devices {args.host_devices}: JAX sees {len(devices)} "
            f"{devices[0].platform} device(s); the flag splits only a CPU"
        )
    counts = args.device_counts or [d for d in (1, 2, 4, 8) if d <= len(devices)]
    if max(counts) > len(devices):
        parser.error(f"--device-counts {max(counts)} > the {len(devices)} local devices")

    task = get_task(args.task)
    overrides = {} if args.samples is None else {"num_samples": args.samples}
    planner = make_planner(args.planner, args.task, **overrides)
    backend = default_backend() if args.backend is None else get_backend(args.backend)
    most = args.states * (max(counts) if args.scaling == "weak" else 1)
    s0_all = task.sample_initial_states(jax.random.PRNGKey(0), most)
    keys_all = jax.random.split(jax.random.PRNGKey(1), most)

    rows, reference = [], None
    for count in counts:
        batch = args.states * (count if args.scaling == "weak" else 1)
        s0 = jax.tree.map(lambda a, batch=batch: a[:batch], s0_all)

        def plan(s0=s0, batch=batch, count=count):
            result = planner.plan(
                task,
                s0,
                keys=keys_all[:batch],
                iterations=args.iterations,
                backend=backend,
                devices=devices[:count],
            )
            return jax.block_until_ready(result)

        first_s, result, runs = first_call_then_repeats(plan, args.repeats)
        seconds = statistics.median(runs)
        costs = np.asarray(result.cost)[: args.states]
        if reference is None:
            reference = costs
        steps = batch * (planner.num_samples + 1) * task.horizon_steps * args.iterations
        rows.append(
            dict(
                devices=count,
                states=batch,
                seconds=seconds,
                first_call_s=first_s,
                planned_states_per_s=batch / seconds,
                sim_steps_per_s=steps / seconds,
                # Where the batch went: devices holding it, and each one's share.
                sharding=f"{len(result.cost.sharding.device_set)} x "
                f"{result.cost.sharding.shard_shape(result.cost.shape)}",
                max_abs_cost_diff_vs_first=float(np.max(np.abs(costs - reference))),
            )
        )
    base = rows[0]["planned_states_per_s"] / rows[0]["devices"]
    for row in rows:
        row["speedup"] = row["planned_states_per_s"] / rows[0]["planned_states_per_s"]
        row["efficiency"] = row["planned_states_per_s"] / (base * row["devices"])

    result = dict(
        task=args.task,
        planner=args.planner,
        backend=backend.name,
        scaling=args.scaling,
        iterations=args.iterations,
        samples=planner.num_samples,
        repeats=args.repeats,
        rows=rows,
        local_devices=len(devices),
        xla_flags=os.environ.get("XLA_FLAGS"),
        **host_metadata(),
    )
    print(
        f"{args.planner} on {args.task} ({backend.name}, {result['device']}, "
        f"{len(devices)} local devices): {args.scaling} scaling, T={args.iterations}, "
        f"N={planner.num_samples}"
    )
    print(
        f"{'devices':>7} {'states':>7} {'seconds':>9} {'states/s':>10} {'speedup':>8} "
        f"{'effic.':>7} {'first s':>8} {'max |dJ|':>9}  sharding"
    )
    for row in rows:
        print(
            f"{row['devices']:>7} {row['states']:>7} {row['seconds']:>9.3f} "
            f"{row['planned_states_per_s']:>10.4g} {row['speedup']:>8.2f} "
            f"{row['efficiency']:>7.2f} {row['first_call_s']:>8.1f} "
            f"{row['max_abs_cost_diff_vs_first']:>9.2g}  {row['sharding']}"
        )
    if args.json:
        write_json(args.json, result)


if __name__ == "__main__":
    main()
