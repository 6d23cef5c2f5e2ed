"""The cost a user reads is the cost of the returned plan, re-simulated alone."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sbnc.backends import CBackend, MJXBackend
from sbnc.backends.rollout import open_loop_cost, plan_costs
from sbnc.planners import make_planner


def _alone(task, backend, s0, x):
    """Each plan rolled out by itself, in its own call, as a user would check it."""
    one = jax.jit(
        lambda s, plan: task.trajectory_cost(
            jax.tree.map(
                lambda a: a[0],
                backend.rollout(task, task.nominal_params(), s, task.knots_to_controls(plan)[None]),
            )
        )
    )
    return np.array(
        [float(one(jax.tree.map(lambda a, i=i: a[i], s0), x[i])) for i in range(len(x))]
    )


CASES = [
    *(("crane", name) for name in ("mppi", "dial", "mbd", "ps", "sbnc", "sbnc-paper")),
    ("point_mass", "sbnc"),
    ("cube", "sbnc"),
]


@pytest.mark.parametrize(("task_name", "planner_name"), CASES)
def test_reported_cost_is_the_re_simulated_search_cost_on_the_c_engine(task_name, planner_name):
    """C rollouts are independent of their batch: the reported cost is the plan's own
    rollout bit for bit, and the search's score of it up to the rounding of the horizon sum,
    which XLA orders by the batch's shape."""
    from sbnc.tasks import get_task

    task = get_task(task_name)
    planner = make_planner(planner_name, task_name, num_samples=8)
    s0 = task.sample_initial_states(jax.random.PRNGKey(0), 2)
    result = planner.plan(task, s0, key=jax.random.PRNGKey(1), iterations=3, backend=CBackend())
    cost, search = np.asarray(result.cost), np.asarray(result.search_cost)
    assert np.isfinite(cost).all()
    np.testing.assert_array_equal(cost, _alone(task, CBackend(), s0, result.best_x))
    np.testing.assert_allclose(cost, search, rtol=1e-6, atol=0)
    np.testing.assert_array_equal(search, np.asarray(result.cost_history)[:, -1])


def test_mjx_reported_cost_is_the_plan_rolled_out_alone(pendulum):
    """On MJX the reported cost is the batch-of-one rollout of each returned plan."""
    backend = MJXBackend()
    planner = make_planner("mppi", "pendulum", num_samples=8)
    s0 = pendulum.sample_initial_states(jax.random.PRNGKey(0), 3)
    result = planner.plan(pendulum, s0, key=jax.random.PRNGKey(1), iterations=3, backend=backend)
    alone = _alone(pendulum, backend, s0, result.best_x)
    np.testing.assert_array_equal(np.asarray(result.cost), alone)
    # open_loop_cost is the same canonical rollout.
    np.testing.assert_array_equal(
        np.asarray(open_loop_cost(pendulum, s0, result.best_x, backend)), alone
    )
    np.testing.assert_allclose(result.cost, result.search_cost, rtol=1e-5)


def test_planners_of_one_batch_compile_the_cost_rollout_once():
    """The reported cost's rollout depends on the task, backend and shapes, not on the
    planner: a second planner of the same batch reuses its compiled program."""
    from sbnc.backends import rollout
    from sbnc.tasks import get_task

    task = get_task("point_mass", num_knots=7, steps_per_knot=3)  # shapes no other test uses
    s0 = task.sample_initial_states(jax.random.PRNGKey(0), 2)
    before = rollout._open_loop_cost._cache_size()
    sizes = []
    for name in ("mppi", "sbnc"):
        planner = make_planner(name, "point_mass", num_samples=8)
        result = planner.plan(task, s0, key=jax.random.PRNGKey(1), iterations=2, backend=CBackend())
        np.testing.assert_array_equal(result.cost, _alone(task, CBackend(), s0, result.best_x))
        sizes.append(rollout._open_loop_cost._cache_size())
    assert sizes == [before + 1, before + 1]


def test_plan_costs_turn_non_finite_costs_into_inf(pendulum):
    s0 = jax.tree.map(lambda a: a[None], pendulum.initial_state())
    x = jnp.full((1, pendulum.num_knots, pendulum.nu), jnp.nan)
    params = jax.tree.map(lambda a: a[None], pendulum.nominal_params())
    cost = plan_costs(pendulum, CBackend(), s0, x, params)
    assert cost.shape == (1,) and cost[0] == jnp.inf


@pytest.mark.parametrize("backend", [CBackend(), MJXBackend()], ids=["c", "mjx"])
def test_batch_costs_scores_several_plans_per_state_as_each_plan_alone_would_cost(
    pendulum, backend
):
    """Side by side per state, each (state, plan) pair costs what it costs alone, up to
    the rounding of the horizon sum (and, on MJX, the batch's float32 effects)."""
    from sbnc.backends.rollout import batch_costs

    s0 = pendulum.sample_initial_states(jax.random.PRNGKey(0), 3)
    nominal = pendulum.nominal_controls()
    noise = jax.random.normal(jax.random.PRNGKey(1), (3, 2, *nominal.shape))
    x = pendulum.clip_controls(nominal + noise)
    params = jax.tree.map(lambda a: jnp.broadcast_to(a, (3, *a.shape)), pendulum.nominal_params())
    costs = np.asarray(batch_costs(pendulum, backend, s0, x, params))
    assert costs.shape == (3, 2)
    alone = np.stack([_alone(pendulum, backend, s0, x[:, i]) for i in range(2)], axis=1)
    np.testing.assert_allclose(costs, alone, rtol=1e-5, atol=0)
    assert len(np.unique(costs)) == costs.size
