"""Predictive Sampling (Howell et al. 2022): keep the best of the mean and N samples."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from sbnc.noise import noise_std
from sbnc.planners.base import Planner, PlannerState, evaluate_candidates, record


@dataclass(frozen=True)
class PredictiveSampling(Planner):
    """Candidates x and x + y_i, y_i ~ N(0, sigma^2 I); x <- the candidate of least cost.

    ``noise_level`` is sigma.
    """

    name = "ps"

    def step(self, state: PlannerState) -> PlannerState:
        key, sub = jax.random.split(state.key)
        std = noise_std(state.noise_level, 0.0, state.task.num_knots)[:, None]
        candidates, costs = evaluate_candidates(state, std, sub, self.num_samples)
        # The iterate is candidate 0, so an all-worse (or all non-finite) draw keeps it.
        return record(state, candidates[jnp.argmin(costs)], candidates, costs, key)
