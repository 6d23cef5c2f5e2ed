"""A prior conditioned on the model: parameter vectors, inputs, training, checkpoints."""

from __future__ import annotations

import dataclasses
import shlex
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from learning import Prior, load_dataset, load_prior, preset, warm_start
from learning.checkpoint import make_checkpoint, read_checkpoint, save_checkpoint
from learning.heldout import input_statistics
from learning.prior import prior_inputs, state_statistics
from learning.train import fit, make_optimizer
from sbnc.tasks import get_task
from sbnc.tasks.crane import WIDE_RANDOMIZATION


@pytest.fixture(scope="module")
def pendulum():
    return get_task("pendulum")


def draws(task, num, seed=0, ranges=None):
    keys = jax.random.split(jax.random.PRNGKey(seed), num)
    return jax.vmap(lambda k: task.randomize_params(k, ranges))(keys)


def test_param_vector_flattens_the_randomised_fields_in_order():
    crane = get_task("crane")
    nominal = crane.nominal_params()
    vector = np.asarray(crane.param_vector(nominal))
    assert vector.shape == (crane.param_dim,) and vector.dtype == np.float32
    expected = np.concatenate([np.ravel(nominal[name]) for name in crane.randomized_fields])
    np.testing.assert_array_equal(vector, expected)
    drawn = draws(crane, 64, ranges=WIDE_RANDOMIZATION)
    vectors = np.asarray(jax.vmap(crane.param_vector)(drawn))
    # The wide ranges vary mass (and inertia), kp (gain and bias), kv, the cable's
    # damping, the hoist's force and the joints' damping; everything else stays nominal.
    varied = np.ptp(vectors, axis=0) > 0
    assert 0 < varied.sum() < crane.param_dim
    np.testing.assert_array_equal(vectors[:, ~varied], np.tile(vector[~varied], (64, 1)))


def test_a_conditioned_zero_prior_is_the_nominal_plan_whatever_the_model(pendulum):
    prior = Prior.zero(pendulum, (8,), seed=0, conditioned=True)
    assert prior.param_dim == pendulum.param_dim == 3
    s0 = pendulum.sample_initial_states(jax.random.PRNGKey(1), 5)
    x0 = warm_start(prior, pendulum, s0, draws(pendulum, 5))
    nominal = np.broadcast_to(np.asarray(pendulum.nominal_controls()), (5, 10, 1))
    np.testing.assert_array_equal(np.asarray(x0), nominal)
    # No models given: f_sim's, for every state.
    np.testing.assert_array_equal(np.asarray(warm_start(prior, pendulum, s0)), nominal)


def test_the_prior_refuses_parameters_it_does_not_read_and_wants_those_it_does(pendulum):
    states = pendulum.state_vector(pendulum.sample_initial_states(jax.random.PRNGKey(0), 3))
    plain = Prior.zero(pendulum, (8,))
    conditioned = Prior.zero(pendulum, (8,), conditioned=True)
    with pytest.raises(ValueError, match="takes no parameter vectors"):
        plain(states, jnp.zeros((3, 2)))
    with pytest.raises(ValueError, match="pass its parameter vectors"):
        conditioned(states)
    with pytest.raises(ValueError, match=r"\(3, 3\), got \(3, 5\)"):
        conditioned(states, jnp.zeros((3, 5)))
    # A prior of the state alone gives the same warm start under any model.
    s0 = pendulum.sample_initial_states(jax.random.PRNGKey(0), 3)
    np.testing.assert_array_equal(
        np.asarray(warm_start(plain, pendulum, s0, draws(pendulum, 3))),
        np.asarray(warm_start(plain, pendulum, s0)),
    )


def test_a_conditioned_prior_learns_what_the_state_alone_cannot(pendulum):
    # Plans that depend on the model's damping only: the state cannot predict them.
    rng = np.random.default_rng(0)
    n = 256
    states = rng.normal(size=(n, 2)).astype(np.float32)
    params = np.asarray(jax.vmap(pendulum.param_vector)(draws(pendulum, n)))
    damping = params[:, 0] / params[:, 0].mean()
    plans = np.repeat((0.4 * (damping - 1.0))[:, None, None], 10, axis=1).astype(np.float32)
    losses = {}
    for conditioned in (False, True):
        inputs = prior_inputs(states, params if conditioned else None)
        stats = state_statistics(inputs)
        prior = Prior.zero(pendulum, (32,), seed=0, state_stats=stats, conditioned=conditioned)
        result = fit(
            prior.net,
            make_optimizer(prior.net, 1e-2),
            (inputs[:200], plans[:200]),
            (inputs[200:], plans[200:]),
            torch.Generator().manual_seed(0),
            max_epochs=60,
            batch_size=32,
        )
        losses[conditioned] = result.best_val_loss
    assert losses[True] < 0.1 * losses[False]


