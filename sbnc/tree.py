"""A fixed-capacity search tree as arrays, with pure, jittable MCTS operations.

The tree knows nothing about tasks or planners: nodes carry a cost and an opaque
payload pytree (``data``, every leaf with a leading node axis), and the functions here
select, expand and back up given the costs the caller computed. Every function maps a
:class:`Tree` to a new one, so a whole search is a ``lax`` loop and ``vmap`` runs many
independent searches at once.

Statistics are costs (lower is better). Each node keeps the sum and count of the
*finite* costs backed up through it; selection normalises them to values in [0, 1]
over the range of finite costs backed up so far (see :func:`normalized_values`), and a
non-finite cost counts as the worst value, 0, without entering any sum.

Visits follow Algorithm 1: a backup from a node adds one visit to it and to each of its
ancestors. The root is created with one visit, so after E expansions it has E + 1 and
every backed-up node has ``visits = 1 + sum(visits of its children)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array

ROOT = 0
"""Index of the root node."""
UNSET = -1
"""Marks a missing parent (the root), a missing child and an unused slot's action."""


class Tree(NamedTuple):
    """A search tree of fixed capacity C over A actions; slots ``>= num_nodes`` are unused.

    Attributes:
        parent: (C,) parent index, ``UNSET`` for the root and unused slots.
        action: (C,) index of the action that created the node, ``UNSET`` for the root.
        children: (C, A) child index per action, ``UNSET`` where not expanded.
        depth: (C,) edges from the root.
        visits: (C,) visit counts (the root's creation counts as its first visit).
        value_sum: (C,) sum of the finite costs backed up through the node.
        value_count: (C,) number of finite costs backed up through the node.
        value_best: (C,) least finite cost backed up through the node (+inf before any).
        cost: (C,) the node's own cost, as given to :func:`expand`.
        data: payload pytree, each leaf with leading axis C.
        num_nodes: () nodes in use.
        value_min: () least finite cost backed up so far (+inf before any).
        value_max: () largest finite cost backed up so far (-inf before any).
    """

    parent: Array
    action: Array
    children: Array
    depth: Array
    visits: Array
    value_sum: Array
    value_count: Array
    value_best: Array
    cost: Array
    data: Any
    num_nodes: Array
    value_min: Array
    value_max: Array

    @property
    def capacity(self) -> int:
        """C, the most nodes the tree can hold (root included)."""
        return self.parent.shape[-1]

    @property
    def num_actions(self) -> int:
        """A, the number of actions (children slots) per node."""
        return self.children.shape[-1]


def init(
    capacity: int, num_actions: int, root_data: Any, root_cost: Array | float = math.inf
) -> Tree:
    """A tree holding only the root.

    Args:
        capacity: C >= 1, the most nodes the tree will hold.
        num_actions: A >= 1.
        root_data: the root's payload; each leaf gets a leading axis of size C.
        root_cost: the root's cost (+inf when not yet known).
    """
    if capacity < 1 or num_actions < 1:
        raise ValueError("capacity and num_actions must be >= 1")

    def slots(leaf: Any) -> Array:
        leaf = jnp.asarray(leaf)
        return jnp.zeros((capacity, *leaf.shape), leaf.dtype).at[ROOT].set(leaf)

    return Tree(
        parent=jnp.full((capacity,), UNSET, jnp.int32),
        action=jnp.full((capacity,), UNSET, jnp.int32),
        children=jnp.full((capacity, num_actions), UNSET, jnp.int32),
        depth=jnp.zeros((capacity,), jnp.int32),
        visits=jnp.zeros((capacity,), jnp.int32).at[ROOT].set(1),
        value_sum=jnp.zeros((capacity,), jnp.float32),
        value_count=jnp.zeros((capacity,), jnp.int32),
        value_best=jnp.full((capacity,), jnp.inf, jnp.float32),
        cost=jnp.full((capacity,), jnp.inf, jnp.float32).at[ROOT].set(root_cost),
        data=jax.tree.map(slots, root_data),
        num_nodes=jnp.ones((), jnp.int32),
        value_min=jnp.full((), jnp.inf, jnp.float32),
        value_max=jnp.full((), -jnp.inf, jnp.float32),
    )


BACKUPS = ("mean", "max")
"""How a node's value summarises the costs backed up through it: their mean (Alg. 1), or
the best of them ("max" value: the least cost found in the subtree, single-player MCTS's
match for Save Best's objective)."""


