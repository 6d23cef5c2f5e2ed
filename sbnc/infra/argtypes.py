"""The planners' value domains, and text-to-value conversions that enforce them.

Counts are int32 in the planners, seeds hold 32 bits and noise levels are float32, so a
value that is fine as a Python number can still overflow, wrap or flush to zero there.
Each conversion raises ``ValueError`` with a one-line reason; the command line turns them
into argparse types that show that reason (``sbnc_cli.argtypes``).
"""

from __future__ import annotations

import math
import os

import numpy as np

INT32_MAX = 2**31 - 1
"""The largest count a flag accepts: iteration and sample counts are int32 in the planners."""

SEED_LIMIT = 2**32
"""Seeds are in [0, 2**32): a JAX PRNG key holds 32 bits of seed, so larger ones would wrap."""

FLOAT32_TINY = float(np.finfo(np.float32).tiny)
FLOAT32_MAX = float(np.finfo(np.float32).max)


def _finite_float(text: str, minimum: float, strict: bool) -> float:
    """A finite float above ``minimum`` (or at it unless ``strict``); NaN and inf fail."""
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and (value > minimum or (not strict and value == minimum))):
        bound = f"{'>' if strict else '>='} {minimum:g}"
        raise ValueError(f"must be a finite number {bound}, got {text}")
    return value


def positive_float(text: str) -> float:
    """A finite float > 0 (rejects NaN and inf)."""
    return _finite_float(text, 0.0, strict=True)


def non_negative_float(text: str) -> float:
    """A finite float >= 0 (rejects NaN and inf)."""
    return _finite_float(text, 0.0, strict=False)


def _float32(text: str, allow_zero: bool) -> float:
    """A float that stays finite, and non-zero unless it is 0, once cast to float32.

    The planners compute in float32: 1e308 would become inf there and 1e-300 would become
    0. Subnormal float32 values (below about 1.2e-38) are refused too: XLA flushes them
    to zero.
    """
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{_short(repr(text))} is not a number") from None
    rule = (
        f"0 or a float32 number in [{FLOAT32_TINY:.2g}, {FLOAT32_MAX:.3g}]"
        if allow_zero
        else f"a float32 number in [{FLOAT32_TINY:.2g}, {FLOAT32_MAX:.3g}]"
    )
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"must be {rule}, got {_short(text)}")
    if value > FLOAT32_MAX or 0 < value < FLOAT32_TINY:
        cast = (
            "overflows to inf in float32"
            if value > 1
            else "underflows to 0 in float32"
            if value < float(np.float32(1.4e-45))
            else "is subnormal in float32 (XLA flushes it to 0)"
        )
        raise ValueError(f"{_short(text)} {cast}; must be {rule}")
    return value


def positive_float32(text: str) -> float:
    """A float > 0 that stays finite and non-zero in float32."""
    return _float32(text, allow_zero=False)


def non_negative_float32(text: str) -> float:
    """0, or a float > 0 that stays finite and non-zero in float32."""
    return _float32(text, allow_zero=True)


def _int(text: str, minimum: int, maximum: int, bounds: str | None = None) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{_short(repr(text))} is not an integer") from None
    if not minimum <= value <= maximum:
        bounds = bounds or f"[{minimum}, {maximum}]"
        raise ValueError(f"must be an integer in {bounds}, got {_short(text.strip())}")
    return value


def _short(text: str, limit: int = 40) -> str:
    """``text`` cut to ``limit`` characters for a message (huge numbers stay readable)."""
    return text if len(text) <= limit else f"{text[: limit - 3]}... ({len(text)} characters)"


def positive_int(text: str) -> int:
    """An integer in [1, 2**31 - 1] (counts are int32 in the planners)."""
    return _int(text, 1, INT32_MAX)


def non_negative_int(text: str) -> int:
    """An integer in [0, 2**31 - 1]."""
    return _int(text, 0, INT32_MAX)


def layer_widths(text: str) -> tuple[int, ...]:
    """Hidden layer widths as comma-separated positive integers, e.g. ``512,512,512``."""
    parts = text.split(",")
    try:
        return tuple(_int(part.strip(), 1, INT32_MAX) for part in parts)
    except ValueError:
        raise ValueError(
            f"must be comma-separated positive integers (e.g. 256,256), got {_short(repr(text))}"
        ) from None


def seed(text: str) -> int:
    """A PRNG seed, an integer in [0, 2**32).

    JAX keys hold 32 bits of seed: 2**32 would silently give seed 0's results.
    """
    return _int(text, 0, SEED_LIMIT - 1, "[0, 2**32) (at most 4294967295)")


def nonempty_path(text: str) -> str:
    """A path that is not empty and that the file system can encode.

    An empty path would silently mean the current folder (or no file at all).
    """
    if not text.strip():
        raise ValueError("must be a path, got an empty string")
    if "\0" in text:
        raise ValueError(f"{text!r} holds a NUL character")
    try:
        os.fsencode(text)
    except UnicodeError:
        raise ValueError(f"{text!r} cannot be encoded as a file name") from None
    return text
