"""Where a result came from: the code's version and commit and the device, for result files.

The commit is that of this project's own git checkout, and only when the package runs from
one (an editable install or ``PYTHONPATH``). An installed package (a wheel in
``site-packages``, or a copy vendored inside another repository) has no commit of its own
to report: asking git there would stamp the surrounding repository's commit into
checkpoints, so such installs report the package version alone.
"""

from __future__ import annotations

import os
import subprocess
import tomllib
from pathlib import Path

import sbnc

PROJECT_NAME = "sbnc"
"""The ``[project].name`` in the ``pyproject.toml`` of this project's checkout."""


def project_checkout(package_dir: Path | None = None) -> Path | None:
    """The root of this project's git checkout that ``package_dir`` lives in, else None.

    A checkout is recognised by three facts together: the package folder's parent holds a
    ``pyproject.toml`` whose ``[project].name`` is ``sbnc``, and that parent is the top
    level of a git work tree. A package installed into ``site-packages`` fails the first;
    a checkout (or copy) nested in another repository fails the last.

    Args:
        package_dir: The folder of the ``sbnc`` package; this module's folder by default.

    Returns:
        The checkout's root folder, or None when the package does not run from one (or
        git is not available).
    """
    package_dir = Path(package_dir or Path(sbnc.__file__).parent).resolve()
    root = package_dir.parent
    try:
        with open(root / "pyproject.toml", "rb") as f:
            name = tomllib.load(f).get("project", {}).get("name")
    except (OSError, tomllib.TOMLDecodeError):
        return None
    if name != PROJECT_NAME:
        return None
    toplevel = _git(root, "rev-parse", "--show-toplevel")
    if toplevel is None or Path(toplevel).resolve() != root:
        return None
    return root


def git_commit(package_dir: Path | None = None) -> str | None:
    """The commit of this project's checkout the package runs from, or None.

    None when the package is installed (not run from its checkout), when the checkout has
    no commit yet, or when git is not available; never another repository's commit.

    Args:
        package_dir: The folder of the ``sbnc`` package; this module's folder by default.

    Returns:
        The full hexadecimal commit id, or None.
    """
    root = project_checkout(package_dir)
    return None if root is None else _git(root, "rev-parse", "HEAD")


def code_version(package_dir: Path | None = None) -> str:
    """The package version, with the checkout's commit as a local label where there is one.

    Args:
        package_dir: The folder of the ``sbnc`` package; this module's folder by default.

    Returns:
        E.g. ``0.1.0+g1a2b3c4d5e6f`` from a checkout, ``0.1.0`` from an installed package.
    """
    commit = git_commit(package_dir)
    return sbnc.__version__ if commit is None else f"{sbnc.__version__}+g{commit[:12]}"


def device_description() -> str:
    """The JAX device in use, e.g. ``cpu (2 cores)`` or ``NVIDIA H100 80GB HBM3``."""
    import jax

    dev = jax.devices()[0]
    if dev.platform == "cpu":
        return f"cpu ({os.cpu_count()} cores)"
    return str(getattr(dev, "device_kind", dev.platform))


def _git(cwd: Path, *args: str) -> str | None:
    """The stripped output of ``git ARGS`` run in ``cwd``, or None if it fails or is empty."""
    # GIT_DIR and the like (set inside git hooks) would point git at another repository.
    env = {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}
    try:
        out = subprocess.run(
            ["git", *args],
            cwd=cwd,
            env=env,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None