def normalized_values(tree: Tree, backup: str = "mean") -> Array:
    """Backed-up value of every node, normalised to [0, 1] (1 is best).

    A backed-up cost J maps to q = (J_max - J) / (J_max - J_min), with J_min and J_max
    the extreme finite costs backed up so far, and a non-finite cost to q = 0; a node's
    value is the mean q over its backups, ``visits`` of them. Because q is affine in J
    this is computed from the raw sums, so the statistics stay exact as the range grows.
    While every finite cost is equal (zero range) all values are 0. Nodes without
    backups get 0; the root's creation visit is no backup and is left out of its mean.
    With ``backup="max"`` a node's value is q of the least cost backed up through it.

    Returns:
        (C,) values in [0, 1].
    """
    if backup not in BACKUPS:
        raise ValueError(f"backup must be one of {BACKUPS}, got {backup!r}")
    spread = tree.value_max - tree.value_min
    scale = jnp.where(spread > 0, spread, 1.0)
    if backup == "max":
        best = jnp.where(jnp.isfinite(tree.value_best), tree.value_max - tree.value_best, 0.0)
        return jnp.clip(best / scale, 0.0, 1.0)
    # Sum over the node's finite backups of (J_max - J_i), without a 0 * inf for empty nodes.
    gap = jnp.where(tree.value_count > 0, tree.value_count * tree.value_max - tree.value_sum, 0.0)
    backups = tree.visits - (jnp.arange(tree.capacity) == ROOT)
    q = gap / (scale * jnp.maximum(backups, 1))
    return jnp.clip(q, 0.0, 1.0)


def ucb_scores(
    tree: Tree, node: Array, c: float, first_play: float | None = None, backup: str = "mean"
) -> Array:
    """Alg. 1's selection score of each action at ``node``.

    ``value(z') + c * sqrt(visits(z)) / visits(z')`` with value(z') from
    :func:`normalized_values`. An unexpanded action scores +inf (Alg. 1: every action
    of a node is tried before any is revisited), or, with ``first_play`` = r, what a
    once-visited child valued at ``value(z) - r`` would score ("first-play urgency"),
    so the search can follow a good child deeper before trying all of its siblings.
    ``backup`` picks the value (:data:`BACKUPS`).

    Returns:
        (A,) scores.
    """
    child = tree.children[node]
    expanded = child != UNSET
    safe = jnp.where(expanded, child, ROOT)
    all_values = normalized_values(tree, backup)
    values = all_values[safe]
    child_visits = jnp.maximum(tree.visits[safe], 1).astype(jnp.float32)
    bonus = c * jnp.sqrt(tree.visits[node].astype(jnp.float32)) / child_visits
    if first_play is None:
        untried = jnp.inf
    else:
        untried = (
            all_values[node] - first_play + c * jnp.sqrt(tree.visits[node].astype(jnp.float32))
        )
    return jnp.where(expanded, values + bonus, untried)


Scorer = Callable[[Tree, Array], Array]
"""A selection rule: ``(tree, node) -> (A,)`` scores of the node's actions; the highest
is followed (ties to the lowest index). Pass one to :func:`select`, as mctx passes its
``interior_action_selection_fn``."""


def ucb(c: float, backup: str = "mean") -> Scorer:
    """Alg. 1's rule: UCB on normalised values, every untried action first (in order)."""
    return lambda tree, node: ucb_scores(tree, node, c, backup=backup)


def first_play_ucb(c: float, urgency: float, backup: str = "mean", from_depth: int = 0) -> Scorer:
    """UCB with first-play urgency: an untried action scores ``urgency`` below its parent.

    A child that beats its parent by more than the urgency is followed before the
    parent's other actions are tried, so good paths grow deep. Nodes shallower than
    ``from_depth`` keep Alg. 1's rule (every action first), so the search still compares
    every action near the root before it commits to a deep path.
    """
    if from_depth == 0:
        return lambda tree, node: ucb_scores(tree, node, c, urgency, backup)

    def score(tree: Tree, node: Array) -> Array:
        broad = ucb_scores(tree, node, c, None, backup)
        deep = ucb_scores(tree, node, c, urgency, backup)
        return jnp.where(tree.depth[node] < from_depth, broad, deep)

    return score


def widened(scorer: Scorer, k: float, alpha: float) -> Scorer:
    """Progressive widening of ``scorer``: a node of n visits has at most max(1, k n^alpha)
    children; while it has that many, its untried actions are closed and the search
    descends into the children it has.
    """

    def score(tree: Tree, node: Array) -> Array:
        scores = scorer(tree, node)
        expanded = tree.children[node] != UNSET
        limit = jnp.maximum(k * tree.visits[node].astype(jnp.float32) ** alpha, 1.0)
        room = jnp.sum(expanded) < limit
        return jnp.where(expanded | room, scores, -jnp.inf)

    return score


