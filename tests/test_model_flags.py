"""The crane's disable flags leave its physics unchanged on both engines."""

from __future__ import annotations

import copy

import jax
import numpy as np
import pytest

from sbnc.backends import CBackend, MJXBackend
from sbnc.backends.select import rollout_costs_fn
from sbnc.infra.diagnostics import mjx
from sbnc.tasks import get_task


class _Unflagged:
    """The crane task with its model's disable flags cleared (everything else shared)."""

    def __init__(self, task):
        self._task = task
        self.mj_model = copy.copy(task.mj_model)
        self.mj_model.opt.disableflags = 0
        self.mjx_model = mjx.put_model(self.mj_model)

    def __getattr__(self, name):
        return getattr(self._task, name)


@pytest.mark.parametrize("backend", [MJXBackend(), CBackend()], ids=["mjx", "c"])
def test_crane_flags_keep_costs(backend):
    task = get_task("crane")
    assert task.mj_model.opt.disableflags != 0
    plain = _Unflagged(task)
    flagged = np.asarray(jax.block_until_ready(rollout_costs_fn(task, backend, 2, 16)()))
    unflagged = np.asarray(rollout_costs_fn(plain, backend, 2, 16)())
    assert np.isfinite(flagged).all()
    np.testing.assert_allclose(flagged, unflagged, rtol=1e-5, atol=0)
