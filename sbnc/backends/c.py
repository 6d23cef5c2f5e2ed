"""MuJoCo's C engine as a rollout backend, called from jitted JAX code on the host.

The planners are jitted, vmapped JAX programs. This backend leaves them unchanged: its
``rollout`` is a ``jax.pure_callback`` whose host function runs every sequence of the call,
across every vmapped planning problem, as one multi-threaded ``mujoco.rollout`` call. On a
CPU that is faster than MJX (no compile, no XLA CPU runtime, which deadlocks on vmapped
contact-rich rollouts) and gives the same arrays as :class:`~sbnc.backends.MJXBackend`.

Each rollout starts, like ``mjx.make_data``, from the model's defaults (``mj_resetData``:
time 0, zero activations and warm start, mocap bodies at their model poses, which
``mujoco.rollout`` restores for every rollout) with qpos and qvel replaced. The callback
has no derivative rule, so rollouts cannot be differentiated through (no planner does).

Under a batch sharded over several devices (``Planner.plan`` with ``devices``), the callback
keeps its bulk semantics: XLA gathers its inputs to the first device, runs it once on the
whole batch and splits its output again (compiling such a plan logs "Involuntary full
rematerialization" warnings for these copies). The rollouts still run as one call on the
host's thread pool, the resource that limits them, and the plans match unsharded ones.

The thread pools and per-model caches are process-wide and created on first use;
:func:`release` (or :meth:`CBackend.close`) shuts the pools down and empties the caches,
and the next rollout creates them again.

A diverging rollout makes MuJoCo warn ("Nan, Inf or huge value in QACC at DOF ..."), which
it would print (and log to ``MUJOCO_LOG.TXT``) once per rollout. The warnings are silenced
while the rollouts run (:func:`sbnc.infra.diagnostics.mujoco_warnings_silenced`, the previous
handler restored after) and every batch's rollouts and diverged rollouts are counted
(:func:`sbnc.infra.diagnostics.record_rollouts`), for a command to report as one line through
:func:`~sbnc.infra.diagnostics.count_divergences`.

Where MuJoCo's C and MJX implementations differ, so do the backends: under the
``implicitfast`` integrator the C engine keeps only the velocity derivatives within one
kinematic tree, so actuators or tendons that join two trees (the crane's cable between
boom and payload) integrate differently; with Euler or RK4 the two agree to float32 rounding.
"""

from __future__ import annotations

import copy
import math
import os
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from sbnc.infra import diagnostics
from sbnc.tasks.base import ModelParams, SimState, TaskProtocol, Trajectory

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
_CTRL = mujoco.mjtState.mjSTATE_CTRL.value

MAX_ENGINES = 8
"""Models whose per-thread ``MjData`` and randomised copies are kept (least recently used)."""
MAX_RANDOMIZED = 512
"""Randomised ``MjModel`` copies kept per model (a plan reuses one per state every iteration)."""


def _default_threads() -> int:
    return os.cpu_count() or 1


