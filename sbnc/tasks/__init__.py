"""Planning tasks, found by name with :func:`get_task`."""

from __future__ import annotations

import importlib
from typing import Any

from sbnc.tasks.base import ModelParams, SimState, Task, TaskProtocol, Trajectory

_REGISTRY: dict[str, str] = {
    "crane": "sbnc.tasks.crane:Crane",
    "cube": "sbnc.tasks.cube:CubeRotation",
    "cube_quarter": "sbnc.tasks.cube:CubeQuarterTurn",
    "pendulum": "sbnc.tasks.pendulum:Pendulum",
    "point_mass": "sbnc.tasks.point_mass:PointMass",
}

TASK_NAMES: tuple[str, ...] = tuple(_REGISTRY)


def get_task(name: str, **kwargs: Any) -> Task:
    """Build a task by name.

    Args:
        name: one of :data:`TASK_NAMES`.
        **kwargs: passed to the task's constructor (e.g. ``num_knots``).

    Raises:
        ValueError: for an unknown name; the message lists the valid ones.
    """
    if name not in _REGISTRY:
        raise ValueError(f"unknown task {name!r}; choose one of: {', '.join(TASK_NAMES)}")
    module, cls = _REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), cls)(**kwargs)


__all__ = [
    "TASK_NAMES",
    "ModelParams",
    "SimState",
    "Task",
    "TaskProtocol",
    "Trajectory",
    "get_task",
]
