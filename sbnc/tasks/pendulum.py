"""Pendulum swing-up: a tiny, fast task for tests and CI."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from sbnc.tasks.base import Array, ModelParams, SimState, Task


class Pendulum(Task):
    """Swing a torque-limited pendulum (max torque below m g l) up to the upright.

    The angle is 0 hanging down and pi upright; the torque limit forces a pumping
    swing, so the problem is not trivially convex. Default horizon: 10 knots x 5
    steps of 0.02 s = 1 s.
    """

    name = "pendulum"
    randomized_fields = ("dof_damping", "body_mass")

    def __init__(self, num_knots: int = 10, steps_per_knot: int = 5) -> None:
        """Build the task.

        Args:
            num_knots: control knots K of a plan.
            steps_per_knot: simulation steps each knot is held for.
        """
        super().__init__(self.load_model("pendulum.xml"), num_knots, steps_per_knot)

    def running_cost(self, qpos: Array, qvel: Array, sensordata: Array, ctrl: Array) -> Array:
        """(1 + cos theta)^2 + 0.1 omega^2 + 0.01 |u|^2."""
        # 1 + cos(theta) is 0 upright and 2 hanging: smooth and free of angle wrapping.
        return (1.0 + jnp.cos(qpos[0])) ** 2 + 0.1 * qvel[0] ** 2 + 0.01 * jnp.sum(ctrl**2)

    def terminal_cost(self, qpos: Array, qvel: Array, sensordata: Array) -> Array:
        """10 (1 + cos theta)^2 + omega^2."""
        return 10.0 * (1.0 + jnp.cos(qpos[0])) ** 2 + qvel[0] ** 2

    def sample_initial_state(self, key: Array) -> SimState:
        """Angle and angular velocity each uniform in [-0.5, 0.5] (near hanging, at rest)."""
        k1, k2 = jax.random.split(key)
        return SimState(
            jax.random.uniform(k1, (1,), minval=-0.5, maxval=0.5),
            jax.random.uniform(k2, (1,), minval=-0.5, maxval=0.5),
        )

    def randomize_params(self, key: Array, ranges: Any = None) -> ModelParams:
        """Damping scaled by U[0.5, 2] and mass by U[0.8, 1.2]."""
        del ranges  # this task's randomisation is fixed
        k1, k2 = jax.random.split(key)
        nominal = self.nominal_params()
        damping = jax.random.uniform(k1, (), minval=0.5, maxval=2.0)
        mass = jax.random.uniform(k2, (), minval=0.8, maxval=1.2)
        return {
            "dof_damping": nominal["dof_damping"] * damping,
            "body_mass": nominal["body_mass"] * mass,
        }
