"""MJX (float32) and MuJoCo's C engine (float64) simulate the same physics.

Contact-free tasks agree to float32 rounding over a whole plan. On the cube one step from
states that random plans visit finds the same contacts per geom pair on both engines and
the same next state; MJX's cost of a sequence does not depend on the rest of its batch.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sbnc.backends import CBackend, MJXBackend
from sbnc.infra.diagnostics import mjx
from sbnc.tasks import get_task
from sbnc.tasks.crane import EulerCrane


def _controls(task, sigma: float, num: int, seed: int = 0) -> jax.Array:
    noise = jax.random.normal(jax.random.PRNGKey(seed), (num, task.num_knots, task.nu))
    knots = task.clip_controls(task.nominal_controls()[None] + sigma * noise)
    return jax.vmap(task.knots_to_controls)(knots)


def _costs(task, backend, controls: jax.Array) -> np.ndarray:
    traj = backend.rollout(task, task.nominal_params(), task.initial_state(), controls)
    return np.asarray(jax.vmap(task.trajectory_cost)(traj))


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(np.asarray(a, np.float64) - b) / np.maximum(np.abs(b), 1e-12)


@pytest.mark.parametrize(
    ("name", "tol"), [("pendulum", 1e-4), ("point_mass", 1e-4), ("crane", 1e-3)]
)
def test_contact_free_tasks_agree_over_a_plan(name: str, tol: float) -> None:
    task = EulerCrane() if name == "crane" else get_task(name)
    controls = _controls(task, 0.3, 8)
    mjx_cost = _costs(task, MJXBackend(), controls)
    c_cost = _costs(task, CBackend(threads=1), controls)
    assert np.all(np.isfinite(c_cost))
    assert _rel(mjx_cost, c_cost).max() <= tol


def test_warp_simulates_the_crane_as_mjx_does() -> None:
    """MuJoCo Warp (its CPU kernels where there is no GPU) under the same Euler check."""
    from mujoco.mjx import warp as mjx_warp

    if not mjx_warp.WARP_INSTALLED:
        pytest.skip("warp-lang is not installed")
    task = EulerCrane()
    controls = _controls(task, 0.3, 8)
    warp = jax.jit(
        lambda u: MJXBackend(name="warp", impl="warp").rollout(
            task, task.nominal_params(), task.initial_state(), u
        )
    )(controls)
    warp_cost = np.asarray(jax.vmap(task.trajectory_cost)(warp))
    assert _rel(warp_cost, _costs(task, MJXBackend(), controls)).max() <= 1e-3


def _visited_states(model: mujoco.MjModel, num: int) -> list[tuple[np.ndarray, ...]]:
    """(qpos, qvel, ctrl) that random knots from the home hold reach, rounded to float32."""
    rng = np.random.default_rng(0)
    data = mujoco.MjData(model)
    low, high = model.actuator_ctrlrange.T
    states = []
    for i in range(num):
        mujoco.mj_resetDataKeyframe(model, data, 0)
        for _ in range(i + 1):
            data.ctrl[:] = np.clip(
                model.key_ctrl[0] + 0.3 * rng.standard_normal(model.nu), low, high
            )
            for _ in range(5):
                mujoco.mj_step(model, data)
        f32 = lambda x: x.astype(np.float32).astype(np.float64)  # noqa: E731
        states.append((f32(data.qpos), f32(data.qvel), data.ctrl.copy()))
    return states


def _pair_counts(model: mujoco.MjModel, geom: np.ndarray) -> dict[tuple[int, int], int]:
    counts: dict[tuple[int, int], int] = {}
    for g in geom:
        key = (int(min(g)), int(max(g)))
        counts[key] = counts.get(key, 0) + 1
    return counts


def test_cube_one_step_matches_the_c_engine() -> None:
    task = get_task("cube")
    model = task.mj_model
    states = _visited_states(model, 8)
    qpos, qvel, ctrl = (jnp.asarray(np.stack(x), jnp.float32) for x in zip(*states, strict=True))
    data0 = mjx.make_data(task.mjx_model)

    @jax.jit
    def step(qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array) -> mjx.Data:
        one = lambda q, v, u: mjx.step(task.mjx_model, data0.replace(qpos=q, qvel=v, ctrl=u))  # noqa: E731
        return jax.vmap(one)(qpos, qvel, ctrl)

    out = step(qpos, qvel, ctrl)
    contact = out._impl.contact
    qvel_rel = []
    in_contact = 0
    for i, (q, v, u) in enumerate(states):
        data = mujoco.MjData(model)
        data.qpos[:], data.qvel[:], data.ctrl[:] = q, v, u
        mujoco.mj_step(model, data)
        in_contact += data.ncon > 0
        active = np.asarray(contact.dist[i]) < 0
        mjx_pairs = _pair_counts(model, np.asarray(contact.geom[i])[active])
        c_pairs = _pair_counts(model, data.contact.geom[: data.ncon])
        # The same contacts, pair by pair (MJX's capsule-box test used to drop pad contacts).
        assert mjx_pairs == c_pairs
        assert np.linalg.norm(out.qpos[i] - data.qpos) <= 1e-4 * np.linalg.norm(data.qpos)
        qvel_rel.append(np.linalg.norm(out.qvel[i] - data.qvel) / np.linalg.norm(data.qvel))
    assert in_contact >= 6  # the states exercise the grasp's contacts
    assert np.median(qvel_rel) <= 1e-4
    assert max(qvel_rel) <= 1e-2


def test_mjx_cost_does_not_depend_on_the_batch() -> None:
    task = get_task("crane")
    controls = _controls(task, 1.0, 8, seed=1)
    costs = jax.jit(lambda u: _costs_traced(task, u))
    batch = np.asarray(costs(controls))
    single = np.array([np.asarray(costs(controls[i : i + 1]))[0] for i in range(8)])
    assert _rel(batch, single).max() <= 1e-3


def _costs_traced(task, controls: jax.Array) -> jax.Array:
    traj = MJXBackend().rollout(task, task.nominal_params(), task.initial_state(), controls)
    return jax.vmap(task.trajectory_cost)(traj)
