"""The rollout backend interface that planners program against."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import jax

from sbnc.tasks.base import ModelParams, SimState, TaskProtocol, Trajectory


@runtime_checkable
class Backend(Protocol):
    """A rollout engine: (task, model parameters, s0, controls) -> trajectories.

    Backends are static arguments of the jitted planners, so an implementation must be
    an immutable, hashable value whose equality means "rolls out the same way" (both
    :class:`~sbnc.backends.MJXBackend` and :class:`~sbnc.backends.CBackend` are frozen
    dataclasses).

    Attributes:
        name: the backend's name, as :func:`~sbnc.backends.get_backend` takes it.
    """

    name: str

    def rollout(
        self, task: TaskProtocol, params: ModelParams, s0: SimState, controls: jax.Array
    ) -> Trajectory:
        """Simulate a batch of control sequences from one initial state.

        Must work under ``jax.jit`` and (nested) ``jax.vmap``.

        Args:
            task: the task whose model is simulated.
            params: model fields that replace the task's nominal values (f_real).
            s0: the initial state, shared by every sequence.
            controls: per-step controls, shape (B, H, nu).

        Returns:
            The state after every step, shape (B, H, ...), float32; ``sensordata`` is read
            at the start of each step, as MuJoCo does.
        """
        ...
