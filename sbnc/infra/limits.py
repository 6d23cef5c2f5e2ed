"""Sizes against the machine: refuse a run up front when it cannot fit, with one line.

A command asks :func:`check_plan_size` (and :func:`check_bytes` for its own arrays)
before it computes anything, so a run that would need more memory than the machine has,
or more simulation steps than the planners' int32 counter holds, fails in a second
with a message naming the size asked for, not after minutes of compute with a numpy
``MemoryError``, an XLA ``RESOURCE_EXHAUSTED`` or a silently wrapped counter.

The estimates count the arrays a run holds at its peak, calibrated against measured
peak memory on both engines and given a margin (:data:`MARGIN`), so a run that is refused
would have met the out-of-memory killer; one that passes may still run out of memory
next to other programs, which the command line reports in one line too.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sbnc.infra.argtypes import INT32_MAX

FLOAT = 4
"""Bytes of a float32 (every planner array)."""
PY_FLOAT = 32
"""Bytes of a Python float in a list (24 for the object, 8 for the list's pointer): result
files are built from ``tolist()``."""


class SizeError(ValueError):
    """A requested size that this machine cannot run (a ``ValueError``: bad input)."""


def gib(n: float) -> str:
    """``n`` bytes, readably (``12.3 GiB``)."""
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{int(n)} B"


def _cgroup_limit() -> int | None:
    """The memory limit of this process's cgroup (v2 or v1), if it sets one."""
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(path).read_text().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < 2**60:
            return int(text)
    return None


def host_memory() -> int | None:
    """Physical memory of the host (bytes), capped by a cgroup limit; None if unknown."""
    try:
        total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        total = None
    limit = _cgroup_limit()
    if total is None or total <= 0:
        return limit
    return total if limit is None else min(total, limit)


def device_memory() -> tuple[int, str] | None:
    """(bytes, name) of the default JAX accelerator's memory, or None on the CPU."""
    import jax

    if jax.default_backend() == "cpu":
        return None
    try:
        device = jax.local_devices()[0]
        stats = device.memory_stats() or {}
    except Exception:  # a backend without memory statistics
        return None
    limit = stats.get("bytes_limit")
    return (int(limit), device.device_kind) if limit else None


@dataclass(frozen=True)
class Footprint:
    """A lower bound on the memory a run needs: bytes, and what they hold (for messages)."""

    bytes: int
    what: str

    def __add__(self, other: Footprint) -> Footprint:
        return Footprint(self.bytes + other.bytes, f"{self.what} + {other.what}")


def check_bytes(request: str, need: Footprint) -> None:
    """Raise :class:`SizeError` if ``need`` exceeds the host's (or accelerator's) memory.

    Args:
        request: the flags asked for, for the message (e.g. ``"--samples 100000000"``).
        need: the lower bound on the run's memory, compared with :func:`host_memory` and,
            when JAX has an accelerator, its memory as well.
    """
    limits = []
    host = host_memory()
    if host is not None:
        limits.append((host, "memory on this machine"))
    device = device_memory()
    if device is not None:
        limits.append((device[0], f"memory on the {device[1]}"))
    for limit, where in limits:
        if need.bytes > limit:
            raise SizeError(
                f"{request} needs at least {gib(need.bytes)} of memory ({need.what}), "
                f"more than the {gib(limit)} of {where}; ask for less"
            )


def check_counter(request: str, steps: int, what: str) -> None:
    """Raise :class:`SizeError` if ``steps`` simulation steps overflow the int32 counter."""
    if steps > INT32_MAX:
        raise SizeError(
            f"{request} asks for {steps:.3g} simulation steps per run ({what}), more than "
            f"the planners' int32 dynamics-evaluation counter holds ({INT32_MAX}); ask for less"
        )


MARGIN = 1.25
"""Factor on every estimate: the measured peaks (docs/results.md) stay below it."""
STEP_SLACK = 24
"""Float32 values per simulated step besides the trajectory itself (the per-step costs,
masks and slices XLA materialises), calibrated against measured peaks."""


def _floats_per_step(task: Any, backend: str) -> int:
    """Float32-equivalent values one simulated step holds at the peak of an iteration.

    MJX keeps each step's qpos, qvel, sensors and controls (and the controls' copy), and
    each sequence's ``mjx.Data`` (counted per rollout in :func:`plan_footprint`). The
    C engine also holds MuJoCo's float64 buffers (full physics state, sensors and
    controls, each two float32 wide) and the float32 trajectory twice (the host result
    and JAX's copy of it).
    """
    model = task.mj_model
    trajectory = model.nq + model.nv + model.nsensordata
    if backend == "mjx":
        return trajectory + 2 * task.nu + STEP_SLACK
    import mujoco

    state = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS.value)
    host = 2 * (state + model.nsensordata + task.nu)
    return host + 2 * trajectory + 2 * task.nu + STEP_SLACK


