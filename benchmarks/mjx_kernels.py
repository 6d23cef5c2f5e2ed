"""Where one MJX physics step's GPU kernels come from, and what model options remove.

For a task and a list of option variants (disable flags set on top of the task's model,
or all of them cleared: ``plain``) it compiles a vmapped ``mjx.step`` and reports, from the
optimized HLO, the kernel-launching instructions of the step (fusions, custom calls, other
non-trivial ops; each ``while`` loop's body counted once) attributed to MJX's stages by the
``jax.named_scope`` each op carries in its metadata (``fwd_position``, ``solve``, ...).
On a GPU it also counts the kernels a full rollout launches per physics step from a
profiler trace (``bench_latency.kernels_per_call``) and times the rollout. Every variant's
rollout costs are compared with the first variant's (relative difference).

Examples:
    python benchmarks/mjx_kernels.py --task crane --batch 129 \\
        --variants plain task contact spring --json mjx_kernels.json
    python benchmarks/mjx_kernels.py --task crane --profile --repeats 5 (on the GPU)
"""

from __future__ import annotations

import argparse
import copy
import re
import sys
from collections import Counter
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from bench_latency import kernels_per_call
from common import call_times, host_metadata

from sbnc.infra.diagnostics import mjx
from sbnc.io.files import write_json
from sbnc.tasks import get_task
from sbnc.tasks.base import Trajectory

STAGES = (
    "fwd_position",
    "fwd_velocity",
    "fwd_actuation",
    "fwd_acceleration",
    "solve",
    "implicit",
    "euler",
    "rungekutta4",
)
"""MJX's named scopes, in step order; ops outside them count as ``other`` (e.g. sensors)."""
TRIVIAL = {
    "parameter",
    "constant",
    "tuple",
    "get-tuple-element",
    "bitcast",
    "broadcast",
    "iota",
    "reshape",
    "after-all",
    "partition-id",
    "replica-id",
}
"""HLO opcodes that launch no kernel (aliases, constants, layout no-ops)."""
_INSTRUCTION = re.compile(r"^\s*(?:ROOT\s+)?%?[\w.\-]+\s*=\s*[^=]*?\s([a-z][a-z\-]*)\(")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_CALLS = re.compile(r"(?:calls|body|condition|to_apply)=%?([\w.\-]+)")


def flag_bits(names: str) -> int:
    """The ``mjtDisableBit`` mask of comma-separated flag names (``contact,spring``)."""
    bits = 0
    for name in filter(None, names.split(",")):
        bits |= int(getattr(mujoco.mjtDisableBit, f"mjDSBL_{name.upper()}"))
    return bits


def variant_model(task: Any, variant: str) -> mujoco.MjModel:
    """The task's model under ``variant``: ``task`` as shipped, ``plain`` with no disable
    flags, or flag names to set on top of the shipped ones."""
    model = copy.copy(task.mj_model)
    if variant == "plain":
        model.opt.disableflags = 0
    elif variant != "task":
        model.opt.disableflags |= flag_bits(variant)
    return model


def _computations(hlo: str) -> dict[str, list[str]]:
    """HLO text split into computations: name -> instruction lines."""
    comps: dict[str, list[str]] = {}
    current = None
    for line in hlo.splitlines():
        header = re.match(r"^(?:ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$", line)
        if header and not line.startswith(" "):
            current = "ENTRY" if line.startswith("ENTRY") else header.group(1)
            comps[current] = []
        elif current is not None and line.strip() and line.strip() != "}":
            comps[current].append(line)
    return comps


def stage_of(line: str) -> str:
    """The MJX stage an HLO instruction belongs to, from its metadata's op_name."""
    found = _OP_NAME.search(line)
    path = found.group(1).split("/") if found else []
    for part in path:
        name = re.sub(r"^\w+\((\w+)\)$", r"\1", part)
        if name in STAGES:
            return name
    return "other"