def select(tree: Tree, scorer: Scorer, max_depth: int | None = None) -> tuple[Array, Array]:
    """Descend from the root by ``scorer`` until the chosen action is unexpanded.

    Args:
        tree: the tree.
        scorer: the selection rule (:func:`ucb`, :func:`first_play_ucb` or any
            :data:`Scorer`).
        max_depth: the deepest a node may lie (edges from the root); None for no limit.
            The descent stops at a node of depth ``max_depth - 1`` and returns its chosen
            action even when that child exists: :func:`expand` then re-expands the child
            in place, so the tree never grows past ``max_depth``.

    Returns:
        ``(node, action)``: the node to expand and the action to expand it with.
    """
    if max_depth is not None and max_depth < 1:
        raise ValueError(f"max_depth must be None or >= 1, got {max_depth}")

    def body(carry):
        node, _, _ = carry
        action = jnp.argmax(scorer(tree, node)).astype(jnp.int32)
        child = tree.children[node, action]
        stop = child == UNSET
        if max_depth is not None:
            stop = stop | (tree.depth[node] + 1 >= max_depth)
        return jnp.where(stop, node, child), action, stop

    node, action, _ = jax.lax.while_loop(
        lambda carry: ~carry[2],
        body,
        (jnp.asarray(ROOT, jnp.int32), jnp.zeros((), jnp.int32), jnp.zeros((), bool)),
    )
    return node, action


def expand(tree: Tree, parent: Array, action: Array, data: Any, cost: Array) -> tuple[Tree, Array]:
    """Add the child of ``parent`` reached by ``action``, with its payload and cost.

    The child starts with no visits; :func:`backup` gives it its first. If the child
    exists already (a ``max_depth`` stop in :func:`select`), its payload and cost are
    overwritten in place and its statistics kept. When a new child does not fit, nothing
    is written and the returned index is ``UNSET``.

    Returns:
        ``(tree, child)``: the new tree and the child's index.
    """
    existing = tree.children[parent, action]
    known = existing != UNSET
    index = jnp.where(known, existing, tree.num_nodes)
    fits = known | (tree.num_nodes < tree.capacity)
    # An index past the end makes every write below a no-op when the tree is full.
    slot = jnp.where(fits, index, tree.capacity)

    def write(arr: Array, value: Any) -> Array:
        return arr.at[slot].set(value, mode="drop")

    child = jnp.where(fits, index, UNSET)
    tree = tree._replace(
        parent=write(tree.parent, parent),
        action=write(tree.action, action),
        children=tree.children.at[parent, action].set(jnp.where(fits, index, existing)),
        depth=write(tree.depth, tree.depth[parent] + 1),
        cost=write(tree.cost, cost),
        data=jax.tree.map(write, tree.data, data),
        num_nodes=tree.num_nodes + (fits & ~known).astype(jnp.int32),
    )
    return tree, child


def backup(tree: Tree, node: Array, value: Array) -> Tree:
    """Alg. 1's backpropagation: one visit and ``value`` to ``node`` and its ancestors.

    A non-finite ``value`` adds visits only (it counts as the worst value). ``node ==
    UNSET`` (a failed expansion) changes nothing.
    """
    finite = jnp.isfinite(value) & (node != UNSET)
    add = jnp.where(finite, value, 0.0).astype(jnp.float32)
    count = finite.astype(jnp.int32)

    best = jnp.where(finite, add, jnp.inf)

    def body(carry):
        n, visits, value_sum, value_count, value_best = carry
        return (
            tree.parent[n],
            visits.at[n].add(1),
            value_sum.at[n].add(add),
            value_count.at[n].add(count),
            value_best.at[n].min(best),
        )

    _, visits, value_sum, value_count, value_best = jax.lax.while_loop(
        lambda carry: carry[0] != UNSET,
        body,
        (
            jnp.asarray(node, jnp.int32),
            tree.visits,
            tree.value_sum,
            tree.value_count,
            tree.value_best,
        ),
    )
    return tree._replace(
        visits=visits,
        value_sum=value_sum,
        value_count=value_count,
        value_best=value_best,
        value_min=jnp.where(finite, jnp.minimum(tree.value_min, add), tree.value_min),
        value_max=jnp.where(finite, jnp.maximum(tree.value_max, add), tree.value_max),
    )


def lower_cost(tree: Tree, node: Array, cost: Array) -> Tree:
    """Replace ``node``'s cost by ``min(cost(node), cost)``."""
    return tree._replace(cost=tree.cost.at[node].min(cost))
