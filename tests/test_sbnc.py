"""SBNC: the array tree, the planner (Algorithm 1), its trace and Fig. 4."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sbnc import tree as tree_lib
from sbnc.planners import make_planner
from sbnc.planners.mppi import MPPI
from sbnc.planners.sbnc import KEEP_FIRST_ACTIONS, SBNC, Search
from sbnc.planners.sbnc_experimental import ExperimentalSBNC, sample_split
from sbnc.selection import UCB, FirstPlayUCB, Widened, best_values, mean_values, ucb_scores
from sbnc.tasks import get_task
from sbnc.trace import plot_search_trace, save_trace, search_trace

SAMPLES = 8


@pytest.fixture(scope="module")
def small():
    """A short-horizon point mass: the tree tests need many steps, not a long horizon."""
    return get_task("point_mass", num_knots=5, steps_per_knot=4)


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


# ---------------------------------------------------------------------------
# The array tree on its own
# ---------------------------------------------------------------------------


def random_search(key, capacity, num_actions, expansions, c=1.0):
    """Expand ``expansions`` times with random costs (some +inf); payload = the cost."""
    tree = tree_lib.init(capacity, num_actions, jnp.zeros(()))

    def body(i, tree):
        node, action = tree_lib.select(tree, UCB(c), mean_values)
        u = jax.random.uniform(jax.random.fold_in(key, i))
        cost = jnp.where(u < 0.1, jnp.inf, 10.0 * u)
        tree, child = tree_lib.expand(tree, node, action, cost, cost)
        return tree_lib.backup(tree, child, cost)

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
    node, action = tree_lib.select(tree, UCB(1.0), mean_values)
    assert 1 <= int(node) <= 4 and int(action) == 0


def test_first_play_scores_untried_actions_below_the_parent():
    tree = tree_lib.init(6, 3, jnp.zeros(()))
    for action, cost in enumerate((1.0, 3.0)):
        tree, child = tree_lib.expand(tree, 0, action, 0.0, cost)
        tree = tree_lib.backup(tree, child, jnp.asarray(cost))
    q = mean_values(tree)
    # The root's mean leaves out its creation visit: the mean of q = 1 and q = 0.
    np.testing.assert_allclose(q[:3], [0.5, 1.0, 0.0])
    c, r = 0.1, 0.2
    scores = np.asarray(ucb_scores(tree, q, 0, c, first_play=r))
    bonus = c * np.sqrt(3.0)
    np.testing.assert_allclose(scores, [1.0 + bonus, 0.0 + bonus, 0.5 - r + bonus], rtol=1e-6)
    # The untried action beats the bad child but not the good one, so selection descends
    # into node 1 (which has no children yet) instead of expanding the root's third action.
    assert tuple(int(a) for a in tree_lib.select(tree, FirstPlayUCB(c, r), mean_values)) == (1, 0)
    assert tuple(int(a) for a in tree_lib.select(tree, UCB(c), mean_values)) == (0, 2)


def test_first_play_grows_deeper_trees_with_the_same_invariants():
    keys = jax.random.split(jax.random.PRNGKey(4), 4)

    def search(key, first_play):
        tree = tree_lib.init(61, 9, jnp.zeros(()))

        def body(i, tree):
            scorer = UCB(0.01) if first_play is None else FirstPlayUCB(0.01, first_play)
            node, action = tree_lib.select(tree, scorer, mean_values)
            # Deeper is better, as when every SBPC step improves the plan.
            depth = tree.depth[node] + 1
            cost = 10.0 / depth + jax.random.uniform(jax.random.fold_in(key, i))
            tree, child = tree_lib.expand(tree, node, action, cost, cost)
            return tree_lib.backup(tree, child, cost)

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
        node, action = tree_lib.select(tree, last_action, mean_values, max_depth=2)
        assert int(action) == 2
        tree, child = tree_lib.expand(
            tree, node, action, jnp.asarray(float(step)), jnp.asarray(float(step))
        )
        tree = tree_lib.backup(tree, child, jnp.asarray(float(step)))
    # A chain root -> 1 -> 2, and the next two steps re-expanded node 2 in place.
    assert int(tree.num_nodes) == 3 and int(np.max(tree.depth)) == 2
    assert float(tree.data[2]) == 3.0 and float(tree.cost[2]) == 3.0
    # Re-expansions add visits to the capped leaf itself, like mctx's max-depth leaves.
    assert int(tree.visits[2]) == 3 and int(tree.visits[0]) == 5
    with pytest.raises(ValueError, match="max_depth"):
        tree_lib.select(tree, last_action, mean_values, max_depth=0)


def test_select_scores_with_the_values_of_its_transform():
    """The rule scores with the transform's values, computed once for the whole descent."""
    tree = random_search(jax.random.PRNGKey(3), 20, 3, 12)
    calls = []

    def ranked(tree):
        calls.append(1)
        # Later nodes are worth more, whatever their costs.
        return jnp.arange(tree.capacity, dtype=jnp.float32) / tree.capacity

    node, action = tree_lib.select(tree, UCB(0.0), ranked)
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
    node, action = tree_lib.select(tree, UCB(1.0), mean_values)
    grown, child = tree_lib.expand(tree, node, action, jnp.zeros(()), jnp.asarray(1.0))
    assert int(child) == tree_lib.UNSET
    backed = tree_lib.backup(grown, child, jnp.asarray(1.0))
    for before, after in zip(jax.tree.leaves(tree), jax.tree.leaves(backed), strict=True):
        np.testing.assert_array_equal(before, after)


