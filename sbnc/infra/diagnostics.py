"""What the engines underneath print, kept out of the output: silenced at the source, counted.

Two sources, each silenced only where it speaks and only while the library uses it, so
importing ``sbnc`` changes no global state (stdout, ``builtins``, ``sys.meta_path``,
MuJoCo's warning handler are all left as they are):

- **MJX's import notice.** ``mujoco.mjx.warp`` prints "Failed to import warp: ..." and
  "Failed to import mujoco_warp: ..." when the optional Warp backend is not installed.
  :func:`import_mjx` (and the module attribute ``mjx``: ``from sbnc.infra.diagnostics import
  mjx``) imports MJX with a no-op ``print`` in that one module's namespace during its
  import; every sbnc module imports MJX through it.
- **MuJoCo's per-step warnings.** A diverging simulation makes the C engine call
  ``mju_warning`` ("Nan, Inf or huge value in QACC at DOF ..."), which prints a line and
  appends to ``MUJOCO_LOG.TXT`` in the working folder, once per diverging rollout: tens of
  thousands of lines in one evaluation. The C backend runs its rollouts inside
  :func:`mujoco_warnings_silenced` and reports how many rollouts diverged to
  :func:`record_rollouts`; callers read the tally with :func:`count_divergences` (for a
  block of code) or :func:`divergence_counts` (for the process) and print one line,
  e.g. "12 of 40960 rollouts diverged".

Diverged rollouts are not errors: their states are reported as NaN and the planners give
non-finite costs zero weight. MJX gives no warnings; its diverging rollouts are NaN states
that the costs treat the same way, and they are not counted here.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.machinery
import importlib.util
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType
from typing import Any

# -- MJX, imported without its notice ------------------------------------------------

_MJX_LOCK = threading.Lock()


def _no_print(*args: Any, **kwargs: Any) -> None:
    """Stands in for ``print`` inside ``mujoco.mjx.warp`` while it is imported."""


def import_mjx() -> ModuleType:
    """Import ``mujoco.mjx`` without the notice its Warp submodule prints; return it.

    ``mujoco.mjx.warp`` tries ``import warp`` and ``mujoco_warp`` at import time and
    ``print``s each failure. This loads that submodule from its own file, with ``print``
    in its namespace bound to a no-op (removed again once it has run), and registers it
    in ``sys.modules`` before MJX's package body runs, so MJX's own
    ``import mujoco.mjx.warp`` finds it; then it runs the package body. The result is the
    module a plain ``import mujoco.mjx`` gives (``mujoco.mjx.warp.WARP_INSTALLED`` says
    whether Warp is there); nothing else is redirected or patched, and stdout,
    ``builtins``, ``sys.meta_path`` and warning filters are untouched.

    Call it before other threads import MJX (at module import time, as sbnc does). If MJX
    is already imported, it is returned as it is; if its layout is not the one expected
    (another MuJoCo release), it is imported plainly.
    """
    with _MJX_LOCK:
        loaded = sys.modules.get("mujoco.mjx")
        if loaded is not None:
            return loaded
        import mujoco

        mjx_spec = importlib.util.find_spec("mujoco.mjx")
        warp_spec = None
        if mjx_spec is not None and mjx_spec.loader is not None:
            locations = list(mjx_spec.submodule_search_locations or ())
            warp_spec = importlib.machinery.PathFinder.find_spec("mujoco.mjx.warp", locations)
        if mjx_spec is None or warp_spec is None or warp_spec.loader is None:
            return importlib.import_module("mujoco.mjx")

        # What the import system does for a package and its submodule, in the order that
        # lets the submodule be loaded first: create both, register both, execute.
        mjx = importlib.util.module_from_spec(mjx_spec)
        warp = importlib.util.module_from_spec(warp_spec)
        sys.modules["mujoco.mjx"] = mjx
        sys.modules["mujoco.mjx.warp"] = warp
        try:
            vars(warp)["print"] = _no_print
            try:
                warp_spec.loader.exec_module(warp)
            finally:
                vars(warp).pop("print", None)
            mjx.warp = warp
            mjx_spec.loader.exec_module(mjx)
        except BaseException:
            # As a failed import leaves them: neither module registered.
            sys.modules.pop("mujoco.mjx.warp", None)
            sys.modules.pop("mujoco.mjx", None)
            raise
        mujoco.mjx = mjx
        return mjx


def __getattr__(name: str) -> Any:
    # ``from sbnc.infra.diagnostics import mjx``: imported on first use, so that importing this
    # module (e.g. for the divergence counters) loads neither JAX nor MJX.
    if name == "mjx":
        return import_mjx()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# -- Diverging MuJoCo rollouts, counted ----------------------------------------------


@dataclasses.dataclass
class DivergenceCount:
    """A tally of C-engine rollouts and how many of them diverged.

    Attributes:
        rollouts: rollouts run (one per control sequence simulated).
        diverged: rollouts the engine gave up on (a warning: a Nan, Inf or huge state,
            a full constraint buffer) or that produced non-finite values; their states
            are reported as NaN, which the costs treat as failed.
        warnings: MuJoCo warnings silenced meanwhile (about one per diverged rollout).
        first_warning: the first of those warnings' text, if any.
    """

    rollouts: int = 0
    diverged: int = 0
    warnings: int = 0
    first_warning: str | None = None

    def summary(self) -> str:
        """One line for a command's output: ``"N of M rollouts diverged"``."""
        return f"{self.diverged} of {self.rollouts} rollouts diverged"

    def __str__(self) -> str:
        return self.summary()