@dataclass(frozen=True)
class CBackend:
    """Roll out open-loop control sequences with MuJoCo's C engine (``mujoco.rollout``).

    A frozen, hashable value (planners take it as a static jit argument): the thread pool
    and the ``MjData`` scratch it needs live in module-level caches, not in the instance,
    so two equal backends share them and jit caches keyed on the backend keep working.

    Attributes:
        name: the backend's name.
        threads: worker threads of the rollout pool (default ``os.cpu_count()``).
    """

    name: str = "c"
    threads: int = field(default_factory=_default_threads)

    def __post_init__(self) -> None:
        if not (isinstance(self.threads, int) and self.threads >= 1):
            raise ValueError(f"threads must be an integer >= 1, got {self.threads!r}")

    def rollout(
        self, task: TaskProtocol, params: ModelParams, s0: SimState, controls: jax.Array
    ) -> Trajectory:
        """Simulate a batch of control sequences from one initial state.

        May be called under ``jax.jit`` and (nested) ``jax.vmap``: the callback then gets
        the whole outer batch and runs it in one threaded call.

        Args:
            task: the task whose model is simulated.
            params: model fields that replace the task's nominal values (f_real); each
                array has the field's full shape.
            s0: the initial state, shared by every sequence.
            controls: per-step controls, shape (B, H, nu).

        Returns:
            The state after every step, shape (B, H, ...), float32; ``sensordata`` is read
            at the start of each step, as MJX and MuJoCo do.

        Raises:
            ValueError: for a parameter that is not an ``mjModel`` array field of that shape.
        """
        model = task.mj_model
        names = tuple(sorted(params))
        for name in names:
            nominal = getattr(model, name, None)
            if not isinstance(nominal, np.ndarray) or nominal.shape != jnp.shape(params[name]):
                raise ValueError(
                    f"parameter {name!r} of shape {jnp.shape(params[name])} is not an mjModel "
                    "array field of that shape"
                )
        batch, horizon, _ = controls.shape
        nq, nv = model.nq, model.nv
        width = nq + nv + model.nsensordata
        # One output array (not three) keeps the callback to a single host-to-device copy.
        flat = jax.pure_callback(
            lambda *args: _host_rollout(model, names, self.threads, *args),
            jax.ShapeDtypeStruct((batch, horizon, width), jnp.float32),
            s0.qpos,
            s0.qvel,
            controls,
            *(params[name] for name in names),
            # expand_dims hands the callback every vmapped problem at once (unbatched
            # inputs get size-1 axes), so a batch of plans is one threaded C call.
            vmap_method="expand_dims",
        )
        return Trajectory(
            qpos=flat[..., :nq],
            qvel=flat[..., nq : nq + nv],
            sensordata=flat[..., nq + nv :],
            ctrl=controls,
        )

    def close(self) -> None:
        """Release the C engine's thread pools and caches (see :func:`release`).

        They are shared by every ``CBackend`` (equal backends are one value), so this frees
        them for all; any backend still works afterwards and re-creates what it needs.
        """
        release()


class _Engine:
    """Host-side resources for one nominal model.

    Attributes:
        model: the task's nominal ``MjModel``.
        state0: its full physics state after ``mj_resetData`` (defaults everywhere).
        time_at, qpos_at, qvel_at: where time, qpos and qvel start in that state vector.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        data = mujoco.MjData(model)
        mujoco.mj_resetData(model, data)
        self.state0 = np.empty(mujoco.mj_stateSize(model, _FULL))
        mujoco.mj_getState(model, data, self.state0, _FULL)
        # State vectors list their components in mjtState bit order: time, qpos, qvel, ...
        self.time_at = 0
        self.qpos_at = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_TIME.value)
        self.qvel_at = self.qpos_at + model.nq
        self._scratch = data
        self._datas: dict[int, list[mujoco.MjData]] = {}
        self._randomized: OrderedDict[tuple[tuple[str, ...], bytes], mujoco.MjModel] = OrderedDict()

    def datas(self, threads: int) -> list[mujoco.MjData]:
        """One ``MjData`` per worker thread (the pool indexes them by worker id)."""
        if threads not in self._datas:
            self._datas[threads] = [mujoco.MjData(self.model) for _ in range(threads)]
        return self._datas[threads]

    def model_for(self, names: Sequence[str], values: Sequence[np.ndarray]) -> mujoco.MjModel:
        """The model with ``values`` in the named fields: the nominal one if they match it.

        Values arrive as float32, so each entry equal to the float32-rounded nominal value
        keeps the exact float64 nominal value; parameters equal to the nominal ones (the
        common case) reuse the task's model without a copy.
        """
        nominal = [np.asarray(getattr(self.model, n)) for n in names]
        same = [v == n.astype(v.dtype) for v, n in zip(values, nominal, strict=True)]
        if all(s.all() for s in same):
            return self.model
        key = (tuple(names), b"".join(np.ascontiguousarray(v).tobytes() for v in values))
        if key in self._randomized:
            self._randomized.move_to_end(key)
            return self._randomized[key]
        randomized = copy.copy(self.model)
        for name, value, nom, s in zip(names, values, nominal, same, strict=True):
            getattr(randomized, name)[...] = np.where(s, nom, value)
        # The C engine reads constants derived from these fields (body_subtreemass, dof_M0,
        # ... from body_mass) where MJX recomputes what it needs; left stale, they made a
        # heavier crane payload move unlike MJX's and often diverge.
        mujoco.mj_setConst(randomized, self._scratch)
        self._randomized[key] = randomized
        if len(self._randomized) > MAX_RANDOMIZED:
            self._randomized.popitem(last=False)
        return randomized


class _Pool:
    """A ``mujoco.rollout`` thread pool that runs one batch at a time.

    Its workers share one ``MjData`` list, so concurrent callbacks (e.g. from two Python
    threads) take turns through ``lock``; ``closed`` tells a callback that waited on a pool
    which :func:`release` shut down to take a new one.
    """

    def __init__(self, threads: int) -> None:
        # nthread=0 runs on the calling thread: a one-thread pool would only add a hand-off.
        self.rollout = mj_rollout.Rollout(nthread=threads if threads > 1 else 0)
        self.lock = threading.Lock()
        self.closed = False

    def close(self) -> None:
        """Stop the pool's threads once its current batch is done (idempotent)."""
        with self.lock:
            if not self.closed:
                self.closed = True
                self.rollout.close()


