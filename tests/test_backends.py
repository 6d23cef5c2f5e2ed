"""Rollout backends: MuJoCo's C engine (through a JAX callback) against MJX and plain MuJoCo.

MJX runs here only on the pendulum and the crane: vmapped MJX rollouts of the contact-rich
cube deadlock XLA's CPU runtime, so the cube is checked against a plain ``mj_step`` loop.

The crane's MJX comparisons use a copy of the model with the Euler integrator. Under the
model's own ``implicitfast`` the two engines differ by design, not by rounding: MuJoCo's C
implicitfast keeps only the velocity-derivative entries inside one kinematic tree, while
MJX's keeps them all, and the hoist's cable couples the boom's tree to the payload's (one
step from rest already differs by ~0.05 rad/s). With Euler they agree to float32 rounding.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sbnc.backends import (
    BACKEND_NAMES,
    Backend,
    CBackend,
    MJXBackend,
    count_divergences,
    default_backend,
    divergence_counts,
    get_backend,
)
from sbnc.backends import c as c_backend
from sbnc.planners.mppi import MPPI
from sbnc.tasks import SimState, TaskProtocol, get_task
from sbnc.tasks.crane import Crane, EulerCrane

C = CBackend()
MJX = MJXBackend()
PLANNER = MPPI(num_samples=16, noise_level=0.3)


@pytest.fixture(scope="module")
def crane_euler():
    return EulerCrane(num_knots=4, steps_per_knot=10)


@pytest.fixture(scope="module")
def cube():
    return get_task("cube", num_knots=3, steps_per_knot=5)


@pytest.fixture(scope="module")
def crane():
    return Crane(num_knots=4, steps_per_knot=10)


def random_controls(task, key, batch):
    """Clipped per-step controls around the task's nominal plan, (batch, H, nu)."""
    noise = 0.3 * jax.random.normal(key, (batch, task.num_knots, task.nu))
    return task.knots_to_controls(task.clip_controls(task.nominal_controls() + noise))


def jit_rollout(backend, task):
    return jax.jit(jax.vmap(lambda s0, p, u: backend.rollout(task, p, s0, u), in_axes=(0, 0, None)))


def mj_step_loop(model, s0, controls):
    """Reference: one plain ``mj_step`` loop per sequence, from reset data with s0 set."""
    data = mujoco.MjData(model)
    qpos, qvel = [], []
    for seq in np.asarray(controls):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = np.asarray(s0.qpos)
        data.qvel[:] = np.asarray(s0.qvel)
        for u in seq:
            data.ctrl[:] = u
            mujoco.mj_step(model, data)
            qpos.append(data.qpos.copy())
            qvel.append(data.qvel.copy())
    shape = (*controls.shape[:2], -1)
    return np.reshape(qpos, shape), np.reshape(qvel, shape)


# ---------------------------------------------------------------------------
# Choosing a backend
# ---------------------------------------------------------------------------


def test_get_backend_names_and_auto():
    """Names resolve to backends, and "auto" follows JAX's default device on any machine.

    Protects the planners' default: the C engine on a CPU, MJX on an accelerator.
    """
    assert BACKEND_NAMES == ("auto", "mjx", "c", "warp")
    assert isinstance(get_backend("mjx"), MJXBackend)
    assert isinstance(get_backend("c"), CBackend)
    auto = CBackend() if jax.default_backend() == "cpu" else MJXBackend()
    assert get_backend("auto") == auto == default_backend()
    assert get_backend() == default_backend()
    with pytest.raises(ValueError, match="nope") as err:
        get_backend("nope")
    assert all(name in str(err.value) for name in BACKEND_NAMES)


def test_backends_are_hashable_values():
    assert CBackend() == CBackend() and hash(CBackend()) == hash(CBackend())
    assert CBackend().threads == os.cpu_count()
    assert CBackend(threads=1) != CBackend(threads=2)
    assert CBackend() != MJXBackend()
    with pytest.raises(ValueError, match="threads"):
        CBackend(threads=0)


def test_backends_and_tasks_satisfy_the_protocols(pendulum, crane_euler):
    for backend in (C, MJX, CBackend(threads=1)):
        assert isinstance(backend, Backend)
    for task in (pendulum, crane_euler, get_task("point_mass")):
        assert isinstance(task, TaskProtocol)


