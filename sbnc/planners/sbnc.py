"""SBNC: search-based noise control (Algorithm 1), a tree search over theta and psi.

The search MDP's state is z = [x, theta, psi] (plus the PRNG key its next SBPC steps
draw from); an action a = (a1, a2) scales the noise parameters and triggers one SBPC
step of eq. (2)-(3) with the noise Sigma(theta, psi) of eq. (5). The search is
:mod:`sbnc.search.step` over the array tree of :mod:`sbnc.search.tree`, held in
``PlannerState.aux``;
SBNC fills the shared step template's ``propose`` (select a node and an action) and
``update`` (the weighted mean, then expand), so every step spends exactly one SBPC step
and SBNC runs under the same ``plan``/``mpc`` loops and budget accounting as the
baselines.

How the search selects, values and weights is a :class:`Search`, composed of functions
as mctx composes its ``search`` (action selection, qtransform): :data:`ALG1_SEARCH` is
Alg. 1 as printed, :data:`TUNED_SEARCH` the ablation's choice. Options the ablation
rejected live in :mod:`sbnc.planners.sbnc_experimental`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from sbnc.infra.validation import (
    check_interval,
    check_nonnegative,
    check_positive,
    check_scale_pair,
)
from sbnc.planners.base import Planner
from sbnc.planners.noise import noise_std
from sbnc.planners.sbpc import SampleWeights, mppi_weights, standardized_weights, weighted_mean
from sbnc.planners.state import PlannerState, Proposal
from sbnc.search import step as search_lib
from sbnc.search.selection import UCB, FirstPlayUCB, best_values, mean_values
from sbnc.search.tree import Scorer, ValueTransform

Array = jax.Array

ACTION_LEVELS = (0.2, 1.0, 5.0)
"""The paper's per-parameter scale factors; A is their Cartesian square."""
DEFAULT_ACTIONS = tuple(itertools.product(ACTION_LEVELS, ACTION_LEVELS))
"""A = {0.2, 1, 5}^2 as (a1, a2) pairs, a1-major: (0.2, 0.2), (0.2, 1), ..., (5, 5)."""
KEEP_FIRST_ACTIONS = ((1.0, 1.0), *(a for a in DEFAULT_ACTIONS if a != (1.0, 1.0)))
"""A with the action that keeps (theta, psi) first: with first-play urgency the first
untried action of a node is then "keep the noise", so a deep path is an SBPC chain that
branches where keeping stops paying."""
TUNED_UCB_C = 0.01
"""The exploration constant of the tuned table's SBNC entries. With values in [0, 1],
the paper's c = 1 keeps revisiting a child until it holds about sqrt(N) of its parent's
N visits, so 100 steps over 9 actions build a shallow tree; a small c follows the best
path deeper (docs/results.md)."""

ALG1_SELECTION = UCB(c=1.0)
"""Alg. 1's selection rule as printed."""


@dataclass(frozen=True)
class Search:
    """How SBNC searches: the functions it is composed of, as mctx composes ``search``.

    Attributes:
        selection: the selection rule (mctx's action selection), e.g.
            :class:`~sbnc.search.selection.UCB` (Alg. 1),
            :class:`~sbnc.search.selection.FirstPlayUCB` or
            :class:`~sbnc.search.selection.Widened`; any :data:`sbnc.search.tree.Scorer`.
        value: the value transform of the backup (mctx's qtransform):
            :func:`~sbnc.search.selection.mean_values` (Alg. 1) or
            :func:`~sbnc.search.selection.best_values` (a node is worth its subtree's best cost).
        weights: the inner SBPC step's sample weights:
            :func:`~sbnc.planners.sbpc.mppi_weights` (eq. (3), softmax(-J / lambda)) or
            :func:`~sbnc.planners.sbpc.standardized_weights` (MBD's rule, independent of
            the scale of the costs).
    """

    selection: Scorer = ALG1_SELECTION
    value: ValueTransform = mean_values
    weights: SampleWeights = mppi_weights


ALG1_SEARCH = Search(ALG1_SELECTION, mean_values, mppi_weights)
"""Alg. 1 as printed: UCB with c = 1 on mean backed-up values, MPPI's weights."""
TUNED_SEARCH = Search(
    FirstPlayUCB(c=TUNED_UCB_C, urgency=0.2, from_depth=2), best_values, standardized_weights
)
"""The ablation's choice (``benchmarks/sbnc_ablation.py``, docs/results.md): first-play
urgency 0.2 below depth 2, so the first two levels try every noise level and deeper paths
follow the best; values backed up as the best cost in the subtree; MBD's standardised
weights in the inner step (with MBD's tau = 0.1 as the temperature)."""


class NodeData(NamedTuple):
    """The search state z of one node (the tree's payload).

    Attributes:
        x: the iterate, control knots (K, m).
        theta: noise scale of eq. (5).
        psi: time-warping exponent of eq. (5).
        key: PRNG key the node's outgoing transitions draw from.
    """

    x: Array
    theta: Array
    psi: Array
    key: Array


