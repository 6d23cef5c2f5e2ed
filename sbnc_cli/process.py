"""Process-wide settings of command-line runs (never made by the library)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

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
