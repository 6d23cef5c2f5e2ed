"""Timing shared by the benchmark scripts (run as ``python benchmarks/NAME.py``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax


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