def test_planner_default_backend_is_auto(pendulum):
    assert PLANNER.init(pendulum, None, jax.random.PRNGKey(0)).backend == default_backend()


# ---------------------------------------------------------------------------
# C engine against MJX (same controls, nominal and randomised models)
# ---------------------------------------------------------------------------


def assert_trajectories_close(a, b, atol):
    for field in ("qpos", "qvel", "sensordata"):
        x, y = np.asarray(getattr(a, field)), np.asarray(getattr(b, field))
        assert x.shape == y.shape and x.dtype == y.dtype == np.float32, field
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=atol[field], err_msg=field)
    np.testing.assert_array_equal(a.ctrl, b.ctrl)


@pytest.mark.parametrize("task_name", ["pendulum", "crane_euler"])
def test_c_rollouts_match_mjx(task_name, request):
    task = request.getfixturevalue(task_name)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    s0 = task.sample_initial_states(keys[0], 2)
    controls = random_controls(task, keys[1], 8)
    # One world nominal, one randomised: the C side builds one model copy, MJX replaces.
    params = jax.tree.map(
        lambda n, r: jnp.stack([n, r]), task.nominal_params(), task.randomize_params(keys[2])
    )
    c_traj = jit_rollout(C, task)(s0, params, controls)
    mjx_traj = jit_rollout(MJX, task)(s0, params, controls)
    assert c_traj.qpos.shape == (2, 8, task.horizon_steps, task.mj_model.nq)
    assert c_traj.sensordata.shape == (2, 8, task.horizon_steps, task.mj_model.nsensordata)
    assert np.isfinite(c_traj.qpos).all()
    assert_trajectories_close(c_traj, mjx_traj, {"qpos": 1e-4, "qvel": 1e-3, "sensordata": 1e-4})
    # The randomised world really is a different model on both engines.
    assert np.abs(c_traj.qpos[0] - c_traj.qpos[1]).max() > 1e-3


@pytest.mark.parametrize("task_name", ["pendulum", "crane_euler"])
def test_mppi_plans_match_between_backends(task_name, request):
    task = request.getfixturevalue(task_name)
    keys = jax.random.split(jax.random.PRNGKey(4), 2)
    s0 = task.sample_initial_states(keys[0], 2)
    params = jax.vmap(task.randomize_params)(jax.random.split(keys[1], 2))
    results = [
        PLANNER.plan(
            task, s0, key=jax.random.PRNGKey(5), iterations=3, params_batch=params, backend=b
        )
        for b in (C, MJX)
    ]
    c_res, mjx_res = results
    assert np.isfinite(c_res.cost).all()
    np.testing.assert_allclose(c_res.cost_history, mjx_res.cost_history, rtol=1e-3)
    np.testing.assert_allclose(c_res.best_x, mjx_res.best_x, atol=1e-3)
    np.testing.assert_array_equal(c_res.dynamics_evaluations, mjx_res.dynamics_evaluations)


# ---------------------------------------------------------------------------
# C engine against plain MuJoCo (the cube: contacts, no sensors)
# ---------------------------------------------------------------------------


def test_cube_rollout_matches_mj_step(cube):
    s0 = cube.sample_initial_state(jax.random.PRNGKey(6))
    controls = random_controls(cube, jax.random.PRNGKey(7), 4)
    traj = jax.jit(lambda u: C.rollout(cube, cube.nominal_params(), s0, u))(controls)
    assert traj.sensordata.shape == (4, cube.horizon_steps, 0)
    qpos, qvel = mj_step_loop(cube.mj_model, s0, controls)
    # Same engine, same float64 arithmetic: equal to the last bit after the float32 cast.
    np.testing.assert_array_equal(traj.qpos, qpos.astype(np.float32))
    np.testing.assert_array_equal(traj.qvel, qvel.astype(np.float32))
    assert np.abs(qpos - qpos[:, :1]).max() > 1e-3  # the hand moved


