"""The array search tree on its own: invariants, selection rules and value transforms."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tree_checks import check_tree, unbatch

from sbnc.search import tree as tree_lib
from sbnc.search.selection import UCB, FirstPlayUCB, Widened, best_values, mean_values, ucb_scores

# Jitted, as a search runs them: op by op, a test's few dozen steps take over ten seconds.
select = jax.jit(tree_lib.select, static_argnames=("scorer", "value", "max_depth"))
expand = jax.jit(tree_lib.expand)
backup = jax.jit(tree_lib.backup)


def random_search(key, capacity, num_actions, expansions, c=1.0):
    """Expand ``expansions`` times with random costs (some +inf); payload = the cost."""
    tree = tree_lib.init(capacity, num_actions, jnp.zeros(()))

    def body(i, tree):
        node, action = select(tree, UCB(c), mean_values)
        u = jax.random.uniform(jax.random.fold_in(key, i))
        cost = jnp.where(u < 0.1, jnp.inf, 10.0 * u)
        tree, child = expand(tree, node, action, cost, cost)
        return backup(tree, child, cost)

    return jax.lax.fori_loop(0, expansions, body, tree)


def test_tree_invariants_on_random_searches():
    keys = jax.random.split(jax.random.PRNGKey(0), 6)
    search = jax.jit(
        jax.vmap(random_search, in_axes=(0, None, None, None, None)), static_argnums=(1, 2, 3, 4)
    )
    # c = 0 is greedy once a node is full: deeper, lopsided trees.
    for num_actions, c in ((1, 1.0), (3, 1.0), (9, 1.0), (3, 0.0)):
        trees = search(keys, 41, num_actions, 40, c)
        for b in range(len(keys)):
            tree = unbatch(trees, b)
            n = check_tree(tree)
            assert n == 41 and int(tree.visits[0]) == 41  # expansions + the root's creation
            cost = np.asarray(tree.cost)[1:n]
            # The payload rode along, and the backed-up statistics are exact.
            np.testing.assert_array_equal(np.asarray(tree.data)[1:n], cost)
            finite = cost[np.isfinite(cost)]
            assert float(tree.value_min) == finite.min()
            assert float(tree.value_max) == finite.max()
            assert int(tree.value_count[0]) == finite.size
            np.testing.assert_allclose(float(tree.value_sum[0]), finite.sum(), rtol=1e-5)
            if num_actions == 1:
                np.testing.assert_array_equal(np.asarray(tree.depth)[:n], np.arange(n))


def test_tree_expands_unvisited_actions_first_in_order():
    tree = random_search(jax.random.PRNGKey(3), 20, 4, 4)
    np.testing.assert_array_equal(tree.children[0], [1, 2, 3, 4])
    np.testing.assert_array_equal(tree.action[1:5], [0, 1, 2, 3])
    # Once the root is full, selection descends into one of its children.
    node, action = select(tree, UCB(1.0), mean_values)
    assert 1 <= int(node) <= 4 and int(action) == 0


def test_first_play_scores_untried_actions_below_the_parent():
    tree = tree_lib.init(6, 3, jnp.zeros(()))
    for action, cost in enumerate((1.0, 3.0)):
        tree, child = expand(tree, 0, action, 0.0, cost)
        tree = backup(tree, child, jnp.asarray(cost))
    q = mean_values(tree)
    # The root's mean leaves out its creation visit: the mean of q = 1 and q = 0.
    np.testing.assert_allclose(q[:3], [0.5, 1.0, 0.0])
    c, r = 0.1, 0.2
    scores = np.asarray(ucb_scores(tree, q, 0, c, first_play=r))
    bonus = c * np.sqrt(3.0)
    np.testing.assert_allclose(scores, [1.0 + bonus, 0.0 + bonus, 0.5 - r + bonus], rtol=1e-6)
    # The untried action beats the bad child but not the good one, so selection descends
    # into node 1 (which has no children yet) instead of expanding the root's third action.
    assert tuple(int(a) for a in select(tree, FirstPlayUCB(c, r), mean_values)) == (1, 0)
    assert tuple(int(a) for a in select(tree, UCB(c), mean_values)) == (0, 2)


def test_first_play_grows_deeper_trees_with_the_same_invariants():
    keys = jax.random.split(jax.random.PRNGKey(4), 4)

    def search(key, first_play):
        tree = tree_lib.init(61, 9, jnp.zeros(()))

        def body(i, tree):
            scorer = UCB(0.01) if first_play is None else FirstPlayUCB(0.01, first_play)
            node, action = select(tree, scorer, mean_values)
            # Deeper is better, as when every SBPC step improves the plan.
            depth = tree.depth[node] + 1
            cost = 10.0 / depth + jax.random.uniform(jax.random.fold_in(key, i))
            tree, child = expand(tree, node, action, cost, cost)
            return backup(tree, child, cost)

        return jax.lax.fori_loop(0, 60, body, tree)

    for key in keys:
        plain, urgent = search(key, None), search(key, 0.1)
        check_tree(plain)
        check_tree(urgent)
        assert int(np.max(plain.depth)) <= 7
        assert int(np.max(urgent.depth)) > int(np.max(plain.depth))


def test_select_takes_any_scorer_and_max_depth():
    """mctx-style pluggable selection; max_depth caps the tree, re-expanding in place."""
    tree = tree_lib.init(8, 3, jnp.zeros(()))

    def last_action(tree, values, node):
        return jnp.arange(tree.num_actions, dtype=jnp.float32)

    for step in range(4):
        node, action = select(tree, last_action, mean_values, max_depth=2)
        assert int(action) == 2
        tree, child = expand(tree, node, action, jnp.asarray(float(step)), jnp.asarray(float(step)))
        tree = backup(tree, child, jnp.asarray(float(step)))
    # A chain root -> 1 -> 2, and the next two steps re-expanded node 2 in place.
    assert int(tree.num_nodes) == 3 and int(np.max(tree.depth)) == 2
    assert float(tree.data[2]) == 3.0 and float(tree.cost[2]) == 3.0
    # Re-expansions add visits to the capped leaf itself, like mctx's max-depth leaves.
    assert int(tree.visits[2]) == 3 and int(tree.visits[0]) == 5
    with pytest.raises(ValueError, match="max_depth"):
        select(tree, last_action, mean_values, max_depth=0)


def test_select_scores_with_the_values_of_its_transform():
    """The rule scores with the transform's values, computed once for the whole descent."""
    tree = random_search(jax.random.PRNGKey(3), 20, 3, 12)
    calls = []

    def ranked(tree):
        calls.append(1)
        # Later nodes are worth more, whatever their costs.
        return jnp.arange(tree.capacity, dtype=jnp.float32) / tree.capacity

    node, action = select(tree, UCB(0.0), ranked)
    assert len(calls) == 1
    # c = 0 follows the highest value, each node's last child, to the first node with an
    # untried action, and picks its first untried action.
    path = [0]
    while int(tree.children[path[-1], 2]) >= 0 and np.all(tree.children[path[-1]] >= 0):
        path.append(int(tree.children[path[-1], 2]))
    untried = np.flatnonzero(np.asarray(tree.children[path[-1]]) < 0)
    assert len(path) > 2 and (int(node), int(action)) == (path[-1], untried[0])


