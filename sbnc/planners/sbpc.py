"""The pieces of eq. (2)-(3) every planner shares: sample, roll out, weight, record.

A planner's ``step`` is the template of :class:`sbnc.planners.base.Planner`; these are its
parts: :func:`evaluate_candidates` (sample -> clip -> roll out), the weight rules of the
update (:func:`mppi_weights`, :func:`standardized_weights`) and :func:`record` (the
best-so-far and the budget, counted here only).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from sbnc.backends.rollout import sequence_costs
from sbnc.planners.state import PlannerState, Proposal

Array = jax.Array
SampleWeights = Callable[[Array, float], Array]
"""A sample-weight rule: ``(costs (N,), temperature) -> weights (N,)`` summing to 1 (or all
0 when no cost is finite), e.g. :func:`mppi_weights` or :func:`standardized_weights`."""


def evaluate_candidates(
    state: PlannerState, x: Array, std: Array, key: Array, num_samples: int
) -> tuple[Array, Array]:
    """Perturb ``x`` and roll out the perturbed sequences and ``x`` itself.

    Args:
        state: the planner state (its task, backend, s0 and params are used).
        x: the sequence to perturb, (K, m).
        std: noise standard deviation, broadcastable to (N, K, m): per knot, or per
            sample and knot (SBNC's batched expansion gives each child its own).
        key: PRNG key for the perturbations.
        num_samples: N.

    Returns:
        ``(candidates, costs)``: the clipped sequences, (N + 1, K, m) with ``x`` first,
        and their cost-to-go, (N + 1,), non-finite costs replaced by +inf.
    """
    task = state.task
    eps = jax.random.normal(key, (num_samples, *x.shape), x.dtype)
    samples = task.clip_controls(x + std * eps)
    candidates = jnp.concatenate([x[None], samples], axis=0)
    return candidates, sequence_costs(task, state.backend, state.params, state.s0, candidates)


def masked_softmax(logits: Array) -> Array:
    """Softmax in which non-finite logits get exactly zero weight.

    If no logit is finite the weights are all zero, so a weighted mean falls back to
    whatever the caller adds for that case (see :func:`weighted_mean`).
    """
    finite = jnp.isfinite(logits)
    shifted = jnp.where(finite, logits - jnp.max(jnp.where(finite, logits, -jnp.inf)), -jnp.inf)
    unnorm = jnp.where(finite, jnp.exp(shifted), 0.0)
    return unnorm / jnp.maximum(jnp.sum(unnorm), jnp.finfo(unnorm.dtype).tiny)


def weighted_mean(weights: Array, sequences: Array, fallback: Array) -> Array:
    """sum_i w_i x_i, or ``fallback`` when every weight is zero (all costs non-finite)."""
    mean = jnp.tensordot(weights, sequences, axes=1)
    return jnp.where(jnp.sum(weights) > 0, mean, fallback)


def mppi_weights(costs: Array, temperature: float) -> Array:
    """w_i = softmax(-(J_i - min J) / lambda); +inf costs get zero weight.

    The paper's eq. (3) writes e^{J}; cost is minimised, so the exponent is -J / lambda.
    """
    return masked_softmax(-costs / temperature)


def standardized_weights(costs: Array, temperature: float) -> Array:
    """MBD's weights: softmax of the rewards r = -J standardised over the finite ones.

    l_n = (r_n - mean r) / (std r * tau), so the weights do not depend on the cost's scale;
    non-finite costs get zero weight.
    """
    rewards = -costs
    finite = jnp.isfinite(rewards)
    count = jnp.maximum(jnp.sum(finite), 1)
    mean = jnp.sum(jnp.where(finite, rewards, 0.0)) / count
    var = jnp.sum(jnp.where(finite, (rewards - mean) ** 2, 0.0)) / count
    logits = (rewards - mean) / (jnp.maximum(jnp.sqrt(var), 1e-4) * temperature)
    return masked_softmax(logits)


def mppi_mean(proposal: Proposal, candidates: Array, costs: Array, temperature: float) -> Array:
    """Eq. (2)-(3): x <- x + sum_i w_i y_i, the MPPI weighted mean of the perturbations.

    With step size eta = Sigma the score estimate of eq. (3) turns eq. (2) into this
    weighted mean; samples are clipped before they are weighted, and an all-non-finite
    draw keeps the proposal's sequence.
    """
    weights = mppi_weights(costs[1:], temperature)
    return weighted_mean(weights, candidates[1:], proposal.x)


def record(
    state: PlannerState, x_new: Array, candidates: Array, costs: Array, key: Array, aux: Any
) -> PlannerState:
    """Advance the state after one SBPC iteration: new iterate, best-so-far and budget."""
    i = jnp.argmin(costs)
    better = costs[i] < state.best_cost
    return dataclasses.replace(
        state,
        x=x_new,
        key=key,
        iteration=state.iteration + 1,
        best_x=jnp.where(better, candidates[i], state.best_x),
        best_cost=jnp.where(better, costs[i], state.best_cost),
        evaluations=state.evaluations + candidates.shape[0] * state.task.horizon_steps,
        aux=aux,
    )