def _leaves(task: Any) -> list:
    """The arrays of the task's default ``mjx.Data``."""
    import jax

    from sbnc.infra.diagnostics import mjx

    return jax.tree.leaves(mjx.make_data(task.mjx_model))


def plan_footprint(
    task: Any, planner: Any, batch: int, iterations: int, backend: str | None = None
) -> Footprint:
    """The memory one jitted ``plan`` call of ``batch`` states needs, with :data:`MARGIN`.

    Per iteration every state rolls out N + 1 sequences (the iterate and N perturbed
    ones) over the horizon H; the scan keeps each state's best cost after every
    iteration; SBNC's tree has room for the whole budget (one node per iteration, or one
    per action under batched expansion), each holding a plan.

    Args:
        task: the task.
        planner: the planner (its ``num_samples`` and, for SBNC, its tree options).
        batch: states planned in one call.
        iterations: SBPC iterations per plan.
        backend: the rollout engine's name; anything but ``"mjx"`` (the JAX
            implementation, on any device) counts the C engine's host buffers, the larger,
            and so does None (``auto``, not yet chosen).
    """
    rollouts = planner.num_samples + 1
    horizon = task.horizon_steps
    floats_per_step = _floats_per_step(task, "mjx" if backend == "mjx" else "c")
    knots = task.num_knots * task.nu
    per_rollout = horizon * floats_per_step
    if backend == "mjx":
        # Each sequence's mjx.Data, the scan's carry, held as input and output of a step.
        per_rollout += 2 * sum(leaf.size for leaf in _leaves(task))
    trajectories = batch * rollouts * per_rollout * FLOAT
    candidates = batch * (2 * rollouts - 1) * knots * FLOAT
    history = batch * iterations * FLOAT
    footprint = Footprint(
        trajectories + candidates,
        f"{batch} states x {rollouts} rollouts x {horizon} steps x {floats_per_step} floats",
    ) + Footprint(history, f"{batch} x {iterations} costs")
    if hasattr(planner, "tree_capacity"):
        nodes = planner.tree_capacity(iterations)
        node_bytes = (knots + 6 + len(planner.actions) + 8) * FLOAT
        footprint += Footprint(batch * nodes * node_bytes, f"{batch} x {nodes} tree nodes")
    return Footprint(int(MARGIN * footprint.bytes), footprint.what)


def plan_steps(task: Any, planner: Any, iterations: int) -> int:
    """Simulation steps one state's ``plan`` counts: T x (N + 1) x H."""
    return iterations * (planner.num_samples + 1) * task.horizon_steps


def check_plan_size(
    request: str,
    task: Any,
    planner: Any,
    batch: int,
    iterations: int,
    extra: Footprint | None = None,
    mpc_steps: int = 0,
    backend: str | None = None,
) -> None:
    """Refuse a plan (or MPC episode) that cannot fit this machine; see the module doc.

    Args:
        request: the flags asked for, for the message.
        task: the task.
        planner: the planner (its ``num_samples`` and, for SBNC, its tree options).
        batch: states planned in one call.
        iterations: SBPC iterations per plan (per replan in MPC).
        extra: memory the command holds besides the plan call (its results).
        mpc_steps: control steps of an MPC episode (0: planning mode), whose counter
            sums every replan's steps.
        backend: the rollout engine's name (see :func:`plan_footprint`).

    Raises:
        SizeError: with a one-line message naming ``request``.
    """
    need = plan_footprint(task, planner, batch, iterations, backend)
    if mpc_steps:
        model = task.mj_model
        per_step = batch * (model.nq + model.nv + task.nu + 2) * FLOAT + 8
        need += Footprint(mpc_steps * per_step, f"{mpc_steps} control steps")
    if extra is not None:
        need += extra
    check_bytes(request, need)
    steps = plan_steps(task, planner, iterations)
    check_counter(
        request,
        steps,
        f"{iterations} iterations x {planner.num_samples + 1} rollouts x "
        f"{task.horizon_steps} steps",
    )
    if mpc_steps:
        check_counter(request, mpc_steps * steps, f"{mpc_steps} replans x {steps} steps")
