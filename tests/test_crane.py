"""Tests of the crane model (models/crane.xml) and its task (sbnc.tasks.crane)."""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sbnc.infra.diagnostics import mjx
from sbnc.tasks import get_task
from sbnc.tasks.base import MODELS_DIR, SimState, Task, Trajectory
from sbnc.tasks.crane import WIDE_RANDOMIZATION, Crane, CraneRandomization


@pytest.fixture(scope="module")
def task() -> Crane:
    return Crane()


@pytest.fixture(scope="module")
def model(task: Crane) -> mujoco.MjModel:
    return task.mj_model


def _site(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> np.ndarray:
    return data.site_xpos[model.site(name).id].copy()


def _forward(model: mujoco.MjModel, qpos, qvel=None) -> mujoco.MjData:
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(qpos, np.float64)
    if qvel is not None:
        data.qvel[:] = np.asarray(qvel, np.float64)
    mujoco.mj_forward(model, data)
    return data


def _effective_mass(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """1 / (g M^-1 g^T) of each actuator's transmission g at ``data``'s configuration."""
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    moment = np.zeros((model.nu, model.nv))
    mujoco.mju_sparse2dense(
        moment, data.actuator_moment, data.moment_rownnz, data.moment_rowadr, data.moment_colind
    )
    return np.array([1.0 / (g @ np.linalg.solve(mass, g)) for g in moment])


# Model ---------------------------------------------------------------------


def test_registry_builds_crane() -> None:
    task = get_task("crane", num_knots=4, steps_per_knot=10)
    assert isinstance(task, Crane)
    assert task.name == "crane"
    assert task.horizon_steps == 40


def test_default_horizon_is_8_knots_over_1_6_seconds(task: Crane) -> None:
    """The default plan is 8 knots of 20 steps of 0.01 s, and its controls span 1.6 s.

    Protects the horizon the task's docstring argues for (within the 2 s budget) and that
    a plan's per-step controls, as planners roll them out, cover exactly that horizon.
    """
    assert (task.num_knots, task.steps_per_knot, task.horizon_steps) == (8, 20, 160)
    assert task.dt == pytest.approx(0.01)
    controls = np.asarray(task.knots_to_controls(task.nominal_controls()))
    assert controls.shape == (task.horizon_steps, task.nu)
    assert controls.shape[0] * task.dt == pytest.approx(1.6)


def test_tasks_are_immutable_once_built() -> None:
    """Tasks are static jit arguments hashed by identity, so they must not change."""
    task = get_task("crane", num_knots=4)
    assert hash(task) == object.__hash__(task)
    with pytest.raises(AttributeError, match="immutable"):
        task.num_knots = 5
    with pytest.raises(AttributeError, match="immutable"):
        del task.steps_per_knot
    assert task.num_knots == 4 and task.steps_per_knot == 20
    assert task != get_task("crane", num_knots=4)  # compared by identity


def test_model_sizes_and_options(model: mujoco.MjModel) -> None:
    assert (model.nq, model.nv, model.nu) == (9, 8, 3)
    assert model.opt.timestep == pytest.approx(0.01)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.iterations == 1
    assert model.opt.ls_iterations == 5
    np.testing.assert_allclose(model.dof_damping, 1e-4)
    joint_types = [int(model.jnt_type[i]) for i in range(model.njnt)]
    assert joint_types == [mujoco.mjtJoint.mjJNT_HINGE] * 2 + [mujoco.mjtJoint.mjJNT_FREE]
    luff = model.joint("luff")
    assert luff.limited[0]
    np.testing.assert_allclose(luff.range, [0.0, np.pi / 3], atol=1e-6)
    np.testing.assert_allclose(model.joint("slew").axis, [0, 0, 1])
    assert model.nmocap == 1


def test_geometry_matches_published_numbers(model: mujoco.MjModel) -> None:
    base = model.geom("base")
    np.testing.assert_allclose(base.size, [0.2, 0.2, 0.05])
    data = _forward(model, model.key_qpos[0])
    assert data.geom_xpos[base.id][2] == pytest.approx(0.3)
    boom = model.geom("boom")
    assert sorted(2 * boom.size) == pytest.approx(sorted([2.44, 0.075, 0.075]))
    assert model.body("boom").mass[0] == pytest.approx(2.44 * 0.075 * 0.075 * 100)
    payload = model.geom("payload")
    assert payload.type[0] == mujoco.mjtGeom.mjGEOM_CAPSULE
    np.testing.assert_allclose(payload.size[:2], [0.01, 0.15])
    # The boom is 2.44 m from the luff axis to the tip site.
    tip = _site(model, data, "boom_tip")
    anchor = data.xanchor[model.joint("luff").id]
    assert np.linalg.norm(tip - anchor) == pytest.approx(2.44, abs=1e-6)


def test_position_actuators(model: mujoco.MjModel) -> None:
    kp = np.array([10.0, 100.0, 10.0])
    assert [model.actuator(i).name for i in range(3)] == ["slew", "luff", "hoist"]
    np.testing.assert_allclose(model.actuator_gainprm[:, 0], kp)
    np.testing.assert_allclose(model.actuator_biasprm[:, 1], -kp)
    assert np.all(model.actuator_biasprm[:, 2] < 0), "position servos need velocity damping"
    np.testing.assert_allclose(model.actuator_ctrlrange, [[-1, 1], [0, 1], [0.05, 2.0]])
    assert np.all(model.actuator_ctrllimited)
    assert list(model.actuator_forcelimited) == [0, 0, 1]
    np.testing.assert_allclose(model.actuator_forcerange[2], [-10.0, 0.0])
    trn = list(model.actuator_trntype)
    assert trn == [mujoco.mjtTrn.mjTRN_JOINT] * 2 + [mujoco.mjtTrn.mjTRN_TENDON]
    assert model.actuator_trnid[0, 0] == model.joint("slew").id
    assert model.actuator_trnid[1, 0] == model.joint("luff").id


def test_servos_are_critically_damped(model: mujoco.MjModel) -> None:
    # dampratio is resolved at qpos0; check kv = 2 sqrt(kp m_eff) there.
    data = _forward(model, model.qpos0)
    kv = -model.actuator_biasprm[:, 2]
    ratio = kv / (2 * np.sqrt(model.actuator_gainprm[:, 0] * _effective_mass(model, data)))
    np.testing.assert_allclose(ratio, 1.0, rtol=1e-6)
    # And close to 1 at the nominal (keyframe) pose too.
    data = _forward(model, model.key_qpos[0])
    ratio = kv / (2 * np.sqrt(model.actuator_gainprm[:, 0] * _effective_mass(model, data)))
    np.testing.assert_allclose(ratio, 1.0, rtol=0.1)


def test_cable_is_spatial_tendon_from_tip_to_payload_top(model: mujoco.MjModel) -> None:
    assert model.ntendon == 1
    adr, num = model.tendon_adr[0], model.tendon_num[0]
    assert num == 2
    assert list(model.wrap_type[adr : adr + 2]) == [mujoco.mjtWrap.mjWRAP_SITE] * 2
    assert list(model.wrap_objid[adr : adr + 2]) == [
        model.site("boom_tip").id,
        model.site("payload_top").id,
    ]
    assert model.actuator_trnid[2, 0] == 0
    data = _forward(model, model.key_qpos[0])
    length = np.linalg.norm(_site(model, data, "boom_tip") - _site(model, data, "payload_top"))
    assert data.ten_length[0] == pytest.approx(length)


def test_nothing_collides(model: mujoco.MjModel) -> None:
    data = _forward(model, model.key_qpos[0])
    data.qpos[model.jnt_qposadr[2] + 2] = -1.0  # payload sunk through the floor
    mujoco.mj_forward(model, data)
    assert data.ncon == 0


def test_keyframe_is_nominal_start(model: mujoco.MjModel) -> None:
    assert model.nkey >= 1
    data = _forward(model, model.key_qpos[0])
    payload = data.xpos[model.body("payload").id]
    np.testing.assert_allclose(payload, [0.0, 2.32, 0.3], atol=1e-6)
    np.testing.assert_allclose(_site(model, data, "target"), [0.05, 2.0, 0.3], atol=1e-9)
    # Hanging straight down: the tip is above the payload's top.
    tip, top = _site(model, data, "boom_tip"), _site(model, data, "payload_top")
    np.testing.assert_allclose(tip[:2], top[:2], atol=1e-5)
    assert tip[2] > top[2]
    np.testing.assert_allclose(model.key_qvel[0], 0.0)
    ctrl = model.key_ctrl[0]
    assert np.all(ctrl >= model.actuator_ctrlrange[:, 0])
    assert np.all(ctrl <= model.actuator_ctrlrange[:, 1])


def test_keyframe_simulation_is_stable(model: mujoco.MjModel) -> None:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    start = _site(model, data, "payload_end")
    drift = 0.0
    for _ in range(300):
        mujoco.mj_step(model, data)
        assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
        drift = max(drift, np.linalg.norm(_site(model, data, "payload_end") - start))
    assert drift < 1e-3
    assert np.abs(data.qvel).max() < 1e-3


# Sensors and costs ---------------------------------------------------------


def test_sensors_are_payload_end_relative_to_target(model: mujoco.MjModel) -> None:
    rng = np.random.default_rng(0)
    for _ in range(5):
        qpos = model.key_qpos[0].copy()
        qpos[:2] += rng.uniform(-0.3, 0.3, 2)
        qpos[2:5] += rng.normal(0, 0.2, 3)
        quat = rng.normal(size=4)
        qpos[5:9] = quat / np.linalg.norm(quat)
        qvel = rng.normal(size=model.nv)
        data = _forward(model, qpos, qvel)
        rel = _site(model, data, "payload_end") - _site(model, data, "target")
        np.testing.assert_allclose(data.sensordata[0:3], rel, atol=1e-9)
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(
            model, data, mujoco.mjtObj.mjOBJ_SITE, model.site("payload_end").id, vel, 0
        )
        np.testing.assert_allclose(data.sensordata[3:6], vel[3:], atol=1e-9)
        assert np.linalg.norm(data.sensordata[3:6]) > 0


def test_costs_match_hand_computation(task: Crane) -> None:
    sensordata = jnp.array([0.3, -0.4, 1.2, 2.0, -1.0, 0.5])
    expected = 0.3**2 + 0.4**2 + 1.2**2 + 0.1 * (4.0 + 1.0 + 0.25)
    qpos, qvel = task.initial_state()
    ctrl = jnp.ones(3)
    assert float(task.running_cost(qpos, qvel, sensordata, ctrl)) == pytest.approx(expected)
    assert float(task.terminal_cost(qpos, qvel, sensordata)) == pytest.approx(expected)
    # The costs read only the sensors.
    assert float(task.running_cost(qpos + 1, qvel + 1, sensordata, 5 * ctrl)) == pytest.approx(
        expected
    )
    traj = Trajectory(
        jnp.tile(qpos, (3, 1)),
        jnp.tile(qvel, (3, 1)),
        jnp.stack([sensordata, 2 * sensordata, 0 * sensordata]),
        jnp.zeros((3, 3)),
    )
    assert float(jax.jit(task.trajectory_cost)(traj)) == pytest.approx(
        task.dt * (expected + 4 * expected)
    )


def test_cost_of_a_simulated_state(task: Crane, model: mujoco.MjModel) -> None:
    data = _forward(model, model.key_qpos[0], np.linspace(-1, 1, model.nv))
    rel = _site(model, data, "payload_end") - _site(model, data, "target")
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(
        model, data, mujoco.mjtObj.mjOBJ_SITE, model.site("payload_end").id, vel, 0
    )
    cost = task.running_cost(data.qpos, data.qvel, jnp.asarray(data.sensordata), data.ctrl)
    assert float(cost) == pytest.approx(rel @ rel + 0.1 * vel[3:] @ vel[3:], rel=1e-5)


def test_nominal_controls_hold_the_keyframe(task: Crane, model: mujoco.MjModel) -> None:
    """The nominal plan is the keyframe's control, unchanged by clipping to the bounds."""
    x = task.nominal_controls()
    assert x.shape == (task.num_knots, 3)
    # Exactly the float32 keyframe control: the bounds clip none of it.
    key_ctrl = model.key_ctrl[0].astype(np.float32)
    np.testing.assert_array_equal(x, np.tile(key_ctrl, (task.num_knots, 1)))
    assert np.all((key_ctrl > task.u_min) & (key_ctrl < task.u_max))


# Initial states ------------------------------------------------------------


def test_boom_tip_matches_mujoco(task: Crane, model: mujoco.MjModel) -> None:
    rng = np.random.default_rng(1)
    tip = jax.jit(task.boom_tip)
    for slew, luff in rng.uniform([-3, 0], [3, 1], (6, 2)):
        qpos = model.key_qpos[0].copy()
        qpos[:2] = slew, luff
        data = _forward(model, qpos)
        np.testing.assert_allclose(tip(slew, luff), _site(model, data, "boom_tip"), atol=1e-5)


def test_sampled_initial_states(task: Crane, model: mujoco.MjModel) -> None:
    states = jax.jit(lambda k: task.sample_initial_states(k, 256))(jax.random.PRNGKey(0))
    qpos, qvel = np.asarray(states.qpos), np.asarray(states.qvel)
    assert qpos.shape == (256, 9) and qvel.shape == (256, 8)
    assert np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))
    np.testing.assert_allclose(np.linalg.norm(qpos[:, 5:9], axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(qvel, 0.0)
    assert np.all((qpos[:, 0] >= -1) & (qpos[:, 0] <= 1))
    assert np.all((qpos[:, 1] > 0) & (qpos[:, 1] < np.pi / 3))
    dist, cable, misalign = [], [], []
    for q in qpos:
        data = _forward(model, q)
        dist.append(np.linalg.norm(data.sensordata[0:3]))
        tip, top = _site(model, data, "boom_tip"), _site(model, data, "payload_top")
        cable.append(data.ten_length[0])
        # The payload hangs on a straight cable and lies along it.
        axis = data.xmat[model.body("payload").id].reshape(3, 3)[:, 2]
        misalign.append(np.linalg.norm(axis - (tip - top) / np.linalg.norm(tip - top)))
        assert _site(model, data, "payload_end")[2] > 0.0
    dist = np.array(dist)
    assert np.all((dist >= 0.3 - 1e-5) & (dist <= 1.5 + 1e-5))
    assert np.all((np.array(cable) > 0.3 - 1e-4) & (np.array(cable) < 1.5 + 1e-4))
    assert max(misalign) < 1e-4
    # A spread of starts, not one repeated state.
    assert dist.max() - dist.min() > 0.8
    assert qpos[:, 0].std() > 0.2
    assert np.abs(qpos[:, 5:9] - [1, 0, 0, 0]).max() > 0.05


def test_sampling_is_deterministic_per_key(task: Crane) -> None:
    sample = jax.jit(task.sample_initial_state)
    a, b = sample(jax.random.PRNGKey(3)), sample(jax.random.PRNGKey(3))
    c = sample(jax.random.PRNGKey(4))
    np.testing.assert_array_equal(a.qpos, b.qpos)
    assert not np.allclose(a.qpos, c.qpos)


def test_state_noise(task: Crane) -> None:
    state = task.initial_state()
    noisy = jax.jit(jax.vmap(task.state_noise, in_axes=(0, None)))(
        jax.random.split(jax.random.PRNGKey(0), 512), state
    )
    np.testing.assert_allclose(np.linalg.norm(noisy.qpos[:, 5:9], axis=1), 1.0, atol=1e-5)
    dq = np.asarray(noisy.qpos[:, :5] - state.qpos[:5])
    dv = np.asarray(noisy.qvel - state.qvel)
    assert np.std(dq) == pytest.approx(0.01, rel=0.1)
    assert np.std(dv) == pytest.approx(0.01, rel=0.1)
    assert abs(np.mean(dv)) < 2e-3


# Domain randomisation ------------------------------------------------------


def _model_arrays(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(model):
        if name.startswith("_"):
            continue
        value = getattr(model, name)
        if isinstance(value, np.ndarray):
            out[name] = value.copy()
    return out


def test_randomize_params_changes_exactly_the_named_fields(task: Crane) -> None:
    model = task.mj_model
    before = _model_arrays(model)
    assert len(before) > 100
    # The wide ranges vary every field (the published ones keep the servos' kv and the cable).
    params = jax.jit(lambda k: task.randomize_params(k, WIDE_RANDOMIZATION))(jax.random.PRNGKey(0))
    assert set(params) == set(task.randomized_fields)
    nominal = task.nominal_params()
    for name, value in params.items():
        assert value.shape == nominal[name].shape and value.dtype == nominal[name].dtype
    real = copy.deepcopy(model)
    for name, value in params.items():
        getattr(real, name)[:] = np.asarray(value)
    after = _model_arrays(real)
    changed = {name for name in before if not np.array_equal(before[name], after[name])}
    assert changed == set(task.randomized_fields)
    # The task's own model is untouched.
    for name, value in _model_arrays(model).items():
        np.testing.assert_array_equal(value, before[name], err_msg=name)


def _close_each(batch: np.ndarray, nominal: np.ndarray, **tol: float) -> None:
    """Every entry of a batch equals the nominal array."""
    np.testing.assert_allclose(batch, np.broadcast_to(nominal, batch.shape), **tol)


def test_randomize_params_ranges(task: Crane) -> None:
    model = task.mj_model
    params = jax.jit(jax.vmap(task.randomize_params))(jax.random.split(jax.random.PRNGKey(1), 256))
    params = {k: np.asarray(v, np.float64) for k, v in params.items()}
    payload = model.body("payload").id

    damping = params["dof_damping"] / model.dof_damping
    assert np.allclose(damping, damping[:, :1], rtol=1e-5), "one multiplier for all dofs"
    assert np.all((damping >= 0.05 * (1 - 1e-5)) & (damping <= 20 * (1 + 1e-5)))
    assert damping[:, 0].max() > 10 and damping[:, 0].min() < 2

    mass = params["body_mass"][:, payload] / model.body_mass[payload]
    inertia = params["body_inertia"][:, payload] / model.body_inertia[payload]
    np.testing.assert_allclose(inertia, np.repeat(mass[:, None], 3, axis=1), rtol=1e-5)
    assert np.all((mass >= 0.5 * (1 - 1e-5)) & (mass <= 2 * (1 + 1e-5)))
    assert mass.max() > 1.5 and mass.min() < 0.7
    others = np.arange(model.nbody) != payload
    _close_each(params["body_mass"][:, others], model.body_mass[others], rtol=1e-6)
    _close_each(params["body_inertia"][:, others], model.body_inertia[others], rtol=1e-6)

    gain, bias = params["actuator_gainprm"], params["actuator_biasprm"]
    offset = gain[:, :, 0] - model.actuator_gainprm[None, :, 0]
    assert np.all(np.abs(offset) <= 5 + 1e-4)
    assert offset.max() > 3 and offset.min() < -3
    # Each actuator has its own offset.
    assert np.abs(offset[:, 0] - offset[:, 2]).max() > 1
    _close_each(gain[:, :, 1:], model.actuator_gainprm[:, 1:], atol=1e-6)
    np.testing.assert_allclose(bias[:, :, 1], -gain[:, :, 0], rtol=1e-6)
    np.testing.assert_allclose(bias[:, :, 0], 0.0)
    _close_each(bias[:, :, 2:], model.actuator_biasprm[:, 2:], rtol=1e-6)


def _c_model_with(params: dict, integrator: int) -> mujoco.MjModel:
    """A C-engine copy of the crane with ``params`` applied.

    mj_setConst refreshes what the compiler derived from the masses (dof_M0, which the C
    engine's mass matrix reads for the free payload, subtree masses, inverse weights); it
    leaves the randomised fields themselves alone (the dampratio is already resolved).
    """
    model = mujoco.MjModel.from_xml_path(str(MODELS_DIR / "crane.xml"))
    for name, value in params.items():
        getattr(model, name)[:] = np.asarray(value)
    mujoco.mj_setConst(model, mujoco.MjData(model))
    model.opt.integrator = integrator
    return model


# Only the servos' kv, the cable's damping and the hoist's force limit differ from f_sim.
_SERVOS_AND_CABLE = CraneRandomization(
    damping=(1.0, 1.0),
    payload_mass=(1.0, 1.0),
    kp_offset=(0.0, 0.0),
    kv=(0.3, 0.3),
    cable_damping=(1.0, 1.0),
    hoist_force=(0.15, 0.15),
)


@pytest.mark.parametrize("ranges", [None, _SERVOS_AND_CABLE], ids=["published", "servos"])
def test_mjx_step_with_randomized_params_matches_mujoco(
    task: Crane, ranges: CraneRandomization | None
) -> None:
    # The costs read MJX's sensordata, so the frame sensors must work there, and f_real's
    # parameters must reach MJX's dynamics (through Model.replace, as planners apply them)
    # as they reach the C engine's. Both use Euler here: under implicitfast, MuJoCo C 3.17
    # leaves the cable damping's coupling of the crane's and the payload's kinematic trees
    # out of qDeriv while MJX keeps it, so the engines differ there (~1e-2 m in 20 steps).
    params = task.randomize_params(jax.random.PRNGKey(5), ranges)
    euler = mujoco.mjtIntegrator.mjINT_EULER
    real = _c_model_with(params, euler)
    nominal = _c_model_with(task.nominal_params(), euler)
    state = task.sample_initial_state(jax.random.PRNGKey(6))
    ctrl = np.array([0.5, 0.6, 1.0])

    mx = mjx.put_model(nominal).replace(**params)
    dx = mjx.make_data(mx).replace(qpos=state.qpos, qvel=state.qvel, ctrl=jnp.asarray(ctrl))
    step = jax.jit(mjx.step)
    data, data_nom = mujoco.MjData(real), mujoco.MjData(nominal)
    for d in (data, data_nom):
        d.qpos[:], d.qvel[:], d.ctrl[:] = np.asarray(state.qpos), 0.0, ctrl
    for _ in range(10):
        dx = step(mx, dx)
        mujoco.mj_step(real, data)
        mujoco.mj_step(nominal, data_nom)
    assert np.all(np.isfinite(np.asarray(dx.sensordata)))
    np.testing.assert_allclose(dx.sensordata, data.sensordata, atol=1e-4)
    np.testing.assert_allclose(dx.qvel, data.qvel, atol=1e-4)
    # The randomised parameters matter: the nominal model moves differently.
    assert np.abs(data_nom.qvel - data.qvel).max() > 1e-2


def test_sim_state_type(task: Crane) -> None:
    state = task.sample_initial_state(jax.random.PRNGKey(0))
    assert isinstance(state, SimState)
    assert state.qpos.dtype == jnp.float32 and state.qvel.dtype == jnp.float32


def test_goal_error_is_the_payload_distance() -> None:
    task = Crane()
    sens = np.array([0.3, -0.4, 0.0, 1.0, 2.0, 3.0], np.float32)
    assert float(task.goal_error(None, None, sens)) == pytest.approx(0.5, rel=1e-6)


# Randomisation ranges ------------------------------------------------------


@pytest.mark.parametrize(
    ("fields", "named"),
    [
        ({"damping": (20.0, 0.05)}, "damping has low 20.0 > high 0.05"),
        ({"payload_mass": (-1.0, 2.0)}, "payload_mass"),
        ({"payload_mass": (0.0, 2.0)}, "payload_mass"),
        ({"kv": (float("nan"), 1.0)}, "kv"),
        ({"hoist_force": (0.5, float("inf"))}, "hoist_force"),
        ({"cable_damping": (-0.1, 1.0)}, "cable_damping"),
        ({"kp_offset": (1.0,)}, "kp_offset"),
        ({"kp_offset": "-5,5"}, "kp_offset"),
        ({"state_noise_std": -0.01}, "state_noise_std"),
        ({"state_noise_std": float("nan")}, "state_noise_std"),
    ],
)
def test_randomization_refuses_bad_ranges(fields: dict, named: str) -> None:
    with pytest.raises(ValueError, match=named) as err:
        CraneRandomization(**fields)
    assert "\n" not in str(err.value)


def test_randomization_defaults_are_the_published_ranges() -> None:
    r = CraneRandomization(kp_offset=[-5, 5])
    assert r == CraneRandomization() and r.kp_offset == (-5.0, 5.0)
    assert (r.damping, r.payload_mass, r.state_noise_std) == ((0.05, 20.0), (0.5, 2.0), 0.01)
    assert (r.kv, r.cable_damping, r.hoist_force) == ((1.0, 1.0), (0.0, 0.0), (1.0, 1.0))


def _published_draw(task: Crane, key: jax.Array) -> dict[str, jax.Array]:
    """The published randomisation as drawn before its ranges became an input."""
    p = task.nominal_params()
    k_damp, k_mass, k_kp = jax.random.split(key, 3)
    damping = jax.random.uniform(k_damp, minval=0.05, maxval=20.0)
    mass = jax.random.uniform(k_mass, minval=0.5, maxval=2.0)
    kp = p["actuator_gainprm"][:, 0] + jax.random.uniform(k_kp, (task.nu,), minval=-5.0, maxval=5.0)
    b = task.mj_model.body("payload").id
    return {
        "dof_damping": p["dof_damping"] * damping,
        "body_mass": p["body_mass"].at[b].multiply(mass),
        "body_inertia": p["body_inertia"].at[b].multiply(mass),
        "actuator_gainprm": p["actuator_gainprm"].at[:, 0].set(kp),
        "actuator_biasprm": p["actuator_biasprm"].at[:, 1].set(-kp),
    }


@pytest.mark.parametrize("seed", [0, 1, 7, 123])
def test_default_ranges_draw_bit_identically_to_the_published_draws(task: Crane, seed: int) -> None:
    key = jax.random.PRNGKey(seed)
    before = _published_draw(task, key)
    nominal = task.nominal_params()
    for params in (
        task.randomize_params(key),
        jax.jit(lambda k: task.randomize_params(k, CraneRandomization()))(key),
    ):
        for name in task.randomized_fields:
            np.testing.assert_array_equal(params[name], before.get(name, nominal[name]), name)
    state = task.sample_initial_state(key)
    k_pos, k_vel = jax.random.split(key)
    noisy = task.state_noise(key, state, CraneRandomization())
    np.testing.assert_array_equal(noisy.qvel, state.qvel + 0.01 * jax.random.normal(k_vel, (8,)))
    np.testing.assert_array_equal(
        noisy.qpos[:5], (state.qpos + 0.01 * jax.random.normal(k_pos, (9,)))[:5]
    )


def test_new_ranges_change_their_fields_only(task: Crane) -> None:
    ranges = CraneRandomization(kv=(0.5, 2.0), cable_damping=(0.5, 1.5), hoist_force=(0.2, 0.6))
    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    draw = jax.jit(jax.vmap(lambda k: task.randomize_params(k, ranges)))
    params = {k: np.asarray(v, np.float64) for k, v in draw(keys).items()}
    published = {
        k: np.asarray(v, np.float64) for k, v in jax.vmap(task.randomize_params)(keys).items()
    }
    model = task.mj_model

    kv = params["actuator_biasprm"][:, :, 2] / model.actuator_biasprm[None, :, 2]
    assert np.all((kv >= 0.5 - 1e-5) & (kv <= 2.0 + 1e-5))
    assert kv.min() < 0.7 and kv.max() > 1.7
    assert np.abs(kv[:, 0] - kv[:, 1]).max() > 0.5, "one multiplier per servo"
    cable = params["tendon_damping"][:, model.tendon("cable").id]
    assert np.all((cable >= 0.5 - 1e-6) & (cable <= 1.5 + 1e-6)) and np.ptp(cable) > 0.5
    force = params["actuator_forcerange"][:, model.actuator("hoist").id, 0] / -10.0
    assert np.all((force >= 0.2 - 1e-6) & (force <= 0.6 + 1e-6)) and np.ptp(force) > 0.2
    np.testing.assert_array_equal(params["actuator_forcerange"][:, :, 1], 0.0)
    # The published fields draw what the published ranges draw from the same keys.
    for name in ("dof_damping", "body_mass", "body_inertia", "actuator_gainprm"):
        np.testing.assert_array_equal(params[name], published[name], name)
    np.testing.assert_array_equal(
        params["actuator_biasprm"][:, :, :2], published["actuator_biasprm"][:, :, :2]
    )


def test_state_noise_std_comes_from_the_ranges(task: Crane) -> None:
    state = task.initial_state()
    keys = jax.random.split(jax.random.PRNGKey(0), 512)
    for std in (0.0, 0.05):
        ranges = CraneRandomization(state_noise_std=std)
        noisy = jax.vmap(lambda k, r=ranges: task.state_noise(k, state, r))(keys)
        dv = np.asarray(noisy.qvel - state.qvel)
        assert np.std(dv) == pytest.approx(std, rel=0.1, abs=1e-9)


def test_drawn_values_read_back_what_randomize_params_drew(task: Crane) -> None:
    point = CraneRandomization(
        damping=(2.5, 2.5),
        payload_mass=(3.0, 3.0),
        kp_offset=(-4.0, -4.0),
        kv=(0.5, 0.5),
        cable_damping=(0.75, 0.75),
        hoist_force=(0.4, 0.4),
    )
    values = task.drawn_values(task.randomize_params(jax.random.PRNGKey(2), point))
    assert set(values) == {
        "damping",
        "payload_mass",
        "kp_offset",
        "kv",
        "cable_damping",
        "hoist_force",
    }
    for name, value in values.items():
        np.testing.assert_allclose(
            value, np.full(np.shape(value), getattr(point, name)[0]), rtol=1e-5, atol=1e-5
        )
    assert np.shape(values["kp_offset"]) == np.shape(values["kv"]) == (task.nu,)
    # Random draws fall in their ranges, per actuator where the draw is per actuator.
    keys = jax.random.split(jax.random.PRNGKey(3), 16)
    for key in keys:
        drawn = task.drawn_values(task.randomize_params(key, WIDE_RANDOMIZATION))
        for name, value in drawn.items():
            low, high = getattr(WIDE_RANDOMIZATION, name)
            assert np.all((value >= low - 1e-4) & (value <= high + 1e-4)), (name, value)
    nominal = task.drawn_values(task.nominal_params())
    assert nominal["payload_mass"] == nominal["hoist_force"] == nominal["damping"] == 1.0
    assert Task.drawn_values(task, task.nominal_params()) == {}
