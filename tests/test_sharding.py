"""Scale-out: batched planning sharded over devices, and data-parallel training of the prior.

The multi-device cases run in a fresh interpreter with four forced CPU devices, since
XLA reads ``--xla_force_host_platform_device_count`` only when JAX starts. Each child
compares sharded plans (every device, a batch of 6 that does not divide by 4) with
unsharded ones (``devices=jax.devices()[:1]``), asserts, and prints a JSON summary of
what it saw for the parent to check. MJX runs only on the pendulum (see test_backends).

Sharding must not change a plan: every state keeps its key and runs the same program, so
every array of the result is bit-for-bit the unsharded one, except that costs may differ
in rounding (XLA compiles their reductions for the shard's batch size; MPPI's best cost on
the C backend differs by an ulp).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from learning.prior import Prior
from learning.train import data_parallel_size, fit, make_optimizer
from sbnc.tasks import get_task

FORCED = "--xla_force_host_platform_device_count=4"

# Shared by the children: the comparison of a sharded plan with an unsharded one.
COMPARE = """
import json
import jax
import numpy as np
from jax.sharding import PartitionSpec
from sbnc.planners import make_planner
from sbnc.tasks import get_task

assert len(jax.devices()) == 4, jax.devices()

def compare(planner, task, backend, batch, rtol):
    s0 = task.sample_initial_states(jax.random.PRNGKey(1), batch)
    key = jax.random.PRNGKey(3)
    sharded = planner.plan(task, s0, key=key, iterations=3, backend=backend)
    single = planner.plan(task, s0, key=key, iterations=3, backend=backend,
                          devices=jax.devices()[:1])
    leaves_a, tree_a = jax.tree_util.tree_flatten_with_path(sharded)
    leaves_b, tree_b = jax.tree.flatten(single)
    assert tree_a == tree_b
    inexact = []  # the leaves that are close but not bit-for-bit equal
    for (path, a), b in zip(leaves_a, leaves_b, strict=True):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.shape[:1] in ((batch,), ()), (a.shape, b.shape)
        np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol)
        if not np.array_equal(a, b):
            inexact.append(jax.tree_util.keystr(path))
    assert np.isfinite(np.asarray(single.cost)).all()
    assert len(single.cost.sharding.device_set) == 1
    return sharded, inexact

