"""Where does a Warp rollout leave MJX's? Per-step state and sensor differences.

The same seeded control sequences of one task are rolled out on MJX's JAX implementation and
on MuJoCo Warp, through ``MJXBackend.rollout``, in variants that separate the suspects:

- ``plain``: the task's model as is (``params={}``), one batch of sequences;
- ``params``: the task's nominal parameters written back into the model (``model.replace``),
  as every planner does;
- ``euler`` (the crane): :class:`~sbnc.tasks.crane.EulerCrane`, where MJX, Warp and the C
  engine integrate the same equations (on the CPU they agree to 1e-5): a gap here is not the
  integrator's;
- ``states``: ``--states`` initial states from the task's rho, each with the nominal
  parameters, in one vmapped call as planners and self-play make it (an outer batch over
  states and models around the batch of sequences); ``states-shared``: the same states
  under one unbatched model (``params={}``), which tells a batched model from a batched
  state; ``states-controls``: as ``states``, but each state with sequences of its own, so
  the controls are batched by both vmaps (as in planners, self-play and the GPU test);
- ``costs-fn``: the GPU test's own quantity, :func:`~sbnc.backends.select.rollout_costs_fn`
  (``--states`` copies of the initial state, sequences of their own), costs only;
- ``alone``: each sequence rolled out in a batch of one, against its row in the batch;
- ``states-alone``: each initial state rolled out in a call of its own, against its row of
  the vmapped ``states`` call;
- ``velocity-readouts``: where a batch's velocities are lost. From a start with nonzero
  velocities, the largest |qvel| (and its difference from MJX's) as read four ways: the
  backend's recorded trajectory, the last of a plain scan's per-step outputs (the
  backend's loop without its optimization barrier), the scan's final carry, and ten
  ``mjx.step`` calls unrolled in one vmapped function, without a scan. A readout that
  equals the start's velocities shows a field passed through, one of zeros a field never
  written.

All but ``alone`` and ``states-alone`` run once per Warp graph mode of ``--graph-modes``
(``default`` is MJX's choice: Warp's own graph capture on a GPU, JAX's on a CPU), since
graphs replayed for matching buffer addresses are the GPU path the CPU never takes. A graph
mode that fails to run is recorded with its error, and the others go on.

For each variant it reports, per physics step, the largest absolute difference of ``qpos``,
``qvel`` and ``sensordata`` from MJX's (the first step where each exceeds 1e-3, and the
values at steps 1, 10 and the last), the largest magnitude of each field on both sides (a
field an engine leaves at zero shows as a zero scale), and the relative difference of the
trajectory costs.

Usage (with warp-lang installed; on a CPU it runs Warp's CPU kernels):
    python benchmarks/warp_agreement.py --task crane --sequences 8 --json warp_agreement.json
    python benchmarks/warp_agreement.py --graph-modes default --variants velocity-readouts
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from common import host_metadata
from engine_agreement import random_controls, rel_diff
from mujoco import mjx

from sbnc.backends import MJXBackend, require_warp
from sbnc.backends.select import rollout_costs_fn
from sbnc.io.files import write_json
from sbnc.tasks import get_task
from sbnc.tasks.crane import EulerCrane

FIELDS = ("qpos", "qvel", "sensordata")
THRESHOLD = 1e-3
VARIANTS = (
    "plain",
    "params",
    "euler",
    "states",
    "states-shared",
    "states-controls",
    "costs-fn",
    "alone",
    "states-alone",
    "velocity-readouts",
)
"""The module's variants (``euler`` on the crane only), in the order they run."""


