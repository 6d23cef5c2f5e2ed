"""Argument types and config helpers shared by every command-line entry (argparse types).

They live in the core so that each layer's command (``table1`` here, ``selfplay`` in
``learning``, ``sim2real`` above it) can validate its flags without importing the CLI.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from typing import Any


def _finite_float(text: str, minimum: float, strict: bool) -> float:
    """A finite float above ``minimum`` (or at it unless ``strict``); NaN and inf fail."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and (value > minimum or (not strict and value == minimum))):
        bound = f"{'>' if strict else '>='} {minimum:g}"
        raise argparse.ArgumentTypeError(f"must be a finite number {bound}, got {text}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite float > 0 (rejects NaN and inf)."""
    return _finite_float(text, 0.0, strict=True)


def non_negative_float(text: str) -> float:
    """argparse type: a finite float >= 0 (rejects NaN and inf)."""
    return _finite_float(text, 0.0, strict=False)


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


def with_flags(config: Any, args: argparse.Namespace, fields: tuple[str, ...]) -> Any:
    """A frozen dataclass ``config`` with each of ``fields`` set from ``args`` where given.

    A flag left at None keeps the preset's (or the class default's) value.
    """
    changes = {f: getattr(args, f) for f in fields if getattr(args, f) is not None}
    return dataclasses.replace(config, **changes)
