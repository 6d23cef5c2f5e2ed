"""The task interface: a MuJoCo model, its costs, its horizon and its randomisation.

A task never touches ``mjx.Data``: costs are pure functions of the arrays a rollout
returns (``qpos``, ``qvel``, ``sensordata``, ``ctrl``), so any rollout backend that
returns those arrays (MJX, MuJoCo's C engine) can drive any planner.
"""

from __future__ import annotations

from importlib.resources import as_file, files
from importlib.resources.abc import Traversable
from typing import Any, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from sbnc.infra.diagnostics import mjx

Array = jax.Array
ModelParams = dict[str, Array]
"""Values of named ``mjModel`` fields (``"dof_damping"``, ``"body_mass"``, ...).

A domain-randomised model f_real is the nominal model with these fields replaced; the
same dictionary works for every backend (``mjx.Model.replace`` on MJX, attribute
assignment on a ``mujoco.MjModel`` copy for the C engine).
"""

# The MJCF scenes are package data, so they ship in the wheel and resolve the same in an
# editable install (the repository's top-level models/ links to this folder).
MODELS_DIR: Traversable = files("sbnc") / "models"


class SimState(NamedTuple):
    """A simulator state: generalised positions and velocities."""

    qpos: Array
    qvel: Array


class Trajectory(NamedTuple):
    """Arrays recorded after every simulation step of a rollout.

    Shapes are ``(H, nq)``, ``(H, nv)``, ``(H, nsensordata)`` and ``(H, nu)`` for one
    rollout of H steps; batched rollouts add leading batch axes. ``qpos`` and ``qvel``
    are the states after each step; ``sensordata`` follows MuJoCo's convention of being
    evaluated at the start of each step (before integration), on every backend.
    """

    qpos: Array
    qvel: Array
    sensordata: Array
    ctrl: Array


@runtime_checkable
class TaskProtocol(Protocol):
    """What planners and rollout backends use of a task; :class:`Task` provides all of it.

    A task is a static argument of jitted functions, so an implementation must be hashable
    and must not change once built (a jitted function traced with it would not see it).
    """

    name: str
    num_knots: int
    steps_per_knot: int
    mj_model: mujoco.MjModel
    mjx_model: mjx.Model
    u_min: Array
    u_max: Array

    @property
    def nu(self) -> int: ...

    @property
    def dt(self) -> float: ...

    @property
    def horizon_steps(self) -> int: ...

    def running_cost(self, qpos: Array, qvel: Array, sensordata: Array, ctrl: Array) -> Array: ...

    def terminal_cost(self, qpos: Array, qvel: Array, sensordata: Array) -> Array: ...

    def trajectory_cost(self, traj: Trajectory) -> Array: ...

    def clip_controls(self, x: Array) -> Array: ...

    def knots_to_controls(self, x: Array) -> Array: ...

    def nominal_controls(self) -> Array: ...

    def initial_state(self) -> SimState: ...

    def nominal_params(self) -> ModelParams: ...


class _FrozenAfterInit(type):
    """Metaclass that freezes an instance once its outermost ``__init__`` has returned.

    Freezing in the metaclass's ``__call__`` (not at the end of ``Task.__init__``) lets
    every subclass ``__init__`` set its own attributes after calling ``super().__init__``.
    """

    def __call__(cls, *args: Any, **kwargs: Any) -> Any:
        instance = super().__call__(*args, **kwargs)
        object.__setattr__(instance, "_frozen", True)
        return instance


