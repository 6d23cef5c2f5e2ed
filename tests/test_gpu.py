"""GPU-only checks (skipped on a CPU-only JAX): the Warp backend and the trimmed crane."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from sbnc.backends import MJXBackend, get_backend
from sbnc.backends.select import rollout_costs_fn
from sbnc.tasks import get_task
from sbnc.tasks.crane import EulerCrane

pytestmark = pytest.mark.skipif(jax.default_backend() == "cpu", reason="needs a GPU")


def _costs(backend, task, states=2, sequences=16):
    return np.asarray(jax.block_until_ready(rollout_costs_fn(task, backend, states, sequences)()))


def test_warp_runs_twice_and_agrees_with_mjx():
    from mujoco.mjx import warp as mjx_warp

    if not mjx_warp.WARP_INSTALLED:
        pytest.skip("warp-lang is not installed")
    task = get_task("crane")
    warp = get_backend("warp")
    # Two separate jits of the cached Warp model: a model built inside the first trace
    # would leak its tracers into the second.
    first = _costs(warp, task)
    second = _costs(warp, task, states=3, sequences=8)
    assert np.isfinite(first).all() and np.isfinite(second).all()
    mjx = _costs(MJXBackend(), task)
    rel = float(np.median(np.abs(first - mjx) / np.abs(mjx)))
    # For these rollouts the C engine (and Warp's CPU kernels) differ from MJX by a median of
    # about 7%: implicitfast across the crane's two trees. Warp is held to that order.
    assert rel < 0.1, rel


def test_warp_returns_the_velocities_it_simulates():
    from mujoco.mjx import warp as mjx_warp

    if not mjx_warp.WARP_INSTALLED:
        pytest.skip("warp-lang is not installed")
    # Under Euler, MJX and Warp integrate the same equations: the states agree to float32.
    task = EulerCrane()
    controls = 0.3 * jax.random.normal(jax.random.PRNGKey(0), (8, 40, task.nu))

    def roll(backend):
        fn = jax.jit(lambda u: backend.rollout(task, {}, task.initial_state(), u))
        return jax.block_until_ready(fn(controls))

    ref, warp = roll(MJXBackend()), roll(get_backend("warp"))
    np.testing.assert_allclose(warp.qpos, ref.qpos, atol=1e-3)
    np.testing.assert_allclose(warp.qvel, ref.qvel, atol=1e-2)


def test_trimmed_crane_matches_plain_on_gpu():
    from test_model_flags import _Unflagged

    task = get_task("crane")
    flagged = _costs(MJXBackend(), task, 4, 64)
    plain = _costs(MJXBackend(), _Unflagged(task), 4, 64)
    np.testing.assert_allclose(flagged, plain, rtol=1e-5, atol=0)