SearchState = search_lib.SearchState
"""SBNC's ``PlannerState.aux``: the tree (payload :class:`NodeData`) and rollout progress."""


class Transition(NamedTuple):
    """What SBNC's ``propose`` hands to its ``update``: the chosen F(z, a).

    Attributes:
        visit: where the transition starts (:class:`sbnc.search.Visit`).
        theta: the child's theta (the action applied, clipped); (A,) for several children.
        psi: the child's psi; (A,) for several children.
        keys: the children's stored keys, (A, 2), for several children (else unused).
    """

    visit: search_lib.Visit
    theta: Array
    psi: Array
    keys: Array | None = None


def child_keys(key: Array, index: Array | int, num_actions: int) -> tuple[Array, Array]:
    """The key a child stores and the key its SBPC step's noise uses.

    ``split(key, 2A)`` gives the child of action j the pair (2j, 2j + 1); with one
    action this is ``split(key)``, MPPI's own chain (stored key, noise key).
    """
    keys = jax.random.split(key, 2 * num_actions)
    return keys[2 * index], keys[2 * index + 1]


@dataclass(frozen=True)
class SBNC(Planner):
    """Search-based noise control: MCTS over the noise parameters of an SBPC solver.

    The transition F(z, a) sets theta' = clip(theta * a1), psi' = clip(psi * a2) and
    runs one SBPC step (the weighted mean of eq. (2)-(3), temperature ``temperature``)
    from x with Sigma(theta', psi'): the action's noise drives the step it triggers. The
    clip keeps theta and psi in ``theta_range``/``psi_range``, so repeated scaling by 5
    or 0.2 can neither overflow nor reach 0 (for theta).

    A node's cost is the cost-to-go of the best sequence its creating step evaluated:
    the parent's iterate (candidate 0) and the N perturbations. This stands for
    J(s0, x(z)) in Save Best; the exact J of the new mean x' would take a second
    rollout per step. The root's cost, J(s0, x0), is unknown (+inf) until the first
    expansion, which always starts from the root and rolls x0 out as candidate 0. Save
    Best is ``PlannerState.best_x``/``best_cost``: the lowest-cost sequence of every step.

    Selection descends from the root by ``search.selection`` on the values of
    ``search.value`` (Alg. 1: value(z') + c sqrt(visits(z)) / visits(z') on the mean
    backed-up cost, normalised to [0, 1]; untried actions first, in the order of
    ``actions``) and expands the chosen action; the new node's cost is backed up. The
    class defaults are Alg. 1 as printed (theta0 = ``noise_level`` = 0.3, psi0 = 1,
    A = {0.2, 1, 5}^2, c = 1).

    Attributes:
        psi0: psi of the root (theta0 is ``noise_level``, or the level ``init``/``plan``
            were given, clipped to ``theta_range``).
        actions: the action set A, (a1, a2) pairs scaling (theta, psi).
        temperature: lambda (or tau, for standardised weights) of the inner SBPC step.
        anneal: a budget-aware default: every transition also scales theta by
            exp(-anneal / T), T the run's budget, so the "keep" action follows a smooth
            annealing of theta (a path of T steps ends at theta0 e^-anneal) and the other
            actions deviate from it. 0 for Alg. 1.
        search: how the search selects, values and weights (:class:`Search`).

    Class attributes:
        theta_range: closed interval theta is clipped to (0 < low <= high < inf).
        psi_range: closed interval psi is clipped to (0 <= low <= high < inf).

    The tree has room for the run's budget (one node per ``PlannerState.budget`` step),
    so a step within the budget always adds its node.
    """

    psi0: float = 1.0
    actions: tuple[tuple[float, float], ...] = DEFAULT_ACTIONS
    temperature: float = 0.1
    anneal: float = 0.0
    search: Search = ALG1_SEARCH

    name = "sbnc"
    display_name = "SBNC"
    theta_range: ClassVar[tuple[float, float]] = (1e-6, 1e3)
    psi_range: ClassVar[tuple[float, float]] = (0.0, 1e3)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.actions:
            raise ValueError("actions must hold at least one (a1, a2) pair, got ()")
        for action in self.actions:
            check_scale_pair("each of actions", action)
        check_interval("noise_level", self.noise_level, *self.theta_range)
        check_interval("psi0", self.psi0, *self.psi_range)
        check_positive("temperature", self.temperature)
        check_nonnegative("anneal", self.anneal)
        if not isinstance(self.search, Search):
            raise ValueError(f"search must be a Search, got {self.search!r}")

    def with_first_play(self, urgency: float) -> SBNC:
        """This planner with first-play urgency ``urgency`` and the keep action first.

        The selection's exploration constant and first-play depth are kept, so
        ``sbnc plan --first-play`` changes only the urgency of either registered SBNC.

        Raises:
            ValueError: if the selection is no :class:`~sbnc.search.selection.UCB` or
                :class:`~sbnc.search.selection.FirstPlayUCB`.
        """
        rule = self.search.selection
        if not isinstance(rule, UCB | FirstPlayUCB):
            raise ValueError(f"first-play urgency replaces a UCB selection, not {rule!r}")
        depth = rule.from_depth if isinstance(rule, FirstPlayUCB) else 0
        selection = FirstPlayUCB(c=rule.c, urgency=urgency, from_depth=depth)
        search = dataclasses.replace(self.search, selection=selection)
        return dataclasses.replace(self, actions=KEEP_FIRST_ACTIONS, search=search)

    def tree_capacity(self, budget: int) -> int:
        """The nodes the tree of a ``budget``-step run holds: one per step, and the root."""
        return budget + 1

    def init_aux(self, state: PlannerState) -> SearchState:
        root = NodeData(
            x=state.x,
            # theta0 is the state's (possibly traced) noise level, e.g. a Table I sweep.
            theta=jnp.clip(state.noise_level, *self.theta_range),
            psi=jnp.asarray(self.psi0, jnp.float32),
            key=state.key,
        )
        return search_lib.init(self.tree_capacity(state.budget), len(self.actions), root)

    def child_params(self, state: PlannerState, z: NodeData, scale: Array) -> tuple[Array, Array]:
        """The child's (theta, psi) for action scales ``scale``, (2, ...): scaled, clipped."""
        factor = scale[0]
        if self.anneal:
            factor = factor * math.exp(-self.anneal / state.budget)
        theta = jnp.clip(z.theta * factor, *self.theta_range)
        psi = jnp.clip(z.psi * scale[1], *self.psi_range)
        return theta, psi

    def child_noise(self, state: PlannerState, z: NodeData, scale: Array) -> tuple[Array, ...]:
        """(child theta, child psi, per-knot std of the step) for action scales (2, ...)."""
        theta, psi = self.child_params(state, z, scale)
        # A trailing axis broadcasts over the knots: (K,) for one action, (A, K) for all.
        std = noise_std(theta[..., None], psi[..., None], state.task.num_knots)
        return theta, psi, std

    def action_of(self, visit: search_lib.Visit) -> tuple[Array, Array, Array]:
        """(scales (2,), stored key, noise key) of the transition ``visit`` selected."""
        key, noise_key = child_keys(visit.data.key, visit.action, len(self.actions))
        return jnp.asarray(self.actions, jnp.float32)[visit.action], key, noise_key

    def transition(
        self, state: PlannerState, visit: search_lib.Visit, scale: Array, key: Array, noise: Array
    ) -> Proposal:
        """The proposal of F(z, a): sample around x(z) with the child's noise."""
        theta, psi, std = self.child_noise(state, visit.data, scale)
        return Proposal(visit.data.x, std[:, None], noise, key, Transition(visit, theta, psi))

    def propose(self, state: PlannerState) -> Proposal:
        """F(z, a)'s sampling: select (z, a), scale (theta, psi) by a, draw around x(z)."""
        visit = search_lib.next_visit(state.aux, self.search.selection, self.search.value)
        return self.transition(state, visit, *self.action_of(visit))

    def child(self, proposal: Proposal, candidates: Array, costs: Array) -> NodeData:
        """The node F(z, a) reaches: the weighted mean from x(z), with the child's noise."""
        transition = proposal.context
        x = self.mean(proposal.x, candidates, costs[1:])
        return NodeData(x, transition.theta, transition.psi, proposal.next_key)

    def update(
        self, state: PlannerState, proposal: Proposal, candidates: Array, costs: Array
    ) -> tuple[Array, SearchState]:
        """The weighted mean from x(z), then the search records the new node.

        Beyond the tree's capacity a step still evaluates the selected transition (and
        so still counts and can improve Save Best) but adds no node and backs nothing
        up; ``init`` sizes the tree to the budget so this never happens within it.
        """
        z_next = self.child(proposal, candidates, costs)
        visit = proposal.context.visit
        search = search_lib.record_visit(state.aux, visit, z_next, jnp.min(costs), costs[0])
        return z_next.x, search

    def mean(self, x: Array, candidates: Array, sample_costs: Array) -> Array:
        """The weighted mean of the perturbed candidates (``x`` if no cost is finite)."""
        weights = self.search.weights(sample_costs, self.temperature)
        return weighted_mean(weights, candidates[1:], x)


@dataclass(frozen=True)
class SBNCPaper(SBNC):
    """SBNC under its Alg. 1 name: ``make_planner("sbnc-paper", task)``.

    The class defaults are :class:`SBNC`'s (Alg. 1 as printed); the tuned table gives
    this name only the task's samples, temperature and UCB constant, never the search
    options of ``"sbnc"``, so it stays Alg. 1 whatever the tuned SBNC becomes, and result
    files and Table I tell the two apart by name.
    """

    name = "sbnc-paper"
    display_name = "SBNC-paper"