def test_inputs_the_ranges_never_vary_are_ignored_through_training():
    crane = get_task("crane")
    config = preset("quick", conditioned=True, seed=0)
    (mean, std), fixed = input_statistics(config, crane)
    assert fixed.shape == mean.shape == (crane.state_dim + crane.param_dim,)
    assert not fixed[: crane.state_dim].any()  # states are never ignored
    params = np.asarray(jax.vmap(crane.param_vector)(draws(crane, 64, ranges=config.randomization)))
    varied = np.ptp(params, axis=0) > 0
    np.testing.assert_array_equal(fixed[crane.state_dim :], ~varied)

    prior = Prior.zero(crane, (16,), seed=0, state_stats=(mean, std), conditioned=True)
    prior.net.ignore_inputs(fixed)
    s0 = crane.sample_initial_states(jax.random.PRNGKey(2), 64)
    inputs = prior_inputs(np.asarray(crane.state_vector(s0)), params)
    targets = np.random.default_rng(1).uniform(0.0, 0.5, (64, crane.num_knots, crane.nu))
    fit(
        prior.net,
        make_optimizer(prior.net, 1e-2),
        (inputs[:48], targets[:48].astype(np.float32)),
        (inputs[48:], targets[48:].astype(np.float32)),
        torch.Generator().manual_seed(0),
        max_epochs=5,
        batch_size=16,
    )
    weight = prior.net.layers[0].weight.detach().numpy()
    assert np.all(weight[:, fixed] == 0) and np.all(weight[:, ~fixed].any(axis=0))
    # A model out of the ranges (the wide kv, cable damping, hoist force) changes the plan
    # only through what the prior has seen vary.
    wide = np.asarray(jax.vmap(crane.param_vector)(draws(crane, 64, 5, WIDE_RANDOMIZATION)))
    clipped = np.where(fixed[crane.state_dim :], params[0], wide)
    states = crane.state_vector(s0)
    np.testing.assert_array_equal(
        np.asarray(prior(states, jnp.asarray(wide))),
        np.asarray(prior(states, jnp.asarray(clipped))),
    )


def test_a_conditioned_checkpoint_round_trips_and_an_old_one_still_loads(pendulum, tmp_path):
    rng = np.random.default_rng(0)
    stats = (rng.normal(size=5).astype(np.float32), rng.uniform(0.5, 2, 5).astype(np.float32))
    prior = Prior.zero(pendulum, (8,), seed=2, state_stats=stats, conditioned=True)
    with torch.no_grad():
        prior.net.layers[-1].weight.normal_(generator=torch.Generator().manual_seed(0))
    path = tmp_path / "conditioned.pt"
    save_checkpoint(path, make_checkpoint(prior, 1))
    assert read_checkpoint(path)["param_dim"] == 3
    loaded = load_prior(path, pendulum)
    states = jnp.asarray(rng.normal(size=(6, 2)), jnp.float32)
    params = jnp.asarray(np.asarray(jax.vmap(pendulum.param_vector)(draws(pendulum, 6))))
    np.testing.assert_array_equal(
        np.asarray(loaded(states, params)), np.asarray(prior(states, params))
    )

    # A checkpoint from before priors could be conditioned has no param_dim field.
    old = make_checkpoint(Prior.zero(pendulum, (8,), seed=2), 1)
    del old["param_dim"]
    save_checkpoint(tmp_path / "old.pt", old)
    assert load_prior(tmp_path / "old.pt", pendulum).param_dim == 0
    assert load_prior("checkpoints/crane_prior.pt", get_task("crane")).param_dim == 0

    bad = make_checkpoint(prior, 1) | {"param_dim": -1}
    save_checkpoint(tmp_path / "bad.pt", bad)
    with pytest.raises(ValueError, match="invalid 'param_dim' field"):
        load_prior(tmp_path / "bad.pt", pendulum)


