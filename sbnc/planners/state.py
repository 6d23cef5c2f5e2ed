"""The state a planner carries between SBPC iterations, and what ``plan`` returns."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, Generic, NamedTuple, TypeVar

import jax

from sbnc.backends.base import Backend
from sbnc.tasks.base import ModelParams, SimState, Task

Array = jax.Array
AuxT = TypeVar("AuxT")
"""A planner's own state between iterations (SBNC: its search tree; others: None)."""


@partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "s0",
        "params",
        "x",
        "key",
        "noise_level",
        "iteration",
        "best_x",
        "best_cost",
        "evaluations",
        "aux",
    ],
    meta_fields=["task", "backend", "budget"],
)
@dataclass
class PlannerState(Generic[AuxT]):
    """Everything a planner needs between iterations (a pytree; task, backend, budget static).

    Attributes:
        s0: the initial state being planned from.
        params: model parameters the rollouts use (f_sim or an f_real draw).
        x: the current iterate, control knots of shape (K, m).
        key: PRNG key for the next iteration.
        noise_level: the (initial) noise level in use; the planner's configured value
            unless ``init``/``plan`` overrode it (a traced value, so a sweep over noise
            levels compiles once).
        iteration: SBPC iterations done; with ``budget`` it is where annealing
            schedules (DIAL, MBD) stand.
        best_x: the lowest-cost sequence evaluated so far.
        best_cost: its cost-to-go J(s0, best_x) (inf before the first iteration).
        evaluations: simulation steps spent (the dynamics-evaluation budget).
        aux: the planner's own typed state (SBNC: :class:`sbnc.planners.sbnc.SearchState`),
            or None.
        task: the task (static).
        backend: the rollout backend (static).
        budget: the SBPC iterations this run is given (static): schedules anneal over it
            and SBNC sizes its tree for it.
    """

    s0: SimState
    params: ModelParams
    x: Array
    key: Array
    noise_level: Array
    iteration: Array
    best_x: Array
    best_cost: Array
    evaluations: Array
    aux: AuxT
    task: Task
    backend: Backend
    budget: int


class Proposal(NamedTuple):
    """Where one SBPC step samples: the sequence it perturbs, the noise and the keys.

    Attributes:
        x: the sequence the N perturbations are drawn around (candidate 0).
        std: per-knot noise standard deviation, broadcastable to (K, m).
        noise_key: key of this step's perturbations.
        next_key: the key the state carries to the next step.
        context: anything ``update`` needs from the proposal (SBNC: the selected node).
    """

    x: Array
    std: Array
    noise_key: Array
    next_key: Array
    context: Any = None


class PlanResult(NamedTuple):
    """The outcome of planning a batch of initial states.

    ``cost`` is what to report: the cost of the returned plan, re-simulated alone
    (:func:`sbnc.backends.rollout.plan_costs`). ``search_cost`` and ``cost_history`` are the
    search's own scores, read inside batches of N + 1 sequences; on MJX they can differ from it.

    Attributes:
        best_x: best control knots per state, (B, K, m).
        cost: cost-to-go of ``best_x``, re-simulated as a batch of one, (B,).
        search_cost: the search's own best cost-to-go (the cost ``best_x`` had when it
            was found), (B,).
        cost_history: the search's best cost-to-go after each iteration, (B, T).
        dynamics_evaluations: simulation steps spent per state, (B,).
        iterations: SBPC iterations done per state (T).
        final: the final planner states (batched), e.g. to read the SBNC tree.
    """

    best_x: Array
    cost: Array
    search_cost: Array
    cost_history: Array
    dynamics_evaluations: Array
    iterations: int
    final: PlannerState


class Snapshot(NamedTuple):
    """A batched plan in progress, as host arrays: what ``Planner.plan`` needs to go on.

    ``plan(..., snapshot_every=k, on_snapshot=f)`` hands one to ``f`` after every k
    iterations; ``plan(..., resume=snapshot)`` continues from it with the same inputs, and
    gives the result the uninterrupted call would have given.

    Attributes:
        done: SBPC iterations finished, 1 <= done < the plan's iterations.
        leaves: the batched :class:`PlannerState`'s array leaves, in pytree order.
        history: the search's best cost-to-go after each finished iteration, (B, done).
    """

    done: int
    leaves: tuple[Any, ...]
    history: Any
