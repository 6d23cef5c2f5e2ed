"""Argument checks of the Python API: one clear ``ValueError`` naming the argument.

Each check raises ``ValueError("NAME must be ALLOWED, got VALUE")``. A bool is no integer
and no number here (``iterations=True`` is refused), and NaN fails every comparison, so it
is refused wherever a range is asked for.
"""

from __future__ import annotations

import math
import numbers
from typing import Any


def _real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def check_int(name: str, value: Any, minimum: int) -> None:
    """Require an integer ``>= minimum`` (bools and integral floats are refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def check_positive(name: str, value: Any) -> None:
    """Require a finite number ``> 0``."""
    if not (_real(value) and 0 < value < math.inf):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def check_nonnegative(name: str, value: Any) -> None:
    """Require a finite number ``>= 0``."""
    if not (_real(value) and 0 <= value < math.inf):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


def check_interval(name: str, value: Any, low: float, high: float) -> None:
    """Require a number in the closed interval ``[low, high]``."""
    if not (_real(value) and low <= value <= high):
        raise ValueError(f"{name} must be a number in [{low:g}, {high:g}], got {value!r}")


def check_scale_pair(name: str, value: Any) -> None:
    """Require a pair of finite numbers ``> 0`` (e.g. an SBNC action's two scales)."""
    if not (
        isinstance(value, tuple | list)
        and len(value) == 2
        and all(_real(a) and 0 < a < math.inf for a in value)
    ):
        raise ValueError(f"{name} must be a pair of finite numbers > 0, got {value!r}")