def split_over_four(result, batch):
    # Every batched array, final included, holds a quarter of the batch on each device.
    for leaf in jax.tree.leaves(result._replace(iterations=None)):
        assert leaf.sharding.spec == PartitionSpec("batch"), leaf.sharding
        shards = leaf.addressable_shards
        assert sorted(s.device.id for s in shards) == [0, 1, 2, 3]
        assert all(s.data.shape[0] == batch // 4 for s in shards)
"""


def assert_only_costs_round_differently(inexact: dict[str, list[str]]) -> None:
    """Every leaf a sharded plan does not reproduce bit for bit is a cost (module docstring).

    Protects the claim that a state's plan does not depend on the device count: plans,
    keys, trees and counters must be identical, not merely within the tolerance.
    """
    for planner, leaves in inexact.items():
        assert all("cost" in leaf.rsplit(".", 1)[-1] for leaf in leaves), (planner, leaves)


def run_forced(code: str, timeout: float) -> dict:
    """Run ``COMPARE + code`` under four forced CPU devices; its last stdout line as JSON."""
    out = subprocess.run(
        [sys.executable, "-c", COMPARE + textwrap.dedent(code)],
        env={**os.environ, "XLA_FLAGS": FORCED},
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert out.returncode == 0, out.stderr[-4000:]
    print(out.stdout)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_sharded_plans_equal_unsharded_on_the_c_backend():
    """Sharded plans are the unsharded ones (costs up to rounding) on the C backend.

    Protects per-state determinism under sharding, the callback's bulk call (all states
    at once, not a shard at a time) and self-play chunks that do not divide the devices.
    """
    seen = run_forced(
        """
        import os
        from learning.dataset import plan_states
        from sbnc.backends import CBackend
        from sbnc.backends import c as c_backend

        worlds = []
        host_rollout = c_backend._host_rollout
        def counting(model, names, threads, qpos, *rest):
            worlds.append(int(np.prod(np.shape(qpos)[:-1])))
            return host_rollout(model, names, threads, qpos, *rest)
        c_backend._host_rollout = counting

        task, backend = get_task("point_mass"), CBackend()
        summary = {"xla_flags": os.environ["XLA_FLAGS"]}
        for name in ("mppi", "sbnc"):
            planner = make_planner(name, "point_mass", num_samples=8)
            result, summary[name] = compare(planner, task, backend, 6, 1e-5)
            # 6 states do not split over 4 devices: planned as 8, trimmed, replicated.
            assert result.cost.sharding.spec == PartitionSpec()
            assert len(result.cost.sharding.device_set) == 4
            worlds.clear()
            result, _ = compare(planner, task, backend, 8, 1e-5)
            split_over_four(result, 8)
            # Sharded or not, the callback gets all 8 states at once, not 2 per shard.
            summary[f"{name}_callback_worlds"] = sorted(set(worlds))

        # Chunked, and resumed from its first snapshot, over the four devices (6 states
        # planned as 8), a plan is the one run in one piece.
        planner = make_planner("sbnc", "point_mass", num_samples=8)
        s0 = task.sample_initial_states(jax.random.PRNGKey(1), 6)
        kw = dict(key=jax.random.PRNGKey(3), iterations=3, backend=backend)
        whole, snaps = planner.plan(task, s0, **kw), []
        cut = planner.plan(task, s0, snapshot_every=1, on_snapshot=snaps.append, **kw)
        resumed = planner.plan(task, s0, resume=snaps[0], **kw)
        for other in (cut, resumed):
            pairs = zip(*(jax.tree.leaves(r._replace(iterations=None)) for r in (whole, other)))
            assert all(np.array_equal(a, b) for a, b in pairs)
        summary["snapshot_rows"] = [s.history.shape[0] for s in snaps]

        # Self-play chunks of 5 states (not a multiple of 4) shard through plan.
        s0 = task.sample_initial_states(jax.random.PRNGKey(2), 7)
        planner = make_planner("mppi", "point_mass", num_samples=8)
        args = (planner, task, None, s0, jax.random.PRNGKey(4), 3, 5)
        sharded = plan_states(*args, backend=backend)
        single = plan_states(*args, backend=backend, devices=jax.devices()[:1])
        for a, b in zip(sharded, single, strict=True):
            assert a.shape[0] == 7
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
        print(json.dumps(summary))
    """,
        timeout=240,
    )
    # Importing the package left the flags as they were (and JAX saw four devices).
    assert seen["xla_flags"] == FORCED
    assert seen["mppi_callback_worlds"] == seen["sbnc_callback_worlds"] == [8]
    assert seen["snapshot_rows"] == [8, 8], "a snapshot holds the padded batch it resumes"
    assert set(seen) == {
        "xla_flags",
        "snapshot_rows",
        "mppi",
        "sbnc",
        "mppi_callback_worlds",
        "sbnc_callback_worlds",
    }
    assert_only_costs_round_differently({name: seen[name] for name in ("mppi", "sbnc")})


def test_sharded_plans_equal_unsharded_on_mjx():
    """Sharded MJX plans are the unsharded ones (costs up to rounding): per-state determinism."""
    seen = run_forced(
        """
        from sbnc.backends import MJXBackend

        # SBNC only: its state (the tree) is the richest pytree to shard, and MPPI's
        # sharding is the same mechanism, checked on the C backend above.
        task, summary = get_task("pendulum"), {}
        planner = make_planner("sbnc", "pendulum", num_samples=8)
        result, summary["sbnc"] = compare(planner, task, MJXBackend(), 6, 1e-5)
        assert len(result.cost.sharding.device_set) == 4
        print(json.dumps(summary))
    """,
        timeout=300,
    )
    assert set(seen) == {"sbnc"}
    assert_only_costs_round_differently(seen)


def regression_data(task, rng, num):
    """States and plans the prior can learn (a smooth function of the state)."""
    states = rng.normal(size=(num, task.state_dim)).astype(np.float32)
    mixing = np.random.default_rng(7).normal(size=(task.state_dim, task.num_knots * task.nu))
    plans = np.tanh(states @ mixing).reshape(num, task.num_knots, task.nu)
    return states, plans.astype(np.float32)


def train_prior(task, train, val, **kwargs):
    prior = Prior.zero(task, (16, 16), seed=3)
    optimizer = make_optimizer(prior.net, 1e-2)
    generator = torch.Generator().manual_seed(5)
    epochs = []
    result = fit(
        prior.net,
        optimizer,
        train,
        val,
        generator,
        max_epochs=4,
        batch_size=16,
        patience=10,
        on_epoch=lambda *losses: epochs.append(losses),
        **kwargs,
    )
    return prior.net, optimizer, generator, result, epochs


def test_two_process_ddp_trains_like_one_process():
    task, rng = get_task("pendulum"), np.random.default_rng(0)
    # 45 samples in minibatches of 16: the last one (13) splits unevenly, 7 and 6.
    train, val = regression_data(task, rng, 45), regression_data(task, rng, 12)
    net, opt, gen, result, epochs = train_prior(task, train, val)
    ddp_net, ddp_opt, ddp_gen, ddp_result, ddp_epochs = train_prior(
        task, train, val, world_size=2, backend="gloo"
    )

    assert result.best_epoch == 4, result  # the kept weights are trained ones
    initial = Prior.zero(task, (16, 16), seed=3).net.state_dict()
    assert any(not torch.equal(initial[k], v) for k, v in net.state_dict().items())
    for name, value in net.state_dict().items():
        torch.testing.assert_close(ddp_net.state_dict()[name], value, rtol=1e-5, atol=1e-6)
    for i, state in opt.state_dict()["state"].items():
        for field, value in state.items():
            torch.testing.assert_close(
                ddp_opt.state_dict()["state"][i][field], value, rtol=1e-5, atol=1e-7
            )
    assert torch.equal(ddp_gen.get_state(), gen.get_state())
    assert (ddp_result.best_epoch, ddp_result.epochs) == (result.best_epoch, result.epochs)
    np.testing.assert_allclose(ddp_result[:3], result[:3], rtol=1e-5)
    np.testing.assert_allclose(ddp_epochs, epochs, rtol=1e-5)


@pytest.mark.parametrize(
    ("gpus", "device", "enabled", "expected"),
    [
        (4, "cuda", True, 4),
        (4, "cuda", False, 1),
        (4, "cpu", True, 1),
        (1, "cuda", True, 1),
    ],
)
def test_ddp_is_used_only_with_several_gpus_and_the_flag(
    monkeypatch, gpus, device, enabled, expected
):
    monkeypatch.setattr(torch.cuda, "device_count", lambda: gpus)
    assert data_parallel_size(torch.device(device), enabled) == expected
