"""MuJoCo MJX rollouts: a ``lax.scan`` over ``mjx.step``, vmapped over sequences."""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import jax

from sbnc.infra.diagnostics import mjx
from sbnc.infra.trees import batched
from sbnc.tasks.base import ModelParams, SimState, TaskProtocol, Trajectory


@dataclass(frozen=True)
class MJXBackend:
    """Roll out open-loop control sequences with MJX (jit-, vmap- and GPU-friendly).

    The same rollout runs on MJX's JAX implementation (``impl="jax"``, backend ``mjx``) or on
    MuJoCo Warp (``impl="warp"``, backend ``warp``): MJX dispatches ``mjx.step`` to Warp's
    CUDA kernels and captures them as CUDA graphs, the engine MuJoCo develops for many
    small parallel rollouts on a GPU. Warp needs the ``warp-lang`` package
    (:func:`require_warp` says so in one line before anything runs); without a GPU it runs
    Warp's CPU kernels, slowly, which is enough to check its physics.

    Attributes:
        name: the backend's name.
        unroll: physics steps per iteration of the rollout's loop (``lax.scan``'s unroll):
            on a GPU each loop iteration costs launches and a loop-condition sync, so
            unrolling trades compile time for fewer of them. 1 is the plain loop.
        impl: MJX's implementation, ``"jax"`` or ``"warp"``.
        graph_mode: Warp only: how its kernels are captured as CUDA graphs, a name of
            ``warp.JaxCallableGraphMode`` (``"NONE"``, ``"JAX"``, ``"WARP"``, ...); None for
            MJX's choice (``"WARP"`` on a GPU, ``"JAX"`` on a CPU). ``"JAX"`` fails on an
            H100 (CUDA cannot add Warp's graph as a child node of JAX's).
    """

    name: str = "mjx"
    unroll: int = 1
    impl: str = "jax"
    graph_mode: str | None = None

    def rollout(
        self, task: TaskProtocol, params: ModelParams, s0: SimState, controls: jax.Array
    ) -> Trajectory:
        """Simulate a batch of control sequences from one initial state.

        Args:
            task: the task whose model is simulated.
            params: model fields that replace the task's nominal values (f_real).
            s0: the initial state, shared by every sequence.
            controls: per-step controls, shape (B, H, nu).

        Returns:
            The state after every step, shape (B, H, ...).
        """
        if self.impl == "jax":
            model = task.mjx_model.replace(**params)
            data0 = mjx.make_data(model)
            per_sequence: ModelParams = {}
        else:
            model, data0 = _warp_model_and_data(task, self.graph_mode)
            # Warp hands a batch of n models to its worlds cyclically (world w gets model
            # w mod n). Under an outer vmap the worlds are states x sequences, row-major, but
            # the models are one per state; a copy per sequence lines the two batches up.
            per_sequence = batched(params, controls.shape[0])
        data0 = data0.replace(qpos=s0.qpos, qvel=s0.qvel)
        # On a GPU, Warp's results read straight into the scan's per-step output can come
        # back as zeros (qvel did) while the carry holds the right values; a barrier makes
        # XLA materialise the step's result before it is recorded.
        record = (lambda t: t) if self.impl == "jax" else jax.lax.optimization_barrier

        def one(ctrl_seq: jax.Array, p: ModelParams) -> Trajectory:
            m = model.replace(**p)

            def body(data: mjx.Data, u: jax.Array) -> tuple[mjx.Data, Trajectory]:
                data = mjx.step(m, data.replace(ctrl=u))
                return data, record(Trajectory(data.qpos, data.qvel, data.sensordata, u))

            return jax.lax.scan(body, data0, ctrl_seq, unroll=self.unroll)[1]

        return jax.vmap(one)(controls, per_sequence)


_WARP_MODELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""Each task's Warp model and initial data per graph mode, built on first use (tasks are
frozen)."""


def require_warp() -> None:
    """Raise a one-line ``ValueError`` unless MuJoCo Warp can run here."""
    from mujoco.mjx import warp as mjx_warp

    if not mjx_warp.WARP_INSTALLED:
        raise ValueError(
            "the warp backend needs the warp-lang package (pip install warp-lang); "
            "use --backend mjx or c"
        )


def _warp_model_and_data(task: TaskProtocol, graph_mode: str | None) -> tuple[mjx.Model, mjx.Data]:
    """The task's Warp model (under ``graph_mode``) and default data, as concrete arrays.

    Both are built from the ``mujoco.MjModel`` (Warp's ``make_data`` takes no ``mjx.Model``)
    and evaluated eagerly even when the first call is traced: built inside a trace they
    would hold that trace's tracers, and the cache would leak them into the next jit.
    """
    cached = _WARP_MODELS.setdefault(task, {})
    if graph_mode not in cached:
        require_warp()
        from mujoco.mjx import warp as mjx_warp

        mode = None if graph_mode is None else mjx_warp.warp.JaxCallableGraphMode[graph_mode]
        with jax.ensure_compile_time_eval():
            model = mjx.put_model(task.mj_model, impl="warp", graph_mode=mode)
            data = mjx.make_data(task.mj_model, impl="warp")
        cached[graph_mode] = (_quiet_iteration_limit(model), data)
    return cached[graph_mode]


def _quiet_iteration_limit(model: mjx.Model) -> mjx.Model:
    """``model`` without Warp's per-step "solver iterations limit reached" message.

    The tasks run one solver iteration on purpose (as MJX and the C engine do), so Warp
    reaching that limit is the expected case, not an overflow; the other overflow
    warnings (constraint and contact buffers) stay on.
    """
    from mujoco.mjx.warp import mjwp_types

    option = model.opt._impl
    quiet = int(option.warn_overflow) & ~int(mjwp_types.OverflowType.ITERATIONS)
    return model.replace(opt=model.opt.replace(_impl=option.replace(warn_overflow=quiet)))
