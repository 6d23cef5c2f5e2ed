"""SBNC with the search options the ablation tried and rejected, for the ablation to rerun.

``benchmarks/sbnc_ablation.py`` builds it as ``make_planner("sbnc-experimental", task,
...)``; it is no registered planner of the commands (not in ``PLANNER_NAMES``). Every
option is off by default, and then it is :class:`~sbnc.planners.sbnc.SBNC` exactly.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from sbnc.infra.validation import check_int, check_scale_pair
from sbnc.planners.noise import noise_std
from sbnc.planners.sbnc import (
    SBNC,
    NodeData,
    SearchState,
    Transition,
    child_keys,
)
from sbnc.planners.state import PlannerState, Proposal
from sbnc.search import step as search_lib
from sbnc.search import tree as tree_lib
from sbnc.search.selection import UCB

Array = jax.Array

FINE_LEVELS = (0.5, 1.0, 2.0)
"""Finer per-parameter scale factors: the reachable theta form a lattice of factor 2."""
FINE_KEEP_FIRST_ACTIONS = (
    (1.0, 1.0),
    *(a for a in itertools.product(FINE_LEVELS, FINE_LEVELS) if a != (1.0, 1.0)),
)
"""{0.5, 1, 2}^2 with the keep action first."""
ACTION_ORDERINGS = ("immediate", "literal")
NOISE_READINGS = ("std", "variance")
EXPANSIONS = ("single", "batched")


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
class ExperimentalSBNC(SBNC):
    """SBNC plus the rejected options: rollouts, a theta floor, eq. (5) read as a variance,
    batched expansion, the literal action ordering and a depth cap.

    Attributes:
        max_depth: the deepest a node may lie (None: no limit; see :func:`sbnc.search.tree.select`).
        rollout_depth: d, SBPC steps that continue from each new node with
            ``rollout_action`` before its value (the lowest cost of the node and those
            steps) is backed up; each counts against the budget (0: none).
        rollout_action: the (a1, a2) every rollout step applies.
        theta_floor: None, or a fraction f: theta never falls below f e^-anneal theta0.
        noise_reading: ``"std"`` (theta scales the standard deviation) or ``"variance"``:
            eq. (5) read literally, Sigma = theta diag(k / K)^psi, so the standard
            deviation is sqrt(theta) (k / K)^(psi / 2).
        expansion: ``"single"`` (Alg. 1: one child per SBPC step) or ``"batched"``: each
            step expands every action of the selected leaf in one rollout, the N samples
            split between the children (``default_share`` of them to the first action,
            the rest evenly), so the tree grows |A| nodes per step at equal evaluations.
        default_share: the first action's share of the samples under batched expansion.
        action_ordering: ``"immediate"`` (the action's noise drives the step it triggers)
            or ``"literal"``: eq. (6)-(8) as printed, the step uses the parent's
            (theta, psi) and the action sets only the child's.
    """

    max_depth: int | None = None
    rollout_depth: int = 0
    rollout_action: tuple[float, float] = (1.0, 1.0)
    theta_floor: float | None = None
    noise_reading: str = "std"
    expansion: str = "single"
    default_share: float = 0.3
    action_ordering: str = "immediate"

    name = "sbnc-experimental"
    display_name = "SBNC-experimental"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.max_depth is not None:
            check_int("max_depth", self.max_depth, 1)
        check_int("rollout_depth", self.rollout_depth, 0)
        check_scale_pair("rollout_action", self.rollout_action)
        if self.theta_floor is not None and not 0 < self.theta_floor <= 1:
            raise ValueError(f"theta_floor must be None or in (0, 1], got {self.theta_floor!r}")
        for field, allowed in (
            ("noise_reading", NOISE_READINGS),
            ("expansion", EXPANSIONS),
            ("action_ordering", ACTION_ORDERINGS),
        ):
            if getattr(self, field) not in allowed:
                raise ValueError(f"{field} must be one of {allowed}, got {getattr(self, field)!r}")
        if not 0 < self.default_share < 1:
            raise ValueError(f"default_share must be in (0, 1), got {self.default_share}")
        if self.expansion == "batched":
            if self.rollout_depth or not isinstance(self.search.selection, UCB):
                raise ValueError(
                    "batched expansion expands every action of a leaf at once: it takes "
                    "no rollout_depth and only the UCB selection (no first play, no widening)"
                )
            sample_split(self.num_samples, len(self.actions), 0, self.default_share)

    @property
    def batched(self) -> bool:
        """Whether each step expands every action of a leaf."""
        return self.expansion == "batched"

    def tree_capacity(self, budget: int) -> int:
        return budget * (len(self.actions) if self.batched else 1) + 1

    def child_noise(self, state: PlannerState, z: NodeData, scale: Array) -> tuple[Array, ...]:
        theta, psi = self.child_params(state, z, scale)
        if self.theta_floor is not None:
            root_theta = state.aux.tree.data.theta[tree_lib.ROOT]
            theta = jnp.maximum(theta, root_theta * self.theta_floor * math.exp(-self.anneal))
        step_theta, step_psi = (
            (theta, psi) if self.action_ordering == "immediate" else (z.theta, z.psi)
        )
        if self.noise_reading == "variance":
            step_theta, step_psi = jnp.sqrt(step_theta), step_psi / 2
        std = noise_std(step_theta[..., None], step_psi[..., None], state.task.num_knots)
        return theta, psi, std

    def action_of(self, visit: search_lib.Visit) -> tuple[Array, Array, Array]:
        """As SBNC's, and a rollout step continues with ``rollout_action`` and MPPI's keys."""
        scale, key, noise_key = super().action_of(visit)
        if self.rollout_depth == 0:
            return scale, key, noise_key
        rollout_key, rollout_noise = child_keys(visit.data.key, 0, 1)
        return (
            jnp.where(visit.rolling, jnp.asarray(self.rollout_action, jnp.float32), scale),
            jnp.where(visit.rolling, rollout_key, key),
            jnp.where(visit.rolling, rollout_noise, noise_key),
        )

    def propose(self, state: PlannerState) -> Proposal:
        """SBNC's proposal, or, batched, each child's share of the samples with its noise."""
        visit = search_lib.next_visit(
            state.aux, self.search.selection, self.search.value, self.rollout_depth, self.max_depth
        )
        if not self.batched:
            return self.transition(state, visit, *self.action_of(visit))
        z = visit.data
        num_actions = len(self.actions)
        keys = jax.random.split(z.key, 2 * num_actions + 1)
        theta, psi, std = self.child_noise(state, z, jnp.asarray(self.actions, jnp.float32).T)
        counts = sample_split(self.num_samples, num_actions, 0, self.default_share)
        per_sample = jnp.repeat(std, counts, axis=0, total_repeat_length=self.num_samples)
        return Proposal(
            z.x,
            per_sample[:, :, None],
            keys[-1],
            keys[0],
            Transition(visit, theta, psi, keys[0 : 2 * num_actions : 2]),
        )

    def update(
        self, state: PlannerState, proposal: Proposal, candidates: Array, costs: Array
    ) -> tuple[Array, SearchState]:
        """SBNC's update with rollouts, or, batched, every child's mean over its samples."""
        if self.batched:
            return self._update_batched(state, proposal, candidates, costs)
        z_next = self.child(proposal, candidates, costs)
        search = search_lib.record_visit(
            state.aux, proposal.context.visit, z_next, jnp.min(costs), costs[0], self.rollout_depth
        )
        return z_next.x, search

    def _update_batched(
        self, state: PlannerState, proposal: Proposal, candidates: Array, costs: Array
    ) -> tuple[Array, SearchState]:
        transition = proposal.context
        num_actions = len(self.actions)
        counts = sample_split(self.num_samples, num_actions, 0, self.default_share)
        owner = jnp.asarray(np.repeat(np.arange(num_actions), counts))

        def child(j: Array) -> tuple[Array, Array]:
            own = jnp.where(owner == j, costs[1:], jnp.inf)
            return self.mean(proposal.x, candidates, own), jnp.minimum(costs[0], jnp.min(own))

        xs, child_costs = jax.vmap(child)(jnp.arange(num_actions))
        children = NodeData(xs, transition.theta, transition.psi, transition.keys)
        search = search_lib.record_children(
            state.aux, transition.visit.node, children, child_costs, costs[0]
        )
        return xs[jnp.argmin(child_costs)], search