def departure(ref: Any, other: Any) -> dict[str, Any]:
    """Per field: first step whose largest |difference| exceeds THRESHOLD, and a few values."""
    out: dict[str, Any] = {}
    for field in FIELDS:
        a, b = np.asarray(getattr(ref, field)), np.asarray(getattr(other, field))
        per_step = np.abs(a - b).reshape(a.shape[0], a.shape[1], -1).max(axis=(0, 2))
        over = np.flatnonzero(per_step > THRESHOLD)
        out[field] = dict(
            first_step_over=int(over[0]) if over.size else None,
            at_step_1=float(per_step[0]),
            at_step_10=float(per_step[min(9, per_step.size - 1)]),
            at_last=float(per_step[-1]),
            ref_scale=float(np.abs(a).max()),
            other_scale=float(np.abs(b).max()),
        )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="crane")
    parser.add_argument("--sequences", type=int, default=8)
    parser.add_argument("--states", type=int, default=3, help="initial states of 'states'")
    parser.add_argument("--sigma", type=float, default=0.3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--graph-modes", nargs="+", default=["default", "NONE", "JAX"], help="Warp graph modes"
    )
    parser.add_argument("--variants", nargs="+", choices=VARIANTS, help="default: all")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if args.variants and "euler" in args.variants and args.task != "crane":
        parser.error("--variants euler: only the crane has an Euler variant")
    require_warp()
    chosen = set(args.variants or VARIANTS)

    task = get_task(args.task)
    controls = random_controls(task, jax.random.PRNGKey(args.seed), args.sigma, args.sequences)
    s0 = task.initial_state()
    warps = {
        f"warp[{mode}]": MJXBackend(
            name="warp", impl="warp", graph_mode=None if mode == "default" else mode
        )
        for mode in args.graph_modes
    }
    engines = {"mjx": MJXBackend(), **warps}
    variants = {"plain": (task, {}), "params": (task, task.nominal_params())}
    if args.task == "crane":
        variants["euler"] = (EulerCrane(), {})
    variants = {name: variant for name, variant in variants.items() if name in chosen}
    rows: list[dict[str, Any]] = []

    def record(row: dict[str, Any]) -> None:
        rows.append(row)
        print(row, flush=True)
        if args.json:
            write_json(args.json, dict(host_metadata(), command="warp_agreement", rows=rows))

    def roll(engine: str, params: dict, ctrl: jax.Array, on: Any = task) -> Any:
        fn = jax.jit(lambda p, u: engines[engine].rollout(on, p, s0, u))
        return jax.block_until_ready(fn(params, ctrl))

    starts = task.sample_initial_states(jax.random.PRNGKey(args.seed + 1), args.states)
    batched_params = jax.tree.map(
        lambda a: jnp.broadcast_to(a, (args.states, *a.shape)), task.nominal_params()
    )

    per_state = jax.vmap(lambda k: random_controls(task, k, args.sigma, args.sequences))(
        jax.random.split(jax.random.PRNGKey(args.seed + 2), args.states)
    )

    def roll_states(engine: str, starts: Any, params: Any, ctrl: jax.Array = controls) -> Any:
        """Rollouts from each start; ``ctrl`` is (B, H, nu), shared, or (states, B, H, nu)."""
        one = lambda s, p, u: engines[engine].rollout(task, p, s, u)  # noqa: E731
        axis = 0 if ctrl.ndim == 4 else None
        fn = jax.jit(jax.vmap(one, in_axes=(0, 0 if params else None, axis)))
        return jax.block_until_ready(fn(starts, params, ctrl))

    def flat(traj: Any) -> Any:
        """(states, B, H, ...) trajectories as (states * B, H, ...); (B, H, ...) as they are."""
        if traj.qpos.ndim == 3:
            return traj
        return jax.tree.map(lambda a: a.reshape(-1, *a.shape[2:]), traj)

    def row(i: int, tree: Any) -> Any:
        return jax.tree.map(lambda a: a[i : i + 1], tree)

    def joined(parts: Any) -> Any:
        """Trajectories of separate calls, concatenated along their first axis."""
        return jax.tree.map(lambda *xs: jnp.concatenate(xs), *parts)

    def cost(traj: Any) -> np.ndarray:
        return np.asarray(jax.vmap(task.trajectory_cost)(traj))

    def attempt(variant: str, engine: str, run: Any, *args: Any) -> Any:
        """``run(engine, *args)``, or None after recording the error of a failing graph mode."""
        try:
            return run(engine, *args)
        except Exception as error:  # a graph mode this GPU cannot run; the rest go on
            record(dict(variant=variant, engine=engine, error=str(error).splitlines()[0]))
            return None

    def compare(variant: str, engine: str, ref: Any, run: Any, *args: Any) -> None:
        warp = attempt(variant, engine, run, *args)
        if warp is None:
            return
        ref, warp = flat(ref), flat(warp)
        record(
            dict(
                variant=variant,
                engine=engine,
                departure=departure(ref, warp),
                cost_mjx=cost(ref).tolist(),
                cost_warp=cost(warp).tolist(),
                cost_rel_diff=rel_diff(cost(warp), cost(ref)).tolist(),
            )
        )

    for variant, (on, params) in variants.items():
        ref = roll("mjx", params, controls, on)
        for engine in warps:
            compare(variant, engine, ref, roll, params, controls, on)
    for variant, params, ctrl in (
        ("states", batched_params, controls),
        ("states-shared", {}, controls),
        ("states-controls", batched_params, per_state),
    ):
        if variant not in chosen:
            continue
        ref = roll_states("mjx", starts, params, ctrl)
        for engine in warps:
            compare(variant, engine, ref, roll_states, starts, params, ctrl)

    def costs_fn(engine: str) -> np.ndarray:
        """The GPU test's (states, sequences) costs on ``engine``."""
        return np.asarray(rollout_costs_fn(task, engines[engine], args.states, args.sequences)())

    if "costs-fn" in chosen:
        ref_costs = costs_fn("mjx")
        for engine in warps:
            costs = attempt("costs-fn", engine, costs_fn)
            if costs is None:
                continue
            record(
                dict(
                    variant="costs-fn",
                    engine=engine,
                    cost_mjx=ref_costs.ravel().tolist(),
                    cost_warp=costs.ravel().tolist(),
                    cost_rel_diff=rel_diff(costs, ref_costs).ravel().tolist(),
                )
            )
    first = next(iter(warps))
    if "alone" in chosen:
        batched = roll(first, {}, controls)
        alone = joined(roll(first, {}, controls[i : i + 1]) for i in range(args.sequences))
        record(dict(variant="alone", engine=first, departure=departure(batched, alone)))
    if "states-alone" in chosen:
        together = roll_states(first, starts, batched_params)
        each = joined(
            roll_states(first, *row(i, (starts, batched_params))) for i in range(args.states)
        )
        gap = departure(flat(together), flat(each))
        record(dict(variant="states-alone", engine=first, departure=gap))
    if "velocity-readouts" not in chosen:
        return 0
    moving = s0._replace(qvel=jnp.full_like(s0.qvel, 0.5))
    ref_reads = velocity_readouts(MJXBackend(), task, moving, controls)
    for engine in warps:
        reads = attempt(
            "velocity-readouts",
            engine,
            lambda name: velocity_readouts(warps[name], task, moving, controls),
        )
        if reads is None:
            continue
        record(
            dict(
                variant="velocity-readouts",
                engine=engine,
                start_scale=float(np.abs(np.asarray(moving.qvel)).max()),
                readouts={
                    name: dict(
                        scale=float(np.abs(value).max()),
                        mjx_scale=float(np.abs(ref_reads[name]).max()),
                        max_diff=float(np.abs(value - ref_reads[name]).max()),
                    )
                    for name, value in reads.items()
                },
            )
        )
    return 0