# The C pools and scratch data are process-wide, not per backend instance, because backends
# are hashable values (static jit arguments) and the callback is traced once per compile;
# a pool per instance would also spawn a thread set per equal copy. Keys are the model's
# id() with the model kept alive by its engine, so an id is never reused while cached.
_ENGINES: OrderedDict[int, _Engine] = OrderedDict()
_POOLS: dict[int, _Pool] = {}
_CACHE_LOCK = threading.Lock()


def release() -> None:
    """Shut down the rollout thread pools and drop every cached engine and model copy.

    Safe to call at any time and more than once: a rollout running meanwhile finishes first,
    and the next rollout creates a new pool and engine.
    """
    # Closing under the cache lock means no new pool exists before the old ones have shut
    # down, so two batches never share an engine's MjData list. No deadlock: a callback
    # never takes the cache lock while it holds a pool's lock.
    with _CACHE_LOCK:
        for pool in _POOLS.values():
            pool.close()
        _POOLS.clear()
        _ENGINES.clear()


def _engine(model: mujoco.MjModel) -> _Engine:
    engine = _ENGINES.get(id(model))
    if engine is None or engine.model is not model:
        engine = _Engine(model)
        _ENGINES[id(model)] = engine
        if len(_ENGINES) > MAX_ENGINES:
            _ENGINES.popitem(last=False)
    _ENGINES.move_to_end(id(model))
    return engine


def _pool(threads: int) -> _Pool:
    with _CACHE_LOCK:
        if threads not in _POOLS:
            _POOLS[threads] = _Pool(threads)
        return _POOLS[threads]


