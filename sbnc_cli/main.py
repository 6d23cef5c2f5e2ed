"""The ``sbnc`` entry point: one parser over every command.

A command's module is imported only when that command is parsed, so ``sbnc --help`` and
``sbnc --version`` load neither JAX nor PyTorch.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import Any

from sbnc.io.outputs import one_line
from sbnc_cli.process import PROCESS_SETTINGS, configure_process

COMMANDS: dict[str, tuple[str, str]] = {
    "plan": ("sbnc_cli.plan", "plan from one initial state with one planner"),
    "table1": (
        "sbnc_cli.table1",
        "Experiment 1: Table I, Fig. 3 and Fig. 4 (theta0 sweep over every planner)",
    ),
    "selfplay": ("sbnc_cli.selfplay", "train the learned prior pi_LM by self-play"),
    "refit": ("sbnc_cli.refit", "fit a fresh prior once on every dataset of a self-play run"),
    "sim2real": (
        "sbnc_cli.sim2real",
        "evaluate pi_LM, pi_SBPC and pi_SBPC+LM on domain-randomised dynamics (Fig. 6)",
    ),
}
"""Command name -> (the module whose ``COMMAND`` runs it, its line in ``sbnc --help``)."""


class OneLineErrorParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (exit code 2), no usage dump."""

    def error(self, message: str):
        self.exit(2, f"{one_line(self.prog)}: error: {one_line(message)} (see --help)\n")


class VersionAction(argparse.Action):
    """``--version``: print the package version (with the checkout's commit) and exit 0.

    The version is read when the flag is given, so other commands run no git.
    """

    def __init__(
        self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None
    ):
        super().__init__(option_strings, dest, nargs=0, default=default, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from sbnc.io.provenance import code_version

        print(f"sbnc {code_version()}")
        parser.exit(0)


class LazyCommands(argparse._SubParsersAction):
    """Subcommands whose flags are added when the command is parsed, from its module."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._unfilled = set(COMMANDS)

    def __call__(self, parser, namespace, values, option_string=None):
        name = values[0]
        if name in self._unfilled:
            self._unfilled.discard(name)
            command = importlib.import_module(COMMANDS[name][0]).COMMAND
            command.fill(self._name_parser_map[name])
        super().__call__(parser, namespace, values, option_string)


def build_parser() -> argparse.ArgumentParser:
    """The ``sbnc`` parser with every subcommand (each one's flags added when parsed)."""
    parser = OneLineErrorParser(
        prog="sbnc",
        description="Sampling-based predictive control with search-based noise control.",
        epilog=PROCESS_SETTINGS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action=VersionAction, help="print the version and exit")
    parser.add_argument(
        "--compile-cache",
        choices=("auto", "on", "off"),
        default="auto",
        help="persistent JAX compilation cache in ~/.cache/sbnc/jax (auto: on with a GPU)",
    )
    sub = parser.add_subparsers(
        dest="command",
        required=True,
        metavar="COMMAND",
        parser_class=OneLineErrorParser,
        action=LazyCommands,
    )
    for name, (_, help_line) in COMMANDS.items():
        sub.add_parser(name, help=help_line)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``sbnc`` command; returns the exit code.

    0: done; 1: the run finished but every final cost is non-finite; 2: bad input, found
    by argparse or by the command's checks before it computes (one line on stderr), or,
    as a last resort, a file-system error or an out-of-memory error during the run (one
    line too, never a traceback); 130: interrupted.
    """
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.argv = ["sbnc", *argv]
    command = f"sbnc {args.command}"
    try:
        configure_process(args)
        from sbnc.infra.diagnostics import count_divergences

        with count_divergences() as divergences:
            code = args.func(args)
        if divergences.diverged:
            print(f"{command}: {divergences.summary()}", file=sys.stderr)
        return code
    except ValueError as err:
        # Bad input found past argparse (e.g. a checkpoint for another task): one line.
        return _fail(command, err)
    except MemoryError as err:
        return _fail(command, f"out of memory{f' ({err})' if str(err) else ''}; ask for less")
    except OSError as err:
        # A file-system failure the checks could not foresee (a full disk, a folder
        # removed mid-run): the error, not a traceback.
        return _fail(command, err)
    except KeyboardInterrupt:
        print(f"{command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        if _resource_exhausted(err):
            first = str(err).strip().splitlines()[0] if str(err).strip() else ""
            return _fail(command, f"out of memory (XLA: {first}); ask for less")
        raise


def _fail(command: str, err: object) -> int:
    print(f"{command}: error: {one_line(err)}", file=sys.stderr)
    return 2


def _resource_exhausted(err: BaseException) -> bool:
    """An XLA out-of-memory error (``RESOURCE_EXHAUSTED``, or a ``MemoryError`` raised in a
    host callback such as the C rollouts), under any JAX version's name."""
    names = {c.__name__ for c in type(err).__mro__}
    text = str(err)
    return bool(names & {"XlaRuntimeError", "JaxRuntimeError"}) and any(
        sign in text for sign in ("RESOURCE_EXHAUSTED", "MemoryError", "Out of memory")
    )


if __name__ == "__main__":
    sys.exit(main())