def test_normalised_values_rank_costs_and_ignore_non_finite():
    tree = tree_lib.init(4, 3, jnp.zeros(()))
    for action, cost in enumerate((1.0, 3.0, jnp.inf)):
        tree, child = tree_lib.expand(tree, 0, action, 0.0, cost)
        tree = tree_lib.backup(tree, child, jnp.asarray(cost))
    q = mean_values(tree)
    # Best finite cost -> 1, worst finite -> 0, +inf counts as the worst value.
    np.testing.assert_allclose(q[1:], [1.0, 0.0, 0.0])
    assert float(tree.value_min) == 1.0 and float(tree.value_max) == 3.0
    scores = np.asarray(ucb_scores(tree, q, 0, 1.0))
    np.testing.assert_allclose(scores, q[1:] + np.sqrt(4.0))


# ---------------------------------------------------------------------------
# The planner
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def searched(small):
    """A 40-step search from three random initial states."""
    planner = SBNC(num_samples=SAMPLES)
    s0 = small.sample_initial_states(jax.random.PRNGKey(2), 3)
    return planner, planner.plan(small, s0, key=jax.random.PRNGKey(0), iterations=40)


def test_search_tree_invariants(small, searched):
    planner, result = searched
    actions = np.asarray(planner.actions)
    assert result.final.aux.tree.capacity == 41  # plan sized the tree for 40 steps
    for b in range(3):
        tree = unbatch(result.final, b).aux.tree
        n = check_tree(tree)
        assert n == 41 and int(tree.visits[0]) == 41
        parent, action = np.asarray(tree.parent)[1:n], np.asarray(tree.action)[1:n]
        theta, psi = np.asarray(tree.data.theta)[:n], np.asarray(tree.data.psi)[:n]
        assert theta[0] == np.float32(planner.noise_level) and psi[0] == planner.psi0
        np.testing.assert_allclose(theta[1:], theta[parent] * actions[action, 0], rtol=1e-6)
        np.testing.assert_allclose(psi[1:], psi[parent] * actions[action, 1], rtol=1e-6)
        # Save Best is the lowest node cost, and the root's cost is J(s0, x0) >= it.
        cost = np.asarray(tree.cost)[:n]
        assert np.all(np.isfinite(cost))
        assert float(result.search_cost[b]) == cost.min() == float(result.cost_history[b, -1])
        assert cost[0] >= cost[1:].min()
        # The state's iterate is the last expanded node's.
        np.testing.assert_array_equal(result.final.x[b], tree.data.x[n - 1])
    history = np.asarray(result.cost_history)
    assert np.all(np.diff(history, axis=1) <= 0)
    assert np.all(
        np.asarray(result.dynamics_evaluations) == 40 * (SAMPLES + 1) * small.horizon_steps
    )
    assert np.isfinite(np.asarray(result.best_x)).all()


