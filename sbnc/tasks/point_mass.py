"""A 2-D point mass that must reach a goal past a cup-shaped obstacle (real local minima)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sbnc.tasks.base import Array, ModelParams, SimState, Task

GOAL = (1.0, 0.0)


def _cup(
    center: tuple[float, float] = (0.2, 0.0),
    radius: float = 0.4,
    spread_deg: float = 110.0,
    count: int = 15,
) -> np.ndarray:
    """Centres of Gaussian cost bumps on an arc that opens towards the start."""
    angles = np.deg2rad(np.linspace(-spread_deg, spread_deg, count))
    return np.stack(
        [center[0] + radius * np.cos(angles), center[1] + radius * np.sin(angles)], axis=1
    ).astype(np.float32)


class PointMass(Task):
    """Drive a damped 2-D point mass from (-1, 0) to (1, 0).

    The straight line runs into a cup of cost bumps that opens towards the start:
    small-noise descent slides into the cup and stops against its far wall (a local
    minimum with terminal cost about 4), while the low-cost basin lies behind it and
    is only reached by going around (cost below 1). Obstacles live in the cost, so
    the model has no contacts and rolls out fast. Default horizon: 10 knots x 10
    steps of 0.02 s = 2 s.
    """

    name = "point_mass"
    randomized_fields = ("dof_damping",)

    def __init__(self, num_knots: int = 10, steps_per_knot: int = 10) -> None:
        """Build the task.

        Args:
            num_knots: control knots K of a plan.
            steps_per_knot: simulation steps each knot is held for.
        """
        super().__init__(self.load_model("point_mass.xml"), num_knots, steps_per_knot)
        self.goal = jnp.asarray(GOAL, jnp.float32)
        self.obstacles = jnp.asarray(_cup())
        self.obstacle_width = 0.08

    def obstacle_cost(self, pos: Array) -> Array:
        """Sum of Gaussian bumps (height 1 each) at the obstacle centres."""
        d2 = jnp.sum((pos[None, :] - self.obstacles) ** 2, axis=-1)
        return jnp.sum(jnp.exp(-d2 / (2 * self.obstacle_width**2)))

    def running_cost(self, qpos: Array, qvel: Array, sensordata: Array, ctrl: Array) -> Array:
        """0.1 |p - goal|^2 + 20 obstacle cost + 0.01 |u|^2."""
        return (
            0.1 * jnp.sum((qpos - self.goal) ** 2)
            + 20.0 * self.obstacle_cost(qpos)
            + 0.01 * jnp.sum(ctrl**2)
        )

    def terminal_cost(self, qpos: Array, qvel: Array, sensordata: Array) -> Array:
        """10 |p - goal|^2 + |v|^2."""
        return 10.0 * jnp.sum((qpos - self.goal) ** 2) + jnp.sum(qvel**2)

    def sample_initial_state(self, key: Array) -> SimState:
        """The start (-1, 0) at rest, its position perturbed by 0.05 N(0, I)."""
        s = self.initial_state()
        return SimState(s.qpos + 0.05 * jax.random.normal(key, (2,)), s.qvel)

    def randomize_params(self, key: Array, ranges: Any = None) -> ModelParams:
        """Damping scaled by U[0.5, 2]."""
        del ranges  # this task's randomisation is fixed
        scale = jax.random.uniform(key, (), minval=0.5, maxval=2.0)
        return {"dof_damping": self.nominal_params()["dof_damping"] * scale}
