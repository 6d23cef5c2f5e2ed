"""Result files: atomic writes and strict JSON, the one place every command writes through.

A file written here is either absent (or its old version) or complete, never partial, and
every JSON file passes a strict parser: non-finite numbers are written as ``null``.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import json
import math
import os
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np


def temporary_path(path: str | Path) -> Path:
    """Where :func:`write_atomic` writes ``path``'s content before renaming it.

    A unique dot-name in the same folder, ``.NAME.PID.HEX.tmp``: the pid says whose it
    is, and :func:`sbnc.io.outputs.remove_temporaries` recognises (and removes) the ones a
    killed write left.
    """
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp")


def write_atomic(path: str | Path, write: Callable[[IO[bytes]], None]) -> None:
    """Write a file so that it is either absent/old or complete, never partial.

    A symbolic link is written through: its target gets the content and the link stays.

    Args:
        path: the target file; its folder is created if needed.
        write: writes the content to the binary file object it is given.

    Raises:
        OSError: with ``filename`` set to ``path``, whatever stopped the write (a full
            disk, say), so that every message names the file.
    """
    shown = os.fspath(path)
    path = Path(os.path.realpath(path)) if os.path.islink(path) else Path(path)
    # A unique dot-name in the same folder (so the rename is atomic); opened with "x" so
    # the file gets the usual umask permissions, unlike tempfile's private 0600 files.
    tmp = temporary_path(path)
    try:
        if os.path.islink(path):
            raise OSError(errno.ELOOP, os.strerror(errno.ELOOP))
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "xb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        # The rename is durable only once the folder's entry is on disk too.
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except BaseException as err:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(err, OSError) and err.filename != shown:
            raise OSError(err.errno, err.strerror or str(err), shown) from err
        raise


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) atomically, creating parent folders."""
    data = text.encode()
    write_atomic(path, lambda f: f.write(data))


def write_npz(path: str | Path, **arrays: Any) -> None:
    """Write ``arrays`` as an uncompressed ``.npz`` file, atomically, creating parent folders."""
    write_atomic(path, lambda f: np.savez(f, **arrays))


def finite_or_none(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, +-inf) replaced by None, recursively.

    Tuples become lists and numpy scalars and arrays become Python values, so the result
    is what :func:`json.dumps` writes with ``allow_nan=False``.
    """
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_none(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, str):
        return finite_or_none(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps_json(payload: Any) -> str:
    """Strict JSON text of ``payload``: non-finite numbers become ``null``."""
    return json.dumps(finite_or_none(payload), indent=2, allow_nan=False) + "\n"


def write_json(path: str | Path, payload: Any) -> None:
    """Write ``payload`` as indented, strict JSON, atomically, creating parent folders.

    Non-finite numbers are written as ``null`` (bare ``NaN``/``Infinity`` are not JSON).
    """
    write_text(path, dumps_json(payload))


def write_csv(path: str | Path, rows: list[dict[str, Any]], fieldnames: list[str]) -> None:
    """Write ``rows`` (dicts keyed by ``fieldnames``) as CSV with a header, atomically."""
    buffer = io.StringIO(newline="")
    writer = csv.DictWriter(buffer, fieldnames=fieldnames)
    writer.writeheader()
    writer.writerows(rows)
    write_text(path, buffer.getvalue())