def test_full_tree_is_left_unchanged():
    tree = random_search(jax.random.PRNGKey(1), 5, 3, 4)
    assert int(tree.num_nodes) == 5
    node, action = select(tree, UCB(1.0), mean_values)
    grown, child = expand(tree, node, action, jnp.zeros(()), jnp.asarray(1.0))
    assert int(child) == tree_lib.UNSET
    backed = backup(grown, child, jnp.asarray(1.0))
    for before, after in zip(jax.tree.leaves(tree), jax.tree.leaves(backed), strict=True):
        np.testing.assert_array_equal(before, after)


def test_normalised_values_rank_costs_and_ignore_non_finite():
    tree = tree_lib.init(4, 3, jnp.zeros(()))
    for action, cost in enumerate((1.0, 3.0, jnp.inf)):
        tree, child = expand(tree, 0, action, 0.0, cost)
        tree = backup(tree, child, jnp.asarray(cost))
    q = mean_values(tree)
    # Best finite cost -> 1, worst finite -> 0, +inf counts as the worst value.
    np.testing.assert_allclose(q[1:], [1.0, 0.0, 0.0])
    assert float(tree.value_min) == 1.0 and float(tree.value_max) == 3.0
    scores = np.asarray(ucb_scores(tree, q, 0, 1.0))
    np.testing.assert_allclose(scores, q[1:] + np.sqrt(4.0))


