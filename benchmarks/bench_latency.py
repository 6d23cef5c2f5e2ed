"""Per-physics-step latency of the MJX rollout and of one SBPC iteration, and what cuts it.

For each task, N (sequences per state besides the iterate) and batch of states B it times
the raw rollout of B x (N + 1) sequences and one MPPI iteration (the same rollout plus
sampling and the update) and reports ms per physics step and simulated steps per second.
With ``--profile`` it also counts the GPU kernels one rollout launches, read from a JAX
profiler trace (``jax.profiler.trace(..., create_perfetto_trace=True)``), per physics step.

Settings that change the launch count are measured as variants: ``--unroll`` (physics steps
per loop iteration of the rollout's scan) in-process, and XLA flag sets, each in a fresh
child process because XLA reads its flags once. ``--xla-flags=SET`` is given once per set
and needs the ``=``: a set starts with ``--``, which argparse would otherwise take for an
option of this script. ``--backends`` adds Warp and the C engine to the same cells, and
``--threads`` times the C engine at each of several thread counts.

Example (on the GPU):
    python benchmarks/bench_latency.py --tasks crane cube --samples 1 128 1024 8192 \\
        --batch 1 64 --unroll 1 4 --profile --xla-flags= \\
        --xla-flags=--xla_gpu_enable_command_buffer= --json bench_latency.json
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
from collections.abc import Iterator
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


def measure(args: argparse.Namespace, flags: str) -> Iterator[dict[str, Any]]:
    """Time every (task, backend, unroll, N, B, planner) cell here (XLA flags already set).

    The rollout cell costs seeded random plans, so each row also carries the median cost
    and, for the second and later backends, the largest relative cost difference from the
    first backend's on the same plans.
    """
    import jax
    import jax.numpy as jnp
    from common import call_times

    from sbnc.backends import CBackend, MJXBackend, require_warp
    from sbnc.backends.select import rollout_costs_fn
    from sbnc.planners import make_planner
    from sbnc.tasks import get_task

    if "warp" in args.backends:
        require_warp()
    reference: dict[tuple, np.ndarray] = {}
    for task_name in args.tasks:
        task = get_task(task_name)
        steps = task.horizon_steps
        for name in args.backends:
            # The C engine's knob is its thread count; the JAX engines' is the unroll.
            knobs = (args.threads or [CBackend().threads]) if name == "c" else args.unroll
            for knob in knobs:
                unroll, threads = (1, knob) if name == "c" else (knob, None)
                backend = (
                    CBackend(threads=threads)
                    if name == "c"
                    else MJXBackend(
                        name=name, unroll=unroll, impl="warp" if name == "warp" else "jax"
                    )
                )
                for n in args.samples:
                    for batch in args.batch:
                        rollout = rollout_costs_fn(task, backend, batch, n + 1)
                        costs = np.asarray(jax.block_until_ready(rollout()))
                        ref = reference.setdefault((task_name, n, batch), costs)
                        diff = float(np.nanmax(np.abs(costs - ref) / np.abs(ref)))
                        s0, params = (
                            jax.tree.map(
                                lambda a, b=batch: jnp.broadcast_to(a, (b, *a.shape)), tree
                            )
                            for tree in (task.initial_state(), task.nominal_params())
                        )
                        keys = jax.random.split(jax.random.PRNGKey(0), batch)
                        cells = {"rollout": rollout}
                        for planner_name in args.planners:
                            planner = make_planner(planner_name, task_name, num_samples=n)
                            states = jax.vmap(
                                lambda k, s, p, pl=planner, t=task, b=backend: pl.init(
                                    t, None, k, s0=s, params=p, backend=b
                                )
                            )(keys, s0, params)
                            step = jax.jit(jax.vmap(planner.step))
                            cells[f"{planner_name}_iteration"] = lambda st=step, ss=states: st(ss)
                        for what, fn in cells.items():
                            jax.block_until_ready(fn())  # compile
                            wall = float(np.median(call_times(fn, args.repeats)))
                            kernels = kernels_per_call(fn) if args.profile else None
                            row = dict(
                                task=task_name,
                                backend=name,
                                what=what,
                                samples=n,
                                batch=batch,
                                unroll=unroll,
                                threads=threads,
                                xla_flags=flags,
                                ms=1e3 * wall,
                                ms_per_physics_step=1e3 * wall / steps,
                                sim_steps_per_s=batch * (n + 1) * steps / wall,
                                kernels_per_physics_step=None
                                if kernels is None
                                else kernels / steps,
                                cost_median=float(np.nanmedian(costs)),
                                max_rel_cost_diff_vs_first_backend=diff,
                            )
                            yield row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["crane"])
    parser.add_argument("--backends", nargs="+", default=["mjx"], choices=("mjx", "warp", "c"))
    parser.add_argument("--planners", nargs="+", default=["mppi"])
    parser.add_argument("--samples", nargs="+", type=int, default=[128])
    parser.add_argument("--batch", nargs="+", type=int, default=[1])
    parser.add_argument("--unroll", nargs="+", type=int, default=[1])
    parser.add_argument(
        "--threads", nargs="+", type=int, default=None, help="C engine threads (default: all)"
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--profile", action="store_true", help="count kernels from a trace")
    parser.add_argument(
        "--xla-flags",
        action="append",
        default=None,
        metavar="SET",
        help="an XLA flag set, as --xla-flags=SET (repeat for more; one child process each)",
    )
    parser.add_argument("--json", default=None)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()

    rows: list[dict[str, Any]] = []

    def record(row: dict[str, Any]) -> None:
        # Rows are printed and the JSON rewritten as each cell finishes, so a run cut off by
        # a time limit keeps every cell it measured.
        rows.append(row)
        print(json.dumps(row), flush=True)
        if args.json and not args.child:
            from common import host_metadata

            from sbnc.io.files import write_json

            write_json(args.json, dict(host_metadata(), command="bench_latency", rows=rows))

    failed = 0
    if args.child or args.xla_flags is None:
        for row in measure(args, os.environ.get("XLA_FLAGS", "")):
            record(row)
        return 0
    child_argv = ["--child", "--repeats", str(args.repeats)]
    for option in ("tasks", "backends", "planners", "samples", "batch", "unroll"):
        child_argv += [f"--{option}", *map(str, getattr(args, option))]
    if args.threads:
        child_argv += ["--threads", *map(str, args.threads)]
    if args.profile:
        child_argv.append("--profile")
    for flags in args.xla_flags:
        # The child's stderr goes to a file: a pipe left unread could fill and stall it.
        with (
            tempfile.TemporaryFile("w+") as err,
            subprocess.Popen(
                [sys.executable, __file__, *child_argv],
                env={**os.environ, "XLA_FLAGS": flags},
                stdout=subprocess.PIPE,
                stderr=err,
                text=True,
            ) as child,
        ):
            for line in child.stdout:
                if line.startswith("{"):
                    record(json.loads(line))
            child.wait()
            err.seek(0)
            stderr = err.read()
        if child.returncode:
            failed += 1
            print(f"flags {flags!r}: child failed: {stderr.strip()[-800:]}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
