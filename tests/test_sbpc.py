"""The SBPC core: eq. (3)/(5), weights, every baseline, batching, determinism, MPC."""

from __future__ import annotations

import dataclasses
import functools
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sbnc.backends import MJXBackend
from sbnc.planners import base, make_planner
from sbnc.planners.dial import DIAL
from sbnc.planners.mbd import MBD
from sbnc.planners.mppi import MPPI
from sbnc.planners.noise import covariance, noise_std
from sbnc.planners.sbpc import masked_softmax, mppi_weights
from sbnc.tasks.base import Trajectory

BASELINES = ("mppi", "dial", "mbd", "ps")

# One planner configuration, iteration count and batch size for the point-mass tests, so
# that they share compiled plans (jit caches on the planner's value and the shapes).
QUICK_SAMPLES, QUICK_ITERATIONS = 16, 4


def quick(name):
    return make_planner(name, "point_mass", num_samples=QUICK_SAMPLES)


def two_states(task):
    return task.sample_initial_states(jax.random.PRNGKey(1), 2)


def test_noise_model_eq5():
    std = noise_std(0.3, 2.0, 4)
    np.testing.assert_allclose(std, 0.3 * (np.arange(1, 5) / 4) ** 2, rtol=1e-6)
    np.testing.assert_allclose(noise_std(0.5, 0.0, 3), [0.5, 0.5, 0.5])
    cov = covariance(0.3, 1.0, 3, 2)
    assert cov.shape == (6, 6)
    # Knot-major Kronecker layout: each knot's m controls share that knot's variance.
    np.testing.assert_allclose(
        np.diag(cov), np.repeat((0.3 * np.arange(1, 4) / 3) ** 2, 2), rtol=1e-6
    )
    assert np.count_nonzero(cov - np.diag(np.diag(cov))) == 0


def test_weights_ignore_non_finite_costs():
    costs = jnp.array([1.0, jnp.inf, 2.0, jnp.nan, 1.0])
    w = mppi_weights(jnp.where(jnp.isfinite(costs), costs, jnp.inf), 0.5)
    assert float(w[1]) == 0.0 and float(w[3]) == 0.0
    np.testing.assert_allclose(float(jnp.sum(w)), 1.0, rtol=1e-6)
    np.testing.assert_allclose(float(w[0]), float(w[4]))
    assert float(w[0]) > float(w[2])
    assert float(jnp.sum(masked_softmax(jnp.full(3, -jnp.inf)))) == 0.0


class IdentityBackend:
    """A 'simulator' whose state is the control: lets the cost be any function of x."""

    name = "identity"

    def rollout(self, task, params, s0, controls):
        zeros = jnp.zeros((*controls.shape[:2], 0))
        return Trajectory(controls, controls, zeros, controls)


class Quadratic:
    """Minimal task stand-in: J(x) = 0.5 (x - c)^T A (x - c) on the last knot's controls."""

    def __init__(self, a_diag, center, knots=1):
        self.a = jnp.asarray(a_diag)
        self.c = jnp.asarray(center)
        self.num_knots = knots
        self.steps_per_knot = 1
        self.horizon_steps = knots
        self.nu = len(center)

    def clip_controls(self, x):
        return x

    def knots_to_controls(self, x):
        return x

    def trajectory_cost(self, traj):
        d = traj.ctrl[-1] - self.c
        return 0.5 * jnp.sum(self.a * d**2)


