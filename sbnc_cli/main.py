"""The ``sbnc`` entry point: one parser over every layer's subcommands."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from sbnc.diagnostics import count_divergences
from sbnc.outputs import one_line
from sbnc_cli.backend import auto_backend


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
        from sbnc.provenance import code_version

        print(f"sbnc {code_version()}")
        parser.exit(0)


PROCESS_SETTINGS = """\
process settings: the command line (never the library) runs PyTorch on one CPU thread,
which fixes the prior's summation order and is the fastest setting for its small layers,
and sets NCCL_NVLS_ENABLE=0 (unless set) for multi-GPU training; with --compile-cache auto
(the default) it keeps a persistent JAX compilation cache in ~/.cache/sbnc/jax on an
accelerator, where a second run of the same shapes then skips the XLA compile (off on the
CPU, where XLA:CPU logs a machine-feature error on every cache hit and gains nothing with
the C engine). Rollouts that diverge are counted and summarised in one line."""


def configure_process(args: argparse.Namespace) -> None:
    """Process-wide settings of command-line runs (see :data:`PROCESS_SETTINGS`)."""
    configure_jax(getattr(args, "compile_cache", "auto"))
    if args.command in ("selfplay", "sim2real") or getattr(args, "prior", None):
        os.environ.setdefault("NCCL_NVLS_ENABLE", "0")
        import torch

        torch.set_num_threads(1)


def configure_jax(compile_cache: str = "auto") -> None:
    """Process-wide JAX settings for command-line runs (never done at import).

    Args:
        compile_cache: ``"on"``, ``"off"`` or ``"auto"``: on with an accelerator, where a
            persistent compilation cache lets a second run of the same command skip the XLA
            compile (tens of seconds for the contact-rich MJX models), off on the CPU, where
            XLA:CPU logs machine-feature errors on every cache hit and the C rollout
            backend compiles little.
    """
    import jax

    if compile_cache == "off" or (compile_cache == "auto" and jax.default_backend() == "cpu"):
        return
    cache = Path.home() / ".cache" / "sbnc" / "jax"
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def build_parser() -> argparse.ArgumentParser:
    """The ``sbnc`` parser with every subcommand."""
    from learning.cli import add_selfplay_parser
    from sbnc.experiments.table1 import add_table1_parser
    from sbnc_cli.plan import add_plan_parser
    from sim2real.evaluate import add_sim2real_parser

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
        dest="command", required=True, metavar="COMMAND", parser_class=OneLineErrorParser
    )
    add_plan_parser(sub)
    add_table1_parser(sub)
    add_selfplay_parser(sub)
    add_sim2real_parser(sub)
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
        with count_divergences() as divergences, auto_backend(args):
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
