"""Crane: swing a hoisted payload onto a target with a luffing crane (Experiment 2)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from sbnc.tasks.base import Array, ModelParams, SimState, Task
from sbnc.tasks.geometry import quat_mul, quat_to_mat, rotate

# The published randomisation defaults of the crane experiment.
DAMPING_RANGE = (0.05, 20.0)
"""One multiplier for every dof's damping."""
PAYLOAD_MASS_RANGE = (0.5, 2.0)
"""One multiplier for the payload's mass and inertia."""
KP_OFFSET_RANGE = (-5.0, 5.0)
"""Additive offset on each actuator's kp, drawn per actuator."""
STATE_NOISE_STD = 0.01
"""Standard deviation of the state-estimate noise on qpos and qvel."""
VELOCITY_WEIGHT = 0.1
"""Weight of |v_payload|^2 in the cost."""

# Initial-state distribution rho.
START_DISTANCE = (0.3, 1.5)
"""Range of the payload end's initial distance to the target (m)."""
SLEW_RANGE = (-1.0, 1.0)
"""Slew angles (rad): the slew servo's control range."""
LUFF_RANGE = (0.05, 0.75)
"""Luff angles (rad). The luff servo sags by ~0.18 rad under the boom's weight, so with its
control range [0, 1] it can hold the boom only up to ~0.8 rad; 0.05 keeps off the joint limit."""
CABLE_RANGE = (0.3, 1.5)
"""Cable lengths (m), inside the hoist's control range [0.05, 2]."""
SWING_RANGE = (-0.3, 0.3)
"""Payload swing angles (rad) about the two horizontal axes."""
FLOOR_CLEARANCE = 0.05
"""Least height (m) of the payload end above the (drawn, non-colliding) floor at the start."""
NUM_CANDIDATES = 64
"""Candidate starts drawn per sample. About 43% are valid (most misses start too far or below
the floor), so all 64 miss with probability ~1e-16; then the keyframe (itself in range) is used."""


