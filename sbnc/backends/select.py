"""Choosing ``auto``'s rollout backend by measured cost.

Which engine is faster depends on the batch, not only on the device: on a GPU host, MJX
wins large batches (thousands of sequences share each kernel launch) while MuJoCo's C
engine on the host's cores wins a single plan of ~100 sequences, whose MJX step is bound
by its ~180 kernel launches. :func:`choose_backend` therefore times a few rollouts of the
call's shape on each candidate and keeps the faster, once per machine and shape bucket:

- On a CPU-only JAX it returns the C engine without timing (MJX on XLA:CPU is slower and
  can deadlock on vmapped contact-rich rollouts).
- Otherwise it times ``REPEATS`` compiled calls of each of :data:`CANDIDATES` (one more
  call compiles first) and caches the medians in ``backend_calibration.json`` under
  :func:`cache_dir`, keyed by host, device, versions, task and shape bucket.

A command decides which shape a run has; :func:`resolving_auto` lets it make
:func:`~sbnc.backends.get_backend`'s ``"auto"`` (and so every planner's default backend)
resolve through such a choice for the duration of a ``with`` block. Nothing here runs, is
written or is set at import.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform as platform_module
import statistics
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import jax
import mujoco

from sbnc.backends.base import Backend
from sbnc.backends.c import CBackend
from sbnc.backends.mjx import MJXBackend
from sbnc.infra.trees import batched
from sbnc.io.files import write_json
from sbnc.tasks.base import TaskProtocol

CANDIDATES: tuple[str, ...] = ("mjx", "c")
"""The backends a calibration times (Warp stays an explicit choice: slower than MJX here)."""
REPEATS = 3
"""Timed calls per candidate after the compiling one; their median is kept."""
CACHE_ENV = "SBNC_CACHE_DIR"
"""Environment variable that overrides :func:`cache_dir` (read, never set, here)."""
CACHE_FILE = "backend_calibration.json"
CACHE_VERSION = 1
"""Bumped when an entry's meaning changes, so older entries are measured again."""

Measure = Callable[[Backend, TaskProtocol, int, int], float]
"""(backend, task, states, sequences per state) -> seconds of one rollout call."""


@dataclass(frozen=True)
class Choice:
    """The backend ``auto`` resolved to, and why.

    Attributes:
        name: the backend's name (:func:`~sbnc.backends.get_backend` takes it).
        reason: one line: what decided (the platform, a measurement or the cache).
        seconds: per-candidate seconds of one rollout call; empty when nothing was timed.
    """

    name: str
    reason: str
    seconds: dict[str, float] = field(default_factory=dict)


