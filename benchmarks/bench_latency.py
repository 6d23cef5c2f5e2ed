"""Per-physics-step latency of the MJX rollout and of one SBPC iteration, and what cuts it.

For each task, N (sequences per state besides the iterate) and batch of states B it times
the raw rollout of B x (N + 1) sequences and one MPPI iteration (the same rollout plus
sampling and the update) and reports ms per physics step and simulated steps per second.
With ``--profile`` it also counts the GPU kernels one rollout launches, read from a JAX
profiler trace (``jax.profiler.trace(..., create_perfetto_trace=True)``), per physics step.

Settings that change the launch count are measured as variants: ``--unroll`` (physics steps
per loop iteration of the rollout's scan) in-process, and XLA flags (e.g. command buffers,
``--xla-flags "--xla_gpu_enable_command_buffer=FUSION,CUSTOM_CALL,WHILE,CONDITIONAL"``), each
in a fresh child process because XLA reads its flags once.

Example (on the GPU):
    python benchmarks/bench_latency.py --tasks crane cube --samples 1 128 1024 8192 \\
        --batch 1 64 --unroll 1 4 --profile --xla-flags "" "--xla_gpu_enable_command_buffer=" \\
        --json bench_latency.json
"""

from __future__ import annotations

import argparse
import glob
import gzip
import json
import os
import subprocess
import sys
import tempfile
from typing import Any

import numpy as np


def kernels_per_call(fn: Any) -> int | None:
    """GPU kernels one call of ``fn`` launches, counted in a profiler trace (None on CPU)."""
    import jax

    if jax.default_backend() == "cpu":
        return None
    with tempfile.TemporaryDirectory() as logdir:
        with jax.profiler.trace(logdir, create_perfetto_trace=True):
            jax.block_until_ready(fn())
        traces = glob.glob(os.path.join(logdir, "**", "*perfetto_trace.json.gz"), recursive=True)
        if not traces:
            return None
        with gzip.open(traces[0]) as f:
            events = json.load(f)
    events = events.get("traceEvents", events) if isinstance(events, dict) else events
    # Device tracks are the processes named for the GPU ("/device:GPU:0 ..."); complete events
    # ("X") on them are kernels and memcpys.
    gpu_pids = {
        e["pid"]
        for e in events
        if e.get("ph") == "M"
        and e.get("name") == "process_name"
        and "gpu" in str(e.get("args", {}).get("name", "")).lower()
    }
    return sum(1 for e in events if e.get("ph") == "X" and e.get("pid") in gpu_pids)


def measure(args: argparse.Namespace, flags: str) -> list[dict[str, Any]]:
    """Time every (task, unroll, N, B) cell in this process (XLA flags already set)."""
    import jax
    import jax.numpy as jnp
    from common import call_times

    from sbnc.backends.mjx import MJXBackend
    from sbnc.planners import make_planner
    from sbnc.tasks import get_task

    rows = []
    for task_name in args.tasks:
        task = get_task(task_name)
        steps = task.horizon_steps
        for unroll in args.unroll:
            backend = MJXBackend(unroll=unroll)
            for n in args.samples:
                planner = make_planner("mppi", task_name, num_samples=n)
                for batch in args.batch:
                    s0 = jax.tree.map(
                        lambda a, b=batch: jnp.broadcast_to(a, (b, *a.shape)), task.initial_state()
                    )
                    params = jax.tree.map(
                        lambda a, b=batch: jnp.broadcast_to(a, (b, *a.shape)), task.nominal_params()
                    )
                    x = jnp.broadcast_to(
                        task.nominal_controls(), (batch, n + 1, task.num_knots, task.nu)
                    )

                    @jax.jit
                    def rollout(s0, params, x, task=task, backend=backend):
                        def one(s, p, xs):
                            traj = backend.rollout(task, p, s, task.knots_to_controls(xs))
                            return jax.vmap(task.trajectory_cost)(traj)

                        return jax.vmap(one)(s0, params, x)

                    keys = jax.random.split(jax.random.PRNGKey(0), batch)
                    states = jax.vmap(
                        lambda k, s, p, pl=planner, t=task, b=backend: pl.init(
                            t, None, k, s0=s, params=p, backend=b
                        )
                    )(keys, s0, params)
                    step = jax.jit(jax.vmap(planner.step))
                    cells = {
                        "rollout": lambda r=rollout, s=s0, p=params, xx=x: r(s, p, xx),
                        "sbpc_iteration": lambda st=step, ss=states: st(ss),
                    }
                    for what, fn in cells.items():
                        jax.block_until_ready(fn())  # compile
                        times = call_times(fn, args.repeats)
                        wall = float(np.median(times))
                        kernels = kernels_per_call(fn) if args.profile else None
                        row = dict(
                            task=task_name,
                            what=what,
                            samples=n,
                            batch=batch,
                            unroll=unroll,
                            xla_flags=flags,
                            ms=1e3 * wall,
                            ms_per_physics_step=1e3 * wall / steps,
                            sim_steps_per_s=batch * (n + 1) * steps / wall,
                            kernels_per_physics_step=None if kernels is None else kernels / steps,
                        )
                        rows.append(row)
                        print(json.dumps(row), flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["crane"])
    parser.add_argument("--samples", nargs="+", type=int, default=[128])
    parser.add_argument("--batch", nargs="+", type=int, default=[1])
    parser.add_argument("--unroll", nargs="+", type=int, default=[1])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--profile", action="store_true", help="count kernels from a trace")
    parser.add_argument(
        "--xla-flags", nargs="+", default=None, help="XLA flag sets, one child process each"
    )
    parser.add_argument("--json", default=None)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.child or args.xla_flags is None:
        rows = measure(args, os.environ.get("XLA_FLAGS", ""))
    else:
        rows = []
        child_argv = ["--child", "--repeats", str(args.repeats)]
        for option in ("tasks", "samples", "batch", "unroll"):
            child_argv += [f"--{option}", *map(str, getattr(args, option))]
        if args.profile:
            child_argv.append("--profile")
        for flags in args.xla_flags:
            out = subprocess.run(
                [sys.executable, __file__, *child_argv],
                env={**os.environ, "XLA_FLAGS": flags},
                capture_output=True,
                text=True,
            )
            for line in out.stdout.splitlines():
                if line.startswith("{"):
                    rows.append(json.loads(line))
                    print(line, flush=True)
            if out.returncode:
                print(f"flags {flags!r}: child failed: {out.stderr.strip()[-800:]}", flush=True)
    if args.json:
        from common import host_metadata

        from sbnc.io import write_json

        write_json(args.json, dict(host_metadata(), command="bench_latency", rows=rows))


if __name__ == "__main__":
    main()
