"""Planners behind one interface: ``init``, ``step``, ``plan`` and ``mpc``.

A planner is a frozen dataclass in its own module, registered here by name; its tuned
settings per task are rows of :data:`sbnc.planners.defaults.TUNED`.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

from sbnc.mpc import MPCResult
from sbnc.planners.base import Planner
from sbnc.planners.defaults import tuned_entry
from sbnc.planners.state import PlannerState, PlanResult, Snapshot

_REGISTRY: dict[str, str] = {
    "mppi": "sbnc.planners.mppi:MPPI",
    "dial": "sbnc.planners.dial:DIAL",
    "mbd": "sbnc.planners.mbd:MBD",
    "ps": "sbnc.planners.ps:PredictiveSampling",
    "sbnc": "sbnc.planners.sbnc:SBNC",
    # Alg. 1 as printed (with the tuned UCB constant), whatever the tuned default becomes.
    "sbnc-paper": "sbnc.planners.sbnc:SBNCPaper",
}

PLANNER_NAMES: tuple[str, ...] = tuple(_REGISTRY)
"""The registered planners, every command's choices."""

_EXPERIMENTAL: dict[str, str] = {
    "sbnc-experimental": "sbnc.planners.sbnc_experimental:ExperimentalSBNC",
}
"""Planners that ``make_planner`` builds for benchmarks but no command offers."""


def planner_class(name: str) -> type[Planner]:
    """The planner class registered under ``name``.

    Raises:
        ValueError: for an unknown name; the message lists the valid ones.
    """
    path = _REGISTRY.get(name) or _EXPERIMENTAL.get(name)
    if path is None:
        raise ValueError(
            f"unknown planner {name!r}; choose one of: {', '.join(PLANNER_NAMES)} "
            f"(or, for experiments, {', '.join(_EXPERIMENTAL)})"
        )
    module, cls = path.split(":")
    return getattr(importlib.import_module(module), cls)


def _check_arguments(cls: type[Planner], name: str, arguments: dict[str, Any], source: str) -> None:
    fields = [f.name for f in dataclasses.fields(cls)]
    for key in arguments:
        if key not in fields:
            raise ValueError(
                f"{name}: unknown argument {key!r} (from {source}); "
                f"{cls.__name__} takes {', '.join(fields)}"
            )


def make_planner(
    name: str, task: str | None = None, variant: str | None = None, **overrides: Any
) -> Planner:
    """Build a planner with the tuned settings for ``task`` (:data:`~.defaults.TUNED`).

    A registered task without an entry for the planner gets the class defaults, with a
    warning that says so.

    Args:
        name: one of :data:`PLANNER_NAMES`.
        task: task name whose tuned settings to use; None for the planner's defaults.
        variant: a named setting of the planner, e.g. ``make_planner("sbnc", task,
            variant="paper")`` is ``make_planner("sbnc-paper", task)``: Alg. 1 as printed.
        **overrides: constructor fields that replace the tuned values.

    Raises:
        ValueError: for an unknown planner or task, or an argument (from the table or
            the call) that the planner does not take; the message names the planner,
            the argument and where it came from.
    """
    if variant is not None:
        name = f"{name}-{variant}"
    cls = planner_class(name)
    settings: dict[str, Any] = {}
    entry = tuned_entry(task, name) if task is not None else None
    if entry is not None:
        _check_arguments(cls, name, entry.arguments, f"the tuned table, {task}: {entry.source}")
        settings.update(entry.arguments)
    _check_arguments(cls, name, overrides, "the call")
    settings.update(overrides)
    return cls(**settings)


__all__ = [
    "PLANNER_NAMES",
    "MPCResult",
    "PlanResult",
    "Planner",
    "PlannerState",
    "Snapshot",
    "make_planner",
    "planner_class",
]
