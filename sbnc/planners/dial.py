"""DIAL-MPC (Xue et al. 2024): MPPI with noise annealed over iterations and knots."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from sbnc.infra.validation import check_positive
from sbnc.planners.base import Planner
from sbnc.planners.sbpc import mppi_mean
from sbnc.planners.state import PlannerState, Proposal


@dataclass(frozen=True)
class DIAL(Planner):
    """sigma[i, h] = sigma0 * exp(-i / (beta1 T) - (K - 1 - h) / (beta2 K)).

    i is the iteration (0 ... T-1), T the run's budget (``PlannerState.budget``: the
    iterations asked for, or each MPC replan's) and h the knot (0 ... K-1): the noise
    shrinks over the iterations and is smaller for early knots. ``noise_level`` is sigma0.

    Attributes:
        temperature: lambda of the MPPI weights.
        beta1: iteration annealing rate.
        beta2: horizon annealing rate.
    """

    temperature: float = 0.1
    beta1: float = 1.0
    beta2: float = 1.0

    name = "dial"
    display_name = "DIAL"

    def __post_init__(self) -> None:
        super().__post_init__()
        for field in ("temperature", "beta1", "beta2"):
            check_positive(field, getattr(self, field))

    def noise_schedule(
        self, sigma0: jax.Array, iteration: jax.Array, iterations: int, num_knots: int
    ) -> jax.Array:
        """The per-knot standard deviation at ``iteration`` of ``iterations``, shape (K,)."""
        h = jnp.arange(num_knots, dtype=jnp.float32)
        return sigma0 * jnp.exp(
            -iteration / (self.beta1 * iterations) - (num_knots - 1 - h) / (self.beta2 * num_knots)
        )

    def sampling_std(self, state: PlannerState) -> jax.Array:
        return self.noise_schedule(
            state.noise_level, state.iteration, state.budget, state.task.num_knots
        )[:, None]

    def update(
        self, state: PlannerState, proposal: Proposal, candidates: jax.Array, costs: jax.Array
    ) -> tuple[jax.Array, None]:
        return mppi_mean(proposal, candidates, costs, self.temperature), None