def test_cube_randomised_friction(cube):
    s0 = cube.sample_initial_state(jax.random.PRNGKey(6))
    controls = random_controls(cube, jax.random.PRNGKey(8), 4)
    params = cube.randomize_params(jax.random.PRNGKey(9))
    run = jax.jit(lambda p: C.rollout(cube, p, s0, controls))
    nominal, randomised = run(cube.nominal_params()), run(params)
    assert np.abs(nominal.qpos - randomised.qpos).max() > 1e-4
    model = copy.copy(cube.mj_model)
    model.geom_friction[:, 0] = np.asarray(params["geom_friction"][:, 0], np.float64)
    mujoco.mj_setConst(model, mujoco.MjData(model))
    qpos, _ = mj_step_loop(model, s0, controls)
    np.testing.assert_array_equal(randomised.qpos, qpos.astype(np.float32))


def test_nominal_params_reuse_the_task_model(cube):
    engine = c_backend._Engine(cube.mj_model)
    names = ("geom_friction",)
    nominal = [np.asarray(cube.nominal_params()["geom_friction"])]
    assert engine.model_for(names, nominal) is cube.mj_model
    changed = [np.asarray(cube.randomize_params(jax.random.PRNGKey(1))["geom_friction"])]
    model = engine.model_for(names, changed)
    assert model is not cube.mj_model
    assert engine.model_for(names, [changed[0].copy()]) is model  # cached
    np.testing.assert_array_equal(model.geom_friction[:, 0], changed[0][:, 0].astype(np.float64))
    # Entries the draw leaves alone keep their exact float64 nominal values.
    np.testing.assert_array_equal(model.geom_friction[:, 1:], cube.mj_model.geom_friction[:, 1:])


# ---------------------------------------------------------------------------
# Batching
# ---------------------------------------------------------------------------


def test_c_backend_under_nested_vmap(crane):
    s0 = crane.sample_initial_states(jax.random.PRNGKey(10), 3)
    params = jax.vmap(crane.randomize_params)(jax.random.split(jax.random.PRNGKey(11), 2))
    controls = random_controls(crane, jax.random.PRNGKey(12), 5)

    def one(state, p):
        return C.rollout(crane, p, state, controls)

    # Params batched on the outer axis (2), states on the inner one (3).
    nested = jax.jit(jax.vmap(jax.vmap(one, in_axes=(0, None)), in_axes=(None, 0)))(s0, params)
    h, m = crane.horizon_steps, crane.mj_model
    assert nested.qpos.shape == (2, 3, 5, h, m.nq)
    assert nested.qvel.shape == (2, 3, 5, h, m.nv)
    assert nested.sensordata.shape == (2, 3, 5, h, m.nsensordata)
    assert nested.ctrl.shape == (2, 3, 5, h, m.nu)
    single = one(jax.tree.map(lambda a: a[2], s0), jax.tree.map(lambda a: a[1], params))
    np.testing.assert_array_equal(nested.qpos[1, 2], single.qpos)
    np.testing.assert_array_equal(nested.sensordata[1, 2], single.sensordata)


def test_vmapped_plan_with_randomised_params_equals_single_plans(crane):
    s0 = crane.sample_initial_states(jax.random.PRNGKey(13), 3)
    params = jax.vmap(crane.randomize_params)(jax.random.split(jax.random.PRNGKey(14), 3))
    keys = jax.random.split(jax.random.PRNGKey(15), 3)
    batched = PLANNER.plan(crane, s0, iterations=3, params_batch=params, backend=C, keys=keys)
    for i in range(3):
        pick = lambda a, i=i: a[i : i + 1]  # noqa: E731
        single = PLANNER.plan(
            crane,
            jax.tree.map(pick, s0),
            iterations=3,
            params_batch=jax.tree.map(pick, params),
            backend=C,
            keys=keys[i : i + 1],
        )
        np.testing.assert_allclose(batched.cost[i], single.cost[0], rtol=1e-6)
        np.testing.assert_allclose(batched.best_x[i], single.best_x[0], rtol=1e-6, atol=1e-6)
    # Different models per state: the costs are not all one value.
    assert len(set(np.asarray(batched.cost).tolist())) == 3


