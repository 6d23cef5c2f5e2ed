"""A killed sweep's ``partial.json``, read back and checked against the sweep it resumes.

Everything a resumed sweep keeps from the file is validated before any compute: its JSON
(strict: no ``NaN`` literal), the config it was written for, and each kept planner's
per-run numbers, whose shape must be the sweep's (theta0 values x seeds, x iterations
for the cost histories). A ``null`` cost is a run that diverged (the writer turns a
non-finite number into ``null``) and comes back as NaN. A planner the file holds without
both of its costs (a file from older code) is not kept, so it is planned again. Any fault
is one ``ValueError`` line naming the file and the fault, so that a damaged file is never
silently dropped, trusted, or rewritten with the fault still in it.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

PER_RUN = ("final", "search_final")
"""Per-planner fields holding one cost per run: [theta0][seed]."""


class ResumeError(ValueError):
    """A resume file that cannot be trusted (a ``ValueError``: bad input, exit code 2)."""


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON")


def _cost(value: Any) -> float:
    """A per-run cost: a number, or ``null`` for a run that diverged (NaN)."""
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"{value!r} is not a cost")
    return float(value)


def _grid(value: Any, shape: Sequence[int]) -> list:
    """``value`` as nested lists of costs of exactly ``shape``."""
    if not shape:
        return _cost(value)
    if not isinstance(value, list) or len(value) != shape[0]:
        got = len(value) if isinstance(value, list) else type(value).__name__
        raise TypeError(f"has {got} entries where the sweep has {shape[0]}")
    return [_grid(v, shape[1:]) for v in value]


def finished_planners(raw: dict[str, Any]) -> list[str]:
    """The planners a sweep's raw numbers hold both costs of, in their order.

    Only these are finished: a file from older code lacks the search's cost, so its
    planners are planned again.
    """
    return [name for name in raw.get("final", {}) if name in raw.get("search_final", {})]


def resume_file(path: str | Path) -> Path | None:
    """``path`` if a resume file is there, None if nothing is.

    Raises:
        ResumeError: something other than a file is in its place.
    """
    path = Path(path)
    if not os.path.lexists(path):
        return None
    if not path.is_file():
        raise ResumeError(f"{path}: is not a file; remove it or run without --resume")
    return path


def check_partial(
    path: str | Path,
    config_json: dict[str, Any],
    planners: Sequence[str],
    thetas: int,
    seeds: int,
    iterations: int,
) -> dict[str, Any] | None:
    """The finished planners of a killed sweep, checked; None if there is no file.

    Args:
        path: the ``partial.json`` file.
        config_json: the resuming sweep's config as JSON (what the file must hold).
        planners: the planners the sweep runs (a kept planner must be one of them).
        thetas: theta0 values of the sweep.
        seeds: seeds per theta0.
        iterations: SBPC iterations per run (the cost histories' length).

    Returns:
        The file's content with every kept cost a float (NaN for ``null``).

    Raises:
        ResumeError: one line naming the file and what is wrong with it.
    """
    path = resume_file(path)
    if path is None:
        return None
    shown = str(path)
    try:
        raw = json.loads(path.read_text(), parse_constant=_reject_constant)
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ResumeError(
            f"{shown}: not a readable resume file ({err}); remove it or run without --resume"
        ) from None
    if not isinstance(raw, dict):
        raise ResumeError(f"{shown}: holds a {type(raw).__name__}, not a resume record")
    if raw.get("config") != config_json:
        stored = raw.get("config") if isinstance(raw.get("config"), dict) else {}
        diffs = sorted(k for k in {*stored, *config_json} if stored.get(k) != config_json.get(k))
        raise ResumeError(
            f"{shown}: was written for another sweep (differs in {', '.join(diffs) or 'config'});"
            " give the same flags, or remove it to start afresh"
        )
    if not isinstance(raw.get("engine"), str):
        raise ResumeError(f"{shown}: names no engine")
    shapes = {field: (thetas, seeds) for field in PER_RUN}
    shapes["history"] = (thetas, seeds, iterations)
    for field in (*shapes, "configs", "wall_s"):
        if not isinstance(raw.get(field, {}), dict):
            raise ResumeError(f"{shown}: {field} is not a mapping of planners")
    # The others are planned again, so only the kept ones must be sound.
    kept = finished_planners(raw)
    for name in kept:
        if name not in planners:
            raise ResumeError(f"{shown}: holds planner {name!r}, which this sweep does not run")
        for field, shape in shapes.items():
            if name not in raw.get(field, {}):
                raise ResumeError(f"{shown}: planner {name!r} has no {field}")
            try:
                raw[field][name] = _grid(raw[field][name], shape)
            except TypeError as err:
                raise ResumeError(f"{shown}: {field} of planner {name!r}: {err}") from None
        if not isinstance(raw.get("configs", {}).get(name), dict):
            raise ResumeError(f"{shown}: planner {name!r} has no config")
        if not isinstance(raw.get("wall_s", {}).get(name), int | float):
            raise ResumeError(f"{shown}: planner {name!r} has no wall time")
    return raw
