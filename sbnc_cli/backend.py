"""``--backend auto`` on the command line: chosen for the run's batch shape, and said so.

Each command's planning call has a shape (states planned together x sequences per state);
:func:`auto_backend` makes ``auto`` resolve, on the first rollout, to the faster backend
for that shape (:func:`sbnc.backends.select.choose_backend`) and prints
``backend: NAME (REASON)`` to stderr. Each command reads its shape from the configuration
it has built and checked.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable
from typing import Any

Shape = tuple[str, int, Any]
"""(task name, states per planning call, the planner)."""


def auto_backend(shape: Callable[[], Shape]) -> contextlib.AbstractContextManager[Any]:
    """A context in which ``auto`` is the backend chosen for the shape ``shape()`` returns.

    ``shape`` is called on the first rollout that asks for ``auto``, so a run that names
    its backend, or fails before it plans, measures nothing.
    """

    def resolve() -> str:
        from sbnc.backends import choose_backend
        from sbnc.tasks import get_task

        task, states, planner = shape()
        # An SBPC iteration rolls out its N samples and the current iterate.
        choice = choose_backend(get_task(task), states, planner.num_samples + 1)
        print(f"backend: {choice.name} ({choice.reason})", file=sys.stderr)
        return choice.name

    from sbnc.backends import resolving_auto

    return resolving_auto(resolve)