def velocity_readouts(
    backend: MJXBackend, task: Any, s0: Any, controls: jax.Array, steps: int = 10
) -> dict[str, np.ndarray]:
    """A batch's velocities after ``steps`` steps, read from four places (see the module)."""
    controls = controls[:, :steps]
    traj = jax.jit(lambda u: backend.rollout(task, {}, s0, u))(controls)
    if backend.impl == "jax":
        model, data0 = task.mjx_model, mjx.make_data(task.mjx_model)
    else:
        from sbnc.backends.mjx import _warp_model_and_data

        model, data0 = _warp_model_and_data(task, backend.graph_mode)
    data0 = data0.replace(qpos=s0.qpos, qvel=s0.qvel)

    def scan(ctrl: jax.Array) -> tuple[Any, jax.Array]:
        def body(d: Any, u: jax.Array) -> tuple[Any, jax.Array]:
            d = mjx.step(model, d.replace(ctrl=u))
            return d, d.qvel

        return jax.lax.scan(body, data0, ctrl)

    def unrolled_one(ctrl: jax.Array) -> jax.Array:
        data = data0
        for t in range(steps):
            data = mjx.step(model, data.replace(ctrl=ctrl[t]))
        return data.qvel

    return {
        "trajectory": np.asarray(traj.qvel[:, -1]),
        "scan_outputs": np.asarray(jax.jit(jax.vmap(lambda c: scan(c)[1][-1]))(controls)),
        "scan_carry": np.asarray(jax.jit(jax.vmap(lambda c: scan(c)[0].qvel))(controls)),
        "unrolled_steps": np.asarray(jax.jit(jax.vmap(unrolled_one))(controls)),
    }


if __name__ == "__main__":
    sys.exit(main())