class Crane(Task):
    """Bring the lower end of a crane's hanging payload to a fixed target point.

    The crane (``models/crane.xml``) slews about a vertical axis, luffs its 2.44 m boom
    and hoists a cable that carries a capsule payload on a free joint: nq = 9, nv = 8 and
    three position servos (slew, luff, hoist), whose controls are absolute joint angles
    and cable length. The payload is underactuated: it moves only through the cable.

    Horizon: the default 8 knots x 20 steps x 0.01 s = 1.6 s, long enough for the slow slew
    servo (natural frequency ~1.9 rad/s) to bring a 1.5 m start within a few cm of the
    target, where 2.0 s gains little for 25% more simulation per rollout.

    Costs read the two sensors only: ``sensordata[0:3]`` is the payload end's position
    relative to the target and ``sensordata[3:6]`` its linear velocity.

    ``nominal_controls`` is the keyframe's control (hold the nominal pose) rather than the
    base class's clipped zeros, which would drop the boom onto its limit and reel the cable
    in at full force.
    """

    name = "crane"
    randomized_fields = (
        "dof_damping",
        "body_mass",
        "body_inertia",
        "actuator_gainprm",
        "actuator_biasprm",
    )

    def __init__(self, num_knots: int = 8, steps_per_knot: int = 20) -> None:
        """Build the task.

        Args:
            num_knots: control knots K of a plan.
            steps_per_knot: simulation steps each knot is held for.
        """
        super().__init__(self.load_model("crane.xml"), num_knots, steps_per_knot)
        m = self.mj_model
        if m.nq != 9 or m.nv != 8 or m.nu != 3:
            raise ValueError(f"crane.xml has nq={m.nq}, nv={m.nv}, nu={m.nu}; want 9, 8, 3")

        self._pos_adr = int(m.sensor_adr[m.sensor("payload_pos").id])
        self._vel_adr = int(m.sensor_adr[m.sensor("payload_vel").id])
        self._slew_adr = int(m.jnt_qposadr[m.joint("slew").id])
        self._luff_adr = int(m.jnt_qposadr[m.joint("luff").id])
        self._payload_adr = int(m.jnt_qposadr[m.joint("payload").id])
        self._payload_body = int(m.body("payload").id)

        # The boom tip's position is analytic in (slew, luff): read the joint anchors and
        # axes and the tip at slew = luff = 0 from a forward pass, so the geometry lives
        # only in crane.xml.
        data = mujoco.MjData(m)
        data.qpos[:] = m.qpos0
        data.qpos[self._slew_adr] = 0.0
        data.qpos[self._luff_adr] = 0.0
        mujoco.mj_kinematics(m, data)
        slew_id, luff_id = m.joint("slew").id, m.joint("luff").id

        def f32(x: np.ndarray) -> Array:
            return jnp.asarray(np.array(x, dtype=np.float64), jnp.float32)

        self._slew_anchor = f32(data.xanchor[slew_id])
        self._slew_axis = f32(data.xaxis[slew_id])
        self._luff_anchor = f32(data.xanchor[luff_id])
        self._luff_axis = f32(data.xaxis[luff_id])
        self._tip0 = f32(data.site_xpos[m.site("boom_tip").id])
        self._target = f32(data.site_xpos[m.site("target").id])
        # Payload sites in the payload body's frame (the body quat in the XML is identity,
        # so the free joint's quaternion is the body's world orientation).
        self._top_local = f32(m.site_pos[m.site("payload_top").id])
        self._end_local = f32(m.site_pos[m.site("payload_end").id])
        self._floor_z = float(m.geom_pos[m.geom("floor").id][2])
        if m.nkey < 1:
            raise ValueError("crane.xml needs a keyframe (the nominal start and its control)")
        self._key_ctrl = f32(m.key_ctrl[0])

    # Costs -----------------------------------------------------------------

    def _cost(self, sensordata: Array) -> Array:
        pos = sensordata[self._pos_adr : self._pos_adr + 3]
        vel = sensordata[self._vel_adr : self._vel_adr + 3]
        return jnp.sum(jnp.square(pos)) + VELOCITY_WEIGHT * jnp.sum(jnp.square(vel))

    def running_cost(self, qpos: Array, qvel: Array, sensordata: Array, ctrl: Array) -> Array:
        """|p_payload - p_target|^2 + 0.1 |v_payload|^2, from the sensors."""
        del qpos, qvel, ctrl
        return self._cost(sensordata)

    def terminal_cost(self, qpos: Array, qvel: Array, sensordata: Array) -> Array:
        """The running cost's expression, on the last state."""
        del qpos, qvel
        return self._cost(sensordata)

    def goal_error(self, qpos: Array, qvel: Array, sensordata: Array) -> Array:
        """Distance (m) of the payload's lower end from the target."""
        del qpos, qvel
        return jnp.linalg.norm(sensordata[..., :3], axis=-1)

    # Controls --------------------------------------------------------------

    def nominal_controls(self) -> Array:
        """Hold the keyframe's control (the nominal pose) at every knot."""
        return self.clip_controls(jnp.tile(self._key_ctrl, (self.num_knots, 1)))

    # States ----------------------------------------------------------------

    def boom_tip(self, slew: Array, luff: Array) -> Array:
        """World position of the boom tip (the cable's upper end) for given joint angles.

        Args:
            slew: slew angle (rad).
            luff: luff angle (rad).

        Returns:
            (3,) position.
        """
        # Luff first, about its axis at zero slew; then slew carries the luff frame along.
        arm = self._luff_anchor - self._slew_anchor
        arm = arm + rotate(self._luff_axis, luff, self._tip0 - self._luff_anchor)
        return self._slew_anchor + rotate(self._slew_axis, slew, arm)

    def hanging_payload(
        self, slew: Array, luff: Array, cable: Array, swing_x: Array, swing_y: Array
    ) -> tuple[Array, Array, Array]:
        """Pose of a payload hanging on a straight cable, swung out of the vertical.

        The capsule lies along the cable (as it does at rest), tilted by ``swing_y`` about
        the world y axis and then ``swing_x`` about the tilted x axis.

        Args:
            slew: slew angle (rad).
            luff: luff angle (rad).
            cable: distance from the boom tip to the payload's top (m).
            swing_x: swing angle about the x axis (rad).
            swing_y: swing angle about the y axis (rad).

        Returns:
            The payload body's position (3,), quaternion (4,) and lower end's position (3,).
        """
        half_x, half_y = 0.5 * swing_x, 0.5 * swing_y
        zero = jnp.zeros_like(half_x)
        quat = quat_mul(
            jnp.stack([jnp.cos(half_y), zero, jnp.sin(half_y), zero]),
            jnp.stack([jnp.cos(half_x), jnp.sin(half_x), zero, zero]),
        )
        rot = quat_to_mat(quat)
        # The body's z axis points from the payload up the cable to the tip.
        top = self.boom_tip(slew, luff) - cable * rot[:, 2]
        pos = top - rot @ self._top_local
        end = pos + rot @ self._end_local
        return pos, quat, end

    def sample_initial_state(self, key: Array) -> SimState:
        """Draw s0 ~ rho: a random crane pose with the payload hanging at rest from it.

        Slew, luff, cable length and two swing angles are uniform; of ``NUM_CANDIDATES``
        such draws the first whose payload end lies 0.3-1.5 m from the target (and above
        the floor) is kept, which keeps the sampler free of Python control flow.

        Args:
            key: PRNG key.

        Returns:
            The state; velocities are zero.
        """
        keys = jax.random.split(key, 4)
        n = (NUM_CANDIDATES,)
        slew = jax.random.uniform(keys[0], n, minval=SLEW_RANGE[0], maxval=SLEW_RANGE[1])
        luff = jax.random.uniform(keys[1], n, minval=LUFF_RANGE[0], maxval=LUFF_RANGE[1])
        cable = jax.random.uniform(keys[2], n, minval=CABLE_RANGE[0], maxval=CABLE_RANGE[1])
        swing = jax.random.uniform(keys[3], (2, *n), minval=SWING_RANGE[0], maxval=SWING_RANGE[1])
        pos, quat, end = jax.vmap(self.hanging_payload)(slew, luff, cable, swing[0], swing[1])

        dist = jnp.linalg.norm(end - self._target, axis=-1)
        valid = (
            (dist >= START_DISTANCE[0])
            & (dist <= START_DISTANCE[1])
            & (end[:, 2] >= self._floor_z + FLOOR_CLEARANCE)
        )
        pick = jnp.argmax(valid)

        nominal = self.initial_state()
        qpos = nominal.qpos
        qpos = qpos.at[self._slew_adr].set(slew[pick])
        qpos = qpos.at[self._luff_adr].set(luff[pick])
        qpos = qpos.at[self._payload_adr : self._payload_adr + 3].set(pos[pick])
        qpos = qpos.at[self._payload_adr + 3 : self._payload_adr + 7].set(quat[pick])
        qpos = jnp.where(valid[pick], qpos, nominal.qpos)
        return SimState(qpos.astype(jnp.float32), jnp.zeros_like(nominal.qvel))

    def state_noise(self, key: Array, state: SimState) -> SimState:
        """Add 0.01 N(0, 1) to qpos and qvel, keeping the payload quaternion unit."""
        k_pos, k_vel = jax.random.split(key)
        qpos = state.qpos + STATE_NOISE_STD * jax.random.normal(
            k_pos, state.qpos.shape, state.qpos.dtype
        )
        qvel = state.qvel + STATE_NOISE_STD * jax.random.normal(
            k_vel, state.qvel.shape, state.qvel.dtype
        )
        quat = qpos[..., self._payload_adr + 3 : self._payload_adr + 7]
        quat = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
        qpos = qpos.at[..., self._payload_adr + 3 : self._payload_adr + 7].set(quat)
        return SimState(qpos, qvel)

    # Domain randomisation --------------------------------------------------

    def randomize_params(self, key: Array) -> ModelParams:
        """Draw f_real with the published defaults (all multipliers uniform).

        Every dof's damping is scaled by one U[0.05, 20] multiplier; the payload's mass and
        inertia by one U[0.5, 2] multiplier; each actuator's kp is shifted by its own
        U[-5, 5], with the position bias set to -kp so each stays a position servo (its
        velocity term, the nominal damping, is kept).

        Args:
            key: PRNG key.

        Returns:
            Full arrays of ``randomized_fields``, shaped as ``nominal_params()``.
        """
        p = self.nominal_params()
        k_damp, k_mass, k_kp = jax.random.split(key, 3)
        damping = jax.random.uniform(k_damp, minval=DAMPING_RANGE[0], maxval=DAMPING_RANGE[1])
        mass = jax.random.uniform(
            k_mass, minval=PAYLOAD_MASS_RANGE[0], maxval=PAYLOAD_MASS_RANGE[1]
        )
        kp = p["actuator_gainprm"][:, 0] + jax.random.uniform(
            k_kp, (self.nu,), minval=KP_OFFSET_RANGE[0], maxval=KP_OFFSET_RANGE[1]
        )
        b = self._payload_body
        return {
            "dof_damping": p["dof_damping"] * damping,
            "body_mass": p["body_mass"].at[b].multiply(mass),
            "body_inertia": p["body_inertia"].at[b].multiply(mass),
            "actuator_gainprm": p["actuator_gainprm"].at[:, 0].set(kp),
            "actuator_biasprm": p["actuator_biasprm"].at[:, 1].set(-kp),
        }
