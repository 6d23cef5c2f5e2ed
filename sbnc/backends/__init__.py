"""Rollout backends: (model parameters, s0, controls) -> trajectories.

Every backend returns the same :class:`~sbnc.tasks.Trajectory` arrays, so planners
and costs never depend on the engine that produced them. ``mjx`` runs MuJoCo MJX inside
the jitted program (the choice on an accelerator); ``c`` runs MuJoCo's C engine on the
host's cores through a callback (the choice on a CPU, where it is faster and where
vmapped MJX rollouts of contact-rich models can deadlock XLA's CPU runtime).

The C backend counts its diverging rollouts instead of letting MuJoCo print a warning per
rollout; :func:`count_divergences` and :func:`divergence_counts` (from
:mod:`sbnc.infra.diagnostics`) read the tally.

``auto`` without a shape is the platform's default (C on a CPU, MJX on an accelerator);
:func:`~sbnc.backends.select.choose_backend` picks by measured cost for a batch shape, and
a command makes ``auto`` follow such a choice with
:func:`~sbnc.backends.select.resolving_auto`.
"""

from __future__ import annotations

import jax

from sbnc.backends.base import Backend
from sbnc.backends.c import CBackend
from sbnc.backends.mjx import MJXBackend, require_warp
from sbnc.backends.select import Choice, choose_backend, resolved_auto, resolving_auto
from sbnc.infra.diagnostics import count_divergences, divergence_counts

BACKEND_NAMES: tuple[str, ...] = ("auto", "mjx", "c", "warp")
BACKEND_HELP = (
    "rollout engine (default auto: on an accelerator the faster of MJX and the C engine for "
    "this run, measured once per machine and said on stderr; the C engine on a CPU)"
)
"""The ``--backend`` help every command shows."""


def get_backend(name: str = "auto") -> Backend:
    """Return a rollout backend by name.

    Args:
        name: ``"mjx"``, ``"c"``, ``"warp"`` (MJX on MuJoCo Warp, with ``warp-lang``: its
            CUDA kernels on an NVIDIA GPU, its CPU kernels elsewhere), or ``"auto"``: inside a
            :func:`~sbnc.backends.select.resolving_auto` block the backend it resolves to,
            else MJX when JAX's default device is an accelerator (GPU or TPU) and the C
            engine on a CPU.

    Raises:
        ValueError: for an unknown name (the message lists the valid ones), or ``"warp"``
            where Warp cannot run (the message says what is missing).
    """
    if name == "auto":
        name = resolved_auto() or ("c" if jax.default_backend() == "cpu" else "mjx")
    if name == "mjx":
        return MJXBackend()
    if name == "c":
        return CBackend()
    if name == "warp":
        require_warp()
        return MJXBackend(name="warp", impl="warp")
    raise ValueError(f"unknown backend {name!r}; choose one of: {', '.join(BACKEND_NAMES)}")


def default_backend() -> Backend:
    """The backend planners use when none is given: ``get_backend("auto")``."""
    return get_backend("auto")


__all__ = [
    "BACKEND_HELP",
    "BACKEND_NAMES",
    "Backend",
    "CBackend",
    "Choice",
    "MJXBackend",
    "choose_backend",
    "count_divergences",
    "default_backend",
    "divergence_counts",
    "get_backend",
    "resolving_auto",
]
