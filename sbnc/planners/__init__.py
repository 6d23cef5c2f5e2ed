"""Planners behind one interface: ``init``, ``step``, ``plan`` and ``mpc``."""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

from sbnc.mpc import MPCResult
from sbnc.planners.base import Planner
from sbnc.planners.defaults import tuned_settings
from sbnc.planners.state import PlannerState, PlanResult

_REGISTRY: dict[str, str] = {
    "mppi": "sbnc.planners.mppi:MPPI",
    "dial": "sbnc.planners.dial:DIAL",
    "mbd": "sbnc.planners.mbd:MBD",
    "ps": "sbnc.planners.ps:PredictiveSampling",
    "sbnc": "sbnc.planners.sbnc:SBNC",
    # Alg. 1 as printed (with the tuned UCB constant), whatever the tuned default becomes.
    "sbnc-paper": "sbnc.planners.sbnc:SBNC",
}

PLANNER_NAMES: tuple[str, ...] = tuple(_REGISTRY)


def planner_class(name: str) -> type[Planner]:
    """The planner class registered under ``name``.

    Raises:
        ValueError: for an unknown name; the message lists the valid ones.
    """
    if name not in _REGISTRY:
        raise ValueError(f"unknown planner {name!r}; choose one of: {', '.join(PLANNER_NAMES)}")
    module, cls = _REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_planner(
    name: str, task: str | None = None, variant: str | None = None, **overrides: Any
) -> Planner:
    """Build a planner with the tuned defaults for ``task`` (see ``defaults.py``).

    Args:
        name: one of :data:`PLANNER_NAMES`.
        task: task name whose tuned settings to use; None for the planner's defaults.
        variant: a named setting of the planner, e.g. ``make_planner("sbnc", task,
            variant="paper")`` is ``make_planner("sbnc-paper", task)``: Alg. 1 as printed.
        **overrides: constructor fields that replace the tuned values.
    """
    if variant is not None:
        name = f"{name}-{variant}"
    cls = planner_class(name)
    fields = {f.name for f in dataclasses.fields(cls)}
    settings = tuned_settings(task, name) if task is not None else {}
    settings = {k: v for k, v in settings.items() if k in fields}
    settings.update(overrides)
    return cls(**settings)


__all__ = [
    "PLANNER_NAMES",
    "MPCResult",
    "PlanResult",
    "Planner",
    "PlannerState",
    "make_planner",
    "planner_class",
]
