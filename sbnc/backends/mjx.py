"""MuJoCo MJX rollouts: a ``lax.scan`` over ``mjx.step``, vmapped over sequences."""

from __future__ import annotations

from dataclasses import dataclass

import jax

from sbnc.diagnostics import mjx
from sbnc.tasks.base import ModelParams, SimState, TaskProtocol, Trajectory


@dataclass(frozen=True)
class MJXBackend:
    """Roll out open-loop control sequences with MJX (jit-, vmap- and GPU-friendly).

    Attributes:
        name: the backend's name.
        unroll: physics steps per iteration of the rollout's loop (``lax.scan``'s unroll):
            on a GPU each loop iteration costs launches and a loop-condition sync, so
            unrolling trades compile time for fewer of them. 1 is the plain loop.
    """

    name: str = "mjx"
    unroll: int = 1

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
        model = task.mjx_model.replace(**params)
        data0 = mjx.make_data(model).replace(qpos=s0.qpos, qvel=s0.qvel)

        def one(ctrl_seq: jax.Array) -> Trajectory:
            def body(data: mjx.Data, u: jax.Array) -> tuple[mjx.Data, Trajectory]:
                data = mjx.step(model, data.replace(ctrl=u))
                return data, Trajectory(data.qpos, data.qvel, data.sensordata, u)

            return jax.lax.scan(body, data0, ctrl_seq, unroll=self.unroll)[1]

        return jax.vmap(one)(controls)
