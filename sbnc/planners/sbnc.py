"""SBNC: search-based noise control (Algorithm 1), a tree search over theta and psi.

The search MDP's state is z = [x, theta, psi] (plus the PRNG key its next SBPC steps
draw from); an action a = (a1, a2) scales the noise parameters and triggers one SBPC
step of eq. (2)-(3) with the noise Sigma(theta, psi) of eq. (5). The search is
:mod:`sbnc.search` over the array tree of :mod:`sbnc.tree`, held in ``PlannerState.aux``;
SBNC fills the shared step template's ``propose`` (select a node and an action) and
``update`` (the MPPI mean, then expand or roll on), so every step spends exactly one
SBPC step and SBNC runs under the same ``plan``/``mpc`` loops and budget accounting as
the baselines.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sbnc import search as search_lib
from sbnc import tree as tree_lib
from sbnc.noise import noise_std
from sbnc.planners.base import Planner
from sbnc.planners.sbpc import mppi_weights, standardized_weights, weighted_mean
from sbnc.planners.state import PlannerState, Proposal

Array = jax.Array

ACTION_LEVELS = (0.2, 1.0, 5.0)
"""The paper's per-parameter scale factors; A is their Cartesian square."""
DEFAULT_ACTIONS = tuple(itertools.product(ACTION_LEVELS, ACTION_LEVELS))
"""A = {0.2, 1, 5}^2 as (a1, a2) pairs, a1-major: (0.2, 0.2), (0.2, 1), ..., (5, 5)."""
FINE_LEVELS = (0.5, 1.0, 2.0)
"""Finer per-parameter scale factors: the reachable theta form a lattice of factor 2."""
KEEP_FIRST_ACTIONS = ((1.0, 1.0), *(a for a in DEFAULT_ACTIONS if a != (1.0, 1.0)))
"""A with the action that keeps (theta, psi) first: with ``first_play`` set, the first
untried action of a node is then "keep the noise", so a deep path is an SBPC chain that
branches where keeping stops paying."""
FINE_KEEP_FIRST_ACTIONS = (
    (1.0, 1.0),
    *(a for a in itertools.product(FINE_LEVELS, FINE_LEVELS) if a != (1.0, 1.0)),
)
"""{0.5, 1, 2}^2 with the keep action first."""
ACTION_ORDERINGS = ("immediate", "literal")
NOISE_READINGS = ("std", "variance")
EXPANSIONS = ("single", "batched")
WEIGHTS = ("mppi", "standardized")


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


class Selection(NamedTuple):
    """What SBNC's ``propose`` hands to its ``update``.

    Attributes:
        visit: where the transition starts (:class:`sbnc.search.Visit`).
        theta: the child's theta (the action applied, clipped); (A,) when batched.
        psi: the child's psi; (A,) when batched.
        keys: the children's stored keys, (A, 2), when batched (else unused).
    """

    visit: search_lib.Visit
    theta: Array
    psi: Array
    keys: Array | None = None


def _child_keys(key: Array, index: Array, num_actions: int) -> tuple[Array, Array]:
    """The key a child stores and the key its SBPC step's noise uses.

    ``split(key, 2A)`` gives the child of action j the pair (2j, 2j + 1); with one
    action this is ``split(key)``, MPPI's own chain (stored key, noise key).
    """
    keys = jax.random.split(key, 2 * num_actions)
    return keys[2 * index], keys[2 * index + 1]