class Task(metaclass=_FrozenAfterInit):
    """Base class of planning tasks.

    Subclasses load an MJCF model and define ``running_cost``, ``terminal_cost``,
    ``sample_initial_state`` and, where they randomise, ``randomize_params``.
    A plan is ``num_knots`` control knots, each held for ``steps_per_knot``
    simulation steps (zero-order hold).

    A task is immutable once built: setting or deleting an attribute after construction
    raises AttributeError (subclasses set theirs in ``__init__``; for other settings, build
    another task). Tasks are compared and hashed by identity, so one task object can be a
    static argument of jitted functions: a task holds an ``MjModel`` and device arrays,
    which have no cheap exact content hash, and with the task frozen its identity stands
    for its content (two tasks built alike merely compile separately). The ``MjModel``
    itself stays a mutable MuJoCo object; changing it after the first jitted call is not
    seen by that call's compiled program.
    """

    name: str = "task"
    randomized_fields: tuple[str, ...] = ()
    """The ``mjModel`` fields that ``randomize_params`` changes."""
    _frozen: bool = False

    def __init__(self, mj_model: mujoco.MjModel, num_knots: int, steps_per_knot: int) -> None:
        """Set up the sizes and control bounds of a task on a compiled model.

        Args:
            mj_model: the task's MuJoCo model (its MJX copy is made here).
            num_knots: control knots K of a plan.
            steps_per_knot: simulation steps each knot is held for.

        Raises:
            ValueError: if ``num_knots`` or ``steps_per_knot`` is below 1.
        """
        if num_knots < 1 or steps_per_knot < 1:
            raise ValueError("num_knots and steps_per_knot must be positive")
        self.mj_model = mj_model
        self.mjx_model = mjx.put_model(mj_model)
        self.num_knots = num_knots
        self.steps_per_knot = steps_per_knot
        ctrlrange = np.array(mj_model.actuator_ctrlrange, dtype=np.float32)
        limited = np.array(mj_model.actuator_ctrllimited, dtype=bool)
        self.u_min = jnp.asarray(np.where(limited, ctrlrange[:, 0], -np.inf), jnp.float32)
        self.u_max = jnp.asarray(np.where(limited, ctrlrange[:, 1], np.inf), jnp.float32)

    def __setattr__(self, name: str, value: Any) -> None:
        if self._frozen:
            raise AttributeError(
                f"{type(self).__name__} is immutable once built: cannot set {name!r} "
                "(set it in a subclass's __init__, or build another task)"
            )
        super().__setattr__(name, value)

    def __delattr__(self, name: str) -> None:
        if self._frozen:
            raise AttributeError(
                f"{type(self).__name__} is immutable once built: cannot delete {name!r}"
            )
        super().__delattr__(name)

    @staticmethod
    def load_model(filename: str) -> mujoco.MjModel:
        """Compile an MJCF scene shipped in the package's ``models/`` folder."""
        # MuJoCo reads a file path; as_file gives one even from a zipped install (the
        # scenes include no other files, so one extracted file is enough).
        with as_file(MODELS_DIR / filename) as path:
            return mujoco.MjModel.from_xml_path(str(path))

    # Sizes -----------------------------------------------------------------

    @property
    def nu(self) -> int:
        """Number of controls m."""
        return int(self.mj_model.nu)

    @property
    def dt(self) -> float:
        """Simulation time step (s)."""
        return float(self.mj_model.opt.timestep)

    @property
    def horizon_steps(self) -> int:
        """Simulation steps in one plan (K knots x steps per knot)."""
        return self.num_knots * self.steps_per_knot

    @property
    def state_dim(self) -> int:
        """Length of the flat state vector the learned prior reads."""
        return int(self.mj_model.nq + self.mj_model.nv)

    # Costs -----------------------------------------------------------------

    def running_cost(self, qpos: Array, qvel: Array, sensordata: Array, ctrl: Array) -> Array:
        """Stage cost c(s, u) of one simulation step."""
        raise NotImplementedError

    def terminal_cost(self, qpos: Array, qvel: Array, sensordata: Array) -> Array:
        """Terminal cost d(s) of the last state."""
        raise NotImplementedError

    def goal_error(self, qpos: Array, qvel: Array, sensordata: Array) -> Array:
        """A task-specific distance to the goal, for reports (e.g. the crane's payload error).

        The default is the square root of the terminal cost.
        """
        return jnp.sqrt(jnp.maximum(self.terminal_cost(qpos, qvel, sensordata), 0.0))

    def trajectory_cost(self, traj: Trajectory) -> Array:
        """Cost-to-go J(s0, x) = dt * sum_k c(s_k, u_k) + d(s_H) of one rollout.

        The running cost is weighted by the time step so that J does not depend on
        how finely the horizon is simulated.
        """
        running = jax.vmap(self.running_cost)(traj.qpos, traj.qvel, traj.sensordata, traj.ctrl)
        terminal = self.terminal_cost(traj.qpos[-1], traj.qvel[-1], traj.sensordata[-1])
        return self.dt * jnp.sum(running) + terminal

    # Controls --------------------------------------------------------------

    def clip_controls(self, x: Array) -> Array:
        """Clip control knots (..., K, m) to the actuator bounds."""
        return jnp.clip(x, self.u_min, self.u_max)

    def knots_to_controls(self, x: Array) -> Array:
        """Zero-order hold: knots (..., K, m) to per-step controls (..., H, m)."""
        return jnp.repeat(x, self.steps_per_knot, axis=-2)

    def nominal_controls(self) -> Array:
        """The plan used when no warm start is given: zeros, clipped to the bounds."""
        return self.clip_controls(jnp.zeros((self.num_knots, self.nu), jnp.float32))

    # States ----------------------------------------------------------------

    def initial_state(self) -> SimState:
        """The nominal initial state (the model's first keyframe, else ``qpos0``)."""
        if self.mj_model.nkey > 0:
            qpos = self.mj_model.key_qpos[0]
            qvel = self.mj_model.key_qvel[0]
        else:
            qpos = self.mj_model.qpos0
            qvel = np.zeros(self.mj_model.nv)
        return SimState(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32))

    def sample_initial_state(self, key: Array) -> SimState:
        """Draw s0 from the task's initial-state distribution rho."""
        raise NotImplementedError

    def sample_initial_states(self, key: Array, num: int) -> SimState:
        """Draw ``num`` initial states from rho (batched on the leading axis)."""
        return jax.vmap(self.sample_initial_state)(jax.random.split(key, num))

    def state_vector(self, state: SimState) -> Array:
        """Flat state vector [qpos, qvel] (what the learned prior reads)."""
        return jnp.concatenate([state.qpos, state.qvel], axis=-1)

    # Domain randomisation --------------------------------------------------

    def nominal_params(self) -> ModelParams:
        """The nominal values of ``randomized_fields`` (f_sim)."""
        return {
            name: jnp.asarray(getattr(self.mj_model, name), jnp.float32)
            for name in self.randomized_fields
        }

    @property
    def param_dim(self) -> int:
        """Length of :meth:`param_vector`: every entry of ``randomized_fields``."""
        return sum(int(np.size(getattr(self.mj_model, name))) for name in self.randomized_fields)

    def param_vector(self, params: ModelParams) -> Array:
        """One parameter set as a flat vector (``randomized_fields`` in order, flattened).

        What a prior conditioned on the model reads; vmap it for a batch of sets.

        Args:
            params: arrays shaped as ``nominal_params()``'s.

        Returns:
            (param_dim,) float32.
        """
        parts = [jnp.ravel(params[name]) for name in self.randomized_fields]
        return jnp.concatenate(parts).astype(jnp.float32) if parts else jnp.zeros(0, jnp.float32)

    def randomize_params(self, key: Array, ranges: Any = None) -> ModelParams:
        """Draw one randomised parameter set (f_real); the nominal task has none.

        Args:
            key: PRNG key.
            ranges: the task's randomisation ranges (the crane's ``CraneRandomization``);
                None for its published ones. A task whose randomisation is fixed (every
                task but the crane) ignores it.
        """
        del key, ranges
        return self.nominal_params()

    def drawn_values(self, params: ModelParams) -> dict[str, np.ndarray]:
        """What :meth:`randomize_params` drew, read back from one parameter set.

        Keyed by the fields of the task's ranges, in their units (the crane's multipliers
        and offsets), so a model can be placed against the ranges it was or was not drawn
        from. Empty for a task whose randomisation is fixed.

        Args:
            params: arrays shaped as ``nominal_params()``'s.
        """
        del params
        return {}

    def state_noise(self, key: Array, state: SimState, ranges: Any = None) -> SimState:
        """Perturb a state estimate; the default adds no noise.

        Args:
            key: PRNG key.
            state: the true state.
            ranges: as for :meth:`randomize_params` (the crane's sets the noise's std).
        """
        del key, ranges
        return state

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(knots={self.num_knots}, steps_per_knot={self.steps_per_knot}, "
            f"nq={self.mj_model.nq}, nv={self.mj_model.nv}, nu={self.nu})"
        )
