"""Process-wide settings of command-line runs, after checking the environment JAX reads."""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

PROCESS_SETTINGS = """\
process settings: the command line (never the library) runs PyTorch on one CPU thread,
which fixes the prior's summation order and is the fastest setting for its small layers,
and sets NCCL_NVLS_ENABLE=0 (unless set) for multi-GPU training; with --compile-cache auto
(the default) it keeps a persistent JAX compilation cache in ~/.cache/sbnc/jax on an
accelerator, where a second run of the same shapes then skips the XLA compile (off on the
CPU, where XLA:CPU logs a machine-feature error on every cache hit and gains nothing with
the C engine). Rollouts that diverge are counted and summarised in one line."""

_XLA_PROBE = "from jaxlib import xla_client; xla_client.make_cpu_client()"
"""A child's first XLA client: the point where XLA parses XLA_FLAGS (about 0.3 s)."""


def configure_process(args: argparse.Namespace) -> None:
    """Process-wide settings of command-line runs (see :data:`PROCESS_SETTINGS`).

    Raises:
        ValueError: for an ``XLA_FLAGS`` or ``JAX_PLATFORMS`` that JAX cannot start with,
            or an ``MPLBACKEND`` that matplotlib refuses.
    """
    check_matplotlib_backend()
    configure_jax(getattr(args, "compile_cache", "auto"))
    if args.command in ("selfplay", "sim2real") or getattr(args, "prior", None):
        os.environ.setdefault("NCCL_NVLS_ENABLE", "0")
        import torch

        torch.set_num_threads(1)


def check_matplotlib_backend() -> None:
    """Refuse an ``MPLBACKEND`` that matplotlib rejects, before a run that would plot.

    matplotlib reads the variable when it is first imported, which a command does only
    when it draws, after its compute; the figures themselves need no backend.
    """
    if "MPLBACKEND" not in os.environ:
        return
    try:
        import matplotlib  # noqa: F401
    except ValueError as err:
        reason = str(err).split(";")[0].removeprefix("Key backend: ")
        raise ValueError(f"MPLBACKEND: {reason}; unset it or name a backend such as agg") from None


def configure_jax(compile_cache: str = "auto") -> None:
    """Start JAX's backend for a command-line run, and set its process-wide options.

    Args:
        compile_cache: ``"on"``, ``"off"`` or ``"auto"``: on with an accelerator, where a
            persistent compilation cache lets a second run of the same command skip the XLA
            compile (tens of seconds for the contact-rich MJX models), off on the CPU, where
            XLA:CPU logs machine-feature errors on every cache hit and the C rollout
            backend compiles little.

    Raises:
        ValueError: for an ``XLA_FLAGS`` or ``JAX_PLATFORMS`` that JAX cannot start with.
    """
    check_xla_flags()
    import jax

    platform = default_platform()
    if compile_cache == "off" or (compile_cache == "auto" and platform == "cpu"):
        return
    cache = Path.home() / ".cache" / "sbnc" / "jax"
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def check_xla_flags() -> None:
    """Refuse an ``XLA_FLAGS`` that XLA would abort the process on.

    XLA parses ``XLA_FLAGS`` when it makes its first client and aborts on a flag it does
    not know, a value it cannot read or a flag file it cannot open, so with ``XLA_FLAGS``
    set a child process makes a CPU client first. Only the child's abort in XLA's flag
    parser refuses: a child that fails otherwise (a jaxlib without this entry point, a
    timeout) leaves the decision to XLA in this process.

    Raises:
        ValueError: with XLA's reason.
    """
    if not os.environ.get("XLA_FLAGS", "").strip():
        return
    try:
        child = subprocess.run(
            [sys.executable, "-c", _XLA_PROBE], capture_output=True, text=True, timeout=60
        )
    except (OSError, subprocess.SubprocessError):
        return
    fatal = re.search(r"^F.* parse_flags_from_env\.cc:\d+\] (.*)$", child.stderr, re.M)
    if child.returncode == 0 or fatal is None:
        return
    # A value XLA cannot read is named on the error line before the abort.
    value = re.search(r"^E.* command_line_flags\.cc:\d+\] (.*)$", child.stderr, re.M)
    reason = (value or fatal).group(1).strip()
    raise ValueError(f"XLA_FLAGS: XLA would abort: {reason}; fix or unset XLA_FLAGS")


def default_platform() -> str:
    """JAX's default platform, started now; a ``JAX_PLATFORMS`` it cannot start is bad input.

    Raises:
        ValueError: naming ``JAX_PLATFORMS`` when none of its platforms starts here.
    """
    import jax

    try:
        return jax.default_backend()
    except (RuntimeError, AssertionError) as err:
        platforms = os.environ.get("JAX_PLATFORMS")
        if not platforms:
            raise
        # JAX skips a CUDA platform without a visible GPU and, left with none, fails an
        # assertion without a message; its other failures say what to do.
        reason = str(err).strip().splitlines()[0] if str(err).strip() else ""
        reason = reason or (
            "none of its platforms is available on this machine (unset JAX_PLATFORMS to use "
            "what it has)"
        )
        raise ValueError(f"JAX_PLATFORMS={platforms}: {reason}") from None
