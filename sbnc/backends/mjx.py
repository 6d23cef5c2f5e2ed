"""MuJoCo MJX rollouts: a ``lax.scan`` over ``mjx.step``, vmapped over sequences."""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import jax

from sbnc.diagnostics import mjx
from sbnc.tasks.base import ModelParams, SimState, TaskProtocol, Trajectory


@dataclass(frozen=True)
class MJXBackend:
    """Roll out open-loop control sequences with MJX (jit-, vmap- and GPU-friendly).

    The same rollout runs on MJX's JAX implementation (``impl="jax"``, backend ``mjx``) or on
    MuJoCo Warp (``impl="warp"``, backend ``warp``): MJX dispatches ``mjx.step`` to Warp's
    CUDA kernels and captures them as CUDA graphs, the engine MuJoCo develops for many
    small parallel rollouts on a GPU. Warp needs the ``warp-lang`` package and an NVIDIA
    GPU; :func:`require_warp` says so in one line before anything runs.

    Attributes:
        name: the backend's name.
        unroll: physics steps per iteration of the rollout's loop (``lax.scan``'s unroll):
            on a GPU each loop iteration costs launches and a loop-condition sync, so
            unrolling trades compile time for fewer of them. 1 is the plain loop.
        impl: MJX's implementation, ``"jax"`` or ``"warp"``.
    """

    name: str = "mjx"
    unroll: int = 1
    impl: str = "jax"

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
        base = task.mjx_model if self.impl == "jax" else _warp_model(task)
        model = base.replace(**params)
        data0 = mjx.make_data(model, impl=self.impl).replace(qpos=s0.qpos, qvel=s0.qvel)

        def one(ctrl_seq: jax.Array) -> Trajectory:
            def body(data: mjx.Data, u: jax.Array) -> tuple[mjx.Data, Trajectory]:
                data = mjx.step(model, data.replace(ctrl=u))
                return data, Trajectory(data.qpos, data.qvel, data.sensordata, u)

            return jax.lax.scan(body, data0, ctrl_seq, unroll=self.unroll)[1]

        return jax.vmap(one)(controls)


_WARP_MODELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""Each task's Warp model, built on first use (tasks are frozen, so it lives here)."""


def require_warp() -> None:
    """Raise a one-line ``ValueError`` unless MuJoCo Warp can run here."""
    from mujoco.mjx import warp as mjx_warp

    if not mjx_warp.WARP_INSTALLED:
        raise ValueError(
            "the warp backend needs the warp-lang package (pip install warp-lang) and an "
            "NVIDIA GPU; use --backend mjx or c"
        )
    if jax.default_backend() != "gpu":
        raise ValueError("the warp backend needs an NVIDIA GPU visible to JAX; use mjx or c")


def _warp_model(task: TaskProtocol) -> mjx.Model:
    if task not in _WARP_MODELS:
        require_warp()
        _WARP_MODELS[task] = mjx.put_model(task.mj_model, impl="warp")
    return _WARP_MODELS[task]
