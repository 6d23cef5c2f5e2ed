"""Rollout backends: (model parameters, s0, controls) -> trajectories.

Every backend returns the same :class:`~sbnc.tasks.Trajectory` arrays, so planners
and costs never depend on the engine that produced them.
"""

from __future__ import annotations

from sbnc.backends.mjx import MJXBackend

BACKEND_NAMES: tuple[str, ...] = ("mjx",)


def get_backend(name: str = "mjx") -> MJXBackend:
    """Return a rollout backend by name.

    Raises:
        ValueError: for an unknown name; the message lists the valid ones.
    """
    if name == "mjx":
        return MJXBackend()
    raise ValueError(f"unknown backend {name!r}; choose one of: {', '.join(BACKEND_NAMES)}")


__all__ = ["BACKEND_NAMES", "MJXBackend", "get_backend"]
