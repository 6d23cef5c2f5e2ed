"""Crane: swing a hoisted payload onto a target with a luffing crane (Experiment 2)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from sbnc.infra.diagnostics import mjx
from sbnc.tasks.base import Array, ModelParams, SimState, Task
from sbnc.tasks.geometry import quat_mul, quat_to_mat, rotate

Range = tuple[float, float]
"""A uniform range (low, high); low == high fixes the value."""


@dataclass(frozen=True)
class CraneRandomization:
    """The crane's domain randomisation: the ranges f_real is drawn from, and estimate noise.

    Every range is sampled uniformly. The defaults are the published ones (damping, payload
    mass, kp, state noise); the other fields default to the nominal model.

    Attributes:
        damping: one multiplier for every dof's damping. The published U[0.05, 20] scales
            the joints' damping of 1e-4 (crane.xml's default), so it changes nearly
            nothing: the servos' own damping (``kv``, 1.8-33) is 10^4-10^5 times larger.
        payload_mass: one multiplier for the payload's mass and inertia (> 0).
        kp_offset: an additive offset on each servo's kp (slew 10, luff 100, hoist 10),
            drawn per actuator; the position bias follows it (-kp), so each stays a servo.
        kv: a multiplier of each servo's velocity gain (``actuator_biasprm[:, 2]``, the
            servo damping of ``dampratio="1"``), drawn per actuator.
        cable_damping: damping (N s/m) added to the cable tendon, nominally 0 (the hoist
            servo's own damping is 1.8).
        hoist_force: a multiplier of the hoist's force limit, nominally 10 N of pull
            against a payload of ~1 N.
        state_noise_std: standard deviation of the noise on a state estimate's qpos and
            qvel.

    Raises:
        ValueError: on construction, naming the field, for a range that is not two finite
            numbers with low <= high, a negative multiplier or damping, a payload mass
            multiplier that is not positive, or a negative or non-finite noise std.
    """

    damping: Range = (0.05, 20.0)
    payload_mass: Range = (0.5, 2.0)
    kp_offset: Range = (-5.0, 5.0)
    kv: Range = (1.0, 1.0)
    cable_damping: Range = (0.0, 0.0)
    hoist_force: Range = (1.0, 1.0)
    state_noise_std: float = 0.01

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            if field.name == "state_noise_std":
                if not (_is_number(value) and math.isfinite(value) and value >= 0):
                    raise ValueError(f"state_noise_std must be finite and >= 0, got {value!r}")
                object.__setattr__(self, field.name, float(value))
                continue
            if not (
                isinstance(value, tuple | list)
                and len(value) == 2
                and all(_is_number(v) and math.isfinite(v) for v in value)
            ):
                raise ValueError(
                    f"{field.name} must be two finite numbers (low, high), got {value!r}"
                )
            low, high = value
            if low > high:
                raise ValueError(f"{field.name} has low {low} > high {high}")
            if field.name == "payload_mass" and low <= 0:
                raise ValueError(f"payload_mass multipliers must be > 0, got low {low}")
            if field.name != "kp_offset" and low < 0:
                raise ValueError(f"{field.name} must be >= 0, got low {low}")
            # Stored as a tuple of floats, so equal ranges compare and serialise alike.
            object.__setattr__(self, field.name, (float(low), float(high)))


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _uniform(key: Array, bounds: Range, shape: tuple[int, ...] = ()) -> Array:
    return jax.random.uniform(key, shape, minval=bounds[0], maxval=bounds[1])


PUBLISHED_RANDOMIZATION = CraneRandomization()
"""The crane experiment's published randomisation (the defaults)."""

WIDE_RANDOMIZATION = CraneRandomization(
    payload_mass=(0.25, 3.0),
    kp_offset=(-7.0, 7.0),
    kv=(0.5, 2.0),
    cable_damping=(0.0, 1.0),
    hoist_force=(0.5, 1.0),
)
"""Wider than the published ranges in every field but the (ineffective) joint damping and
the noise: f_real out of the published distribution, for out-of-distribution evaluation."""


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
        "tendon_damping",
        "actuator_forcerange",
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
        self._cable = int(m.tendon("cable").id)
        self._hoist = int(m.actuator("hoist").id)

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

    def state_noise(
        self, key: Array, state: SimState, ranges: CraneRandomization | None = None
    ) -> SimState:
        """Add ``state_noise_std`` N(0, 1) to qpos and qvel, keeping the payload quaternion unit.

        Args:
            key: PRNG key.
            state: the true state.
            ranges: the randomisation; None for the published one (std 0.01).
        """
        std = (ranges or PUBLISHED_RANDOMIZATION).state_noise_std
        k_pos, k_vel = jax.random.split(key)
        qpos = state.qpos + std * jax.random.normal(k_pos, state.qpos.shape, state.qpos.dtype)
        qvel = state.qvel + std * jax.random.normal(k_vel, state.qvel.shape, state.qvel.dtype)
        quat = qpos[..., self._payload_adr + 3 : self._payload_adr + 7]
        quat = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
        qpos = qpos.at[..., self._payload_adr + 3 : self._payload_adr + 7].set(quat)
        return SimState(qpos, qvel)

    # Domain randomisation --------------------------------------------------

    def randomize_params(self, key: Array, ranges: CraneRandomization | None = None) -> ModelParams:
        """Draw f_real from ``ranges`` (all uniform; see :class:`CraneRandomization`).

        Every dof's damping is scaled by one multiplier; the payload's mass and inertia by
        another; each actuator's kp is shifted by its own offset, with the position bias set
        to -kp so each stays a position servo, and its kv scaled by its own multiplier; the
        cable tendon gets a damping and the hoist's force limit a multiplier.

        The published fields' draws use ``split(key, 3)`` and the others keys folded in
        from ``key``, so with the published ranges a key draws what it drew before the
        other fields existed (the nominal values for those).

        Args:
            key: PRNG key.
            ranges: the randomisation; None for the published one.

        Returns:
            Full arrays of ``randomized_fields``, shaped as ``nominal_params()``.
        """
        r = ranges or PUBLISHED_RANDOMIZATION
        p = self.nominal_params()
        k_damp, k_mass, k_kp = jax.random.split(key, 3)
        k_kv, k_cable, k_force = (jax.random.fold_in(key, i) for i in (3, 4, 5))
        damping = _uniform(k_damp, r.damping)
        mass = _uniform(k_mass, r.payload_mass)
        kp = p["actuator_gainprm"][:, 0] + _uniform(k_kp, r.kp_offset, (self.nu,))
        kv = _uniform(k_kv, r.kv, (self.nu,))
        b, hoist = self._payload_body, self._hoist
        return {
            "dof_damping": p["dof_damping"] * damping,
            "body_mass": p["body_mass"].at[b].multiply(mass),
            "body_inertia": p["body_inertia"].at[b].multiply(mass),
            "actuator_gainprm": p["actuator_gainprm"].at[:, 0].set(kp),
            "actuator_biasprm": p["actuator_biasprm"].at[:, 1].set(-kp).at[:, 2].multiply(kv),
            "tendon_damping": p["tendon_damping"]
            .at[self._cable]
            .add(_uniform(k_cable, r.cable_damping)),
            "actuator_forcerange": p["actuator_forcerange"]
            .at[hoist]
            .multiply(_uniform(k_force, r.hoist_force)),
        }

    def drawn_values(self, params: ModelParams) -> dict[str, np.ndarray]:
        """The draws of :meth:`randomize_params` behind ``params``, by range field.

        ``damping``, ``payload_mass``, ``kv`` (per actuator) and ``hoist_force`` are
        multipliers of the nominal model's values, ``kp_offset`` (per actuator) and
        ``cable_damping`` are added to them, as :class:`CraneRandomization` draws them.
        """
        p = {k: np.asarray(v, np.float64) for k, v in params.items()}
        n = {k: np.asarray(v, np.float64) for k, v in self.nominal_params().items()}
        b, hoist, cable = self._payload_body, self._hoist, self._cable
        return {
            "damping": p["dof_damping"][0] / n["dof_damping"][0],
            "payload_mass": p["body_mass"][b] / n["body_mass"][b],
            "kp_offset": p["actuator_gainprm"][:, 0] - n["actuator_gainprm"][:, 0],
            "kv": p["actuator_biasprm"][:, 2] / n["actuator_biasprm"][:, 2],
            "cable_damping": p["tendon_damping"][cable] - n["tendon_damping"][cable],
            "hoist_force": p["actuator_forcerange"][hoist, 0] / n["actuator_forcerange"][hoist, 0],
        }


class EulerCrane(Crane):
    """The crane integrated by Euler, for checks of one engine against another.

    Under the task's implicitfast, each engine treats the velocity derivatives of the cable
    tendon, which joins the boom's and the payload's kinematic trees, its own way, so costs
    differ by a few percent between MJX, Warp and the C engine; under Euler all three
    integrate the same equations. Not a task of its own (it names none): build it directly.
    """

    def __init__(self, num_knots: int = 8, steps_per_knot: int = 20) -> None:
        super().__init__(num_knots, steps_per_knot)
        self.mj_model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        # The MJX model follows the edited MjModel (Warp's is built from the MjModel).
        self.mjx_model = mjx.put_model(self.mj_model)
