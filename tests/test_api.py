"""The Python API refuses bad arguments on the host, naming the argument: a hypothesis suite."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sbnc.planners import PLANNER_NAMES, make_planner
from sbnc.tasks import get_task

API = settings(max_examples=25, deadline=None, derandomize=True, database=None)
TASK = get_task("pendulum")
KEY = jax.random.PRNGKey(0)

NOT_COUNTS = st.one_of(
    st.integers(max_value=0),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=3),
    st.none(),
)
NOT_POSITIVE = st.one_of(
    st.floats(max_value=0.0),
    st.just(math.nan),
    st.just(math.inf),
    st.just(-math.inf),
    st.booleans(),
    st.text(max_size=3),
)


@API
@given(name=st.sampled_from(PLANNER_NAMES), value=NOT_COUNTS)
def test_a_sample_count_that_is_no_positive_integer_is_refused(name, value):
    with pytest.raises(ValueError, match="num_samples"):
        make_planner(name, "pendulum", num_samples=value)


@API
@given(name=st.sampled_from(PLANNER_NAMES), value=NOT_POSITIVE)
def test_a_noise_level_that_is_no_finite_positive_number_is_refused(name, value):
    with pytest.raises(ValueError, match="noise_level"):
        make_planner(name, "pendulum", noise_level=value)


@API
@given(value=NOT_POSITIVE)
def test_an_mppi_temperature_that_is_no_finite_positive_number_is_refused(value):
    with pytest.raises(ValueError, match="temperature"):
        make_planner("mppi", "pendulum", temperature=value)


@API
@given(value=st.one_of(st.integers(max_value=0), st.booleans(), st.floats(), st.none()))
def test_an_iteration_count_that_is_no_positive_integer_is_refused(value):
    planner = make_planner("mppi", "pendulum", num_samples=4)
    with pytest.raises(ValueError, match="iterations"):
        planner.plan(TASK, key=KEY, iterations=value)


def test_an_unknown_task_or_planner_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="pendulum"):
        make_planner("mppi", "nope")
    with pytest.raises(ValueError, match="mppi"):
        make_planner("nope", "pendulum")


STATES = TASK.sample_initial_states(KEY, 2)


@pytest.mark.parametrize(
    ("arguments", "fault"),
    [
        (dict(s0_batch=STATES, key=KEY, keys=jax.random.split(KEY, 2)), "not both"),
        (dict(s0_batch=STATES), "needs a PRNG key"),
        (dict(s0_batch=TASK.initial_state(), key=KEY), "leading batch axis"),
        (dict(s0_batch=jnp.zeros((2, 2)), key=KEY), "must be a SimState batch"),
        (
            dict(s0_batch=STATES._replace(qvel=STATES.qvel * jnp.nan), key=KEY),
            "qvel must be finite",
        ),
        (dict(s0_batch=STATES, x0_batch=jnp.zeros((2, 3)), key=KEY), "x0_batch must have shape"),
        (
            dict(s0_batch=STATES, x0_batch=jnp.full((2, 10, 1), jnp.inf), key=KEY),
            "x0_batch must be finite",
        ),
        (dict(s0_batch=STATES, keys=jax.random.split(KEY, 3)), "one key per state (2), got 3"),
        (
            dict(s0_batch=STATES, key=KEY, noise_level_batch=jnp.ones(3)),
            "noise_level_batch must have shape (2,)",
        ),
    ],
)
def test_bad_plan_inputs_are_one_value_error_before_compute(arguments, fault, monkeypatch):
    from sbnc.planners import base

    planner = make_planner("mppi", "pendulum", num_samples=4)
    monkeypatch.setattr(base, "plan_bar", lambda *a, **k: pytest.fail("planned"))
    with pytest.raises(ValueError) as err:
        planner.plan(TASK, iterations=2, **arguments)
    assert fault in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("call", "fault"),
    [
        (lambda p: p.init(TASK, jnp.zeros((3, 1)), KEY), "x0 must have shape (10, 1)"),
        (lambda p: p.init(TASK, jnp.full((10, 1), jnp.nan), KEY), "x0 must be finite"),
        (lambda p: p.init(TASK, None, KEY, s0=STATES), "s0.qpos must have shape (1,)"),
        (lambda p: p.mpc(TASK, KEY, steps=0), "steps must be an integer >= 1"),
        (lambda p: p.mpc(TASK, KEY, steps=True), "steps must be an integer >= 1"),
        (lambda p: p.mpc(TASK, KEY, x0=jnp.ones((10, 2))), "x0 must have shape (10, 1)"),
    ],
)
def test_bad_init_and_mpc_inputs_are_one_value_error(call, fault):
    planner = make_planner("mppi", "pendulum", num_samples=4)
    with pytest.raises(ValueError) as err:
        call(planner)
    assert fault in str(err.value) and "\n" not in str(err.value)


def test_init_checks_only_shapes_under_vmap():
    planner = make_planner("mppi", "pendulum", num_samples=4)
    keys = jax.random.split(KEY, 2)
    states = jax.vmap(lambda k, s: planner.init(TASK, None, k, s0=s))(keys, STATES)
    assert states.x.shape == (2, 10, 1)