_COUNT_LOCK = threading.Lock()
_TOTAL = DivergenceCount()
_ACTIVE: list[DivergenceCount] = []


def record_rollouts(rollouts: int, diverged: int) -> None:
    """Add a batch of rollouts to the process tally and every open :func:`count_divergences`.

    Called by the C backend after each batch (from whichever thread runs JAX's host
    callback, hence one tally under a lock rather than per-thread state).
    """
    with _COUNT_LOCK:
        for count in (_TOTAL, *_ACTIVE):
            count.rollouts += int(rollouts)
            count.diverged += int(diverged)


def _on_mujoco_warning(message: str) -> None:
    """The ``mju_user_warning`` handler while rollouts run: count, do not print."""
    with _COUNT_LOCK:
        for count in (_TOTAL, *_ACTIVE):
            count.warnings += 1
            if count.first_warning is None:
                count.first_warning = str(message).strip()


def divergence_counts() -> DivergenceCount:
    """The process's tally since it started (a snapshot copy)."""
    with _COUNT_LOCK:
        return dataclasses.replace(_TOTAL)


@contextmanager
def count_divergences() -> Iterator[DivergenceCount]:
    """Count the C-engine rollouts run, and how many diverged, inside a ``with`` block.

    ::

        with count_divergences() as divergences:
            result = planner.plan(task, s0, key=key, iterations=100)
            costs = np.asarray(result.cost_history)  # wait for the rollouts
        if divergences.diverged:
            print(divergences.summary())  # "12 of 40960 rollouts diverged"

    JAX dispatches asynchronously: rollouts count when they run, so block on the results
    (``np.asarray``, ``jax.block_until_ready``) inside the block. Blocks may nest and run
    in several threads; each counts every rollout run while it is open.

    Yields:
        The live :class:`DivergenceCount`; it stops changing when the block exits.
    """
    count = DivergenceCount()
    with _COUNT_LOCK:
        _ACTIVE.append(count)
    try:
        yield count
    finally:
        with _COUNT_LOCK:
            # By identity: two open tallies with equal counts are still two.
            del _ACTIVE[next(i for i, c in enumerate(_ACTIVE) if c is count)]


_SILENCE_LOCK = threading.Lock()
_silence_depth = 0
_saved_handler: Any = None


@contextmanager
def mujoco_warnings_silenced() -> Iterator[None]:
    """Count MuJoCo's warnings instead of printing them, for the duration of the block.

    Installs a counting ``mju_user_warning`` handler (``mujoco.set_mju_user_warning``)
    and restores the one that was there (MuJoCo's default print-and-log when None) when
    the last of any concurrently open blocks exits. The handler is process-wide, so
    warnings from MuJoCo calls outside sbnc made meanwhile in other threads are counted
    too; none are printed.
    """
    global _silence_depth, _saved_handler
    import mujoco

    with _SILENCE_LOCK:
        if _silence_depth == 0:
            _saved_handler = mujoco.get_mju_user_warning()
            mujoco.set_mju_user_warning(_on_mujoco_warning)
        _silence_depth += 1
    try:
        yield
    finally:
        with _SILENCE_LOCK:
            _silence_depth -= 1
            if _silence_depth == 0:
                mujoco.set_mju_user_warning(_saved_handler)
                _saved_handler = None


__all__ = [
    "DivergenceCount",
    "count_divergences",
    "divergence_counts",
    "import_mjx",
    "mujoco_warnings_silenced",
    "record_rollouts",
]
