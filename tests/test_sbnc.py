"""SBNC: the planner (Algorithm 1), its two named compositions, its trace and Fig. 4."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tree_checks import check_tree, unbatch

from sbnc.planners import make_planner
from sbnc.planners.mppi import MPPI
from sbnc.planners.sbnc import KEEP_FIRST_ACTIONS, SBNC, Search
from sbnc.planners.sbnc_experimental import ExperimentalSBNC
from sbnc.planners.trace import plot_search_trace, save_trace, search_trace
from sbnc.search.selection import UCB, FirstPlayUCB, Widened
from sbnc.tasks import get_task

SAMPLES = 8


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


@pytest.mark.default_xla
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
