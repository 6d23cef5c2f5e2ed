"""Open-loop evaluation of plans: roll each plan out from its state and return its cost."""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp

from sbnc.backends import default_backend
from sbnc.tasks.base import ModelParams, SimState, Task


@partial(jax.jit, static_argnums=(0, 1))
def _open_loop_cost(
    task: Task, backend: Any, s0: SimState, x: jax.Array, params: ModelParams
) -> jax.Array:
    def one(s, plan, p):
        traj = backend.rollout(task, p, s, task.knots_to_controls(plan)[None])
        return task.trajectory_cost(jax.tree.map(lambda a: a[0], traj))

    return jax.vmap(one)(s0, x, params)


def open_loop_cost(
    task: Task,
    s0_batch: SimState,
    x_batch: jax.Array,
    backend: Any = None,
    params_batch: ModelParams | None = None,
) -> jax.Array:
    """Cost-to-go J(s0, x) of each plan rolled out open loop from its state.

    Args:
        task: the task.
        s0_batch: initial states, leading axis B.
        x_batch: plans, (B, K, m) (e.g. pi_LM's).
        backend: rollout backend; default the planners' default backend.
        params_batch: model parameters per state; default nominal (f_sim).

    Returns:
        (B,) costs.
    """
    batch = s0_batch.qpos.shape[0]
    if params_batch is None:
        params_batch = jax.tree.map(
            lambda a: jnp.broadcast_to(a, (batch, *a.shape)), task.nominal_params()
        )
    backend = default_backend() if backend is None else backend
    return _open_loop_cost(task, backend, s0_batch, jnp.asarray(x_batch), params_batch)
