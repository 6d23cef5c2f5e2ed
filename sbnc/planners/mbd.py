"""MBD: model-based diffusion (Pan et al. 2024), its reverse process as SBPC iterations."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from sbnc.infra.validation import check_interval, check_positive
from sbnc.planners.base import Planner
from sbnc.planners.sbpc import standardized_weights, weighted_mean
from sbnc.planners.state import PlannerState, Proposal


@dataclass(frozen=True)
class MBD(Planner):
    """The reverse diffusion process of MBD, one reverse step per SBPC iteration.

    Schedule over D = T + 1 diffusion steps, T the run's budget (``PlannerState.budget``):
    beta linear from ``beta_start`` to ``beta_end``, alpha_i = 1 - beta_i,
    abar_i = prod_{j<=i} alpha_j and sigma_i = sqrt(1 - abar_i). Iteration t runs reverse
    step i = T - t, so the last iteration runs i = 1: draw Y0_n = Ybar_i + s * sigma_i *
    eps_n (clipped), standardise the rewards r = -J to l_n = (r_n - mean r) / (std r * tau)
    and set Ybar = sum_n softmax(l)_n Y0_n.

    To sweep an initial noise level theta0 as in Table I, the whole schedule is scaled
    by s = noise_level / sigma_T, so the first (largest) sigma equals the noise level.

    The score step of MBD, Y_{i-1} = (Y_i + (1 - abar_i) score) / sqrt(alpha_i) with
    score = (-Y_i + sqrt(abar_i) Ybar) / (1 - abar_i), gives Y_{i-1} = sqrt(abar_{i-1}) Ybar,
    so the next iterate Ybar_{i-1} = Y_{i-1} / sqrt(abar_{i-1}) is exactly the weighted
    mean above; the iterate is therefore kept in Ybar form.

    Attributes:
        temperature: tau, the sampling temperature on standardised rewards.
        beta_start: first beta of the schedule.
        beta_end: last beta of the schedule.
    """

    temperature: float = 0.1
    beta_start: float = 1e-4
    beta_end: float = 1e-2

    name = "mbd"
    display_name = "MBD"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive("temperature", self.temperature)
        # Each beta is the variance fraction one diffusion step adds.
        check_interval("beta_start", self.beta_start, 0.0, 1.0)
        check_interval("beta_end", self.beta_end, 0.0, 1.0)

    def sigmas(self, first: jax.Array | float, iterations: int) -> jax.Array:
        """sigma_i for i = 0 ... T (index i = reverse step), scaled so sigma_T = ``first``."""
        betas = jnp.linspace(self.beta_start, self.beta_end, iterations + 1)
        sigma = jnp.sqrt(1.0 - jnp.cumprod(1.0 - betas))
        return sigma * (first / sigma[-1])

    def sampling_std(self, state: PlannerState) -> jax.Array:
        # Past the schedule's end (a step beyond the budget) keep refining at i = 1.
        i = jnp.maximum(state.budget - state.iteration, 1)
        return self.sigmas(state.noise_level, state.budget)[i]

    def update(
        self, state: PlannerState, proposal: Proposal, candidates: jax.Array, costs: jax.Array
    ) -> tuple[jax.Array, None]:
        weights = standardized_weights(costs[1:], self.temperature)
        return weighted_mean(weights, candidates[1:], proposal.x), None
