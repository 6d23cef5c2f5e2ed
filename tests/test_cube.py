"""Tests of the CubeRotation task and its model, run with MuJoCo's C engine only.

Batched (vmapped) MJX rollouts of this contact-rich model can deadlock XLA's CPU runtime, so
every simulation here uses plain ``mujoco``; the cost functions (jax) are evaluated on the
arrays it produces.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sbnc.tasks import Trajectory, get_task
from sbnc.tasks.cube import CubeQuarterTurn, CubeRotation
from sbnc.tasks.geometry import quat_mul, yaw_quat

# The published joint ranges (rad) of the LEAP hand.
FINGER_RANGES = {
    "mcp": (-1.114, 1.43),
    "rot": (-1.047, 1.047),
    "pip": (-1.306, 1.085),
    "dip": (-1.166, 1.242),
}
THUMB_RANGES = {
    "cmc": (-1.149, 1.294),
    "axl": (-1.149, 1.294),
    "mcp": (-1.27, 1.643),
    "ipl": (-1.34, 1.88),
}
PUBLISHED_RANGES = {
    **{f"{f}_{j}": r for f in ("if", "mf", "rf") for j, r in FINGER_RANGES.items()},
    **{f"th_{j}": r for j, r in THUMB_RANGES.items()},
}
HAND_JOINTS = list(PUBLISHED_RANGES)  # the published order, which the actuators follow
PRIMITIVES = {
    int(t)
    for t in (
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        mujoco.mjtGeom.mjGEOM_BOX,
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        mujoco.mjtGeom.mjGEOM_ELLIPSOID,
    )
}
GRASP_XY = np.array([0.11, 0.0])


@pytest.fixture(scope="module")
def task() -> CubeRotation:
    """The quarter-turn cube: the model and cost tests below read a 90 degree goal."""
    return CubeQuarterTurn()


@pytest.fixture(scope="module")
def model(task: CubeRotation) -> mujoco.MjModel:
    return task.mj_model


def home_data(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    return data


def simulate(model: mujoco.MjModel, qpos: np.ndarray, ctrl: np.ndarray, seconds: float):
    """Hold ``ctrl`` from rest at ``qpos``; return the per-step (qpos, qvel, ctrl) arrays."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    data.ctrl[:] = ctrl
    qs, vs = [], []
    for _ in range(round(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
        qs.append(data.qpos.copy())
        vs.append(data.qvel.copy())
    qs, vs = np.array(qs), np.array(vs)
    return qs, vs, np.tile(ctrl, (len(qs), 1))


def qpos_with_cube_quat(task: CubeRotation, quat) -> jax.Array:
    return task.home_qpos.at[19:23].set(jnp.asarray(quat, jnp.float32))


# Model ---------------------------------------------------------------------


def test_sizes(model: mujoco.MjModel) -> None:
    assert (model.nq, model.nv, model.nu) == (23, 22, 16)
    assert model.njnt == 17


def test_simulation_options(model: mujoco.MjModel) -> None:
    opt = model.opt
    assert opt.timestep == pytest.approx(0.01)
    assert opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert opt.impratio == pytest.approx(0.1)
    assert (opt.iterations, opt.ls_iterations) == (4, 10)
    assert opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP


def test_joints_as_published(model: mujoco.MjModel) -> None:
    for name, (lo, hi) in PUBLISHED_RANGES.items():
        joint = model.joint(name)
        assert joint.type[0] == mujoco.mjtJoint.mjJNT_HINGE, name
        assert model.jnt_limited[joint.id], name
        np.testing.assert_allclose(joint.range, (lo, hi), err_msg=name)
        np.testing.assert_allclose(joint.axis, (0.0, 0.0, -1.0), err_msg=name)
        np.testing.assert_allclose(joint.damping, 0.05, err_msg=name)
        np.testing.assert_allclose(joint.armature, 0.001, err_msg=name)
    assert model.joint("cube").type[0] == mujoco.mjtJoint.mjJNT_FREE


def test_actuators_are_position_servos_on_the_joint_ranges(model: mujoco.MjModel) -> None:
    for i in range(model.nu):
        joint_id = model.actuator_trnid[i, 0]
        assert model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
        assert model.joint(joint_id).name == HAND_JOINTS[i]  # actuators in joint order
        assert model.actuator_dyntype[i] == mujoco.mjtDyn.mjDYN_NONE
        assert model.actuator_gaintype[i] == mujoco.mjtGain.mjGAIN_FIXED
        assert model.actuator_biastype[i] == mujoco.mjtBias.mjBIAS_AFFINE
        # force = kp * ctrl - kp * q - kv * qdot
        assert model.actuator_gainprm[i, 0] == pytest.approx(0.2)
        np.testing.assert_allclose(model.actuator_biasprm[i, :3], (0.0, -0.2, -0.01))
        assert model.actuator_ctrllimited[i] and model.actuator_forcelimited[i]
        np.testing.assert_allclose(model.actuator_ctrlrange[i], model.jnt_range[joint_id])
        np.testing.assert_allclose(model.actuator_forcerange[i], (-1.0, 1.0))


def test_link_masses_as_published(model: mujoco.MjModel) -> None:
    masses = {"palm": 0.237, "if_bs": 0.044, "if_px": 0.032, "if_md": 0.037, "if_ds": 0.016}
    masses |= {"th_mp": 0.032, "th_bs": 0.003, "th_px": 0.038, "th_ds": 0.049, "cube": 0.108}
    for body, mass in masses.items():
        assert model.body(body).mass[0] == pytest.approx(mass, rel=1e-6), body


def test_only_primitive_geoms(model: mujoco.MjModel) -> None:
    assert model.nmesh == 0 and model.nhfield == 0
    for g in range(model.ngeom):
        assert int(model.geom_type[g]) in PRIMITIVES, model.geom(g).name


def test_cube_and_grasp_site(model: mujoco.MjModel) -> None:
    cube = model.geom("cube")
    assert cube.type[0] == mujoco.mjtGeom.mjGEOM_BOX
    np.testing.assert_allclose(cube.size, 0.035)
    data = home_data(model)
    np.testing.assert_allclose(data.site("grasp").xpos, (0.11, 0.0, 0.087), atol=1e-9)
    # The reference is the seat: the home cube sits within 5 mm of it in 3-D.
    assert np.linalg.norm(data.body("cube").xpos - data.site("grasp").xpos) < 5e-3


def test_hand_geoms_touch_only_the_cube(model: mujoco.MjModel) -> None:
    def can_collide(a: int, b: int) -> bool:
        return bool(
            (model.geom_contype[a] & model.geom_conaffinity[b])
            or (model.geom_contype[b] & model.geom_conaffinity[a])
        )

    cube = model.geom("cube").id
    hand = [g for g in range(model.ngeom) if model.geom_bodyid[g] != model.geom_bodyid[cube]]
    touching = [g for g in hand if can_collide(g, cube)]
    assert len(touching) >= 10  # every finger can touch the cube
    assert not any(can_collide(a, b) for a in hand for b in hand)
    # Few candidate pairs keep MJX's collision stage small: three spheres per link shape
    # (nine per finger, six on the thumb) and the palm's box.
    assert len(touching) <= 34


# Home keyframe ---------------------------------------------------------------


def test_home_is_the_first_keyframe(task: CubeRotation, model: mujoco.MjModel) -> None:
    assert model.key(0).name == "home"
    np.testing.assert_allclose(task.initial_state().qpos, model.key_qpos[0], atol=1e-6)
    np.testing.assert_allclose(task.initial_state().qvel, 0.0)


def test_home_cube_is_seated_on_the_fingers(model: mujoco.MjModel) -> None:
    data = home_data(model)
    cube = model.geom("cube").id
    cube_contacts = [c for c in data.contact[: data.ncon] if cube in (c.geom1, c.geom2)]
    fingers = {model.geom(c.geom2 if c.geom1 == cube else c.geom1).name[:2] for c in cube_contacts}
    assert {"if", "mf", "rf"} <= fingers  # resting on three fingers
    assert min(c.dist for c in data.contact[: data.ncon]) > -0.002  # small penetration
    # the cube is well clear of the palm: it rests on the fingers, not in the palm
    fromto = np.zeros(6)
    gap = mujoco.mj_geomDistance(model, data, cube, model.geom("palm").id, 0.5, fromto)
    assert gap > 0.02
    centre = data.body("cube").xpos
    assert np.linalg.norm(centre[:2] - GRASP_XY) < 0.01
    assert 0.07 < centre[2] < 0.11
    # the cube starts level, so that a turn about the vertical keeps it seated
    assert np.abs(data.body("cube").xmat.reshape(3, 3)[2, 2]) > np.cos(np.radians(3.0))


def test_holding_the_home_ctrl_keeps_the_cube_in_the_grasp(model: mujoco.MjModel) -> None:
    qs, _, _ = simulate(model, model.key_qpos[0], model.key_ctrl[0], 0.5)
    xy_err = np.linalg.norm(qs[:, 16:18] - GRASP_XY, axis=1)
    assert xy_err.max() < 0.02
    assert qs[-1, 18] > model.key_qpos[0, 18] - 0.01  # still on the fingers


def test_sampled_initial_states_are_seated_too(task: CubeRotation, model: mujoco.MjModel) -> None:
    states = jax.jit(task.sample_initial_states, static_argnums=1)(jax.random.PRNGKey(0), 4)
    for qpos in np.asarray(states.qpos, np.float64):
        qs, _, _ = simulate(model, qpos, model.key_ctrl[0], 0.5)
        assert np.linalg.norm(qs[:, 16:18] - GRASP_XY, axis=1).max() < 0.02
        assert qs[-1, 18] > model.key_qpos[0, 18] - 0.01


def test_zero_control_drops_the_cube(model: mujoco.MjModel) -> None:
    # As on the published model, the grasp exists only while the servos push.
    qs, _, _ = simulate(model, model.key_qpos[0], np.zeros(model.nu), 1.0)
    assert model.key_qpos[0, 18] - qs[-1, 18] > 0.03


# Costs ---------------------------------------------------------------------


def test_cube_slices_follow_the_model(task: CubeRotation, model: mujoco.MjModel) -> None:
    data = home_data(model)
    qpos = jnp.asarray(data.qpos, jnp.float32)
    np.testing.assert_allclose(task.cube_position(qpos), data.body("cube").xpos, atol=1e-6)
    np.testing.assert_allclose(task.cube_quat(qpos), data.body("cube").xquat, atol=1e-6)


def test_default_goal_is_home_turned_90_degrees_about_vertical(task: CubeRotation) -> None:
    home = task.cube_quat(task.home_qpos)
    expected = quat_mul(yaw_quat(np.pi / 2), home)
    assert abs(float(jnp.dot(task.goal_quat, expected))) == pytest.approx(1.0, abs=1e-6)
    err = task.orientation_error(task.home_qpos)
    assert float(jnp.sum(err**2)) == pytest.approx((np.pi / 2) ** 2, rel=1e-4)
    # the remaining turn is about the vertical
    np.testing.assert_allclose(np.abs(err) / np.linalg.norm(err), (0, 0, 1), atol=0.01)


def test_orientation_error_zero_at_goal_and_double_cover(task: CubeRotation) -> None:
    at_goal = qpos_with_cube_quat(task, task.goal_quat)
    np.testing.assert_allclose(task.orientation_error(at_goal), 0.0, atol=1e-5)
    at_minus_goal = qpos_with_cube_quat(task, -task.goal_quat)
    np.testing.assert_allclose(task.orientation_error(at_minus_goal), 0.0, atol=1e-5)
    assert np.all(np.isfinite(jax.grad(lambda q: jnp.sum(task.orientation_error(q) ** 2))(at_goal)))

    quats = np.array(jax.random.normal(jax.random.PRNGKey(3), (64, 4)), np.float64)
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    for q in quats:
        plus = task.orientation_error(qpos_with_cube_quat(task, q))
        minus = task.orientation_error(qpos_with_cube_quat(task, -q))
        np.testing.assert_allclose(plus, minus, atol=1e-5)
        assert float(jnp.linalg.norm(plus)) <= np.pi + 1e-5
        # MuJoCo's own quaternion difference: the rotation vector of goal^-1 * q
        ref = np.zeros(3)
        mujoco.mju_subQuat(ref, q, np.asarray(task.goal_quat, np.float64))
        np.testing.assert_allclose(plus, ref, atol=2e-4)


def test_orientation_error_for_a_90_degree_offset(task: CubeRotation) -> None:
    sq = lambda qpos: float(jnp.sum(task.orientation_error(qpos) ** 2))  # noqa: E731
    for axis in np.eye(3):
        offset = np.r_[np.cos(np.pi / 4), np.sin(np.pi / 4) * axis]
        qpos = qpos_with_cube_quat(task, quat_mul(task.goal_quat, jnp.asarray(offset)))
        assert sq(qpos) == pytest.approx((np.pi / 2) ** 2, rel=1e-4)


def test_custom_goal() -> None:
    goal = np.array([2.0, 0.0, 0.0, 0.0])  # normalised by the task
    custom = CubeQuarterTurn(goal_quat=goal)
    np.testing.assert_allclose(custom.goal_quat, (1, 0, 0, 0))
    qpos = custom.home_qpos.at[19:23].set(jnp.array([1.0, 0, 0, 0]))
    np.testing.assert_allclose(custom.orientation_error(qpos), 0.0, atol=1e-6)


def test_position_penalty_is_steep_beyond_tolerance(task: CubeRotation) -> None:
    def cost_at(offset_m: float) -> float:
        xy = GRASP_XY + np.array([offset_m, 0.0])
        qpos = task.home_qpos.at[16:18].set(jnp.asarray(xy, jnp.float32))
        return float(task.position_cost(qpos))

    assert cost_at(0.0) == pytest.approx(0.0, abs=1e-9)
    assert cost_at(0.01) == pytest.approx(0.1 * 0.01**2, rel=1e-3)
    assert cost_at(0.02) == pytest.approx(0.1 * 0.02**2 + 100 * (0.02**2 - 0.015**2), rel=1e-3)
    inside = cost_at(0.014) - cost_at(0.004)
    outside = cost_at(0.026) - cost_at(0.016)
    assert outside > 500 * inside
    # only the horizontal error counts
    lifted = task.home_qpos.at[16:19].set(jnp.array([0.11, 0.0, 0.3]))
    assert float(task.position_cost(lifted)) == pytest.approx(0.0, abs=1e-9)


def test_costs_on_a_c_engine_trajectory(task: CubeRotation, model: mujoco.MjModel) -> None:
    qs, vs, us = simulate(model, model.key_qpos[0], model.key_ctrl[0], task.dt * 50)
    sensordata = np.zeros((len(qs), model.nsensordata))
    traj = Trajectory(*(jnp.asarray(a, jnp.float32) for a in (qs, vs, sensordata, us)))

    running = jax.vmap(task.running_cost)(traj.qpos, traj.qvel, traj.sensordata, traj.ctrl)
    # cube held near the grasp (no position penalty), a quarter turn from the goal
    err_xy = np.linalg.norm(qs[:, 16:18] - GRASP_XY, axis=1)
    ctrl_term = 0.001 * np.sum(us**2, axis=1)
    assert np.all(err_xy < 0.015)
    np.testing.assert_allclose(running, (np.pi / 2) ** 2 + ctrl_term, rtol=0.02)

    terminal = task.terminal_cost(traj.qpos[-1], traj.qvel[-1], traj.sensordata[-1])
    expected = 100 * np.sum((qs[-1, 16:19] - (0.11, 0.0, 0.087)) ** 2)
    assert float(terminal) == pytest.approx(expected, rel=1e-4)
    total = task.trajectory_cost(traj)
    assert float(total) == pytest.approx(task.dt * float(jnp.sum(running)) + expected, rel=1e-4)


# Horizon, controls and states ---------------------------------------------------------------


def test_horizon_fits_a_quarter_turn_and_the_budget(task: CubeRotation) -> None:
    assert task.horizon_steps <= 100
    assert 0.6 <= task.horizon_steps * task.dt <= 1.0
    assert get_task("cube_quarter").horizon_steps == task.horizon_steps


def test_paper_cube_is_two_quarter_turns_with_twice_the_horizon(task: CubeRotation) -> None:
    """Table I's cube: the goal is the home orientation turned 180 degrees about the vertical,
    and the plan has 0.8 s per quarter turn."""
    half = get_task("cube")
    assert isinstance(half, CubeRotation) and half.quarter_turns == 2
    assert half.num_knots == 2 * task.num_knots and half.horizon_steps * half.dt == pytest.approx(
        1.6
    )
    home = half.cube_quat(half.home_qpos)
    expected = quat_mul(yaw_quat(np.pi), home)
    assert abs(float(jnp.dot(half.goal_quat, expected))) == pytest.approx(1.0, abs=1e-6)
    err = half.orientation_error(half.home_qpos)
    assert float(jnp.sum(err**2)) == pytest.approx(np.pi**2, rel=1e-4)
    # Halfway, the remaining error is the quarter-turn task's starting error.
    halfway = half.home_qpos.at[half._quat_idx].set(quat_mul(yaw_quat(np.pi / 2), home))
    assert float(jnp.sum(half.orientation_error(halfway) ** 2)) == pytest.approx(
        (np.pi / 2) ** 2, rel=1e-4
    )


def test_nominal_controls_hold_the_grasp(task: CubeRotation, model: mujoco.MjModel) -> None:
    knots = np.asarray(task.nominal_controls())
    assert knots.shape == (task.num_knots, model.nu)
    np.testing.assert_allclose(knots, np.tile(model.key_ctrl[0], (task.num_knots, 1)), atol=1e-6)


def test_sample_initial_state_distribution(task: CubeRotation) -> None:
    states = jax.jit(jax.vmap(task.sample_initial_state))(
        jax.random.split(jax.random.PRNGKey(1), 256)
    )
    home = np.asarray(task.home_qpos)
    dq = np.asarray(states.qpos)[:, :16] - home[:16]
    assert np.abs(dq).max() <= 0.02 + 1e-6 and np.abs(dq).max() > 0.015
    np.testing.assert_allclose(np.asarray(states.qpos)[:, 16:19], np.tile(home[16:19], (256, 1)))
    np.testing.assert_allclose(states.qvel, 0.0)
    # the cube's orientation differs from home by a turn about the vertical of at most 0.1 rad
    home_quat = jnp.asarray(home[19:23])
    rel = quat_mul(states.qpos[:, 19:23], home_quat * jnp.array([1.0, -1, -1, -1]))
    rel = np.asarray(rel) * np.sign(np.asarray(rel)[:, :1])
    np.testing.assert_allclose(rel[:, 1:3], 0.0, atol=1e-5)
    yaw = 2 * np.arctan2(rel[:, 3], rel[:, 0])
    assert np.abs(yaw).max() <= 0.1 + 1e-5 and np.abs(yaw).max() > 0.08


def test_state_noise(task: CubeRotation) -> None:
    state = task.initial_state()
    noisy = jax.jit(jax.vmap(task.state_noise, in_axes=(0, None)))(
        jax.random.split(jax.random.PRNGKey(2), 512), state
    )
    dq = np.asarray(noisy.qpos - state.qpos)
    assert np.std(dq[:, :19]) == pytest.approx(0.005, rel=0.05)
    np.testing.assert_allclose(np.linalg.norm(noisy.qpos[:, 19:23], axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(noisy.qvel, np.tile(state.qvel, (512, 1)))


def test_randomize_params_scales_only_sliding_friction(task: CubeRotation) -> None:
    nominal = np.asarray(task.nominal_params()["geom_friction"])
    draws = jax.jit(jax.vmap(task.randomize_params))(jax.random.split(jax.random.PRNGKey(4), 64))
    assert set(draws) == {"geom_friction"}
    friction = np.asarray(draws["geom_friction"])
    assert friction.shape == (64, *nominal.shape)
    np.testing.assert_allclose(
        friction[:, :, 1:], np.broadcast_to(nominal[:, 1:], (64, nominal.shape[0], 2))
    )
    ratio = friction[:, :, 0] / nominal[:, 0]
    assert ratio.min() >= 0.5 - 1e-6 and ratio.max() <= 2.0 + 1e-6
    assert ratio.min() < 0.6 and ratio.max() > 1.9  # the draws span the range
    assert np.std(ratio, axis=1).min() > 0.1  # each geom has its own multiplier
