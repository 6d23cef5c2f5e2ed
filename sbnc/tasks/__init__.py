"""Planning tasks, found by name with :func:`get_task`.

A task is a :class:`Task` subclass that sets its own ``name``, defined in a module of this
package: the package finds it there, so adding a task is its module and its MJCF scene
(plus, if it is tuned, its rows in :data:`sbnc.planners.defaults.TUNED`).
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import Any

from sbnc.tasks.base import ModelParams, SimState, Task, TaskProtocol, Trajectory


def find_tasks(package: str, path: list[str]) -> dict[str, type[Task]]:
    """Every task class of a package's modules, by name, in module then source order.

    Args:
        package: the package's import name.
        path: its ``__path__``.

    Raises:
        RuntimeError: if two classes take the same name.
    """
    found: dict[str, type[Task]] = {}
    for info in sorted(pkgutil.iter_modules(path), key=lambda info: info.name):
        module = importlib.import_module(f"{package}.{info.name}")
        for obj in vars(module).values():
            if not (isinstance(obj, type) and issubclass(obj, Task)) or obj is Task:
                continue
            # Only classes defined here that name themselves; base classes and imports don't.
            if obj.__module__ != module.__name__ or "name" not in vars(obj):
                continue
            if obj.name in found and found[obj.name] is not obj:
                raise RuntimeError(
                    f"two tasks are named {obj.name!r}: {found[obj.name].__qualname__} "
                    f"and {obj.__qualname__}"
                )
            found[obj.name] = obj
    return found


_TASKS = find_tasks(__name__, __path__)

TASK_NAMES: tuple[str, ...] = tuple(_TASKS)


def get_task(name: str, **kwargs: Any) -> Task:
    """Build a task by name.

    Args:
        name: one of :data:`TASK_NAMES`.
        **kwargs: passed to the task's constructor (e.g. ``num_knots``).

    Raises:
        ValueError: for an unknown name; the message lists the valid ones.
    """
    if name not in _TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of: {', '.join(TASK_NAMES)}")
    return _TASKS[name](**kwargs)


__all__ = [
    "TASK_NAMES",
    "ModelParams",
    "SimState",
    "Task",
    "TaskProtocol",
    "Trajectory",
    "find_tasks",
    "get_task",
]
