"""The closed loop: replan from the observed state, apply the first knot, warm-start, repeat.

One loop serves every closed-loop use: ``Planner.mpc`` (one state), ``sbnc plan --mode
mpc`` and the sim-to-real evaluation (batches of states under f_real models, with a
learned prior as the warm start and noisy state estimates). What differs between them is
passed in as hooks:

- ``observe(t, states) -> estimates``: the state estimate the planner plans from
  (default: the true state);
- ``warm_start(t, estimates, shifted) -> plans``: the first iterate of each replan
  (default: the last plan shifted by one knot);
- ``real_params``: the executed model f_real (default: the planner's model).

Each control step is one jitted, vmapped call; the hooks run on the host between them,
so they may be anything (a PyTorch prior included).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from sbnc.backends import default_backend
from sbnc.backends.base import Backend
from sbnc.infra.progress import bar
from sbnc.infra.trees import batched
from sbnc.infra.validation import check_int
from sbnc.tasks.base import ModelParams, SimState, Task

Array = jax.Array
Observe = Callable[[int, SimState], SimState]
WarmStart = Callable[[int, SimState, Array], Array]


class Planner(Protocol):
    """What the loop needs of a planner (:class:`sbnc.planners.base.Planner` is one).

    Typed structurally so that this module does not import the planners, which call it.
    """

    name: str

    def init(self, task: Task, x0: Array | None, key: Array, **kwargs: Any) -> Any:
        """The planner state of a replan (see ``Planner.init``)."""
        ...

    def step(self, state: Any) -> Any:
        """One SBPC iteration."""
        ...


class MPCResult(NamedTuple):
    """A closed-loop episode per state (leading batch axis B; ``Planner.mpc`` drops it).

    Attributes:
        states: the executed states, flat vectors [qpos, qvel], (B, S + 1, nq + nv).
        final_state: the last executed state.
        controls: the applied knot at each control step, (B, S, m).
        stage_costs: dt-weighted running cost of each control step, (B, S).
        episode_cost: sum of stage costs plus the terminal cost of the last state, (B,).
        final_error: the task's goal error at the last state, (B,).
        plan_costs: the planner's best cost-to-go at each replan, (B, S).
        dynamics_evaluations: simulation steps the planner spent in total, (B,).
    """

    states: Array
    final_state: SimState
    controls: Array
    stage_costs: Array
    episode_cost: Array
    final_error: Array
    plan_costs: Array
    dynamics_evaluations: Array


def shift(plan: Array) -> Array:
    """The plan advanced by one knot, its last knot repeated: (..., K, m) -> (..., K, m)."""
    return jnp.concatenate([plan[..., 1:, :], plan[..., -1:, :]], axis=-2)


def control_step(
    planner: Planner,
    task: Task,
    backend: Backend,
    iterations: int,
    params: ModelParams,
    real_params: ModelParams,
    state: SimState,
    observed: SimState,
    x0: Array,
    key: Array,
) -> tuple[Any, ...]:
    """One control step for one state: replan from ``observed``, apply the first knot.

    Args:
        planner, task, backend: what plans and simulates.
        iterations: SBPC iterations of this replan (0: apply ``x0``'s first knot).
        params: the planner's model parameters.
        real_params: the executed model's parameters.
        state: the true state, which the real model steps.
        observed: the state estimate the planner plans from.
        x0: the replan's warm start, (K, m).
        key: PRNG key of this replan.

    Returns:
        ``(next_state, best_plan, applied_knot, stage_cost, plan_cost, evaluations)``.
    """
    plan = planner.init(
        task, x0, key, s0=observed, params=params, backend=backend, iterations=max(iterations, 1)
    )
    plan = jax.lax.fori_loop(0, iterations, lambda _, st: planner.step(st), plan)
    u = plan.best_x[0]
    traj = backend.rollout(
        task, real_params, state, jnp.broadcast_to(u, (1, task.steps_per_knot, task.nu))
    )
    traj = jax.tree.map(lambda a: a[0], traj)
    stage = task.dt * jnp.sum(
        jax.vmap(task.running_cost)(traj.qpos, traj.qvel, traj.sensordata, traj.ctrl)
    )
    s_next = SimState(traj.qpos[-1], traj.qvel[-1])
    return s_next, plan.best_x, u, stage, plan.best_cost, plan.evaluations


@partial(jax.jit, static_argnums=(0, 1, 2, 3))
def control_steps(
    planner: Planner, task: Task, backend: Backend, iterations: int, *batch: Any
) -> tuple[Any, ...]:
    """:func:`control_step` for a batch of states, jitted.

    ``batch`` is control_step's ``params, real_params, state, observed, x0, key``, each
    with a leading axis B.
    """
    return jax.vmap(partial(control_step, planner, task, backend, iterations))(*batch)


def final_readings(
    task: Task, backend: Backend, params: ModelParams, state: SimState
) -> tuple[Array, Array]:
    """(goal error, terminal cost) of each state of a batch, read at the state itself.

    The sensors are read by one simulation step held at the nominal first control: MuJoCo
    evaluates ``sensordata`` before integrating, so it describes ``state``.
    """
    return _final_readings(task, backend, params, state)


@partial(jax.jit, static_argnums=(0, 1))
def _final_readings(task, backend, params, state):
    def one(p, st):
        ctrl = jnp.broadcast_to(task.nominal_controls()[0], (1, 1, task.nu))
        sens = backend.rollout(task, p, st, ctrl).sensordata[0, 0]
        return (task.goal_error(st.qpos, st.qvel, sens), task.terminal_cost(st.qpos, st.qvel, sens))

    return jax.vmap(one)(params, state)


def run_mpc(
    planner: Planner,
    task: Task,
    s0: SimState,
    key: Array,
    *,
    steps: int,
    iterations: int,
    x0: Array | None = None,
    params: ModelParams | None = None,
    real_params: ModelParams | None = None,
    backend: Backend | None = None,
    observe: Observe | None = None,
    warm_start: WarmStart | None = None,
    progress: bool | str = False,
) -> MPCResult:
    """Run closed-loop MPC episodes for a batch of initial states.

    Control step t uses the key ``split(split(key, steps)[t], B)[b]`` for state b.

    Args:
        planner: the planner (its ``step`` runs ``iterations`` times per replan).
        task: the task.
        s0: initial states, leading axis B.
        key: PRNG key of the episodes.
        steps: control steps S >= 1 (each ``task.steps_per_knot`` simulation steps).
        iterations: SBPC iterations per replan (0: no planning, the warm start acts).
        x0: the first warm starts, (B, K, m); default the nominal plan.
        params: the planner's model per state; default nominal (f_sim).
        real_params: the executed model per state; default ``params``.
        backend: rollout backend; default auto (MJX with a GPU, else the C engine).
        observe: ``(t, true states) -> estimates``; default the true states.
        warm_start: ``(t, estimates, shifted plans) -> warm starts``; default the shift.
        progress: show a progress bar over control steps (a string is its label).

    Returns:
        The episodes, with batch axis B.
    """
    check_int("steps", steps, 1)
    check_int("iterations", iterations, 0)
    batch = s0.qpos.shape[0]

    plans = batched(task.nominal_controls(), batch) if x0 is None else x0
    params = batched(task.nominal_params(), batch) if params is None else params
    real_params = params if real_params is None else real_params
    backend = default_backend() if backend is None else backend
    state, spent = s0, jnp.zeros((batch,), jnp.int32)
    vectors, controls, stages, plan_costs = [task.state_vector(s0)], [], [], []
    label = progress if isinstance(progress, str) else f"mpc {planner.name}"
    for t, step_key in enumerate(
        bar(jax.random.split(key, steps), desc=label, disable=not progress, leave=False)
    ):
        seen = state if observe is None else observe(t, state)
        if warm_start is not None:
            plans = warm_start(t, seen, plans)
        state, best, u, stage, plan_cost, evals = control_steps(
            planner,
            task,
            backend,
            iterations,
            params,
            real_params,
            state,
            seen,
            plans,
            jax.random.split(step_key, batch),
        )
        plans, spent = shift(best), spent + evals
        vectors.append(task.state_vector(state))
        controls.append(u)
        stages.append(np.asarray(stage))
        plan_costs.append(plan_cost)
    error, terminal = final_readings(task, backend, real_params, state)
    stage_costs = np.stack(stages, axis=1)
    return MPCResult(
        states=jnp.stack(vectors, axis=1),
        final_state=state,
        controls=jnp.stack(controls, axis=1),
        stage_costs=jnp.asarray(stage_costs),
        # Summed on the host over steps in order, as the evaluation has always reported it.
        episode_cost=jnp.asarray(np.sum(stages, axis=0) + np.asarray(terminal)),
        final_error=error,
        plan_costs=jnp.stack(plan_costs, axis=1),
        dynamics_evaluations=spent,
    )
