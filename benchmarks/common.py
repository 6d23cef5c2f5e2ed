"""Timing and metadata shared by the benchmark scripts (``python benchmarks/NAME.py``)."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from typing import Any

import jax

from sbnc.io.provenance import git_commit

# Read when a benchmark starts, so a run that outlives a commit names the code it ran.
START_COMMIT = git_commit()


def call_times(fn: Callable[[], Any], repeats: int) -> list[float]:
    """Wall seconds of each of ``repeats`` calls of ``fn()``, waiting for JAX results."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return times


def first_call_then_repeats(fn: Callable[[], Any], repeats: int) -> tuple[float, Any, list[float]]:
    """(seconds of the first call, its result, seconds of ``repeats`` more calls).

    The first call includes compilation; the repeats time the compiled function.
    """
    start = time.perf_counter()
    result = jax.block_until_ready(fn())
    return time.perf_counter() - start, result, call_times(fn, repeats)


def host_metadata(**extra: Any) -> dict[str, Any]:
    """Where a benchmark ran (device, cores, machine, JAX, start commit), + ``extra``."""
    device = jax.devices()[0]
    return dict(
        device=getattr(device, "device_kind", device.platform),
        platform=device.platform,
        cpu_count=os.cpu_count(),
        machine=platform.machine(),
        jax=jax.__version__,
        commit=START_COMMIT,
        **extra,
    )
