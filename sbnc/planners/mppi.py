"""MPPI: the SBPC step of eq. (2)-(3) with a constant noise level."""

from __future__ import annotations

from dataclasses import dataclass

import jax

from sbnc.infra.validation import check_positive
from sbnc.planners.base import Planner
from sbnc.planners.noise import noise_std
from sbnc.planners.sbpc import mppi_mean
from sbnc.planners.state import PlannerState, Proposal


@dataclass(frozen=True)
class MPPI(Planner):
    """Model-predictive path integral control (Williams et al.; Vlahov et al.).

    y_i ~ N(0, sigma^2 I), w = softmax(-(J - min J) / lambda), x <- sum_i w_i (x + y_i).
    ``noise_level`` is sigma; it is eq. (5) with theta = sigma and psi = 0.

    Attributes:
        temperature: lambda, in units of cost.
    """

    temperature: float = 0.1

    name = "mppi"
    display_name = "MPPI"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive("temperature", self.temperature)

    def sampling_std(self, state: PlannerState) -> jax.Array:
        return noise_std(state.noise_level, 0.0, state.task.num_knots)[:, None]

    def update(
        self, state: PlannerState, proposal: Proposal, candidates: jax.Array, costs: jax.Array
    ) -> tuple[jax.Array, None]:
        return mppi_mean(proposal, candidates, costs, self.temperature), None