def test_root_cost_is_the_cost_of_x0(small):
    planner = SBNC(num_samples=SAMPLES)
    x0 = jnp.full((small.num_knots, small.nu), 0.3)
    state = jax.jit(planner.step)(planner.init(small, x0, jax.random.PRNGKey(0)))
    traj = state.backend.rollout(small, state.params, state.s0, small.knots_to_controls(x0[None]))
    j0 = small.trajectory_cost(unbatch(traj))
    np.testing.assert_allclose(float(state.aux.tree.cost[0]), float(j0), rtol=1e-6)


def test_search_disabled_is_mppi(small):
    """One action (1, 1) and psi0 = 0: the tree is a chain of MPPI steps, same keys."""
    mppi = MPPI(num_samples=SAMPLES, noise_level=0.2)
    ref = mppi.plan(small, key=jax.random.PRNGKey(5), iterations=25)
    alone = dict(num_samples=SAMPLES, noise_level=0.2, psi0=0.0, actions=((1.0, 1.0),))
    for sbnc in (SBNC(**alone), ExperimentalSBNC(**alone, action_ordering="literal")):
        out = sbnc.plan(small, key=jax.random.PRNGKey(5), iterations=25)
        np.testing.assert_allclose(out.cost_history, ref.cost_history, rtol=1e-6)
        np.testing.assert_allclose(out.best_x, ref.best_x, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(out.final.x, ref.final.x, rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(out.final.key, ref.final.key)
        np.testing.assert_array_equal(out.final.aux.tree.depth[0], np.arange(26))


def test_action_ordering(small):
    """Immediate: the action scales the step it triggers; literal: the next one."""

    def first_cost(planner):
        return float(planner.plan(small, key=jax.random.PRNGKey(1), iterations=1).cost[0])

    base = dict(num_samples=SAMPLES, psi0=0.0)
    grow = ((5.0, 1.0),)
    immediate = first_cost(SBNC(noise_level=0.05, actions=grow, **base))
    literal = first_cost(
        ExperimentalSBNC(noise_level=0.05, actions=grow, action_ordering="literal", **base)
    )
    assert immediate == first_cost(MPPI(num_samples=SAMPLES, noise_level=0.25))
    assert literal == first_cost(MPPI(num_samples=SAMPLES, noise_level=0.05))
    assert immediate != literal


def test_theta_and_psi_stay_in_range(small):
    for scale, end in ((5.0, 1), (0.2, 0)):
        planner = SBNC(num_samples=2, actions=((scale, scale),))
        tree = planner.plan(small, key=jax.random.PRNGKey(0), iterations=60).final.aux.tree
        theta, psi = np.asarray(tree.data.theta[0]), np.asarray(tree.data.psi[0])
        assert np.all(np.isfinite(theta)) and np.all(np.isfinite(psi))
        assert theta[-1] == np.float32(planner.theta_range[end])
        assert psi[-1] == np.float32(planner.psi_range[end]) or (end == 0 and psi[-1] < 1e-30)
        assert np.all((theta >= planner.theta_range[0]) & (theta <= planner.theta_range[1]))


def test_deterministic_and_batched_equals_unbatched(small):
    planner = SBNC(num_samples=SAMPLES)
    s0 = small.sample_initial_states(jax.random.PRNGKey(4), 3)
    x0 = 0.3 * jax.random.normal(jax.random.PRNGKey(6), (3, small.num_knots, small.nu))
    key = jax.random.PRNGKey(9)
    a = planner.plan(small, s0, x0, key=key, iterations=12)
    b = planner.plan(small, s0, x0, key=key, iterations=12)
    for leaf_a, leaf_b in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(leaf_a, leaf_b)
    other = planner.plan(small, s0, x0, key=jax.random.PRNGKey(10), iterations=12)
    assert not np.array_equal(a.best_x, other.best_x)

    @jax.jit
    def unbatched(s0, x0, key):
        def body(state, _):
            state = planner.step(state)
            return state, state.best_cost

        return jax.lax.scan(
            body, planner.init(small, x0, key, s0=s0, iterations=12), None, length=12
        )

    for i, k in enumerate(jax.random.split(key, 3)):
        state, history = unbatched(unbatch(s0, i), x0[i], k)
        np.testing.assert_allclose(history, a.cost_history[i], rtol=1e-5)
        np.testing.assert_allclose(state.best_x, a.best_x[i], rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(state.aux.tree.parent, a.final.aux.tree.parent[i])
    # The warm start is the root's iterate.
    np.testing.assert_array_equal(a.final.aux.tree.data.x[:, 0], small.clip_controls(x0))


def test_steps_beyond_the_budget_are_safe(small):
    planner = SBNC(num_samples=SAMPLES)
    step = jax.jit(planner.step)
    state = planner.init(small, None, jax.random.PRNGKey(0), iterations=3)
    for _ in range(3):
        state = step(state)
    full = state.aux.tree
    beyond = []
    for _ in range(4):
        state = step(state)
        beyond.append(float(state.best_cost))
    for before, after in zip(jax.tree.leaves(full), jax.tree.leaves(state.aux.tree), strict=True):
        np.testing.assert_array_equal(before, after)
    assert int(state.iteration) == 7
    assert int(state.evaluations) == 7 * (SAMPLES + 1) * small.horizon_steps
    # Each extra step re-evaluates the same selected transition: counted, never stored.
    assert beyond[0] <= float(np.min(full.cost)) and len(set(beyond)) == 1
    # plan sizes the tree for the iterations it is asked for.
    result = planner.plan(small, key=jax.random.PRNGKey(0), iterations=9)
    assert int(result.final.aux.tree.num_nodes[0]) == 10


@pytest.mark.parametrize("iterations", [12, 13])
def test_rollout_depth(small, iterations):
    """d = 2: each expansion is followed by two rollout steps, all counted as SBPC steps."""
    planner = ExperimentalSBNC(num_samples=SAMPLES, rollout_depth=2)
    result = planner.plan(small, key=jax.random.PRNGKey(3), iterations=iterations)
    state = unbatch(result.final)
    expansions = -(-iterations // 3)
    tree = state.aux.tree
    pending = () if iterations % 3 == 0 else (expansions,)
    assert check_tree(tree, pending) == expansions + 1
    assert int(tree.visits[0]) == expansions + 1 - len(pending)
    assert int(state.aux.phase) == iterations % 3
    assert int(state.evaluations) == iterations * (SAMPLES + 1) * small.horizon_steps
    # Rollout steps take part in Save Best, so it can only beat the nodes' own costs.
    assert float(state.best_cost) <= float(np.min(tree.cost))
    # A node's value is the least cost of itself and its rollout.
    for node in range(1, expansions + 1 - len(pending)):
        assert float(tree.value_sum[node]) <= float(tree.cost[node])


def test_sbnc_escapes_the_cup_where_mppi_is_trapped(point_mass):
    """theta0 = 0.3 / 8: MPPI slides into the cup (cost ~4); SBNC grows theta and escapes.

    Ten seeds, the tuned N = 64 and the paper's budget of 100 SBPC steps for both. The
    search uses c = 0.01: with |A| = 9 and 100 steps, c = 1 keeps the tree about three
    levels deep (a loser's bonus sqrt(N)/n reaches the whole [0, 1] value range after
    ~sqrt(N) visits), i.e. three SBPC steps on any path, which cannot leave the cup
    from the zero plan; c = 0.01 lets the search follow the best path 5-7 steps deep.
    """
    theta0, seeds = 0.3 / 8, 10
    s0 = jax.tree.map(lambda a: jnp.broadcast_to(a, (seeds, *a.shape)), point_mass.initial_state())
    key = jax.random.PRNGKey(0)
    sbnc = make_planner("sbnc", "point_mass", noise_level=theta0)
    mppi = make_planner("mppi", "point_mass", noise_level=theta0)
    assert sbnc.num_samples == mppi.num_samples == 64
    ours = np.asarray(sbnc.plan(point_mass, s0, key=key, iterations=100).cost)
    theirs = np.asarray(mppi.plan(point_mass, s0, key=key, iterations=100).cost)
    assert np.sum(ours < 1.0) >= 6, ours
    assert np.sum(theirs < 1.0) <= 2, theirs
    assert np.median(theirs) > 3.0, "MPPI should sit in the cup's local minimum"


def test_mpc_mode(small):
    planner = SBNC(num_samples=SAMPLES)
    result = planner.mpc(small, jax.random.PRNGKey(0), steps=2, iterations=4)
    assert result.controls.shape == (2, small.nu)
    assert np.isfinite(float(result.episode_cost))
    assert np.all(np.isfinite(np.asarray(result.plan_costs)))
    assert int(result.dynamics_evaluations) == 2 * 4 * (SAMPLES + 1) * small.horizon_steps


def test_tuned_and_paper_compositions_search_differently(small):
    """sbnc-paper is Alg. 1 (every action of a node before any deeper step, in A's order);
    sbnc keeps the noise first, anneals it and, below depth 2, follows the best path."""
    iterations = 30
    trees = {}
    for name in ("sbnc", "sbnc-paper"):
        planner = make_planner(name, "point_mass", num_samples=SAMPLES)
        result = planner.plan(small, key=jax.random.PRNGKey(0), iterations=iterations)
        trees[name] = tree = unbatch(result.final).aux.tree
        check_tree(tree)
        # Both try all nine root actions first, in the order of their action sets.
        np.testing.assert_array_equal(tree.parent[1:10], np.zeros(9))
        np.testing.assert_array_equal(tree.action[1:10], np.arange(9))
    theta = {name: float(tree.data.theta[1]) for name, tree in trees.items()}
    # The first child: the keep action, annealed by e^(-3 / T), against (0.2, 0.2).
    assert theta["sbnc"] == pytest.approx(0.3 * np.exp(-3.0 / iterations), rel=1e-6)
    assert theta["sbnc-paper"] == pytest.approx(0.3 * 0.2, rel=1e-6)
    depth = {name: int(np.max(tree.depth)) for name, tree in trees.items()}
    # 30 expansions of Alg. 1 over 9 actions reach depth 4 at most.
    assert depth["sbnc-paper"] <= 4 < depth["sbnc"], depth


def test_inner_step_weights_follow_the_task(small):
    """Without a published lambda the tuned SBNC weighs by standardised costs (their scale
    does not matter); on the cube it keeps MPPI's weights with the published lambda."""
    x = jnp.zeros((small.num_knots, small.nu))
    candidates = jax.random.normal(jax.random.PRNGKey(0), (SAMPLES + 1, *x.shape))
    # Spreads of about lambda: neither set of weights saturates on the best sample.
    costs = jnp.linspace(0.0, 2e-3, SAMPLES)

    def means(planner):
        return [np.asarray(planner.mean(x, candidates, scale * costs)) for scale in (1.0, 10.0)]

    tuned, scaled = means(make_planner("sbnc", "point_mass"))
    np.testing.assert_allclose(tuned, scaled, rtol=1e-5, atol=1e-6)
    for planner in (make_planner("sbnc-paper", "point_mass"), make_planner("sbnc", "cube")):
        plain, scaled = means(planner)
        assert np.max(np.abs(plain - scaled)) > 1e-3


def test_with_first_play_changes_only_the_urgency(small):
    """``sbnc plan --first-play``: keep-first actions and the urgency, the rest kept."""
    paper = make_planner("sbnc-paper", "point_mass").with_first_play(0.2)
    assert paper.actions == KEEP_FIRST_ACTIONS
    assert paper.search.selection == FirstPlayUCB(c=0.01, urgency=0.2)
    tuned = make_planner("sbnc", "cube")
    urgent = tuned.with_first_play(0.05)
    assert urgent.search.selection == FirstPlayUCB(c=0.01, urgency=0.05, from_depth=2)
    assert urgent.search.value is tuned.search.value and urgent.anneal == tuned.anneal
    widened = SBNC(search=Search(Widened(UCB(1.0))))
    with pytest.raises(ValueError, match="UCB"):
        widened.with_first_play(0.1)


@pytest.mark.parametrize(
    ("build", "needle"),
    [
        (lambda: SBNC(actions=()), "actions"),
        (lambda: SBNC(actions=((1.0, -1.0),)), "actions"),
        (lambda: SBNC(actions=((1.0,),)), "actions"),
        (lambda: SBNC(noise_level=2e3), "noise_level"),
        (lambda: SBNC(psi0=-1.0), "psi0"),
        (lambda: SBNC(temperature=0.0), "temperature"),
        (lambda: SBNC(anneal=-1.0), "anneal"),
        (lambda: SBNC(anneal=float("nan")), "anneal"),
        (lambda: SBNC(search="ucb"), "search"),
        (lambda: UCB(c=-1.0), "c"),
        (lambda: FirstPlayUCB(urgency=-0.1), "urgency"),
        (lambda: FirstPlayUCB(urgency=float("nan")), "urgency"),
        (lambda: FirstPlayUCB(urgency=float("inf")), "urgency"),
        (lambda: FirstPlayUCB(from_depth=1.5), "from_depth"),
        (lambda: Widened(UCB(), k=0.0), "k"),
        (lambda: Widened(UCB(), alpha=2.0), "alpha"),
        (lambda: ExperimentalSBNC(rollout_action=(0.0, 1.0)), "rollout_action"),
        (lambda: ExperimentalSBNC(rollout_depth=-1), "rollout_depth"),
        (lambda: ExperimentalSBNC(max_depth=0), "max_depth"),
        (lambda: ExperimentalSBNC(theta_floor=2.0), "theta_floor"),
        (lambda: ExperimentalSBNC(noise_reading="log"), "noise_reading"),
        (lambda: ExperimentalSBNC(expansion="all"), "expansion"),
        (lambda: ExperimentalSBNC(action_ordering="later"), "action_ordering"),
        (
            lambda: ExperimentalSBNC(expansion="batched", search=Search(FirstPlayUCB(0.1, 0.1))),
            "batched",
        ),
    ],
)
def test_bad_search_settings_are_refused(build, needle):
    with pytest.raises(ValueError, match=needle):
        build()


# ---------------------------------------------------------------------------
# The trace and Fig. 4
# ---------------------------------------------------------------------------


def test_search_trace(searched, tmp_path):
    _, result = searched
    state = unbatch(result.final, 1)
    trace = search_trace(state)
    assert set(trace) == {"nodes", "best_path"}
    nodes = trace["nodes"]
    assert len(nodes) == 41
    keys = {"id", "parent", "action", "depth", "theta", "psi", "visits", "value", "cost"}
    assert all(set(node) == keys for node in nodes)
    assert [node["id"] for node in nodes] == list(range(41))
    assert nodes[0]["parent"] == -1 and nodes[0]["action"] == -1 and nodes[0]["visits"] == 41
    # With no rollout a node's value is the mean cost over its subtree (Alg. 1's backup).
    subtree = {node["id"]: [node["cost"]] for node in nodes}
    for node in reversed(nodes[1:]):
        assert node["depth"] == nodes[node["parent"]]["depth"] + 1
        assert node["visits"] == len(subtree[node["id"]])
        assert node["value"] == pytest.approx(np.mean(subtree[node["id"]]), rel=1e-5)
        subtree[node["parent"]] += subtree[node["id"]]
    path = trace["best_path"]
    assert path[0] == 0
    assert nodes[path[-1]]["cost"] == pytest.approx(float(result.search_cost[1]))
    for a, b in itertools.pairwise(path):
        assert nodes[b]["parent"] == a
    with pytest.raises(ValueError, match="unbatched"):
        search_trace(result.final)

    out = tmp_path / "trace.json"
    save_trace(trace, out)
    assert json.loads(out.read_text()) == trace
    for params in (("theta", "psi"), ("theta",), ("psi",)):
        png = tmp_path / f"fig4_{'_'.join(params)}.png"
        plot_search_trace(trace, png, params=params)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="params"):
        plot_search_trace(trace, tmp_path / "bad.png", params=("sigma",))


# ---------------------------------------------------------------------------
# Search options beyond Alg. 1
# ---------------------------------------------------------------------------


def test_max_backup_on_a_hand_built_tree():
    """best_values: a node's value is its subtree's best cost, not the mean of its backups."""
    tree = tree_lib.init(6, 3, jnp.zeros(()))
    # Root -> a (cost 1) -> a1 (cost 9), a2 (cost 0.5); root -> b (cost 3), c (cost 5).
    tree, a = tree_lib.expand(tree, 0, 0, 0.0, 1.0)
    tree = tree_lib.backup(tree, a, jnp.asarray(1.0))
    tree, b = tree_lib.expand(tree, 0, 1, 0.0, 3.0)
    tree = tree_lib.backup(tree, b, jnp.asarray(3.0))
    for action, cost in ((0, 9.0), (1, 0.5)):
        tree, child = tree_lib.expand(tree, a, action, 0.0, cost)
        tree = tree_lib.backup(tree, child, jnp.asarray(cost))
    tree, c = tree_lib.expand(tree, 0, 2, 0.0, 5.0)
    tree = tree_lib.backup(tree, c, jnp.asarray(5.0))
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
    assert tuple(int(v) for v in tree_lib.select(tree, UCB(0.0), best_values)) == (1, 2)
    assert tuple(int(v) for v in tree_lib.select(tree, UCB(0.0), mean_values)) == (2, 0)


@pytest.mark.parametrize(("k", "alpha"), [(1.0, 0.5), (2.0, 0.0)])
def test_progressive_widening_limits_children(k, alpha):
    """A node of n visits never has more than max(1, k n^alpha) children."""
    tree = tree_lib.init(40, 9, jnp.zeros(()))
    scorer = Widened(UCB(0.01), k, alpha)
    for step in range(39):
        node, action = tree_lib.select(tree, scorer, mean_values)
        # A node's children may only be added while it is under its limit.
        visits = int(tree.visits[node])
        children = int(np.sum(np.asarray(tree.children[node]) >= 0))
        assert children < max(1.0, k * visits**alpha)
        cost = jnp.asarray(1.0 + 0.01 * step)
        tree, child = tree_lib.expand(tree, node, action, cost, cost)
        tree = tree_lib.backup(tree, child, cost)
    check_tree(tree)
    assert int(np.max(tree.depth)) > 2, "widening sends the search deeper than 9-wide levels"


@pytest.mark.parametrize("task_name", ["point_mass", "pendulum"])
def test_paper_variant_reproduces_alg1_bit_for_bit(task_name):
    """``sbnc-paper`` (variant="paper") is the SBNC that produced the committed results.

    The reference numbers were written by the SBNC of the commit before the search options
    existed (tests/data/sbnc_alg1_reference.json); the C engine is deterministic, so the
    plans must match exactly.
    """
    from sbnc.backends import get_backend

    ref = json.loads((Path(__file__).parent / "data" / "sbnc_alg1_reference.json").read_text())
    ref = ref[task_name]
    task = get_task(task_name, **ref["kwargs"])
    planner = make_planner("sbnc", task_name, variant="paper", num_samples=8)
    assert planner == make_planner("sbnc-paper", task_name, num_samples=8)
    s0 = task.sample_initial_states(jax.random.PRNGKey(2), 3)
    result = planner.plan(
        task, s0, key=jax.random.PRNGKey(7), iterations=ref["iterations"], backend=get_backend("c")
    )
    np.testing.assert_array_equal(
        np.asarray(result.cost_history), np.asarray(ref["cost_history"], np.float32)
    )
    np.testing.assert_array_equal(np.asarray(result.best_x), np.asarray(ref["best_x"], np.float32))


def test_batched_expansion_spends_exactly_the_budget(small):
    """Every step rolls out N + 1 sequences, split between all |A| children of a leaf."""
    counts = sample_split(20, 9, 0, 0.3)
    assert counts.sum() == 20 and counts[0] == 6 and np.all(counts[1:] >= 1)
    assert sample_split(9, 9, 0, 0.5).tolist() == [1] * 9
    with pytest.raises(ValueError, match="num_samples"):
        ExperimentalSBNC(num_samples=4, expansion="batched")
    planner = ExperimentalSBNC(
        num_samples=18, expansion="batched", search=Search(UCB(1.0), best_values)
    )
    iterations = 7
    result = planner.plan(small, key=jax.random.PRNGKey(1), iterations=iterations)
    state = unbatch(result.final)
    tree = state.aux.tree
    assert int(state.evaluations) == iterations * 19 * small.horizon_steps
    assert int(tree.num_nodes) == iterations * 9 + 1 == tree.capacity
    check_tree(tree)
    # Every expanded node has all nine children, and Save Best is the best node cost.
    kids = np.sum(np.asarray(tree.children) >= 0, axis=1)
    assert set(kids.tolist()) <= {0, 9} and np.sum(kids == 9) == iterations
    assert float(state.best_cost) <= float(np.min(tree.cost))
    assert np.all(np.diff(np.asarray(result.cost_history[0])) <= 0)


def test_annealed_keep_and_theta_floor(small):
    """anneal: the keep action multiplies theta by exp(-anneal / T); the floor bounds it."""
    keep = ((1.0, 1.0),)
    iterations = 10
    plain = SBNC(num_samples=4, actions=keep, anneal=2.0)
    tree = unbatch(
        plain.plan(small, key=jax.random.PRNGKey(0), iterations=iterations).final
    ).aux.tree
    theta = np.asarray(tree.data.theta)
    np.testing.assert_allclose(theta, 0.3 * np.exp(-2.0 * np.arange(11) / iterations), rtol=1e-5)
    floored = ExperimentalSBNC(num_samples=4, actions=((0.2, 1.0),), anneal=2.0, theta_floor=0.5)
    tree = unbatch(
        floored.plan(small, key=jax.random.PRNGKey(0), iterations=iterations).final
    ).aux.tree
    assert float(np.min(tree.data.theta)) == pytest.approx(0.3 * 0.5 * np.exp(-2.0), rel=1e-5)


def test_variance_reading_takes_the_square_root():
    """noise_reading="variance": Sigma = theta diag(k/K)^psi, so std = sqrt(theta) ramp^(psi/2)."""
    from sbnc.noise import noise_std

    small_task = get_task("point_mass", num_knots=4, steps_per_knot=2)
    planner = ExperimentalSBNC(
        num_samples=4, actions=((1.0, 1.0),), noise_reading="variance", noise_level=0.09, psi0=2.0
    )
    state = planner.init(small_task, None, jax.random.PRNGKey(0), iterations=2)
    proposal = planner.propose(state)
    np.testing.assert_allclose(proposal.std[:, 0], noise_std(0.3, 1.0, 4), rtol=1e-6)


def test_first_play_depth_keeps_alg1_breadth_near_the_root():
    """first_play_depth = 1: the root tries every action first, deeper nodes go deep."""
    tree = tree_lib.init(40, 9, jnp.zeros(()))
    scorer = FirstPlayUCB(0.01, 0.2, from_depth=1)
    for step in range(30):
        node, action = tree_lib.select(tree, scorer, best_values)
        if step < 9:
            assert (int(node), int(action)) == (0, step), "the root's actions come first"
        depth = tree.depth[node] + 1
        cost = 10.0 / depth  # deeper is better, as when every SBPC step improves the plan
        tree, child = tree_lib.expand(tree, node, action, cost, cost)
        tree = tree_lib.backup(tree, child, cost)
    check_tree(tree)
    assert int(np.sum(np.asarray(tree.children[0]) >= 0)) == 9
    assert int(np.max(tree.depth)) >= 15, "below the root the search follows one deep path"
