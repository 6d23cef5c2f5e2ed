"""A fixed-capacity search tree as arrays, with pure, jittable MCTS operations.

The tree knows nothing about tasks or planners: nodes carry a cost and an opaque
payload pytree (``data``, every leaf with a leading node axis), and the functions here
select, expand and back up given the costs the caller computed. Every function maps a
:class:`Tree` to a new one, so a whole search is a ``lax`` loop and ``vmap`` runs many
independent searches at once.

Statistics are costs (lower is better). Each node keeps the sum, count and least of the
*finite* costs backed up through it, and the tree the range of finite costs backed up
so far; a value transform (:mod:`sbnc.search.selection`) turns them into values in [0, 1] for
selection. A non-finite cost enters no sum and counts as the worst value.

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


Scorer = Callable[[Tree, Array, Array], Array]
"""A selection rule: ``(tree, values, node) -> (A,)`` scores of the node's actions, given
every node's value; the highest is followed (ties to the lowest index). Pass one to
:func:`select`, as mctx passes its ``interior_action_selection_fn``
(:mod:`sbnc.search.selection` has Alg. 1's and its variants)."""
ValueTransform = Callable[[Tree], Array]
"""How backed-up statistics become values: ``tree -> (C,)`` values in [0, 1], 1 best
(mctx's ``qtransform``; :func:`sbnc.search.selection.mean_values` is Alg. 1's)."""


def select(
    tree: Tree, scorer: Scorer, value: ValueTransform, max_depth: int | None = None
) -> tuple[Array, Array]:
    """Descend from the root by ``scorer`` until the chosen action is unexpanded.

    The values are computed once, before the descent, and every level scores with them.

    Args:
        tree: the tree.
        scorer: the selection rule (see :mod:`sbnc.search.selection`, or any :data:`Scorer`).
        value: the value transform the rule scores with.
        max_depth: the deepest a node may lie (edges from the root); None for no limit.
            The descent stops at a node of depth ``max_depth - 1`` and returns its chosen
            action even when that child exists: :func:`expand` then re-expands the child
            in place, so the tree never grows past ``max_depth``.

    Returns:
        ``(node, action)``: the node to expand and the action to expand it with.
    """
    if max_depth is not None and max_depth < 1:
        raise ValueError(f"max_depth must be None or >= 1, got {max_depth}")

    values = value(tree)

    def body(carry):
        node, _, _ = carry
        action = jnp.argmax(scorer(tree, values, node)).astype(jnp.int32)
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
