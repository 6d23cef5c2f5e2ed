"""The one skeleton every ``sbnc`` command runs; each command supplies what differs."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Generic, TypeVar

from sbnc_cli.backend import Shape, auto_backend

ConfigT = TypeVar("ConfigT")


@dataclass(frozen=True)
class Outputs:
    """What a command will write, checked before it computes.

    Attributes:
        files: flag -> file path (None: not asked for).
        folder: (flag, path) of the run folder, made and locked for the run; None for a
            command without one.
    """

    files: Mapping[str, str | Path | None] = field(default_factory=dict)
    folder: tuple[str, str | Path] | None = None


@dataclass(frozen=True)
class Run:
    """A run's provenance, taken once its input is checked and before it computes.

    Attributes:
        command: the command line, as the run folder's lock and result files record it.
        commit: the checkout's commit (None when installed), read before the run so that
            it names the code that ran.
        start: ``time.perf_counter()`` at the start.
    """

    command: str
    commit: str | None
    start: float

    def elapsed(self) -> float:
        """Seconds since the start."""
        return time.perf_counter() - self.start

    def meta(self, **fields: Any) -> dict[str, Any]:
        """The result files' provenance: command, commit and device, then ``fields``."""
        from sbnc.io.provenance import device_description

        return {
            "command": self.command,
            "commit": self.commit,
            "device": device_description(),
            **fields,
        }


class Command(ABC, Generic[ConfigT]):
    """One ``sbnc`` subcommand; calling it with the parsed arguments runs it.

    Every command runs the same steps (:meth:`__call__`):

    1. :meth:`config`: the preset, then the flags over it;
    2. :meth:`outputs`: every file and folder it writes, checked at once;
    3. :meth:`check`: the sizes, and any other refusal that needs the configuration;
    4. its run folder, if it has one, made and locked;
    5. provenance (:class:`Run`);
    6. :meth:`execute`: compute, write and report, under ``--backend auto`` resolved for
       :meth:`shape`; returns the exit code.

    Steps 1-3 raise ``ValueError`` for bad input, before anything is computed or written.
    """

    name: ClassVar[str]
    description: ClassVar[str]

    @abstractmethod
    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """Add the command's flags to ``parser``."""

    @abstractmethod
    def config(self, args: argparse.Namespace) -> ConfigT:
        """The run's configuration from the preset and the flags."""

    @abstractmethod
    def outputs(self, args: argparse.Namespace, config: ConfigT) -> Outputs:
        """The files and the run folder the run writes."""

    @abstractmethod
    def check(self, args: argparse.Namespace, config: ConfigT) -> None:
        """Refuse a run that cannot fit this machine (``ValueError``)."""

    @abstractmethod
    def shape(self, config: ConfigT) -> Shape:
        """The shape of the run's planning calls, for ``--backend auto``."""

    @abstractmethod
    def execute(self, args: argparse.Namespace, config: ConfigT, run: Run) -> int:
        """Compute, write and report; returns the exit code."""

    def fill(self, parser: argparse.ArgumentParser) -> None:
        """Make ``parser`` this command's: its description, flags and runner."""
        parser.description = self.description
        self.add_arguments(parser)
        parser.set_defaults(func=self)

    def __call__(self, args: argparse.Namespace) -> int:
        """Run the command from parsed arguments (the steps above); returns the exit code."""
        from sbnc.io.outputs import check_outputs, run_folder_lock
        from sbnc.io.provenance import git_commit

        config = self.config(args)
        outputs = self.outputs(args, config)
        folders = dict([outputs.folder]) if outputs.folder else {}
        check_outputs(files=outputs.files, folders=folders)
        self.check(args, config)
        command = " ".join(getattr(args, "argv", None) or ["sbnc", *sys.argv[1:]])
        lock = (
            run_folder_lock(outputs.folder[1], outputs.folder[0], command)
            if outputs.folder
            else contextlib.nullcontext()
        )
        explicit = getattr(args, "backend", None) not in (None, "auto")
        backend = contextlib.nullcontext() if explicit else auto_backend(lambda: self.shape(config))
        with lock, backend:
            run = Run(command, git_commit(), time.perf_counter())
            return self.execute(args, config, run)
