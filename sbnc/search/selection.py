"""The search's pluggable pieces: value transforms and selection rules, as in mctx.

mctx's ``search`` takes its action-selection functions and its ``qtransform`` as
arguments; :func:`sbnc.search.tree.select` takes the same two pieces:

- a value transform (mctx's qtransform), ``(tree) -> (C,)`` values in [0, 1], 1 best:
  :func:`mean_values` (Alg. 1: the mean backed-up cost, normalised) or :func:`best_values`
  (the least cost backed up through the node);
- a selection rule, ``(tree, values, node) -> (A,)`` scores of the node's actions:
  :class:`UCB` (Alg. 1), :class:`FirstPlayUCB` (first-play urgency) or :class:`Widened`
  (progressive widening of another rule).

``select`` computes the values once per descent and hands them to the rule at every
level. The rules are frozen dataclasses, hashable and equal by value, so a planner that
holds one stays a valid static argument of ``jax.jit``.

Values normalise a backed-up cost J to q = (J_max - J) / (J_max - J_min), J_min and J_max
the extreme finite costs backed up so far; a non-finite cost counts as q = 0. While every
finite cost is equal (zero range) all values are 0, and nodes without backups get 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from sbnc.infra.validation import check_int, check_interval, check_nonnegative, check_positive
from sbnc.search.tree import ROOT, UNSET, Scorer, Tree

Array = jax.Array


def _scale(tree: Tree) -> Array:
    spread = tree.value_max - tree.value_min
    return jnp.where(spread > 0, spread, 1.0)


def mean_values(tree: Tree) -> Array:
    """Alg. 1's value: the mean q over a node's backups, ``visits`` of them.

    Because q is affine in J this is computed from the raw sums, so the statistics stay
    exact as the range grows; the root's creation visit is no backup and is left out.

    Returns:
        (C,) values in [0, 1].
    """
    # Sum over the node's finite backups of (J_max - J_i), without a 0 * inf for empty nodes.
    gap = jnp.where(tree.value_count > 0, tree.value_count * tree.value_max - tree.value_sum, 0.0)
    backups = tree.visits - (jnp.arange(tree.capacity) == ROOT)
    q = gap / (_scale(tree) * jnp.maximum(backups, 1))
    return jnp.clip(q, 0.0, 1.0)


def best_values(tree: Tree) -> Array:
    """A node's value is q of the least cost backed up through it (a "max" backup).

    Single-player MCTS's match for Save Best's objective: failed noisy children do not
    drag a good node down.

    Returns:
        (C,) values in [0, 1].
    """
    best = jnp.where(jnp.isfinite(tree.value_best), tree.value_max - tree.value_best, 0.0)
    return jnp.clip(best / _scale(tree), 0.0, 1.0)


def ucb_scores(
    tree: Tree, values: Array, node: Array, c: float, first_play: float | None = None
) -> Array:
    """Alg. 1's selection score of each action at ``node``.

    ``value(z') + c * sqrt(visits(z)) / visits(z')``. An unexpanded action scores +inf
    (Alg. 1: every action of a node is tried before any is revisited), or, with
    ``first_play`` = r, what a once-visited child valued at ``value(z) - r`` would score
    ("first-play urgency"), so the search can follow a good child deeper before trying
    all of its siblings.

    Args:
        tree: the tree.
        values: (C,) the value of every node (a value transform's output).
        node: the node whose actions are scored.
        c: the exploration constant.
        first_play: the urgency r, or None for Alg. 1's rule.

    Returns:
        (A,) scores.
    """
    child = tree.children[node]
    expanded = child != UNSET
    safe = jnp.where(expanded, child, ROOT)
    child_visits = jnp.maximum(tree.visits[safe], 1).astype(jnp.float32)
    bonus = c * jnp.sqrt(tree.visits[node].astype(jnp.float32)) / child_visits
    if first_play is None:
        untried = jnp.inf
    else:
        untried = values[node] - first_play + c * jnp.sqrt(tree.visits[node].astype(jnp.float32))
    return jnp.where(expanded, values[safe] + bonus, untried)


@dataclass(frozen=True)
class UCB:
    """Alg. 1's rule: UCB on the values, every untried action first (in order).

    Attributes:
        c: exploration constant. Until a child has about c sqrt(N) of its parent's N
            visits its bonus c sqrt(N)/n exceeds the whole [0, 1] value range, however
            bad it is, so a large c keeps the tree shallow.
    """

    c: float = 1.0

    def __post_init__(self) -> None:
        check_nonnegative("c", self.c)

    def __call__(self, tree: Tree, values: Array, node: Array) -> Array:
        return ucb_scores(tree, values, node, self.c)


@dataclass(frozen=True)
class FirstPlayUCB:
    """UCB with first-play urgency: an untried action scores ``urgency`` below its parent.

    A child that beats its parent by more than the urgency is followed before the
    parent's other actions are tried, so good paths grow deep. Nodes shallower than
    ``from_depth`` keep Alg. 1's rule (every action first), so the search still compares
    every action near the root before it commits to a deep path.

    Attributes:
        c: exploration constant (as :class:`UCB`'s).
        urgency: r >= 0, how far below its parent's value an untried action scores.
        from_depth: the depth from which the urgency applies (0: every node).
    """

    c: float = 1.0
    urgency: float = 0.0
    from_depth: int = 0

    def __post_init__(self) -> None:
        check_nonnegative("c", self.c)
        check_nonnegative("urgency", self.urgency)
        check_int("from_depth", self.from_depth, 0)

    def __call__(self, tree: Tree, values: Array, node: Array) -> Array:
        deep = ucb_scores(tree, values, node, self.c, self.urgency)
        if self.from_depth == 0:
            return deep
        broad = ucb_scores(tree, values, node, self.c)
        return jnp.where(tree.depth[node] < self.from_depth, broad, deep)


@dataclass(frozen=True)
class Widened:
    """Progressive widening of ``rule``: a node of n visits has at most max(1, k n^alpha)
    children; while it has that many, its untried actions are closed and the search
    descends into the children it has.

    Attributes:
        rule: the selection rule widened.
        k: the widening coefficient (> 0).
        alpha: the widening exponent, in [0, 1].
    """

    rule: Scorer
    k: float = 1.0
    alpha: float = 0.5

    def __post_init__(self) -> None:
        check_positive("k", self.k)
        check_interval("alpha", self.alpha, 0.0, 1.0)

    def __call__(self, tree: Tree, values: Array, node: Array) -> Array:
        scores = self.rule(tree, values, node)
        expanded = tree.children[node] != UNSET
        limit = jnp.maximum(self.k * tree.visits[node].astype(jnp.float32) ** self.alpha, 1.0)
        room = jnp.sum(expanded) < limit
        return jnp.where(expanded | room, scores, -jnp.inf)