def test_release_frees_the_pools_and_caches_and_rollouts_still_work(pendulum):
    """release()/close() empty the C engine's caches, twice is harmless, and it recovers."""
    backend = CBackend(threads=2)
    s0 = pendulum.initial_state()
    controls = random_controls(pendulum, jax.random.PRNGKey(16), 3)
    run = jax.jit(lambda u: backend.rollout(pendulum, pendulum.nominal_params(), s0, u))
    before = run(controls)
    assert c_backend._POOLS and c_backend._ENGINES
    pools = list(c_backend._POOLS.values())
    backend.close()
    assert not c_backend._POOLS and not c_backend._ENGINES
    assert all(pool.closed for pool in pools)
    c_backend.release()  # a second release finds nothing to do
    after = run(controls)  # the compiled callback re-creates its pool and engine
    np.testing.assert_array_equal(after.qpos, before.qpos)
    assert c_backend._POOLS and c_backend._ENGINES
    assert not any(pool.closed for pool in c_backend._POOLS.values())


def test_diverging_rollout_is_reported_as_nan(pendulum):
    # A huge velocity makes MuJoCo warn and reset the data; the backend must not pass the
    # reset state off as a trajectory.
    s0 = SimState(jnp.zeros((2, 1)), jnp.array([[0.0], [1e11]]))
    controls = jnp.zeros((3, pendulum.horizon_steps, pendulum.nu))
    params = jax.tree.map(lambda a: jnp.stack([a, a]), pendulum.nominal_params())
    traj = jit_rollout(C, pendulum)(s0, params, controls)
    assert np.isfinite(traj.qpos[0]).all() and np.isfinite(traj.qvel[0]).all()
    assert np.isnan(traj.qpos[1]).all() and np.isnan(traj.qvel[1]).all()
    costs = jax.vmap(jax.vmap(pendulum.trajectory_cost))(traj)
    assert np.isfinite(costs[0]).all() and np.isnan(costs[1]).all()


def test_diverging_rollouts_are_counted_not_printed(pendulum, capfd, tmp_path, monkeypatch):
    """MuJoCo's per-rollout warning is silenced while rollouts run and counted instead."""
    monkeypatch.chdir(tmp_path)  # MuJoCo's default handler would write MUJOCO_LOG.TXT here
    handler = mujoco.get_mju_user_warning()
    s0 = SimState(jnp.zeros((2, 1)), jnp.array([[0.0], [1e11]]))
    controls = jnp.zeros((3, pendulum.horizon_steps, pendulum.nu))
    params = jax.tree.map(lambda a: jnp.stack([a, a]), pendulum.nominal_params())
    before = divergence_counts()
    for threads in (1, 2):
        backend = CBackend(threads=threads)
        with count_divergences() as outer:
            with count_divergences() as inner:
                traj = jit_rollout(backend, pendulum)(s0, params, controls)
                np.asarray(traj.qpos)
            assert (inner.rollouts, inner.diverged) == (6, 3)
            assert inner.summary() == "3 of 6 rollouts diverged" == str(inner)
            assert inner.warnings == 3 and "QVEL" in inner.first_warning
            finite = SimState(jnp.zeros((2, 1)), jnp.zeros((2, 1)))
            np.asarray(jit_rollout(backend, pendulum)(finite, params, controls).qpos)
        assert (outer.rollouts, outer.diverged) == (12, 3)
        assert (inner.rollouts, inner.diverged) == (6, 3)  # closed: no longer counts
    after = divergence_counts()
    assert (after.rollouts - before.rollouts, after.diverged - before.diverged) == (24, 6)
    captured = capfd.readouterr()
    assert "WARNING" not in captured.out + captured.err
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert mujoco.get_mju_user_warning() is handler  # the previous handler is back
    # Outside the library's rollouts MuJoCo's own handler speaks as before.
    data = mujoco.MjData(pendulum.mj_model)
    data.qvel[:] = 1e11
    mujoco.mj_step(pendulum.mj_model, data)
    if handler is None:
        captured = capfd.readouterr()
        assert "WARNING" in captured.out + captured.err


def _run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=240, check=False
    )


