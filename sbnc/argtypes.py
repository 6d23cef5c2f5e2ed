"""Argument types and config helpers shared by every command-line entry (argparse types).

They live in the core so that each layer's command (``table1`` here, ``selfplay`` in
``learning``, ``sim2real`` above it) can validate its flags without importing the CLI.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
from typing import Any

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


def _float32(text: str, allow_zero: bool) -> float:
    """A float that stays finite, and non-zero unless it is 0, once cast to float32.

    The planners compute in float32: 1e308 would become inf there and 1e-300 would become
    0. Subnormal float32 values (below about 1.2e-38) are refused too: XLA flushes them
    to zero.
    """
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{_short(repr(text))} is not a number") from None
    rule = (
        f"0 or a float32 number in [{FLOAT32_TINY:.2g}, {FLOAT32_MAX:.3g}]"
        if allow_zero
        else f"a float32 number in [{FLOAT32_TINY:.2g}, {FLOAT32_MAX:.3g}]"
    )
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise argparse.ArgumentTypeError(f"must be {rule}, got {_short(text)}")
    if value > FLOAT32_MAX or 0 < value < FLOAT32_TINY:
        cast = (
            "overflows to inf in float32"
            if value > 1
            else "underflows to 0 in float32"
            if value < float(np.float32(1.4e-45))
            else "is subnormal in float32 (XLA flushes it to 0)"
        )
        raise argparse.ArgumentTypeError(f"{_short(text)} {cast}; must be {rule}")
    return value


def positive_float32(text: str) -> float:
    """argparse type: a float > 0 that stays finite and non-zero in float32."""
    return _float32(text, allow_zero=False)


def non_negative_float32(text: str) -> float:
    """argparse type: 0, or a float > 0 that stays finite and non-zero in float32."""
    return _float32(text, allow_zero=True)


def _int(text: str, minimum: int, maximum: int, bounds: str | None = None) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{_short(repr(text))} is not an integer") from None
    if not minimum <= value <= maximum:
        bounds = bounds or f"[{minimum}, {maximum}]"
        raise argparse.ArgumentTypeError(
            f"must be an integer in {bounds}, got {_short(text.strip())}"
        )
    return value


def _short(text: str, limit: int = 40) -> str:
    """``text`` cut to ``limit`` characters for a message (huge numbers stay readable)."""
    return text if len(text) <= limit else f"{text[: limit - 3]}... ({len(text)} characters)"


def positive_int(text: str) -> int:
    """argparse type: an integer in [1, 2**31 - 1] (counts are int32 in the planners)."""
    return _int(text, 1, INT32_MAX)


def non_negative_int(text: str) -> int:
    """argparse type: an integer in [0, 2**31 - 1]."""
    return _int(text, 0, INT32_MAX)


def seed(text: str) -> int:
    """argparse type: a PRNG seed, an integer in [0, 2**32).

    JAX keys hold 32 bits of seed: 2**32 would silently give seed 0's results.
    """
    return _int(text, 0, SEED_LIMIT - 1, "[0, 2**32) (at most 4294967295)")


SEED_HELP = "an integer in [0, 2**32)"
"""What every command's ``--seed`` help says about its range."""


def nonempty_path(text: str) -> str:
    """argparse type: a path that is not empty and that the file system can encode.

    An empty path would silently mean the current folder (or no file at all).
    """
    if not text.strip():
        raise argparse.ArgumentTypeError("must be a path, got an empty string")
    if "\0" in text:
        raise argparse.ArgumentTypeError(f"{text!r} holds a NUL character")
    try:
        os.fsencode(text)
    except UnicodeError:
        raise argparse.ArgumentTypeError(f"{text!r} cannot be encoded as a file name") from None
    return text


_DEVICE = re.compile(r"cpu|cuda(:\d+)?")


def torch_device(text: str) -> str:
    """argparse type: a PyTorch device name, ``cpu``, ``cuda`` or ``cuda:N``.

    Only the form is checked here (the core does not import torch); whether CUDA is
    available is the command's check, before it computes.
    """
    if not _DEVICE.fullmatch(text):
        raise argparse.ArgumentTypeError(f"must be cpu, cuda or cuda:N, got {text!r}")
    return text


def with_flags(config: Any, args: argparse.Namespace, fields: tuple[str, ...]) -> Any:
    """A frozen dataclass ``config`` with each of ``fields`` set from ``args`` where given.

    A flag left at None keeps the preset's (or the class default's) value.
    """
    changes = {f: getattr(args, f) for f in fields if getattr(args, f) is not None}
    return dataclasses.replace(config, **changes)