def test_max_backup_on_a_hand_built_tree():
    """best_values: a node's value is its subtree's best cost, not the mean of its backups."""
    tree = tree_lib.init(6, 3, jnp.zeros(()))
    # Root -> a (cost 1) -> a1 (cost 9), a2 (cost 0.5); root -> b (cost 3), c (cost 5).
    tree, a = expand(tree, 0, 0, 0.0, 1.0)
    tree = backup(tree, a, jnp.asarray(1.0))
    tree, b = expand(tree, 0, 1, 0.0, 3.0)
    tree = backup(tree, b, jnp.asarray(3.0))
    for action, cost in ((0, 9.0), (1, 0.5)):
        tree, child = expand(tree, a, action, 0.0, cost)
        tree = backup(tree, child, jnp.asarray(cost))
    tree, c = expand(tree, 0, 2, 0.0, 5.0)
    tree = backup(tree, c, jnp.asarray(5.0))
    np.testing.assert_allclose(np.asarray(tree.value_best)[:5], [0.5, 0.5, 3.0, 9.0, 0.5])
    q_max = np.asarray(best_values(tree))
    q_mean = np.asarray(mean_values(tree))
    # Range [0.5, 9]: a's best is the best cost (q = 1); its mean (1 + 9 + 0.5) / 3 is worse
    # than b's 3, so the mean ranks b above a and the max ranks a above b.
    np.testing.assert_allclose(q_max[[1, 2]], [1.0, (9 - 3) / 8.5], rtol=1e-6)
    np.testing.assert_allclose(q_mean[1], (9 - 3.5) / 8.5, rtol=1e-6)
    assert q_mean[1] < q_mean[2] and q_max[1] > q_max[2]
    # With every root action tried, c = 0 follows the best value: a (then its untried
    # action 2) under max, b (a leaf) under the mean.
    assert tuple(int(v) for v in select(tree, UCB(0.0), best_values)) == (1, 2)
    assert tuple(int(v) for v in select(tree, UCB(0.0), mean_values)) == (2, 0)


@pytest.mark.parametrize(("k", "alpha"), [(1.0, 0.5), (2.0, 0.0)])
def test_progressive_widening_limits_children(k, alpha):
    """A node of n visits never has more than max(1, k n^alpha) children."""
    tree = tree_lib.init(40, 9, jnp.zeros(()))
    scorer = Widened(UCB(0.01), k, alpha)
    for step in range(39):
        node, action = select(tree, scorer, mean_values)
        # A node's children may only be added while it is under its limit.
        visits = int(tree.visits[node])
        children = int(np.sum(np.asarray(tree.children[node]) >= 0))
        assert children < max(1.0, k * visits**alpha)
        cost = jnp.asarray(1.0 + 0.01 * step)
        tree, child = expand(tree, node, action, cost, cost)
        tree = backup(tree, child, cost)
    check_tree(tree)
    assert int(np.max(tree.depth)) > 2, "widening sends the search deeper than 9-wide levels"


def test_first_play_depth_keeps_alg1_breadth_near_the_root():
    """first_play_depth = 1: the root tries every action first, deeper nodes go deep."""
    tree = tree_lib.init(40, 9, jnp.zeros(()))
    scorer = FirstPlayUCB(0.01, 0.2, from_depth=1)
    for step in range(30):
        node, action = select(tree, scorer, best_values)
        if step < 9:
            assert (int(node), int(action)) == (0, step), "the root's actions come first"
        depth = tree.depth[node] + 1
        cost = 10.0 / depth  # deeper is better, as when every SBPC step improves the plan
        tree, child = expand(tree, node, action, cost, cost)
        tree = backup(tree, child, cost)
    check_tree(tree)
    assert int(np.sum(np.asarray(tree.children[0]) >= 0)) == 9
    assert int(np.max(tree.depth)) >= 15, "below the root the search follows one deep path"