def test_import_mjx_is_quiet_and_leaves_no_trace():
    code = """
import builtins, sys, warnings
import mujoco
import scipy.sparse, scipy.special  # MJX's dependencies add their own warning filters
state = (list(sys.meta_path), builtins.print, sys.stdout, sys.stderr, list(warnings.filters),
         mujoco.get_mju_user_warning())
from sbnc.infra.diagnostics import import_mjx, mjx as lazy
quiet = import_mjx()
import mujoco.mjx
import mujoco.mjx.warp
from mujoco import mjx
assert quiet is lazy is mjx is mujoco.mjx is sys.modules["mujoco.mjx"], "one module"
assert mjx.warp is sys.modules["mujoco.mjx.warp"] and mjx.warp.WARP_INSTALLED is False
assert "print" not in vars(mjx.warp), "the no-op print is removed"
after = (list(sys.meta_path), builtins.print, sys.stdout, sys.stderr, list(warnings.filters),
         mujoco.get_mju_user_warning())
assert after == state, "global state changed"
model = mujoco.MjModel.from_xml_string(
    "<mujoco><worldbody><body><joint type='hinge'/><geom size='0.1'/></body></worldbody></mujoco>"
)
m = mjx.put_model(model)
d = mjx.step(m, mjx.make_data(m).replace(qvel=mjx.make_data(m).qvel + 1.0))
assert abs(float(d.qpos[0]) - model.opt.timestep) < 1e-6, d.qpos
"""
    result = _run_python(code)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout == "" and result.stderr == ""


def test_importing_the_library_prints_nothing():
    result = _run_python(
        "import sbnc, sbnc.planners, sbnc.tasks, sbnc.backends, sbnc.infra.diagnostics"
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout == "" and result.stderr == ""


def test_warp_backend_says_what_is_missing_in_one_line(capsys):
    """Without warp-lang ``--backend warp`` is one line and exit 2, before compute."""
    from mujoco.mjx import warp as mjx_warp

    from sbnc.backends import BACKEND_NAMES, get_backend
    from sbnc_cli import main

    assert "warp" in BACKEND_NAMES
    if mjx_warp.WARP_INSTALLED:
        pytest.skip("Warp can run here; the test below covers it")
    with pytest.raises(ValueError, match="warp"):
        get_backend("warp")
    code = main(["plan", "--task", "pendulum", "--backend", "warp", "--iterations", "2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "warp-lang" in err[0] and "Traceback" not in err[0]


@pytest.mark.parametrize("graph_mode", [None, "NONE"])
def test_warp_rollout_matches_mjx(pendulum, graph_mode):
    """With warp-lang (Warp's CUDA kernels on a GPU, its CPU kernels elsewhere), the Warp
    rollout follows the MJX one to float tolerance, whichever way it captures graphs."""
    from mujoco.mjx import warp as mjx_warp

    from sbnc.backends import get_backend

    if not mjx_warp.WARP_INSTALLED:
        pytest.skip("warp-lang is not installed")
    controls = 0.3 * jax.random.normal(jax.random.PRNGKey(0), (4, 20, pendulum.nu))
    args = (pendulum, pendulum.nominal_params(), pendulum.initial_state(), controls)
    ref = jax.jit(MJXBackend().rollout, static_argnums=0)(*args)
    backend = dataclasses.replace(get_backend("warp"), graph_mode=graph_mode)
    warp = jax.jit(backend.rollout, static_argnums=0)(*args)
    np.testing.assert_allclose(warp.qpos, ref.qpos, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(warp.qvel, ref.qvel, rtol=1e-4, atol=1e-4)


def test_warp_gives_each_state_its_own_model_under_vmap(pendulum):
    """Per-state models in a vmap over states: each state's rows equal its call alone."""
    from mujoco.mjx import warp as mjx_warp

    from sbnc.backends import get_backend

    if not mjx_warp.WARP_INSTALLED:
        pytest.skip("warp-lang is not installed")
    backend = get_backend("warp")
    nominal = pendulum.nominal_params()
    scales = jnp.array([0.5, 1.0, 2.0])
    params = {
        "body_mass": nominal["body_mass"] * scales[:, None],
        "dof_damping": jnp.broadcast_to(nominal["dof_damping"], (3, 1)) + scales[:, None],
    }
    s0 = pendulum.initial_state()
    controls = 0.5 * jax.random.normal(jax.random.PRNGKey(1), (4, 30, pendulum.nu))

    def roll(p):
        return backend.rollout(pendulum, p, s0, controls)

    together = jax.jit(jax.vmap(roll))(params)
    for i in range(3):
        alone = jax.jit(roll)({name: value[i] for name, value in params.items()})
        np.testing.assert_allclose(together.qpos[i], alone.qpos, rtol=1e-6, atol=1e-6)
    # The models differ enough that a state given another's model would fail above.
    assert float(jnp.abs(together.qpos[0] - together.qpos[2]).max()) > 1e-2
