"""The experimental SBNC: the options the ablation rejected still do what they say."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from tree_checks import check_tree, unbatch

from sbnc.planners.mppi import MPPI
from sbnc.planners.sbnc import SBNC, Search
from sbnc.planners.sbnc_experimental import ExperimentalSBNC, sample_split
from sbnc.search.selection import UCB, best_values
from sbnc.tasks import get_task

SAMPLES = 8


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
    from sbnc.planners.noise import noise_std

    small_task = get_task("point_mass", num_knots=4, steps_per_knot=2)
    planner = ExperimentalSBNC(
        num_samples=4, actions=((1.0, 1.0),), noise_reading="variance", noise_level=0.09, psi0=2.0
    )
    state = planner.init(small_task, None, jax.random.PRNGKey(0), iterations=2)
    proposal = planner.propose(state)
    np.testing.assert_allclose(proposal.std[:, 0], noise_std(0.3, 1.0, 4), rtol=1e-6)
