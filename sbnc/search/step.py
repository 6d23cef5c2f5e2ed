"""One search step over the array tree, with optional rollouts, as pure functions.

A search spends its budget one transition at a time. Each transition either expands the
node that :func:`sbnc.search.tree.select` picks, or, with a rollout depth d > 0, is one of the
d steps that continue from a freshly expanded node before its value is backed up. The
progress of a rollout is part of the search state (``phase``, ``leaf``, ``carry``), so a
planner step that spends exactly one transition can stop and resume anywhere inside
it; this keeps every planner at one SBPC step per iteration and the budgets equal.

The caller owns the transition (what a payload is and how a step from it is computed):
:func:`next_visit` says where the next transition starts, :func:`record_visit` takes
its result.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from sbnc.search import tree as tree_lib

Array = jax.Array


class SearchState(NamedTuple):
    """The tree and the progress of a rollout.

    Attributes:
        tree: the search tree.
        phase: 0 when the next transition expands; i in 1..d when it is rollout step i.
        leaf: the node whose rollout is in progress (``UNSET`` if none).
        carry: the rollout's current payload.
        value: the lowest cost seen since ``leaf`` was expanded (its pending value).
    """

    tree: tree_lib.Tree
    phase: Array
    leaf: Array
    carry: Any
    value: Array


class Visit(NamedTuple):
    """Where the next transition starts.

    Attributes:
        node: the selected node (the parent of an expansion).
        action: the selected action index.
        rolling: whether this transition is a rollout step (from ``data = carry``).
        data: the payload the transition starts from.
    """

    node: Array
    action: Array
    rolling: Array
    data: Any


def init(capacity: int, num_actions: int, root: Any) -> SearchState:
    """A search holding only the root, with no rollout in progress."""
    return SearchState(
        tree=tree_lib.init(capacity, num_actions, root),
        phase=jnp.zeros((), jnp.int32),
        leaf=jnp.asarray(tree_lib.UNSET, jnp.int32),
        carry=root,
        value=jnp.full((), jnp.inf, jnp.float32),
    )


def next_visit(
    search: SearchState,
    scorer: tree_lib.Scorer,
    value: tree_lib.ValueTransform,
    rollout_depth: int = 0,
    max_depth: int | None = None,
) -> Visit:
    """Select the next transition: an expansion, or the next step of a rollout."""
    node, action = tree_lib.select(search.tree, scorer, value, max_depth)
    data = jax.tree.map(lambda leaf: leaf[node], search.tree.data)
    if rollout_depth == 0:
        return Visit(node, action, jnp.zeros((), bool), data)
    rolling = search.phase > 0
    data = jax.tree.map(lambda a, b: jnp.where(rolling, a, b), search.carry, data)
    return Visit(node, action, rolling, data)


def record_visit(
    search: SearchState,
    visit: Visit,
    data: Any,
    cost: Array,
    start_cost: Array,
    rollout_depth: int = 0,
) -> SearchState:
    """Add a transition's result: expand (and back up, or start a rollout), or roll on.

    Args:
        search: the search before the transition.
        visit: where it started (:func:`next_visit`).
        data: the payload it reached.
        cost: its cost (the child's cost, or this rollout step's).
        start_cost: the cost of the payload it started from, where the transition
            measured it; it lowers the root's cost when the root was expanded (the root
            is created before any cost is known).
        rollout_depth: d, rollout steps after each expansion.
    """
    tree = search.tree

    def expansion() -> SearchState:
        new = tree_lib.lower_cost(
            tree, tree_lib.ROOT, jnp.where(visit.node == tree_lib.ROOT, start_cost, jnp.inf)
        )
        new, child = tree_lib.expand(new, visit.node, visit.action, data, cost)
        if rollout_depth == 0:
            return search._replace(tree=tree_lib.backup(new, child, cost))
        return SearchState(new, jnp.ones((), jnp.int32), child, data, cost)

    def rollout_step() -> SearchState:
        value = jnp.minimum(search.value, cost)
        done = search.phase >= rollout_depth
        new = jax.lax.cond(done, lambda: tree_lib.backup(tree, search.leaf, value), lambda: tree)
        phase = jnp.where(done, 0, search.phase + 1).astype(jnp.int32)
        return SearchState(new, phase, search.leaf, data, value)

    if rollout_depth == 0:
        return expansion()
    return jax.lax.cond(visit.rolling, rollout_step, expansion)


def record_children(
    search: SearchState, node: Array, children: Any, costs: Array, start_cost: Array
) -> SearchState:
    """Add every child of ``node`` at once (batched expansion), each backed up with its cost.

    Args:
        search: the search before the step (no rollout in progress).
        node: the expanded node.
        children: the children's payloads, each leaf with a leading action axis A.
        costs: (A,) the children's costs.
        start_cost: the cost of ``node``'s payload where the step measured it (lowers
            the root's cost when the root was expanded).
    """
    tree = tree_lib.lower_cost(
        search.tree, tree_lib.ROOT, jnp.where(node == tree_lib.ROOT, start_cost, jnp.inf)
    )
    for action in range(costs.shape[0]):
        data = jax.tree.map(lambda leaf, a=action: leaf[a], children)
        tree, child = tree_lib.expand(
            tree, node, jnp.asarray(action, jnp.int32), data, costs[action]
        )
        tree = tree_lib.backup(tree, child, costs[action])
    return search._replace(tree=tree)
