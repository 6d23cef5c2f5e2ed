"""Do MJX and MuJoCo's C engine give the same rollout costs, and does MJX's batch shape matter?

For every task, random control sequences (the nominal plan + sigma * N(0, 1) on every knot,
clipped to the bounds) are rolled out from the task's nominal start and scored with its
trajectory cost:

- **Batch-shape invariance (MJX).** The same sequences as one batch, one at a time (batch 1),
  padded to a batch of 129, and as a ``jax.lax.map`` over batch-1 rollouts (one program for
  every sequence, the cost of removing any batch-dependent reduction order), each against
  one at a time: fraction within 1e-3 relative, the largest relative difference, wall time.
- **MJX vs C.** Relative cost difference |J_mjx - J_c| / |J_c| per sequence: median, fraction
  above 5% and 10%, maximum. A chaos control rolls the C engine out again from the start with
  qpos nudged by one float32 ulp: where that spreads as much as MJX does, the gap is float32
  chaos; where it stays tiny, it is a mismatch between the engines.

MJX runs on JAX's default device (the CPU here, the GPU where one is visible); the C engine
always runs on the host. Writes ``docs/bench/engine_agreement_<platform>.json``.

Usage: ``python benchmarks/engine_agreement.py [--tasks cube crane] [--sequences 64]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from common import host_metadata

from sbnc.backends import CBackend, MJXBackend
from sbnc.io.files import write_json
from sbnc.tasks import SimState, Task, get_task

TASKS = ("cube", "crane", "pendulum", "point_mass")
PAD_TO = 129
"""Padded batch size: odd and above a power of two, so XLA cannot tile it like the batch."""


def log(msg: str) -> None:
    """Print a progress line to stderr."""
    print(msg, file=sys.stderr, flush=True)


def rel_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| / |b| per entry (b the reference); inf where exactly one is not finite."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    out = np.abs(a - b) / np.maximum(np.abs(b), 1e-12)
    both_bad = ~np.isfinite(a) & ~np.isfinite(b)
    return np.where(both_bad, 0.0, np.where(np.isfinite(out), out, np.inf))


def random_controls(task: Task, key: jax.Array, sigma: float, num: int) -> jax.Array:
    """``num`` per-step control sequences: nominal knots + sigma * N(0, 1), clipped."""
    noise = jax.random.normal(key, (num, task.num_knots, task.nu))
    knots = task.clip_controls(task.nominal_controls()[None] + sigma * noise)
    return jax.vmap(task.knots_to_controls)(knots)


def cost_fns(task: Task) -> dict[str, Any]:
    """Jitted functions from (controls (B, H, nu), start state) to costs (B,)."""
    params = task.nominal_params()

    def costs(backend: Any, controls: jax.Array, s0: SimState) -> jax.Array:
        return jax.vmap(task.trajectory_cost)(backend.rollout(task, params, s0, controls))

    def mapped(controls: jax.Array, s0: SimState) -> jax.Array:
        # One batch-1 program per sequence, run in sequence: no reduction can depend on B.
        return jax.lax.map(lambda u: costs(MJXBackend(), u[None], s0)[0], controls)

    cpu = jax.devices("cpu")[0]
    return dict(
        mjx=jax.jit(lambda u, s: costs(MJXBackend(), u, s)),
        mjx_map=jax.jit(mapped),
        # The C engine runs on the host whatever JAX's default device is.
        c=jax.jit(lambda u, s: costs(CBackend(), u, s), device=cpu),
    )


def timed(fn: Any, *args: Any) -> tuple[np.ndarray, float]:
    """(result as numpy, wall seconds of a second, compiled call)."""
    jax.block_until_ready(fn(*args))
    start = time.perf_counter()
    out = np.asarray(jax.block_until_ready(fn(*args)))
    return out, time.perf_counter() - start


def summary(rel: np.ndarray) -> dict[str, float]:
    """Median, fractions above 5% and 10%, and maximum of relative differences."""
    return dict(
        median_rel=float(np.median(rel)),
        frac_over_5pct=float(np.mean(rel > 0.05)),
        frac_over_10pct=float(np.mean(rel > 0.10)),
        max_rel=float(np.max(rel)),
    )


def invariance(rel: np.ndarray) -> dict[str, float]:
    """Fraction within 1e-3 relative and maximum of a batch-shape comparison."""
    return {"frac_within_1e-3": float(np.mean(rel <= 1e-3)), "max_rel": float(np.max(rel))}


def measure(task_name: str, sigmas: list[float], num: int, seed: int) -> dict[str, Any]:
    """Every measurement of one task, one entry per sigma."""
    task = get_task(task_name)
    fns = cost_fns(task)
    s0 = task.initial_state()
    cpu = jax.devices("cpu")[0]
    nudged = s0._replace(qpos=jnp.asarray(np.nextafter(np.asarray(s0.qpos), np.float32(np.inf))))
    s0_c, nudged_c = jax.device_put(s0, cpu), jax.device_put(nudged, cpu)
    out: dict[str, Any] = dict(horizon_steps=task.horizon_steps, sigmas={})
    for i, sigma in enumerate(sigmas):
        controls = random_controls(task, jax.random.PRNGKey(seed + i), sigma, num)
        log(f"{task_name} sigma={sigma}: MJX batch of {num}")
        batch, t_batch = timed(fns["mjx"], controls, s0)
        log(f"{task_name} sigma={sigma}: MJX one at a time")
        start = time.perf_counter()
        single = np.array([np.asarray(fns["mjx"](controls[j : j + 1], s0))[0] for j in range(num)])
        t_single = time.perf_counter() - start
        padded_in = jnp.concatenate([controls, jnp.repeat(controls[:1], PAD_TO - num, axis=0)])
        padded = np.asarray(fns["mjx"](padded_in, s0))[:num]
        log(f"{task_name} sigma={sigma}: MJX lax.map")
        mapped, t_map = timed(fns["mjx_map"], controls, s0)
        log(f"{task_name} sigma={sigma}: C engine")
        controls_c = jax.device_put(controls, cpu)
        c_cost, t_c = timed(fns["c"], controls_c, s0_c)
        c_nudged = np.asarray(fns["c"](controls_c, nudged_c))
        entry = dict(
            batch_invariance=dict(
                batch_vs_single=invariance(rel_diff(batch, single)),
                padded_vs_single=invariance(rel_diff(padded, single)),
                lax_map_vs_single=invariance(rel_diff(mapped, single)),
                seconds=dict(batch=t_batch, single_total=t_single, lax_map=t_map, c=t_c),
            ),
            mjx_vs_c=summary(rel_diff(batch, c_cost)),
            c_vs_c_nudged_1ulp=summary(rel_diff(c_nudged, c_cost)),
            non_finite=dict(
                mjx=int((~np.isfinite(batch)).sum()), c=int((~np.isfinite(c_cost)).sum())
            ),
            median_cost_c=float(np.nanmedian(c_cost)),
        )
        m = entry["mjx_vs_c"]
        log(
            f"{task_name} sigma={sigma}: MJX vs C median {m['median_rel']:.2e} "
            f">5% {m['frac_over_5pct']:.2f} >10% {m['frac_over_10pct']:.2f} "
            f"max {m['max_rel']:.2e}; "
            f"batch vs single max {entry['batch_invariance']['batch_vs_single']['max_rel']:.1e}"
        )
        out["sigmas"][str(sigma)] = entry
    return out


def main(argv: list[str] | None = None) -> None:
    """Parse arguments, measure every task and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), help="tasks to measure")
    parser.add_argument("--sigmas", nargs="+", type=float, default=[0.1, 0.3, 1.0])
    parser.add_argument("--sequences", type=int, default=64, help="control sequences per sigma")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--json",
        type=pathlib.Path,
        default=None,
        help="output path (default docs/bench/engine_agreement_<platform>.json)",
    )
    args = parser.parse_args(argv)
    if not 1 <= args.sequences < PAD_TO:
        parser.error(f"--sequences must be in [1, {PAD_TO - 1}]")
    meta = host_metadata(
        sequences=args.sequences, sigmas=args.sigmas, seed=args.seed, pad_to=PAD_TO
    )
    path = args.json or pathlib.Path(f"docs/bench/engine_agreement_{meta['platform']}.json")
    results: dict[str, Any] = {}
    for name in args.tasks:
        results[name] = measure(name, args.sigmas, args.sequences, args.seed)
        # Written after every task, so a run stopped by a time limit keeps what finished.
        write_json(path, dict(meta=meta, tasks=results))
        log(f"wrote {path} ({len(results)} of {len(args.tasks)} tasks)")


if __name__ == "__main__":
    main()
