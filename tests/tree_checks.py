"""Assertions on search trees that several test modules share."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sbnc.search.selection import best_values, mean_values


def unbatch(state, i=0):
    return jax.tree.map(lambda a: a[i], state)


def check_tree(tree, pending=()):
    """Assert the structural invariants of one (unbatched) tree; return its node count.

    ``pending`` lists nodes expanded but not yet backed up (a rollout in progress).
    """
    n = int(tree.num_nodes)
    parent, action, depth, visits = (
        np.asarray(a) for a in (tree.parent, tree.action, tree.depth, tree.visits)
    )
    children = np.asarray(tree.children)
    assert 1 <= n <= tree.capacity
    assert parent[0] == -1 and action[0] == -1 and depth[0] == 0
    for i in range(1, n):
        p = parent[i]
        assert 0 <= p < i, "parents are created before their children"
        assert children[p, action[i]] == i
        assert depth[i] == depth[p] + 1
    for i in range(n):
        kids = children[i][children[i] >= 0]
        assert np.all((kids > 0) & (kids < n)) and np.all(parent[kids] == i)
        if i not in pending:
            assert visits[i] == 1 + visits[kids].sum(), f"node {i}"
    for i in pending:
        assert visits[i] == 0
    # Unused slots stay untouched.
    assert np.all(parent[n:] == -1) and np.all(children[n:] == -1) and np.all(visits[n:] == 0)
    for leaf in jax.tree.leaves(tree):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            assert not np.isnan(np.asarray(leaf)).any()
    for value in (mean_values, best_values):
        q = np.asarray(value(tree))
        assert np.all((q >= 0) & (q <= 1))
    return n
