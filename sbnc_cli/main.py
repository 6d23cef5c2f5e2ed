"""The ``sbnc`` entry point: one parser over every layer's subcommands."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path


class OneLineErrorParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (exit code 2), no usage dump."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


PROCESS_SETTINGS = """\
process settings: the command line (never the library) runs PyTorch on one CPU thread,
which fixes the prior's summation order and is the fastest setting for its small layers,
and sets NCCL_NVLS_ENABLE=0 (unless set) for multi-GPU training; on an accelerator it keeps
a persistent JAX compilation cache in ~/.cache/sbnc/jax."""


def configure_process(args: argparse.Namespace) -> None:
    """Process-wide settings of command-line runs (see :data:`PROCESS_SETTINGS`)."""
    configure_jax()
    if args.command in ("selfplay", "sim2real") or getattr(args, "prior", None):
        os.environ.setdefault("NCCL_NVLS_ENABLE", "0")
        import torch

        torch.set_num_threads(1)


def configure_jax() -> None:
    """Process-wide JAX settings for command-line runs (never done at import).

    On an accelerator a persistent compilation cache lets a second run of the same
    command skip the XLA compile (tens of seconds for the contact-rich MJX models). On
    the CPU it stays off: XLA:CPU logs machine-feature errors on every cache hit, and
    the C rollout backend compiles little.
    """
    import jax

    if jax.default_backend() == "cpu":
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
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=OneLineErrorParser
    )
    add_plan_parser(sub)
    add_table1_parser(sub)
    add_selfplay_parser(sub)
    add_sim2real_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``sbnc`` command; returns the exit code (2 for bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_process(args)
    try:
        return args.func(args)
    except ValueError as err:
        # Bad input found past argparse (e.g. a checkpoint for another task): one line.
        print(f"sbnc {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