def test_estimator_matches_smoothed_quadratic_gradient():
    """Eq. (3): sum_i w_i y_i -> Sigma grad log pi~(x), pi~ = exp(-J/lambda) * N(0, Sigma).

    For a quadratic J, pi ~ N(c, lambda A^-1), so pi~ = N(c, lambda A^-1 + Sigma) and
    Sigma grad log pi~(x) = -Sigma (lambda A^-1 + Sigma)^-1 (x - c), coordinate-wise here.
    """
    from sbnc.planners.state import PlannerState

    a = np.array([2.0, 0.5, 1.0])
    c = np.array([0.3, -0.2, 0.1])
    x = jnp.array([[1.0, 0.5, -0.4]])
    lam, sigma, n = 0.5, 0.4, 200_000
    task = Quadratic(a, c)
    state = PlannerState(
        s0=None,
        params={},
        x=x,
        key=jax.random.PRNGKey(3),
        noise_level=sigma,
        iteration=0,
        best_x=x,
        best_cost=jnp.inf,
        evaluations=0,
        aux=None,
        task=task,
        backend=IdentityBackend(),
        budget=1,
    )
    x_new = MPPI(num_samples=n, noise_level=sigma, temperature=lam).step(state).x
    estimate = np.asarray(x_new - x)[0]
    var = sigma**2
    expected = -var / (lam / a + var) * (np.asarray(x)[0] - c)
    # Self-normalised importance sampling: error ~ sigma / sqrt(effective N); 200k samples
    # put it near 1e-3, so 0.01 is a tight test of the sign and the scale.
    np.testing.assert_allclose(estimate, expected, atol=0.01)
    assert np.all(np.sign(estimate) == np.sign(expected))


@pytest.mark.parametrize("name", BASELINES)
def test_every_planner_lowers_pendulum_cost(pendulum, name):
    planner = make_planner(name, "pendulum")
    result = planner.plan(pendulum, key=jax.random.PRNGKey(0), iterations=30)
    history = np.asarray(result.cost_history[0])
    assert history.shape == (30,)
    assert np.all(np.diff(history) <= 0), "best-so-far cost must never increase"
    assert history[-1] < 0.8 * history[0], (name, history[0], history[-1])
    n = planner.num_samples
    assert int(result.dynamics_evaluations[0]) == 30 * (n + 1) * pendulum.horizon_steps
    assert np.isfinite(np.asarray(result.best_x)).all()


