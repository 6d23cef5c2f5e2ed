"""argparse types of every command: the core's value checks, with their reasons shown.

argparse shows the message of an ``ArgumentTypeError`` but replaces a ``ValueError``'s by
a generic ``invalid VALUE``; each type here is a check of :mod:`sbnc.infra.argtypes` whose
``ValueError`` becomes an ``ArgumentTypeError``, so the one-line error says what is wrong.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import re
from collections.abc import Callable
from typing import Any, TypeVar

from sbnc.infra import argtypes as checks

T = TypeVar("T")

SEED_HELP = "an integer in [0, 2**32)"
"""What every command's ``--seed`` help says about its range."""


def argument_type(check: Callable[[str], T]) -> Callable[[str], T]:
    """``check`` as an argparse type: its ``ValueError`` reason becomes the error shown."""

    @functools.wraps(check)
    def parse(text: str) -> T:
        try:
            return check(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None

    return parse


positive_float = argument_type(checks.positive_float)
non_negative_float = argument_type(checks.non_negative_float)
positive_float32 = argument_type(checks.positive_float32)
non_negative_float32 = argument_type(checks.non_negative_float32)
positive_int = argument_type(checks.positive_int)
non_negative_int = argument_type(checks.non_negative_int)
seed = argument_type(checks.seed)
nonempty_path = argument_type(checks.nonempty_path)
layer_widths = argument_type(checks.layer_widths)

_DEVICE = re.compile(r"cpu|cuda(:\d+)?")


@argument_type
def torch_device(text: str) -> str:
    """A PyTorch device name, ``cpu``, ``cuda`` or ``cuda:N``.

    Only the form is checked here (parsing loads no torch); whether CUDA is available is
    the command's check, before it computes.
    """
    if not _DEVICE.fullmatch(text):
        raise ValueError(f"must be cpu, cuda or cuda:N, got {text!r}")
    return text


def with_flags(config: Any, args: argparse.Namespace, fields: tuple[str, ...]) -> Any:
    """A frozen dataclass ``config`` with each of ``fields`` set from ``args`` where given.

    A flag left at None keeps the preset's (or the class default's) value.
    """
    changes = {f: getattr(args, f) for f in fields if getattr(args, f) is not None}
    return dataclasses.replace(config, **changes)


RANGE_HELP = (
    "override one of the crane's randomisation ranges, as FIELD=LOW,HIGH (repeat for more): "
    "damping (one multiplier of every joint's damping; the published U[0.05, 20] scales a "
    "damping of 1e-4, so it changes nearly nothing), payload_mass (multiplier), kp_offset "
    "(added to each servo's kp), kv (multiplier of each servo's damping), cable_damping "
    "(N s/m on the cable), hoist_force (multiplier of the hoist's 10 N limit); or "
    "state_noise_std=STD. Defaults: the published ranges"
)


def range_item(text: str) -> tuple[str, tuple[float, ...]]:
    """``FIELD=LOW,HIGH`` (or ``state_noise_std=STD``) as (field, numbers); checked later."""
    field, sep, values = text.partition("=")
    if not sep or not field.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not FIELD=LOW,HIGH")
    try:
        numbers = tuple(float(v) for v in values.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: {values!r} are not numbers") from None
    return field.strip(), numbers


def add_range_flag(parser: argparse.ArgumentParser, flag: str, dest: str, help: str) -> None:
    """Add a repeatable ``FLAG FIELD=LOW,HIGH`` option collecting :func:`range_item` s."""
    parser.add_argument(
        flag, dest=dest, action="append", type=range_item, metavar="FIELD=LOW,HIGH", help=help
    )


def with_ranges(base: Any, items: list[tuple[str, tuple[float, ...]]] | None) -> Any:
    """``base`` (a ``CraneRandomization``) with ``--range`` items applied.

    Raises:
        ValueError: for an unknown field or a range the dataclass refuses (one line).
    """
    if not items:
        return base
    names = [f.name for f in dataclasses.fields(base)]
    changes: dict[str, Any] = {}
    for field, numbers in items:
        if field not in names:
            raise ValueError(f"--range {field}: unknown field; choose one of {', '.join(names)}")
        if field == "state_noise_std":
            if len(numbers) != 1:
                raise ValueError("--range state_noise_std takes one number, the std")
            changes[field] = numbers[0]
        elif len(numbers) != 2:
            raise ValueError(f"--range {field} takes two numbers, LOW,HIGH")
        else:
            changes[field] = numbers
    try:
        return dataclasses.replace(base, **changes)
    except ValueError as err:
        raise ValueError(f"--range: {err}") from None
