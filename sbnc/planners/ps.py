"""Predictive Sampling (Howell et al. 2022): keep the best of the mean and N samples."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from sbnc.planners.base import Planner
from sbnc.planners.noise import noise_std
from sbnc.planners.state import PlannerState, Proposal


@dataclass(frozen=True)
class PredictiveSampling(Planner):
    """Candidates x and x + y_i, y_i ~ N(0, sigma^2 I); x <- the candidate of least cost.

    ``noise_level`` is sigma.
    """

    name = "ps"
    display_name = "PS"

    def sampling_std(self, state: PlannerState) -> jax.Array:
        return noise_std(state.noise_level, 0.0, state.task.num_knots)[:, None]

    def update(
        self, state: PlannerState, proposal: Proposal, candidates: jax.Array, costs: jax.Array
    ) -> tuple[jax.Array, None]:
        # The iterate is candidate 0, so an all-worse (or all non-finite) draw keeps it.
        return candidates[jnp.argmin(costs)], None