def _host_rollout(
    model: mujoco.MjModel,
    names: tuple[str, ...],
    threads: int,
    qpos: np.ndarray,
    qvel: np.ndarray,
    controls: np.ndarray,
    *values: np.ndarray,
) -> np.ndarray:
    """Run the callback's rollouts: W vmapped problems x B sequences in one C call.

    Each input carries the same number of leading vmap axes (size 1 where unbatched);
    the output has their broadcast shape followed by (B, H, nq + nv + nsensordata).
    """
    lead = np.ndim(qpos) - 1
    qpos, qvel, controls = np.asarray(qpos), np.asarray(qvel), np.asarray(controls)
    values = tuple(np.asarray(v) for v in values)
    param_shape = np.broadcast_shapes(*(v.shape[:lead] for v in values), (1,) * lead)
    world_shape = np.broadcast_shapes(
        qpos.shape[:lead], qvel.shape[:lead], controls.shape[:lead], param_shape
    )
    worlds = math.prod(world_shape)
    batch, horizon, nu = controls.shape[lead:]
    nseq = worlds * batch

    with _CACHE_LOCK:
        engine = _engine(model)
        # One model per distinct parameter set; unbatched parameters give a single one.
        flat_values = [
            np.broadcast_to(v, param_shape + v.shape[lead:]).reshape(-1, *v.shape[lead:])
            for v in values
        ]
        param_models = [
            engine.model_for(names, [v[i] for v in flat_values])
            for i in range(math.prod(param_shape))
        ]
        datas = engine.datas(threads)
    which = np.broadcast_to(np.arange(len(param_models)).reshape(param_shape), world_shape)
    world_models = [param_models[i] for i in which.reshape(-1)]
    models = [m for m in world_models for _ in range(batch)]

    state0 = np.tile(engine.state0, (worlds, 1))
    state0[:, engine.qpos_at : engine.qvel_at] = np.broadcast_to(
        qpos, world_shape + qpos.shape[lead:]
    ).reshape(worlds, -1)
    state0[:, engine.qvel_at : engine.qvel_at + model.nv] = np.broadcast_to(
        qvel, world_shape + qvel.shape[lead:]
    ).reshape(worlds, -1)
    state0 = np.repeat(state0, batch, axis=0)
    ctrl = np.ascontiguousarray(
        np.broadcast_to(controls, world_shape + controls.shape[lead:]).reshape(nseq, horizon, nu),
        dtype=np.float64,
    )
    state = np.empty((nseq, horizon, state0.shape[1]))
    sensordata = np.empty((nseq, horizon, model.nsensordata))

    while True:
        pool = _pool(threads)
        with pool.lock:
            if pool.closed:  # released while this call waited: take the new pool
                continue
            # MuJoCo warns once per diverging rollout; counted, not printed.
            with diagnostics.mujoco_warnings_silenced():
                pool.rollout.rollout(
                    models,
                    datas,
                    state0,
                    ctrl,
                    control_spec=_CTRL,
                    skip_checks=True,
                    nstep=horizon,
                    state=state,
                    sensordata=sensordata,
                )
            break

    # Cast into one float32 array slice by slice: a float64 concatenation first would
    # hold a third copy of every trajectory at the peak.
    width = model.nq + model.nv
    out = np.empty((nseq, horizon, width + model.nsensordata), np.float32)
    out[..., :width] = state[..., engine.qpos_at : engine.qvel_at + model.nv]
    out[..., width:] = sensordata
    dt = np.repeat([m.opt.timestep for m in world_models], batch)
    failed = _failed(engine, dt, state)
    diverged = failed | ~np.isfinite(out).all(axis=(1, 2))
    out[failed] = np.nan
    diagnostics.record_rollouts(nseq, int(diverged.sum()))
    return out.reshape(*world_shape, batch, horizon, -1)


def _failed(engine: _Engine, dt: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Which rollouts the engine gave up on, as a (nseq,) mask.

    When a step warns (a diverging state, which MuJoCo answers by resetting the data; a
    full constraint buffer), ``mujoco.rollout`` repeats that state to the end. Such a
    trajectory would be scored as if it were physical, so it is reported as NaN, which
    the planners' costs treat as failed, as they do MJX's NaNs. The simulated time gives
    it away: a reset sends it back to zero and a repeated state stops it.
    """
    expected = engine.state0[engine.time_at] + dt[:, None] * np.arange(1, state.shape[1] + 1)
    return np.any(np.abs(state[..., engine.time_at] - expected) > 0.5 * dt[:, None], axis=1)
