"""The held-out evaluation of a self-play run, under f_sim and out of distribution, and the
run's other fixed draws (the PRNG streams, the prior's input normalisation).

Every evaluation of a run uses the same held-out states and planner keys, all derived
from the run's seed (:func:`stream_key`), so its metrics compare across iterations:

- ``heldout/prior_cost``: mean cost-to-go of pi_LM alone, its plan rolled out open loop;
- ``heldout/hybrid_cost``: mean final cost of pi_SBPC+LM after ``planner_iterations``;
- ``heldout/iterations_to_threshold``: mean number of iterations pi_SBPC+LM needs to
  reach the *threshold*, defined per state as the final cost of the planner without a
  prior (the zero prior of eq. (11)) on that state, measured once at l = 0. A state that
  never reaches it counts as ``planner_iterations + 1``; ``heldout/reached_fraction``
  is the share that do. At l = 0 the threshold is reached by construction.

The same four metrics under ``ood/`` are measured on the same states and keys under
f_real out of distribution: one model per held-out state drawn (once per run) from
``ood_randomization``, the threshold being the zero prior's final cost there.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cached_property
from typing import Any

import jax
import numpy as np

from learning.config import SelfPlayConfig
from learning.dataset import Plans
from learning.prior import Prior, param_vectors, prior_inputs, state_statistics, warm_start
from sbnc.backends.base import Backend
from sbnc.backends.rollout import open_loop_cost
from sbnc.tasks import ModelParams, SimState, Task

# Purposes of the PRNG streams derived from (seed, l); fixed so that runs stay comparable.
STATES, PLAN, SPLIT, TRAIN, INIT, EVAL_STATES, EVAL_PLAN, STATS, PARAMS, OOD = range(10)

GROUPS = ("heldout", "ood")
"""The metric groups: f_sim, and f_real out of distribution."""

PlanFn = Callable[[Prior, SimState, jax.Array, str, "ModelParams | None"], Plans]
"""``(prior, s0, key, description, params) -> Plans``: pi_SBPC+LM on a batch of states."""


def stream_key(seed: int, iteration: int, purpose: int) -> jax.Array:
    """The JAX key of one purpose's stream at learning iteration ``iteration``."""
    return jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), iteration), purpose)


def stream_seed(seed: int, iteration: int, purpose: int) -> int:
    """The torch seed of one purpose's stream at learning iteration ``iteration``."""
    return int(np.random.SeedSequence([seed, iteration, purpose]).generate_state(1, np.uint64)[0])


def draw_params(task: Task, key: jax.Array, num: int, ranges: Any) -> ModelParams:
    """``num`` models drawn from ``ranges`` (the task's randomisation), batched."""
    return jax.vmap(lambda k: task.randomize_params(k, ranges))(jax.random.split(key, num))


STATS_STATES = 4096
"""Draws from rho that fix the prior's input normalisation at l = 0. rho does not change
over the run, so the statistics are computed once rather than per dataset."""


def input_statistics(
    config: SelfPlayConfig, task: Task
) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """The prior's input normalisation: draws from rho, and from the ranges if conditioned.

    Drawn from the run's l = 0 streams (iteration 0 plans no dataset, so its PARAMS
    stream is free for the models' draw).

    Returns:
        ``((mean, std), fixed)``: the statistics of :func:`~learning.prior.state_statistics`
        and, per input, whether it is a parameter the ranges never vary (for
        :meth:`~learning.prior.PriorNet.ignore_inputs`).
    """
    states = task.state_vector(
        task.sample_initial_states(stream_key(config.seed, 0, STATS), STATS_STATES)
    )
    fixed = np.zeros(task.state_dim, bool)
    params = None
    if config.conditioned:
        key = stream_key(config.seed, 0, PARAMS)
        drawn = draw_params(task, key, STATS_STATES, config.randomization)
        params = np.asarray(param_vectors(task, drawn, STATS_STATES))
        fixed = np.concatenate([fixed, np.ptp(params, axis=0) == 0])
    return state_statistics(prior_inputs(states, params)), fixed


def iterations_to_threshold(cost_history: np.ndarray, threshold: np.ndarray) -> np.ndarray:
    """1-based first iteration whose best cost is <= the state's threshold.

    Args:
        cost_history: (B, T) best cost after each iteration.
        threshold: (B,) per-state thresholds.

    Returns:
        (B,) integers; T + 1 for a state that never reaches its threshold.
    """
    reached = cost_history <= threshold[:, None]
    return np.where(reached.any(axis=1), np.argmax(reached, axis=1) + 1, cost_history.shape[1] + 1)


class HeldOut:
    """A run's fixed evaluation: its held-out states and their out-of-distribution models.

    Args:
        config: the run configuration (seed, ``eval_states``, ``ood_randomization``).
        task: the run's task.
        plan: pi_SBPC+LM with the run's planner, budget and backend.
        backend: the backend of the open-loop rollouts; None for the default.
    """

    def __init__(
        self, config: SelfPlayConfig, task: Task, plan: PlanFn, backend: Backend | None
    ) -> None:
        self.config, self.task, self.plan, self.backend = config, task, plan, backend

    @cached_property
    def states(self) -> SimState:
        """The held-out states of every evaluation (drawn once per run from the seed)."""
        return self.task.sample_initial_states(
            stream_key(self.config.seed, 0, EVAL_STATES), self.config.eval_states
        )

    @cached_property
    def ood_params(self) -> ModelParams:
        """The out-of-distribution f_real of each held-out state (drawn once per run)."""
        key = stream_key(self.config.seed, 0, OOD)
        return draw_params(self.task, key, self.config.eval_states, self.config.ood_randomization)

    def evaluate(
        self, prior: Prior, thresholds: dict[str, np.ndarray] | None
    ) -> tuple[dict[str, float], dict[str, np.ndarray]]:
        """The metrics of ``prior`` in both groups, and the thresholds they were read against.

        Args:
            prior: the prior to evaluate.
            thresholds: per group, the per-state thresholds; None for the zero prior's
                evaluation, which defines them (its own final costs).

        Returns:
            ``(metrics, thresholds)``.
        """
        s0, metrics, measured = self.states, {}, {}
        key = stream_key(self.config.seed, 0, EVAL_PLAN)
        for group, params in zip(GROUPS, (None, self.ood_params), strict=True):
            # A conditioned prior reads each group's models; one of the state alone
            # gives both groups the same plans.
            x = warm_start(prior, self.task, s0, params)
            prior_cost = np.asarray(
                open_loop_cost(self.task, s0, x, backend=self.backend, params_batch=params)
            )
            where = "held-out states" if group == "heldout" else "out-of-distribution f_real"
            plans = self.plan(
                prior, s0, key, f"evaluate pi_SBPC+LM on {len(s0.qpos)} {where}", params
            )
            threshold = plans.cost_history[:, -1] if thresholds is None else thresholds[group]
            measured[group] = threshold
            steps = iterations_to_threshold(plans.cost_history, threshold)
            metrics.update(
                {
                    f"{group}/prior_cost": float(np.mean(prior_cost)),
                    f"{group}/hybrid_cost": float(np.mean(plans.cost)),
                    f"{group}/iterations_to_threshold": float(np.mean(steps)),
                    f"{group}/reached_fraction": float(
                        np.mean(steps <= plans.cost_history.shape[1])
                    ),
                }
            )
        return metrics, measured
