"""The cost of a plan: each plan rolled out alone, open loop, from its state.

This is the one canonical rollout behind every cost a user reads. A search scores a
sequence inside a batch of N + 1; on MJX a sequence's trajectory can depend (through
float32 rounding, amplified by contacts) on what else is in that batch, so a search's
best cost can be a lucky draw. Rolling each plan out as a batch of one, with the
same backend and parameters, gives the cost of the plan that is returned.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp

from sbnc.backends import CBackend, default_backend
from sbnc.infra.trees import batched
from sbnc.tasks.base import ModelParams, SimState, Task


def sequence_costs(
    task: Task, backend: Any, params: ModelParams, s0: SimState, plans: jax.Array
) -> jax.Array:
    """J(s0, x_i) of plans (n, K, m) rolled out together from one state (traceable).

    Returns:
        (n,) costs; a non-finite cost is +inf, so a search never prefers a diverged plan.
    """
    traj = backend.rollout(task, params, s0, task.knots_to_controls(plans))
    costs = jax.vmap(task.trajectory_cost)(traj)
    return jnp.where(jnp.isfinite(costs), costs, jnp.inf)


def plan_costs(
    task: Task, backend: Any, s0: SimState, x: jax.Array, params: ModelParams
) -> jax.Array:
    """J(s0_b, x_b) of each plan of a batch, re-simulated as a batch of one (traceable).

    The C engine rolls every sequence out independently, so one threaded call of the
    whole batch gives each plan's batch-of-one trajectory bit for bit; any other backend
    rolls the plans out one after another (``lax.map``), each in a batch of one. The cost
    can still differ from the search's score of the same trajectory by float32 rounding:
    XLA orders the horizon sum by the shape of the batch around it.

    Args:
        task: the task.
        backend: the rollout backend.
        s0: initial states, leading axis B.
        x: plans, (B, K, m).
        params: model parameters per state, leading axis B.

    Returns:
        (B,) costs; a non-finite cost is +inf, as in the search.
    """

    def one(args: tuple[SimState, jax.Array, ModelParams]) -> jax.Array:
        s, plan, p = args
        return sequence_costs(task, backend, p, s, plan[None])[0]

    if isinstance(backend, CBackend):
        return jax.vmap(lambda *args: one(args))(s0, x, params)
    return jax.lax.map(one, (s0, x, params))


@partial(jax.jit, static_argnums=(0, 1))
def batch_costs(
    task: Task, backend: Any, s0: SimState, x: jax.Array, params: ModelParams
) -> jax.Array:
    """J(s0_b, x_bi) of several plans per state, rolled out together as a search scores them.

    Each state's plans are one batch, and the states' batches run side by side, so on
    MJX a cost can carry the batch effects :func:`plan_costs` avoids; use it to choose
    between plans, not for a cost a user reads.

    Args:
        task: the task.
        backend: the rollout backend.
        s0: initial states, leading axis B.
        x: plans, (B, n, K, m).
        params: model parameters per state, leading axis B.

    Returns:
        (B, n) costs; a non-finite cost is +inf.
    """

    return jax.vmap(partial(sequence_costs, task, backend))(params, s0, x)


@partial(jax.jit, static_argnums=(0, 1))
def _open_loop_cost(
    task: Task, backend: Any, s0: SimState, x: jax.Array, params: ModelParams
) -> jax.Array:
    return plan_costs(task, backend, s0, x, params)


def open_loop_cost(
    task: Task,
    s0_batch: SimState,
    x_batch: jax.Array,
    backend: Any = None,
    params_batch: ModelParams | None = None,
) -> jax.Array:
    """Cost-to-go J(s0, x) of each plan rolled out alone, open loop, from its state.

    Args:
        task: the task.
        s0_batch: initial states, leading axis B.
        x_batch: plans, (B, K, m) (e.g. pi_LM's).
        backend: rollout backend; default the planners' default backend.
        params_batch: model parameters per state; default nominal (f_sim).

    Returns:
        (B,) costs, as :func:`plan_costs` computes them.
    """
    batch = s0_batch.qpos.shape[0]
    if params_batch is None:
        params_batch = batched(task.nominal_params(), batch)
    backend = default_backend() if backend is None else backend
    return _open_loop_cost(task, backend, s0_batch, jnp.asarray(x_batch), params_batch)