def test_batched_plan_equals_per_state_plans(point_mass):
    planner = quick("mppi")
    s0 = two_states(point_mass)
    key = jax.random.PRNGKey(7)
    batched = planner.plan(point_mass, s0, key=key, iterations=QUICK_ITERATIONS)
    keys = jax.random.split(key, 2)
    step = jax.jit(planner.step)
    for i in range(2):
        s0_i = jax.tree.map(lambda a, i=i: a[i], s0)
        state = planner.init(point_mass, None, keys[i], s0=s0_i)
        history = []
        for _ in range(QUICK_ITERATIONS):
            state = step(state)
            history.append(float(state.best_cost))
        # vmapped and unvmapped float32 weight arithmetic differ by a rounding step,
        # which a few MPPI iterations amplify to ~1e-5.
        np.testing.assert_allclose(history, batched.cost_history[i], rtol=1e-4)
        np.testing.assert_allclose(state.best_x, batched.best_x[i], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", BASELINES)
def test_same_seed_same_result(point_mass, name):
    planner, s0 = quick(name), two_states(point_mass)
    a = planner.plan(point_mass, s0, key=jax.random.PRNGKey(4), iterations=QUICK_ITERATIONS)
    b = planner.plan(point_mass, s0, key=jax.random.PRNGKey(4), iterations=QUICK_ITERATIONS)
    c = planner.plan(point_mass, s0, key=jax.random.PRNGKey(5), iterations=QUICK_ITERATIONS)
    np.testing.assert_array_equal(a.best_x, b.best_x)
    np.testing.assert_array_equal(a.cost_history, b.cost_history)
    assert not np.array_equal(a.best_x, c.best_x)


@pytest.mark.default_xla
@pytest.mark.parametrize("name", ["dial", "sbnc"])
def test_a_plan_in_chunks_or_resumed_is_the_plan_in_one_piece(point_mass, name):
    """Snapshots carry everything: keys, DIAL's schedule, SBNC's tree and the cost history.

    The baselines carry no state of their own (``aux`` is None), DIAL's annealing reads the
    iteration count; SBNC is also checked sharded (test_sharding).
    """
    planner, s0 = quick(name), two_states(point_mass)
    kw = dict(key=jax.random.PRNGKey(4), iterations=QUICK_ITERATIONS)
    whole, snaps = planner.plan(point_mass, s0, **kw), []
    cut = planner.plan(point_mass, s0, snapshot_every=3, on_snapshot=snaps.append, **kw)
    assert [s.done for s in snaps] == [3] and snaps[0].history.shape == (2, 3)
    resumed = planner.plan(point_mass, s0, resume=snaps[0], **kw)
    for other in (cut, resumed):
        for a, b in zip(jax.tree.leaves(whole), jax.tree.leaves(other), strict=True):
            np.testing.assert_array_equal(a, b)
    # A snapshot of another plan is refused before anything runs.
    one_state = snaps[0]._replace(leaves=tuple(a[:1] for a in snaps[0].leaves))
    with pytest.raises(ValueError, match=r"array 0 is .* \(2,"):
        planner.plan(point_mass, s0, resume=one_state, **kw)
    with pytest.raises(ValueError, match="has done 4 iterations, not 1 to 3"):
        planner.plan(point_mass, s0, resume=snaps[0]._replace(done=4), **kw)
    with pytest.raises(ValueError, match="only with snapshot_every"):
        planner.plan(point_mass, s0, on_snapshot=snaps.append, **kw)


def test_warm_start_is_the_first_iterate(point_mass):
    planner = quick("ps")
    x0 = jnp.full((2, point_mass.num_knots, point_mass.nu), 0.5)
    state = planner.init(point_mass, x0[0], jax.random.PRNGKey(0))
    np.testing.assert_array_equal(state.x, x0[0])
    s0 = jax.tree.map(lambda a: jnp.stack([a, a]), point_mass.initial_state())
    result = planner.plan(
        point_mass, s0, x0, key=jax.random.PRNGKey(0), iterations=QUICK_ITERATIONS
    )
    # Iteration 1 evaluates the warm start itself, so its cost bounds the first best.
    traj = state.backend.rollout(
        point_mass, state.params, state.s0, point_mass.knots_to_controls(x0)
    )
    j0 = float(point_mass.trajectory_cost(jax.tree.map(lambda a: a[0], traj)))
    assert float(result.cost_history[0, 0]) <= j0 + 1e-5


def test_dial_schedule():
    dial = DIAL(noise_level=0.4, beta1=0.5, beta2=2.0)
    std = np.asarray(dial.noise_schedule(0.4, jnp.asarray(3.0), 10, 5))
    h = np.arange(5)
    np.testing.assert_allclose(std, 0.4 * np.exp(-3 / (0.5 * 10) - (4 - h) / (2.0 * 5)), rtol=1e-5)
    assert std[-1] > std[0]


@pytest.mark.parametrize("iterations", [10, 100])
@pytest.mark.parametrize("name", ["dial", "mbd"])
def test_schedules_anneal_over_the_iterations_asked_for(point_mass, name, iterations):
    """DIAL and MBD reach their final noise level at the last iteration of any budget T.

    Protects against annealing over a fixed schedule length: with T = 10 the old fixed
    100-step schedules ran only their 10 noisiest steps.
    """
    planner = make_planner(name, "point_mass", num_samples=4)
    state = planner.init(point_mass, None, jax.random.PRNGKey(0), iterations=iterations)
    stds = []
    for _ in range(iterations):
        stds.append(float(np.max(planner.sampling_std(state))))
        state = dataclasses.replace(state, iteration=state.iteration + 1)
    stds = np.asarray(stds)
    assert np.all(np.diff(stds) < 0), "the noise shrinks at every iteration"
    first, last = stds[0], stds[-1]
    if name == "mbd":
        sigmas = np.asarray(planner.sigmas(planner.noise_level, iterations))
        np.testing.assert_allclose([first, last], [planner.noise_level, sigmas[1]], rtol=1e-5)
    else:
        # The iteration factor exp(-i / (beta1 T)) ends at exp(-(T - 1) / T) ~ exp(-1).
        np.testing.assert_allclose(last / first, np.exp(-(iterations - 1) / iterations), rtol=1e-5)
        assert last / first < np.exp(-0.85)


def test_mbd_schedule_starts_at_noise_level():
    sig = np.asarray(MBD().sigmas(0.3, 100))
    assert sig.shape == (101,)
    np.testing.assert_allclose(sig[-1], 0.3, rtol=1e-6)
    assert np.all(np.diff(sig) > 0), "sigma_i grows with the diffusion step i"


def test_mpc_mode_runs_closed_loop(pendulum):
    planner = make_planner("mppi", "pendulum", num_samples=16)
    result = planner.mpc(pendulum, jax.random.PRNGKey(0), steps=6, iterations=3)
    assert result.states.shape == (7, pendulum.state_dim)
    assert result.controls.shape == (6, pendulum.nu)
    assert np.isfinite(float(result.episode_cost))
    expected = 6 * 3 * 17 * pendulum.horizon_steps
    assert int(result.dynamics_evaluations) == expected
    # The executed states follow from the applied knots: replay them open loop.
    replay = pendulum.knots_to_controls(result.controls)
    traj = planner.init(pendulum, None, jax.random.PRNGKey(0)).backend.rollout(
        pendulum, pendulum.nominal_params(), pendulum.initial_state(), replay[None]
    )
    np.testing.assert_allclose(
        result.states[-1],
        pendulum.state_vector(jax.tree.map(lambda a: a[0, -1], traj))[0:],
        rtol=1e-4,
        atol=1e-5,
    )


def test_mpc_hooks_observe_warm_start_and_real_model(pendulum):
    """The one closed loop: its hooks decide what is planned from and what is executed."""
    from sbnc.mpc import final_readings, run_mpc

    planner = make_planner("mppi", "pendulum", num_samples=8)
    s0 = pendulum.sample_initial_states(jax.random.PRNGKey(3), 2)
    fixed = jnp.full((2, pendulum.num_knots, pendulum.nu), 0.5)
    seen_steps = []

    def observe(t, states):
        seen_steps.append(t)
        return states

    # No planning: the warm start's first knot is applied at every step.
    episode_of = functools.partial(
        run_mpc,
        planner,
        pendulum,
        s0,
        jax.random.PRNGKey(4),
        steps=3,
        iterations=0,
        warm_start=lambda t, seen, shifted: fixed,
    )
    episode = episode_of(observe=observe)
    assert seen_steps == [0, 1, 2]
    np.testing.assert_array_equal(episode.controls, pendulum.clip_controls(fixed)[:, :3])
    assert np.all(np.asarray(episode.dynamics_evaluations) == 0)
    error, terminal = final_readings(
        pendulum,
        planner.init(pendulum, None, jax.random.PRNGKey(0)).backend,
        jax.tree.map(lambda a: jnp.broadcast_to(a, (2, *a.shape)), pendulum.nominal_params()),
        episode.final_state,
    )
    np.testing.assert_allclose(
        episode.episode_cost, np.sum(episode.stage_costs, axis=1) + terminal, rtol=1e-6
    )
    np.testing.assert_allclose(episode.final_error, error)
    # A heavier executed model moves the same controls differently.
    heavy = {k: 3.0 * v for k, v in pendulum.nominal_params().items()}
    heavy_batch = jax.tree.map(lambda a: jnp.broadcast_to(a, (2, *a.shape)), heavy)
    moved = episode_of(real_params=heavy_batch)
    assert not np.allclose(moved.states, episode.states)


def test_plan_progress_bar_changes_nothing(point_mass, capsys):
    planner = quick("mppi")
    s0, key = two_states(point_mass), jax.random.PRNGKey(8)
    quiet = planner.plan(point_mass, s0, key=key, iterations=QUICK_ITERATIONS)
    assert capsys.readouterr().err == ""
    shown = planner.plan(point_mass, s0, key=key, iterations=QUICK_ITERATIONS, progress=True)
    np.testing.assert_array_equal(quiet.cost_history, shown.cost_history)
    # The bar is advanced from inside the jitted loop, to the last iteration.
    done = rf"mppi on point_mass: 100%\|#+\| {QUICK_ITERATIONS}/{QUICK_ITERATIONS} "
    assert re.search(done, capsys.readouterr().err)
    with pytest.raises(ValueError, match="key"):
        planner.plan(point_mass, s0, iterations=QUICK_ITERATIONS)


def test_only_a_plan_with_a_bar_calls_back_to_the_host(point_mass):
    """A plan without a progress bar carries no host callback for it in its loop."""
    planner = quick("mppi")
    shapes = planner.state_shapes(point_mass, 2, QUICK_ITERATIONS, MJXBackend())
    start = jnp.zeros((), jnp.int32)

    def program(bar_id):
        steps = functools.partial(base._steps, planner, QUICK_ITERATIONS)
        return str(jax.make_jaxpr(steps)(bar_id, shapes, start))

    assert "debug_callback" not in program(None)
    assert "debug_callback" in program(jnp.ones((), jnp.int32))


@pytest.mark.parametrize(
    ("name", "fields", "needle"),
    [
        ("mppi", {"noise_level": float("nan")}, "noise_level"),
        ("mppi", {"num_samples": 0}, "num_samples must be an integer >= 1, got 0"),
        ("mppi", {"num_samples": 4.5}, "num_samples must be an integer >= 1, got 4.5"),
        ("mppi", {"num_samples": True}, "num_samples must be an integer >= 1, got True"),
        ("mppi", {"temperature": 0.0}, "temperature must be a finite number > 0, got 0.0"),
        ("mppi", {"temperature": float("nan")}, "temperature"),
        ("mppi", {"temperature": -1.0}, "temperature"),
        ("dial", {"beta1": float("nan")}, "beta1 must be a finite number > 0, got nan"),
        ("dial", {"beta2": 0.0}, "beta2"),
        ("mbd", {"beta_end": 2.0}, "beta_end"),
        ("sbnc", {"temperature": float("inf")}, "temperature"),
    ],
)
def test_planner_config_validation(name, fields, needle):
    with pytest.raises(ValueError, match=re.escape(needle)):
        make_planner(name, **fields)


def test_iterations_must_be_a_positive_integer(point_mass):
    planner = quick("mppi")
    for bad in (True, 0, 2.0):
        with pytest.raises(ValueError, match=f"iterations must be an integer >= 1, got {bad}"):
            planner.plan(point_mass, key=jax.random.PRNGKey(0), iterations=bad)
        with pytest.raises(ValueError, match="iterations"):
            planner.init(point_mass, None, jax.random.PRNGKey(0), iterations=bad)


@pytest.mark.parametrize("name", BASELINES)
def test_noise_level_batch_matches_configured_level(point_mass, name):
    planner, s0 = quick(name), two_states(point_mass)
    key = jax.random.PRNGKey(2)
    level = planner.noise_level
    swept = planner.plan(
        point_mass,
        s0,
        key=key,
        iterations=QUICK_ITERATIONS,
        noise_level_batch=jnp.array([0.05, level]),
    )
    configured = planner.plan(point_mass, s0, key=key, iterations=QUICK_ITERATIONS)
    # The traced override at the configured value is the configured planner exactly...
    np.testing.assert_array_equal(swept.best_x[1], configured.best_x[1])
    # ...and another value changes the plan from the same keys.
    assert not np.allclose(swept.best_x[0], configured.best_x[0])
