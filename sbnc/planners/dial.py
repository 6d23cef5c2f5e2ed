"""DIAL-MPC (Xue et al. 2024): MPPI with noise annealed over iterations and knots."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from sbnc.planners.base import Planner, PlannerState, record, sbpc_update


@dataclass(frozen=True)
class DIAL(Planner):
    """sigma[i, h] = sigma0 * exp(-i / (beta1 T) - (K - 1 - h) / (beta2 K)).

    i is the iteration (0 ... T-1) and h the knot (0 ... K-1): the noise shrinks over
    iterations and is smaller for early knots. ``noise_level`` is sigma0.

    Attributes:
        temperature: lambda of the MPPI weights.
        beta1: iteration annealing rate.
        beta2: horizon annealing rate.
        schedule_iterations: T, the iterations the schedule anneals over.
    """

    temperature: float = 0.1
    beta1: float = 1.0
    beta2: float = 1.0
    schedule_iterations: int = 100

    name = "dial"

    def noise_schedule(self, sigma0: jax.Array, iteration: jax.Array, num_knots: int) -> jax.Array:
        """The per-knot standard deviation at ``iteration``, shape (K,)."""
        h = jnp.arange(num_knots, dtype=jnp.float32)
        return sigma0 * jnp.exp(
            -iteration / (self.beta1 * self.schedule_iterations)
            - (num_knots - 1 - h) / (self.beta2 * num_knots)
        )

    def step(self, state: PlannerState) -> PlannerState:
        key, sub = jax.random.split(state.key)
        std = self.noise_schedule(state.noise_level, state.iteration, state.task.num_knots)
        std = std[:, None]
        x, candidates, costs = sbpc_update(state, std, sub, self.num_samples, self.temperature)
        return record(state, x, candidates, costs, key)
