"""Progress bars that stay readable in a log: every bar of the package is made here.

On a terminal :func:`bar` is ``tqdm.auto.tqdm``, nested bars and all. Anywhere else (a CI
log, ``nohup``, a pipe) a redrawn bar turns into noise: carriage returns, and the
cursor-up codes (``ESC[A``) that tqdm moves nested bars with. There :func:`bar` prints
plain ASCII status lines instead: the outermost open bar one line at most every
:data:`LOG_INTERVAL` seconds and one at the end. A bar opened inside it stays quiet unless
it runs long: then it prints a line at most every :data:`NESTED_INTERVAL` seconds, after
the outer bar's name and count, so that a log shows progress within a long outer step.
"""

from __future__ import annotations

import itertools
import sys
from collections.abc import Iterable
from typing import Any, TextIO

from tqdm import tqdm as _tqdm

LOG_INTERVAL = 15.0
"""Seconds between status lines of a bar in a log (not a terminal)."""

NESTED_INTERVAL = 60.0
"""Seconds between status lines of a nested bar in a log; a shorter one prints none."""

_open_in_log: list[Any] = []
"""Bars open in log mode, outermost first."""


def _is_terminal(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def _in_notebook(stream: Any) -> bool:
    """A Jupyter kernel's stream (not a TTY, but it renders tqdm's widgets)."""
    return type(stream).__module__.startswith("ipykernel")


class _Lines:
    """A text stream that turns tqdm's redraws into whole lines, skipping repeats.

    A line repeats the last one when its count is the same (the text before the timings'
    ``[``): a bar closing at 100%, or a refresh while nothing advanced, would only print
    the same count again with a newer elapsed time and a stale estimate.
    """

    def __init__(self, stream: TextIO) -> None:
        self.stream, self.last = stream, None

    def write(self, text: str) -> int:
        for part in text.replace("\r", "\n").split("\n"):
            part = part.strip()
            count = part.split("[", 1)[0].rstrip()
            if part and count != self.last:
                self.stream.write(part + "\n")
                self.last = count
        return len(text)

    def flush(self) -> None:
        self.stream.flush()


def log_mode(stream: Any = None) -> bool:
    """Whether bars print plain lines: ``stream`` (default stderr) is no terminal."""
    stream = sys.stderr if stream is None else stream
    return not (_is_terminal(stream) or _in_notebook(stream))


class _LogBar(_tqdm):
    """A tqdm bar of log mode: leaves the open bars when it closes.

    A nested one prints nothing when it opens (tqdm would print its 0 count), names the
    bar it runs in, and its ``mininterval`` keeps it quiet until it has run that long.
    """

    def __init__(self, *args: Any, outer: str = "", **kwargs: Any) -> None:
        self._outer, self._opened = outer, False
        super().__init__(*args, **kwargs)
        self._opened = True

    def display(self, msg: str | None = None, pos: int | None = None) -> bool | None:
        if self._outer and not self._opened:
            return None
        if self._outer and msg is None:
            msg = f"{self._outer} > {self.__str__()}"
        return super().display(msg, pos)

    def close(self) -> None:
        # By identity: tqdm's bars compare equal by screen position.
        _open_in_log[:] = [b for b in _open_in_log if b is not self]
        super().close()


def bar(iterable: Iterable | None = None, **kwargs: Any) -> Any:
    """A tqdm progress bar (same arguments) that prints plain lines outside a terminal.

    In log mode (see the module doc) ``leave``, ``position``, ``ascii``, ``ncols`` and
    ``mininterval`` are set here; a bar opened while another is open prints only if it
    runs longer than :data:`NESTED_INTERVAL`.
    """
    if kwargs.get("disable") or not log_mode(kwargs.get("file")):
        from tqdm.auto import tqdm

        return tqdm(iterable, **kwargs)
    stream = kwargs.pop("file", None) or sys.stderr
    outer = ""
    if _open_in_log:
        parent = _open_in_log[0]
        count = f"{parent.n}/{parent.total}" if parent.total else f"{parent.n}"
        outer = f"{parent.desc or 'progress'} {count}"
    interval = NESTED_INTERVAL if outer else LOG_INTERVAL
    kwargs.update(
        leave=not outer,
        position=0,
        ascii=True,
        dynamic_ncols=False,
        ncols=None if outer else 100,
        mininterval=interval,
        maxinterval=max(interval, kwargs.get("maxinterval", 0.0)),
        file=_Lines(stream),
    )
    opened = _LogBar(iterable, outer=outer, **kwargs)
    _open_in_log.append(opened)
    return opened


_PLAN_BARS: dict[int, Any] = {}
"""Open progress bars of running jitted loops, by id: the loop carries the id as a traced
argument, so opening a new bar needs no recompilation."""
_PLAN_BAR_IDS = itertools.count(1)


class plan_bar:  # noqa: N801 - used as a context manager, like contextlib's
    """A :func:`bar` that a jitted loop advances through :func:`advance_plan_bar`.

    Entering gives the bar's id, which the loop passes to its host callback, or None when
    ``enabled`` is false (no bar, and no callback in the loop).
    """

    def __init__(self, total: int, label: str, enabled: bool) -> None:
        self.id = next(_PLAN_BAR_IDS) if enabled else None
        if enabled:
            _PLAN_BARS[self.id] = bar(total=total, desc=label, leave=False)

    def __enter__(self) -> int | None:
        return self.id

    def __exit__(self, *exc: Any) -> None:
        opened = _PLAN_BARS.pop(self.id, None)
        if opened is not None:
            opened.close()


def advance_plan_bar(bar_id: Any, iteration: Any) -> None:
    """Host callback: bar ``bar_id`` has finished iteration ``iteration`` (0-based)."""
    opened = _PLAN_BARS.get(int(bar_id))
    # Sharded runs call back once per device: set the count instead of adding to it.
    if opened is not None and int(iteration) + 1 > opened.n:
        opened.update(int(iteration) + 1 - opened.n)
