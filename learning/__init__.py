"""learning: the learned state-to-plan prior pi_LM and its self-play training (PyTorch).

Warm-start any planner from a trained prior::

    from learning import load_prior, warm_start

    prior = load_prior("checkpoints/crane_prior.pt", task)
    result = planner.plan(task, s0, warm_start(prior, task, s0), key, iterations)

A prior conditioned on the model (``sbnc selfplay --conditioned``) also reads the
parameters of the model each state is planned under, ``warm_start(prior, task, s0,
params)``; without ``params`` it reads f_sim's.

Names are imported on first use, so importing ``learning`` loads neither PyTorch nor JAX
and changes no global state.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    "Prior": "learning.prior",
    "PriorNet": "learning.prior",
    "warm_start": "learning.prior",
    "CheckpointError": "learning.checkpoint",
    "CheckpointMismatchError": "learning.checkpoint",
    "load_prior": "learning.checkpoint",
    "read_checkpoint": "learning.checkpoint",
    "Dataset": "learning.dataset",
    "load_dataset": "learning.dataset",
    "save_dataset": "learning.dataset",
    "plan_states": "learning.dataset",
    "fit": "learning.train",
    "PRESETS": "learning.config",
    "SelfPlayConfig": "learning.config",
    "preset": "learning.config",
    "SelfPlay": "learning.selfplay",
    "run_selfplay": "learning.selfplay",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'learning' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