def hlo_kernels(hlo: str) -> dict[str, Any]:
    """Kernel-launching instructions of a compiled module, per stage and kind.

    Walks from the entry computation into ``while`` bodies and conditionals (each once);
    fusion bodies are not entered (a fusion is one kernel).
    """
    comps = _computations(hlo)
    stages: Counter = Counter()
    kinds: Counter = Counter()
    seen: set[str] = set()

    def walk(name: str) -> None:
        if name in seen or name not in comps:
            return
        seen.add(name)
        for line in comps[name]:
            m = _INSTRUCTION.match(line)
            if not m:
                continue
            op = m.group(1)
            if op in ("while", "conditional", "call"):
                kinds[op] += 1
                for callee in _CALLS.findall(line):
                    walk(callee)
                continue
            if op in TRIVIAL:
                continue
            kinds[
                "fusion" if op == "fusion" else "custom-call" if op == "custom-call" else "other"
            ] += 1
            stages[stage_of(line)] += 1

    walk("ENTRY")
    return dict(total=sum(stages.values()), by_stage=dict(stages), by_kind=dict(kinds))


def rollout_fn(model: Any, task: Any, batch: int, seed: int = 0):
    """A jitted rollout of ``batch`` random control sequences of the task's horizon, as
    MJXBackend runs it; returns their costs."""
    s0 = task.initial_state()
    data0 = mjx.make_data(model).replace(qpos=s0.qpos, qvel=s0.qvel)
    nominal = task.nominal_controls()
    noise = jax.random.normal(jax.random.PRNGKey(seed), (batch, *nominal.shape))
    controls = jax.vmap(task.knots_to_controls)(task.clip_controls(nominal + 0.3 * noise))

    @jax.jit
    def run(controls):
        def one(seq):
            def body(d, u):
                d = mjx.step(model, d.replace(ctrl=u))
                return d, Trajectory(d.qpos, d.qvel, d.sensordata, u)

            return task.trajectory_cost(jax.lax.scan(body, data0, seq)[1])

        return jax.vmap(one)(controls)

    return lambda: run(controls)


def measure(args: argparse.Namespace) -> list[dict[str, Any]]:
    """One row per variant (see the module docstring)."""
    task = get_task(args.task)
    steps = task.horizon_steps
    rows, reference = [], None
    for variant in args.variants:
        mj_model = variant_model(task, variant)
        model = mjx.put_model(mj_model)
        data = jax.tree.map(
            lambda a: jnp.broadcast_to(a, (args.batch, *a.shape)), mjx.make_data(model)
        )
        step = jax.jit(jax.vmap(mjx.step, in_axes=(None, 0)))
        hlo = step.lower(model, data).compile().as_text()
        fn = rollout_fn(model, task, args.batch)
        costs = np.asarray(jax.block_until_ready(fn()))
        reference = costs if reference is None else reference
        row = dict(
            task=args.task,
            variant=variant,
            disableflags=int(mj_model.opt.disableflags),
            batch=args.batch,
            hlo_step=hlo_kernels(hlo),
            max_rel_cost_diff_vs_first=float(np.max(np.abs(costs - reference) / np.abs(reference))),
            rollout_ms=1e3 * float(np.median(call_times(fn, args.repeats))),
        )
        if args.profile:
            kernels = kernels_per_call(fn)
            row["kernels_per_physics_step"] = None if kernels is None else kernels / steps
        rows.append(row)
        print(
            f"{variant:>12}: {row['hlo_step']['total']} HLO kernels/step "
            f"{row['hlo_step']['by_stage']}, rollout {row['rollout_ms']:.1f} ms, "
            f"traced kernels/step {row.get('kernels_per_physics_step')}, "
            f"max relative cost diff {row['max_rel_cost_diff_vs_first']:.2g}",
            flush=True,
        )
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="crane")
    parser.add_argument("--batch", type=int, default=129, help="sequences rolled out together")
    parser.add_argument(
        "--variants",
        nargs="+",
        default=["plain", "task"],
        help="plain, task, or comma-separated disable flags set on the task's model",
    )
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--profile", action="store_true", help="count kernels from a trace")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    rows = measure(args)
    if args.json:
        write_json(args.json, dict(host_metadata(), command="mjx_kernels", rows=rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