def cache_dir() -> Path:
    """The per-user cache folder: ``$SBNC_CACHE_DIR``, else ``$XDG_CACHE_HOME/sbnc``, else
    ``~/.cache/sbnc``."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "sbnc"


def bucket(n: int) -> int:
    """The power of two nearest ``n`` on a log scale (129 -> 128, 1025 -> 1024).

    Shapes in one bucket share a calibration: N + 1 sequences (the iterate and N samples)
    land with N, and costs change little within a factor of sqrt(2).
    """
    return 2 ** round(math.log2(max(n, 1)))


def calibration_key(task: TaskProtocol, states: int, sequences: int, device_kind: str) -> str:
    """The cache key of a calibration: machine, versions, task and shape bucket."""
    host = f"{platform_module.node()}/{os.cpu_count()}cpu"
    return (
        f"{host}|{device_kind}|jax{jax.__version__}|mujoco{mujoco.__version__}|{task.name}|"
        f"{bucket(states)}x{bucket(sequences)}x{task.horizon_steps}"
    )


def rollout_costs_fn(
    task: TaskProtocol, backend: Backend, states: int, sequences: int
) -> Callable[[], jax.Array]:
    """A jitted call that rolls out ``states`` x ``sequences`` random plans and costs them.

    Every state is the task's initial state under its nominal parameters; the plans are
    the nominal controls plus Gaussian noise of 0.3 (PRNG key 0), clipped. Returns a
    zero-argument function giving the (states, sequences) costs.
    """
    s0 = batched(task.initial_state(), states)
    params = batched(task.nominal_params(), states)
    nominal = task.nominal_controls()
    noise = jax.random.normal(jax.random.PRNGKey(0), (states, sequences, *nominal.shape))
    x = task.clip_controls(nominal + 0.3 * noise)

    # Imported here: the rollout module imports the backends package, which imports this one.
    from sbnc.backends.rollout import batch_costs

    return lambda: batch_costs(task, backend, s0, x, params)


def time_rollouts(backend: Backend, task: TaskProtocol, states: int, sequences: int) -> float:
    """Median seconds of :data:`REPEATS` calls of :func:`rollout_costs_fn` after compiling.

    Runs eagerly even when called while a planner is being traced.
    """
    with jax.ensure_compile_time_eval():
        fn = rollout_costs_fn(task, backend, states, sequences)
        jax.block_until_ready(fn())
        times = []
        for _ in range(REPEATS):
            start = time.perf_counter()
            jax.block_until_ready(fn())
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def _candidate(name: str) -> Backend:
    return CBackend() if name == "c" else MJXBackend()


def choose_backend(
    task: TaskProtocol,
    states: int,
    sequences: int,
    *,
    measure: Measure | None = None,
    platform: str | None = None,
    device_kind: str | None = None,
    cache: Path | None = None,
) -> Choice:
    """The faster of :data:`CANDIDATES` for rollouts of this shape on this machine.

    Args:
        task: the task rolled out.
        states: planning problems per call (vmapped states).
        sequences: sequences per state and call (N + 1 for N samples).
        measure: times one call (default :func:`time_rollouts`).
        platform: JAX's platform (default ``jax.default_backend()``); ``"cpu"`` means the
            C engine, untimed.
        device_kind: the accelerator's name in the cache key (default: JAX's first device).
        cache: the cache folder (default :func:`cache_dir`).

    Returns:
        The choice. A cache that cannot be read is measured over and rewritten; one that
        cannot be written leaves the choice uncached (the reason says so). A candidate
        that fails to run loses; if both fail, ``mjx`` (today's accelerator default) is
        returned with the error in the reason.
    """
    platform = platform or jax.default_backend()
    if platform == "cpu":
        return Choice("c", "CPU-only JAX: MuJoCo's C engine, not timed")
    device_kind = device_kind or getattr(jax.devices()[0], "device_kind", platform)
    key = calibration_key(task, states, sequences, device_kind)
    shape = f"{bucket(states)} x {bucket(sequences)} sequences of {task.horizon_steps} steps"
    path = (cache or cache_dir()) / CACHE_FILE
    entries, note = _read_cache(path)
    cached = entries.get(key)
    if _valid(cached):
        seconds = {k: float(v) for k, v in cached["seconds"].items()}
        return Choice(cached["backend"], f"cached calibration: {_summary(seconds, shape)}", seconds)

    measure = measure or time_rollouts
    seconds, errors = {}, []
    for name in CANDIDATES:
        try:
            seconds[name] = float(measure(_candidate(name), task, states, sequences))
        except Exception as err:  # a candidate that cannot run this shape (e.g. OOM) loses
            errors.append(f"{name} failed: {type(err).__name__}: {str(err)[:120]}")
    finite = {k: v for k, v in seconds.items() if math.isfinite(v)}
    if not finite:
        return Choice("mjx", "calibration failed, accelerator default: " + "; ".join(errors))
    best = min(finite, key=finite.get)
    reason = f"measured on {device_kind}: {_summary(finite, shape)}"
    if errors:
        reason += "; " + "; ".join(errors)
    entries[key] = {
        "version": CACHE_VERSION,
        "backend": best,
        "seconds": finite,
        "measured": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    try:
        write_json(path, {"version": CACHE_VERSION, "entries": entries})
    except OSError as err:
        note = f"not cached: {err}"
    return Choice(best, reason + (f" ({note})" if note else ""), finite)


def _summary(seconds: dict[str, float], shape: str) -> str:
    ranked = sorted(seconds.items(), key=lambda kv: kv[1])
    return " < ".join(f"{k} {1e3 * v:.3g} ms" for k, v in ranked) + f" for {shape}"


def _valid(entry: object) -> bool:
    return (
        isinstance(entry, dict)
        and entry.get("version") == CACHE_VERSION
        and entry.get("backend") in CANDIDATES
        and isinstance(entry.get("seconds"), dict)
        and all(isinstance(v, int | float) for v in entry["seconds"].values())
    )


def _read_cache(path: Path) -> tuple[dict[str, object], str]:
    """The cache's entries and a note: empty with the reason when it cannot be read."""
    try:
        payload = json.loads(path.read_text())
    except FileNotFoundError:
        return {}, ""
    except (OSError, ValueError) as err:
        return {}, f"replaced an unreadable calibration cache: {type(err).__name__}"
    entries = payload.get("entries") if isinstance(payload, dict) else None
    if not isinstance(entries, dict):
        return {}, "replaced a calibration cache of another format"
    return entries, ""


_AUTO_LOCK = threading.RLock()
_AUTO_RESOLVERS: list[list] = []
"""Active :func:`resolving_auto` blocks, innermost last: [resolve, resolved name or None]."""


@contextlib.contextmanager
def resolving_auto(resolve: Callable[[], str]) -> Iterator[None]:
    """Within the block, ``get_backend("auto")`` is the backend ``resolve()`` names.

    ``resolve`` runs once, on the first such call, so a command can install it before
    validating its input and pay for a calibration only when something rolls out.

    Args:
        resolve: returns a backend name other than ``"auto"``.
    """
    slot = [resolve, None]
    with _AUTO_LOCK:
        _AUTO_RESOLVERS.append(slot)
    try:
        yield
    finally:
        with _AUTO_LOCK:
            _AUTO_RESOLVERS.remove(slot)


def resolved_auto() -> str | None:
    """The name ``auto`` resolves to in the innermost :func:`resolving_auto` block, if any."""
    with _AUTO_LOCK:
        if not _AUTO_RESOLVERS:
            return None
        slot = _AUTO_RESOLVERS[-1]
        if slot[1] is None:
            slot[1] = slot[0]()
        return slot[1]