def sample_split(num_samples: int, num_actions: int, default: int, share: float) -> np.ndarray:
    """How batched expansion splits N samples between the A children of a node.

    The default action's child gets ``round(share * N)`` (at least one), the others share
    the rest evenly (earlier actions take the remainder); every child gets at least one.

    Returns:
        (A,) sample counts summing to N.
    """
    if num_samples < num_actions:
        raise ValueError(
            f"batched expansion needs num_samples >= {num_actions} (one sample "
            f"per action), got {num_samples}"
        )
    others = num_actions - 1
    keep = min(max(round(share * num_samples), 1), num_samples - others)
    if others == 0:
        return np.asarray([num_samples])
    rest = num_samples - keep
    counts = np.full(num_actions, rest // others)
    counts[default] = keep
    extra = [j for j in range(num_actions) if j != default][: rest % others]
    counts[extra] += 1
    return counts


@dataclass(frozen=True)
class SBNC(Planner):
    """Search-based noise control: MCTS over the noise parameters of an SBPC solver.

    The transition F(z, a) sets theta' = clip(theta * a1), psi' = clip(psi * a2) and
    runs one SBPC step (the MPPI update of eq. (2)-(3), temperature ``temperature``)
    from x with Sigma(theta', psi'): the action's noise drives the step it triggers
    (``action_ordering="immediate"``). Eq. (6)-(8) as printed index it one step later:
    with ``"literal"`` the step uses the parent's (theta, psi) and the action sets only
    the child's. The clip keeps theta and psi in ``theta_range``/``psi_range``, so
    repeated scaling by 5 or 0.2 can neither overflow nor reach 0 (for theta).

    A node's cost is the cost-to-go of the best sequence its creating step evaluated:
    the parent's iterate (candidate 0) and the N perturbations. This stands for
    J(s0, x(z)) in Save Best; the exact J of the new mean x' would take a second
    rollout per step. The root's cost, J(s0, x0), is unknown (+inf) until the first
    expansion, which always starts from the root and rolls x0 out as candidate 0. Save
    Best is ``PlannerState.best_x``/``best_cost``: the lowest-cost sequence of every step.

    Selection descends from the root while every action of the node has been tried,
    by Alg. 1's rule value(z') + c sqrt(visits(z)) / visits(z'); the value is the mean
    backed-up cost J normalised to q = (J_max - J) / (J_max - J_min) in [0, 1] over the
    finite costs backed up so far, a non-finite cost counting as 0
    (:func:`sbnc.tree.normalized_values`). Untried actions come first, in the order of
    ``actions``, and the first untried one is expanded. By default a new node's value
    is its own cost; with ``rollout_depth`` d > 0 the next d steps continue from it
    with ``rollout_action`` and its value is the lowest cost of the node and those
    steps. Expansions and rollout steps are both SBPC steps and both count against the
    budget. The class defaults are Alg. 1 as printed; the options below change the
    search, each off by default (``make_planner``'s tuned variant turns some on).

    Attributes:
        psi0: psi of the root (theta0 is ``noise_level``, or the level ``init``/``plan``
            were given, clipped to ``theta_range``).
        actions: the action set A, (a1, a2) pairs scaling (theta, psi).
        temperature: lambda of the MPPI weights inside F.
        ucb_c: exploration constant c of the selection rule. Until a child has about
            c sqrt(N) of its parent's N visits its bonus c sqrt(N)/n exceeds the whole
            [0, 1] value range, however bad it is: with |A| = 9 and 100 steps, c = 1
            keeps the tree about three levels deep (three SBPC steps on any path), while
            c = 0.01 follows the best path 5-7 levels deep.
        backup: ``"mean"`` (Alg. 1) or ``"max"``: a node's value is the best cost found
            in its subtree, so failed noisy children do not drag a good node down.
        first_play: None for Alg. 1's rule (every action of a node before any revisit);
            r >= 0 scores an untried action value(parent) - r plus the exploration bonus
            of a once-visited child ("first-play urgency", :func:`sbnc.tree.first_play_ucb`).
        first_play_depth: with ``first_play``, nodes shallower than this keep Alg. 1's
            rule (every action tried first), e.g. 1: all |A| noise levels from the root,
            then deep paths below.
        widening: None, or (k, alpha) for progressive widening: a node of n visits has at
            most max(1, k n^alpha) children (:func:`sbnc.tree.widened`).
        max_depth: the deepest a node may lie (None: no limit; see :func:`sbnc.tree.select`).
        anneal: a budget-aware default: every transition also scales theta by
            exp(-anneal / T), T the run's budget, so the "keep" action follows a smooth
            annealing of theta (a path of T steps ends at theta0 e^-anneal) and the other
            actions deviate from it. 0 for Alg. 1.
        theta_floor: None, or a fraction f: theta never falls below f e^-anneal theta0,
            a floor that keeps a greedy search from collapsing the noise early.
        noise_reading: ``"std"``: theta scales the standard deviation (theta = MPPI's
            sigma at psi = 0); ``"variance"``: eq. (5) read literally, Sigma = theta
            diag(k / K)^psi, so the standard deviation is sqrt(theta) (k / K)^(psi / 2)
            and each action's factor acts on the deviation by its square root.
        expansion: ``"single"`` (Alg. 1: one child per SBPC step) or ``"batched"``: each
            step expands every action of the selected leaf in one rollout, the N samples
            split between the children (``default_share`` of them to the first action,
            the rest evenly), so the tree grows |A| nodes per step at equal evaluations.
        default_share: the first action's share of the samples under batched expansion.
        weights: the inner SBPC step's weights: ``"mppi"`` (eq. (3), softmax(-J / lambda))
            or ``"standardized"`` (MBD's rule, softmax of standardised rewards over
            ``temperature``), which does not depend on the scale of the costs.
        rollout_depth: d, rollout steps after each expansion (0: none).
        rollout_action: the (a1, a2) every rollout step applies.
        theta_range: closed interval theta is clipped to (0 < low <= high < inf).
        psi_range: closed interval psi is clipped to (0 <= low <= high < inf).
        action_ordering: ``"immediate"`` or ``"literal"`` (see above).

    The tree has room for the run's budget (``PlannerState.budget`` expansions), so a
    step within the budget always adds its nodes.
    """

    psi0: float = 1.0
    actions: tuple[tuple[float, float], ...] = DEFAULT_ACTIONS
    temperature: float = 0.1
    ucb_c: float = 1.0
    backup: str = "mean"
    first_play: float | None = None
    first_play_depth: int = 0
    widening: tuple[float, float] | None = None
    max_depth: int | None = None
    anneal: float = 0.0
    theta_floor: float | None = None
    noise_reading: str = "std"
    expansion: str = "single"
    default_share: float = 0.3
    weights: str = "mppi"
    rollout_depth: int = 0
    rollout_action: tuple[float, float] = (1.0, 1.0)
    theta_range: tuple[float, float] = (1e-6, 1e3)
    psi_range: tuple[float, float] = (0.0, 1e3)
    action_ordering: str = "immediate"

    name = "sbnc"
    display_name = "SBNC"

    def __post_init__(self) -> None:
        super().__post_init__()

        def positive_pair(pair) -> bool:
            return len(pair) == 2 and all(0 < a < math.inf for a in pair)

        if not self.actions or not all(positive_pair(a) for a in self.actions):
            raise ValueError(
                f"actions must be (a1, a2) pairs of positive finite scales, got {self.actions!r}"
            )
        if not positive_pair(self.rollout_action):
            raise ValueError(
                f"rollout_action must be a positive finite pair, got {self.rollout_action!r}"
            )
        (t_lo, t_hi), (p_lo, p_hi) = self.theta_range, self.psi_range
        if not (0 < t_lo <= self.noise_level <= t_hi < math.inf):
            raise ValueError(
                f"need 0 < theta_range[0] <= noise_level <= theta_range[1] < inf, "
                f"got {self.theta_range} and {self.noise_level}"
            )
        if not (0 <= p_lo <= self.psi0 <= p_hi < math.inf):
            raise ValueError(
                f"need 0 <= psi_range[0] <= psi0 <= psi_range[1] < inf, got "
                f"{self.psi_range} and {self.psi0}"
            )
        if not self.temperature > 0:
            raise ValueError(f"temperature must be positive, got {self.temperature}")
        if not self.ucb_c >= 0:
            raise ValueError(f"ucb_c must be >= 0, got {self.ucb_c}")
        if self.backup not in tree_lib.BACKUPS:
            raise ValueError(f"backup must be one of {tree_lib.BACKUPS}, got {self.backup!r}")
        if self.first_play is not None and not 0 <= self.first_play < math.inf:
            raise ValueError(
                f"first_play must be None or a finite number >= 0, got {self.first_play}"
            )
        if not (isinstance(self.first_play_depth, int) and self.first_play_depth >= 0):
            raise ValueError(
                f"first_play_depth must be an integer >= 0, got {self.first_play_depth!r}"
            )
        if self.widening is not None and not (
            len(self.widening) == 2
            and 0 < self.widening[0] < math.inf
            and 0 <= self.widening[1] <= 1
        ):
            raise ValueError(
                f"widening must be None or (k > 0, 0 <= alpha <= 1), got {self.widening!r}"
            )
        if self.max_depth is not None and not (
            isinstance(self.max_depth, int) and self.max_depth >= 1
        ):
            raise ValueError(f"max_depth must be None or an integer >= 1, got {self.max_depth}")
        if not 0 <= self.anneal < math.inf:
            raise ValueError(f"anneal must be a finite number >= 0, got {self.anneal}")
        if self.theta_floor is not None and not 0 < self.theta_floor <= 1:
            raise ValueError(f"theta_floor must be None or in (0, 1], got {self.theta_floor}")
        if self.noise_reading not in NOISE_READINGS:
            raise ValueError(
                f"noise_reading must be one of {NOISE_READINGS}, got {self.noise_reading!r}"
            )
        if self.weights not in WEIGHTS:
            raise ValueError(f"weights must be one of {WEIGHTS}, got {self.weights!r}")
        if self.expansion not in EXPANSIONS:
            raise ValueError(f"expansion must be one of {EXPANSIONS}, got {self.expansion!r}")
        if not 0 < self.default_share < 1:
            raise ValueError(f"default_share must be in (0, 1), got {self.default_share}")
        if self.expansion == "batched":
            if self.rollout_depth or self.first_play is not None or self.widening:
                raise ValueError(
                    "batched expansion expands every action of a leaf at once: "
                    "it takes no rollout_depth, first_play or widening"
                )
            sample_split(self.num_samples, len(self.actions), 0, self.default_share)
        if not (isinstance(self.rollout_depth, int) and self.rollout_depth >= 0):
            raise ValueError(f"rollout_depth must be an integer >= 0, got {self.rollout_depth}")
        if self.action_ordering not in ACTION_ORDERINGS:
            raise ValueError(
                f"action_ordering must be one of {ACTION_ORDERINGS}, got {self.action_ordering!r}"
            )

    def scorer(self) -> tree_lib.Scorer:
        """The selection rule: Alg. 1's UCB, optionally with first-play urgency and widening."""
        if self.first_play is None:
            score = tree_lib.ucb(self.ucb_c, self.backup)
        else:
            score = tree_lib.first_play_ucb(
                self.ucb_c, self.first_play, self.backup, self.first_play_depth
            )
        if self.widening is not None:
            score = tree_lib.widened(score, *self.widening)
        return score

    def init_aux(self, state: PlannerState) -> SearchState:
        root = NodeData(
            x=state.x,
            # theta0 is the state's (possibly traced) noise level, e.g. a Table I sweep.
            theta=jnp.clip(state.noise_level, *self.theta_range),
            psi=jnp.asarray(self.psi0, jnp.float32),
            key=state.key,
        )
        per_step = len(self.actions) if self.expansion == "batched" else 1
        return search_lib.init(state.budget * per_step + 1, len(self.actions), root)

    def _noise(self, state: PlannerState, z: NodeData, scale: Array) -> tuple[Array, ...]:
        """(child theta, child psi, per-knot std of the step) for action scales (2, ...)."""
        factor = scale[0]
        if self.anneal:
            factor = factor * math.exp(-self.anneal / state.budget)
        theta = jnp.clip(z.theta * factor, *self.theta_range)
        if self.theta_floor is not None:
            root_theta = state.aux.tree.data.theta[tree_lib.ROOT]
            theta = jnp.maximum(theta, root_theta * self.theta_floor * math.exp(-self.anneal))
        psi = jnp.clip(z.psi * scale[1], *self.psi_range)
        step_theta, step_psi = (
            (theta, psi) if self.action_ordering == "immediate" else (z.theta, z.psi)
        )
        if self.noise_reading == "variance":
            step_theta, step_psi = jnp.sqrt(step_theta), step_psi / 2
        # A trailing axis broadcasts over the knots: (K,) for one action, (A, K) for all.
        std = noise_std(step_theta[..., None], step_psi[..., None], state.task.num_knots)
        return theta, psi, std

    def propose(self, state: PlannerState) -> Proposal:
        """F(z, a)'s sampling: select (z, a), scale (theta, psi) by a, draw around x(z).

        The action's (a1, a2) scale theta and psi (clipped to their ranges); the step
        samples with Sigma(theta', psi') (``"immediate"``) or with the parent's
        (theta, psi) (``"literal"``). A rollout step continues from the rollout's state
        with ``rollout_action``. Batched expansion draws each child's share of the
        samples with that child's noise.
        """
        visit = search_lib.next_visit(state.aux, self.scorer(), self.rollout_depth, self.max_depth)
        z = visit.data
        num_actions = len(self.actions)
        if self.expansion == "batched":
            keys = jax.random.split(z.key, 2 * num_actions + 1)
            theta, psi, std = self._noise(state, z, jnp.asarray(self.actions, jnp.float32).T)
            counts = sample_split(self.num_samples, num_actions, 0, self.default_share)
            per_sample = jnp.repeat(std, counts, axis=0, total_repeat_length=self.num_samples)
            return Proposal(
                z.x,
                per_sample[:, :, None],
                keys[-1],
                keys[0],
                Selection(visit, theta, psi, keys[0 : 2 * num_actions : 2]),
            )
        key, noise_key = _child_keys(z.key, visit.action, num_actions)
        scale = jnp.asarray(self.actions, jnp.float32)[visit.action]
        if self.rollout_depth > 0:
            rollout_key, rollout_noise = _child_keys(z.key, 0, 1)
            key = jnp.where(visit.rolling, rollout_key, key)
            noise_key = jnp.where(visit.rolling, rollout_noise, noise_key)
            scale = jnp.where(visit.rolling, jnp.asarray(self.rollout_action, jnp.float32), scale)
        theta, psi, std = self._noise(state, z, scale)
        return Proposal(z.x, std[:, None], noise_key, key, Selection(visit, theta, psi))

    def update(
        self, state: PlannerState, proposal: Proposal, candidates: Array, costs: Array
    ) -> tuple[Array, SearchState]:
        """The MPPI mean from x(z), then the search records the new node(s) or rollout step.

        Beyond the tree's capacity a step still evaluates the selected transition (and
        so still counts and can improve Save Best) but adds no node and backs nothing
        up; ``init`` sizes the tree to the budget so this never happens within it.
        """
        selection = proposal.context
        if self.expansion == "batched":
            return self._update_batched(state, proposal, candidates, costs)
        z_next = NodeData(
            self._mean(proposal.x, candidates, costs[1:]),
            selection.theta,
            selection.psi,
            proposal.next_key,
        )
        search = search_lib.record_visit(
            state.aux, selection.visit, z_next, jnp.min(costs), costs[0], self.rollout_depth
        )
        return z_next.x, search

    def _mean(self, x: Array, candidates: Array, sample_costs: Array) -> Array:
        """The weighted mean of the perturbed candidates (``x`` if no cost is finite)."""
        if self.weights == "standardized":
            weights = standardized_weights(sample_costs, self.temperature)
        else:
            weights = mppi_weights(sample_costs, self.temperature)
        return weighted_mean(weights, candidates[1:], x)

    def _update_batched(
        self, state: PlannerState, proposal: Proposal, candidates: Array, costs: Array
    ) -> tuple[Array, SearchState]:
        """Each child's MPPI mean over its own samples; all children join the tree."""
        selection = proposal.context
        num_actions = len(self.actions)
        counts = sample_split(self.num_samples, num_actions, 0, self.default_share)
        owner = jnp.asarray(np.repeat(np.arange(num_actions), counts))

        def child(j: Array) -> tuple[Array, Array]:
            own = jnp.where(owner == j, costs[1:], jnp.inf)
            return self._mean(proposal.x, candidates, own), jnp.minimum(costs[0], jnp.min(own))

        xs, child_costs = jax.vmap(child)(jnp.arange(num_actions))
        children = NodeData(xs, selection.theta, selection.psi, selection.keys)
        search = search_lib.record_children(
            state.aux, selection.visit.node, children, child_costs, costs[0]
        )
        return xs[jnp.argmin(child_costs)], search
