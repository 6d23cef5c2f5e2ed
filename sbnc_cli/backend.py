"""``--backend auto`` on the command line: chosen for the run's batch shape, and said so.

Each command's planning call has a shape (states planned together x sequences per state);
:func:`auto_backend` makes ``auto`` resolve, on the first rollout, to the faster backend
for that shape (:func:`sbnc.backends.select.choose_backend`) and prints
``backend: NAME (REASON)`` to stderr. The shape is read from the same preset and flags the
command reads, after the command has validated them.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable
from typing import Any

Shape = tuple[str, int, int]
"""(task name, states per planning call, sequences per state)."""


def _sequences(planner: str, task: str, samples: int | None) -> int:
    from sbnc.planners import make_planner

    overrides = {} if samples is None else {"num_samples": samples}
    # An SBPC iteration rolls out its N samples and the current iterate.
    return make_planner(planner, task, **overrides).num_samples + 1


def _plan_shape(args: argparse.Namespace) -> Shape:
    return args.task, 1, _sequences(args.planner, args.task, args.samples)


def _table1_shape(args: argparse.Namespace) -> Shape:
    from sbnc.experiments.table1 import PRESETS, Table1Config

    config = PRESETS[args.preset] if args.preset else Table1Config()
    task = args.task or config.task
    thetas = len(set(args.thetas or config.thetas))
    seeds = args.seeds or config.seeds
    samples = args.samples if args.samples is not None else config.samples
    return task, thetas * seeds, _sequences((args.planners or config.planners)[0], task, samples)


def _selfplay_shape(args: argparse.Namespace) -> Shape:
    from learning.config import PRESETS

    config = PRESETS[args.preset]
    task = args.task or config.task
    samples = args.samples if args.samples is not None else config.num_samples
    states = args.batch_size or config.batch_size
    return task, states, _sequences(args.planner or config.planner, task, samples)


def _sim2real_shape(args: argparse.Namespace) -> Shape:
    from learning import read_checkpoint
    from sim2real.evaluate import PRESETS, Sim2RealConfig

    config = PRESETS[args.preset] if args.preset else Sim2RealConfig()
    task = read_checkpoint(args.checkpoint or config.checkpoint)["task"]
    states = (args.models or config.models) * (args.states or config.states)
    samples = args.samples if args.samples is not None else config.samples
    return task, states, _sequences("sbnc", task, samples)


_SHAPES: dict[str, Callable[[argparse.Namespace], Shape]] = {
    "plan": _plan_shape,
    "table1": _table1_shape,
    "selfplay": _selfplay_shape,
    "sim2real": _sim2real_shape,
}


def auto_backend(args: argparse.Namespace) -> contextlib.AbstractContextManager[Any]:
    """A context in which ``auto`` is the backend chosen for this command's shape.

    A command run with an explicit backend, or one without a shape, keeps the library's
    ``auto``.
    """
    shape_of = _SHAPES.get(args.command)
    if shape_of is None or getattr(args, "backend", None) not in (None, "auto"):
        return contextlib.nullcontext()

    def resolve() -> str:
        from sbnc.backends import choose_backend
        from sbnc.tasks import get_task

        task, states, sequences = shape_of(args)
        choice = choose_backend(get_task(task), states, sequences)
        print(f"backend: {choice.name} ({choice.reason})", file=sys.stderr)
        return choice.name

    from sbnc.backends import resolving_auto

    return resolving_auto(resolve)