def test_a_conditioned_prior_needs_randomised_selfplay():
    with pytest.raises(ValueError, match="needs randomised self-play"):
        preset("paper", conditioned=True)
    assert preset("paper", conditioned=True, randomize=True).conditioned


def test_a_dataset_written_before_models_were_recorded_is_refused_plainly(tmp_path):
    path = tmp_path / "dataset_001.npz"
    n = 4
    np.savez(
        path,
        states=np.zeros((n, 2), np.float32),
        plans=np.zeros((n, 10, 1), np.float32),
        costs=np.zeros(n, np.float32),
        cost_history=np.zeros((n, 3), np.float32),
        val_mask=np.array([True, False, False, False]),
        meta=np.array("{}"),
    )
    with pytest.raises(ValueError, match="written by an earlier sbnc") as err:
        load_dataset(path)
    assert "\n" not in str(err.value)
    np.savez(path, states=np.zeros((n, 2), np.float32))
    with pytest.raises(
        ValueError, match="lacks plans, costs, cost_history, val_mask, params, meta"
    ):
        load_dataset(path)


def test_resuming_a_run_stored_before_a_config_field_existed_reads_its_default(tmp_path):
    from learning.run_files import check_resumable

    config = preset("quick", task="pendulum")
    stored = config.to_dict()
    del stored["conditioned"]
    pendulum = get_task("pendulum")
    checkpoint = make_checkpoint(Prior.zero(pendulum, config.hidden), 0, config=stored)
    check_resumable(checkpoint, tmp_path / "latest.pt", pendulum, config)
    with pytest.raises(ValueError, match="conditioned False \\(checkpoint\\) vs True"):
        check_resumable(
            checkpoint,
            tmp_path / "latest.pt",
            pendulum,
            dataclasses.replace(config, conditioned=True),
        )


def test_the_shipped_conditioned_prior_plans_for_the_model_it_is_given():
    crane = get_task("crane")
    prior = load_prior("checkpoints/crane_prior_conditioned.pt", crane)
    checkpoint = read_checkpoint("checkpoints/crane_prior_conditioned.pt")
    assert prior.param_dim == crane.param_dim
    # Its provenance, as checkpoints/README.md says: the README's two commands for it (the
    # self-play run, then the refit on its datasets), which reproduce the stored
    # configuration field for field.
    from learning.refit import refit_provenance, with_training
    from sbnc_cli import build_parser
    from sbnc_cli.refit import training_overrides
    from sbnc_cli.selfplay import COMMAND as SELFPLAY

    readme = Path(__file__).resolve().parents[1] / "README.md"
    commands = [
        build_parser().parse_args(shlex.split(line, comments=True)[1:])
        for line in readme.read_text().splitlines()
        # The shipped prior's commands, not the usage line's placeholders.
        if line.startswith(("sbnc selfplay ", "sbnc refit ")) and "|" not in line
    ]
    (refit,) = (
        c
        for c in commands
        if c.command == "refit" and str(c.out) == "checkpoints/crane_prior_conditioned.pt"
    )
    runs = {str(c.out): c for c in commands if c.command == "selfplay"}
    selfplay, added = runs[str(refit.run)], [runs[str(r)] for r in refit.with_run]
    config = with_training(SELFPLAY.config(selfplay), training_overrides(refit))
    assert checkpoint["config"] == refit_provenance(config, refit.run, refit.seed, refit.with_run)
    # The refit read every dataset the README's runs write.
    assert checkpoint["iteration"] == selfplay.iterations + sum(a.iterations for a in added)
    assert selfplay.iterations == 13
    assert checkpoint["hidden"] == [512, 512, 512]
    s0 = crane.sample_initial_states(jax.random.PRNGKey(3), 8)
    light, heavy = (
        warm_start(
            prior,
            crane,
            s0,
            draws(crane, 8, ranges=dataclasses.replace(WIDE_RANDOMIZATION, payload_mass=(m, m))),
        )
        for m in (0.3, 2.8)
    )
    x0 = np.asarray(warm_start(prior, crane, s0))
    assert np.isfinite(x0).all() and not np.array_equal(np.asarray(light), np.asarray(heavy))
    # Its plans stay within the control bounds whatever the model.
    lo, hi = np.asarray(crane.u_min), np.asarray(crane.u_max)
    assert np.all((np.asarray(heavy) >= lo) & (np.asarray(heavy) <= hi))
