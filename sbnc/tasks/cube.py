"""CubeRotation: turn a cube held on a LEAP-style hand to a goal orientation (Experiment 1).

Two variants: ``cube`` (the paper's benchmark, the cube of Table I) turns the cube two
quarter turns about the vertical, so a plan passes a plateau after the first quarter turn
where the paper's cost-to-go is about 10 and ends near 5 when it completes; ``cube_quarter``
is the single quarter turn this project used first (its results stay in docs/results).

The model (``models/cube.xml``) is a 16-DoF right hand, palm up, with a free cube seated on the
curled index, middle and ring fingers. Its soft position servos (kp 0.2) make the grasp a
balance the plan has to keep: costs reward the cube's orientation for matching the goal and
penalise it steeply for leaving the grasp region.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from sbnc.tasks.base import Array, ModelParams, SimState, Task
from sbnc.tasks.geometry import quat_conj, quat_mul, quat_to_rotvec, yaw_quat

_POSITION_TOLERANCE = 0.015
"""Radius (m) of the horizontal region around the grasp site in which the cube goes unpenalised."""


class CubeRotation(Task):
    """Rotate a cube held on the LEAP hand to a goal orientation while keeping it in the grasp.

    Horizon: 0.8 s (8 knots of 10 steps at dt = 0.01 s) per quarter turn, against the
    published MPC setting of 4 knots over 0.25 s: the plan is open loop from a fixed s0, so
    every turn has to fit in it, and the slow servos (a finger settles on a new set-point
    with a time constant of (damping 0.05 + kv 0.01) / kp 0.2 = 0.3 s) need about 0.8 s for
    the push and catch of a turn. Knots every 0.1 s (a third of that time constant) keep
    the search at 128 dimensions per quarter turn.

    Attributes:
        goal_quat: goal orientation of the cube (w, x, y, z).
        grasp_pos: world position of the ``grasp`` site, the cube's position reference.
        home_qpos: configuration of the ``home`` keyframe (the cube seated on the fingers).
        home_ctrl: servo set-points of the ``home`` keyframe (the hold that keeps the cube seated).
    """

    name = "cube"
    randomized_fields = ("geom_friction",)

    quarter_turns = 2
    """Quarter turns about the world vertical from the home orientation to the default goal."""

    def __init__(
        self,
        num_knots: int | None = None,
        steps_per_knot: int = 10,
        goal_quat: Array | None = None,
    ) -> None:
        """Load the model and fix the goal.

        Args:
            num_knots: control knots K in one plan; default 8 per quarter turn.
            steps_per_knot: simulation steps each knot is held for.
            goal_quat: goal orientation (w, x, y, z) of the cube, normalised here. Defaults to
                the home orientation turned ``quarter_turns`` x 90 degrees about the world
                vertical axis.
        """
        if num_knots is None:
            num_knots = 8 * self.quarter_turns
        model = self.load_model("cube.xml")
        super().__init__(model, num_knots, steps_per_knot)
        if model.nkey < 1 or model.key(0).name != "home":
            raise ValueError("cube.xml must define the 'home' keyframe first")

        # Read the cube's slice of qpos from its free joint so that the model can grow (more
        # hand joints, sensors) without silently shifting the indices the costs use.
        cube_joint = model.joint("cube")
        if cube_joint.type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError("the cube joint must be a free joint")
        adr = int(cube_joint.qposadr[0])
        self._pos_idx = np.arange(adr, adr + 3)
        self._quat_idx = np.arange(adr + 3, adr + 7)
        self._hand_idx = np.array(
            [
                model.jnt_qposadr[j]
                for j in range(model.njnt)
                if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
            ]
        )

        # The grasp site hangs off fixed bodies, so its world position is a constant.
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        self.grasp_pos = jnp.asarray(data.site("grasp").xpos, jnp.float32)

        self.home_qpos = jnp.asarray(model.key_qpos[0], jnp.float32)
        self.home_ctrl = jnp.asarray(model.key_ctrl[0], jnp.float32)
        home_quat = self.home_qpos[self._quat_idx]
        if goal_quat is None:
            goal = quat_mul(yaw_quat(0.5 * np.pi * self.quarter_turns), home_quat)
        else:
            goal = jnp.asarray(goal_quat, jnp.float32).reshape(4)
        self.goal_quat = goal / jnp.linalg.norm(goal)

    # Cost terms ------------------------------------------------------------

    def cube_position(self, qpos: Array) -> Array:
        """World position of the cube's centre."""
        return qpos[..., self._pos_idx]

    def cube_quat(self, qpos: Array) -> Array:
        """Orientation (w, x, y, z) of the cube."""
        return qpos[..., self._quat_idx]

    def position_cost(self, qpos: Array) -> Array:
        """Horizontal grasp cost: a gentle bowl inside 1.5 cm, a steep wall outside it."""
        e = self.cube_position(qpos)[..., :2] - self.grasp_pos[:2]
        sq = jnp.sum(jnp.square(e), axis=-1)
        return 0.1 * sq + 100.0 * jnp.maximum(sq - _POSITION_TOLERANCE**2, 0.0)

    def orientation_error(self, qpos: Array) -> Array:
        """Rotation vector of q_goal^-1 ⊗ q: the turn still needed, as axis times angle."""
        return quat_to_rotvec(quat_mul(quat_conj(self.goal_quat), self.cube_quat(qpos)))

    def running_cost(self, qpos: Array, qvel: Array, sensordata: Array, ctrl: Array) -> Array:
        """Stage cost: grasp position + squared orientation error + a small control penalty."""
        del qvel, sensordata
        orientation = jnp.sum(jnp.square(self.orientation_error(qpos)), axis=-1)
        return self.position_cost(qpos) + orientation + 0.001 * jnp.sum(jnp.square(ctrl), axis=-1)

    def terminal_cost(self, qpos: Array, qvel: Array, sensordata: Array) -> Array:
        """Terminal cost: squared 3-D distance of the cube from the grasp site, weight 100."""
        del qvel, sensordata
        return 100.0 * jnp.sum(jnp.square(self.cube_position(qpos) - self.grasp_pos), axis=-1)

    # Controls and states -------------------------------------------------------

    def nominal_controls(self) -> Array:
        """The home keyframe's hold on every knot, so an unprimed plan keeps the cube seated."""
        knots = jnp.broadcast_to(self.home_ctrl, (self.num_knots, self.nu))
        return self.clip_controls(knots)

    def sample_initial_state(self, key: Array) -> SimState:
        """Draw s0: the home state, slightly disturbed.

        The hand joints are jittered by U[-0.02, 0.02] rad each and the cube is turned by
        U[-0.1, 0.1] rad about the vertical through its centre, which keeps it seated.
        """
        k_hand, k_yaw = jax.random.split(key)
        qpos = self.home_qpos
        jitter = jax.random.uniform(k_hand, (self._hand_idx.size,), minval=-0.02, maxval=0.02)
        qpos = qpos.at[self._hand_idx].add(jitter)
        yaw = jax.random.uniform(k_yaw, (), minval=-0.1, maxval=0.1)
        qpos = qpos.at[self._quat_idx].set(quat_mul(yaw_quat(yaw), qpos[self._quat_idx]))
        return SimState(qpos, jnp.zeros(self.mj_model.nv, jnp.float32))

    def state_noise(self, key: Array, state: SimState, ranges: Any = None) -> SimState:
        """Configuration noise 0.005·N(0, 1) on qpos, the cube's quaternion kept unit length."""
        del ranges  # this task's randomisation is fixed
        qpos = state.qpos + 0.005 * jax.random.normal(key, state.qpos.shape, state.qpos.dtype)
        quat = qpos[..., self._quat_idx]
        quat = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
        return SimState(qpos.at[..., self._quat_idx].set(quat), state.qvel)

    # Domain randomisation --------------------------------------------------

    def randomize_params(self, key: Array, ranges: Any = None) -> ModelParams:
        """Scale every geom's sliding friction by its own draw from U[0.5, 2].

        Torsional and rolling friction (columns 1 and 2) keep their nominal values.
        """
        del ranges  # this task's randomisation is fixed
        friction = self.nominal_params()["geom_friction"]
        scale = jax.random.uniform(key, (friction.shape[0],), minval=0.5, maxval=2.0)
        return {"geom_friction": friction.at[:, 0].multiply(scale)}


class CubeQuarterTurn(CubeRotation):
    """The single quarter turn (0.8 s plan): the cube task this project used first."""

    name = "cube_quarter"
    quarter_turns = 1
