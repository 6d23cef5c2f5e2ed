"""Argument checks of the Python API: one clear ``ValueError`` naming the argument.

Each check raises ``ValueError("NAME must be ALLOWED, got VALUE")``. A bool is no integer
and no number here (``iterations=True`` is refused), and NaN fails every comparison, so it
is refused wherever a range is asked for.
"""

from __future__ import annotations

import math
import numbers
from typing import Any


def _real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def check_int(name: str, value: Any, minimum: int) -> None:
    """Require an integer ``>= minimum`` (bools and integral floats are refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def check_positive(name: str, value: Any) -> None:
    """Require a finite number ``> 0``."""
    if not (_real(value) and 0 < value < math.inf):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def check_nonnegative(name: str, value: Any) -> None:
    """Require a finite number ``>= 0``."""
    if not (_real(value) and 0 <= value < math.inf):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


def check_interval(name: str, value: Any, low: float, high: float) -> None:
    """Require a number in the closed interval ``[low, high]``."""
    if not (_real(value) and low <= value <= high):
        raise ValueError(f"{name} must be a number in [{low:g}, {high:g}], got {value!r}")


def check_scale_pair(name: str, value: Any) -> None:
    """Require a pair of finite numbers ``> 0`` (e.g. an SBNC action's two scales)."""
    if not (
        isinstance(value, tuple | list)
        and len(value) == 2
        and all(_real(a) and 0 < a < math.inf for a in value)
    ):
        raise ValueError(f"{name} must be a pair of finite numbers > 0, got {value!r}")


def _shape(name: str, value: Any, want: tuple[int, ...], hint: str = "") -> None:
    shape = tuple(getattr(value, "shape", ()))
    if shape != want:
        raise ValueError(f"{name} must have shape {want}, got {shape}{hint}")


def _finite(name: str, value: Any) -> None:
    import jax
    import numpy as np

    if isinstance(value, jax.core.Tracer):  # traced: no values to look at
        return
    bad = int(np.size(value) - np.isfinite(np.asarray(value)).sum())
    if bad:
        raise ValueError(f"{name} must be finite, got {bad} non-finite values")


def state_batch_size(task: Any, s0_batch: Any) -> int:
    """B of a batch of initial states, after checking it is one (a ``SimState`` of (B, nq)).

    Raises:
        ValueError: for anything else, e.g. an unbatched state, with how to batch it.
    """
    qpos = getattr(s0_batch, "qpos", None)
    if qpos is None or not hasattr(s0_batch, "qvel"):
        raise ValueError(f"s0_batch must be a SimState batch, got {type(s0_batch).__name__}")
    if getattr(qpos, "ndim", 0) != 2:
        raise ValueError(
            f"s0_batch must have a leading batch axis: qpos of shape (B, {task.mj_model.nq}), "
            f"got {tuple(getattr(qpos, 'shape', ()))}; batch one state with "
            "jax.tree.map(lambda a: a[None], s0)"
        )
    return int(qpos.shape[0])


def check_plan_inputs(
    task: Any, s0_batch: Any, x0_batch: Any, key: Any, keys: Any, noise_level_batch: Any
) -> None:
    """Check ``plan``'s batch arguments against the task and each other (see ``Planner.plan``).

    Raises:
        ValueError: naming the argument, its shape or values, and what is allowed.
    """
    if key is not None and keys is not None:
        raise ValueError("pass key= (split per state) or keys= (one per state), not both")
    nq, nv = task.mj_model.nq, task.mj_model.nv
    batch, qpos = state_batch_size(task, s0_batch), s0_batch.qpos
    _shape("s0_batch.qpos", qpos, (batch, nq))
    _shape("s0_batch.qvel", s0_batch.qvel, (batch, nv))
    _shape("x0_batch", x0_batch, (batch, task.num_knots, task.nu), " (B, K, m)")
    _shape("noise_level_batch", noise_level_batch, (batch,))
    if keys is not None and len(getattr(keys, "shape", ())) and keys.shape[0] != batch:
        raise ValueError(f"keys must hold one key per state ({batch}), got {keys.shape[0]}")
    for name, value in (
        ("s0_batch.qpos", qpos),
        ("s0_batch.qvel", s0_batch.qvel),
        ("x0_batch", x0_batch),
        ("noise_level_batch", noise_level_batch),
    ):
        _finite(name, value)


def check_run_inputs(task: Any, s0: Any, x0: Any) -> None:
    """Check one run's initial state and iterate (``init``, ``mpc``): shapes and values.

    Under ``jax.vmap`` or ``jit`` only the per-run shapes are checked (a traced array has no
    values to look at).

    Raises:
        ValueError: naming the argument, its shape or values, and what is allowed.
    """
    if x0 is not None:
        _shape("x0", x0, (task.num_knots, task.nu), " (K, m)")
        _finite("x0", x0)
    if s0 is not None:
        if not hasattr(s0, "qpos") or not hasattr(s0, "qvel"):
            raise ValueError(f"s0 must be a SimState, got {type(s0).__name__}")
        _shape("s0.qpos", s0.qpos, (task.mj_model.nq,))
        _shape("s0.qvel", s0.qvel, (task.mj_model.nv,))
        _finite("s0.qpos", s0.qpos)
        _finite("s0.qvel", s0.qvel)
