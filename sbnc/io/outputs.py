"""Output paths checked before a run, and run folders locked for one writer at a time.

Every command checks each path it will write before it computes (:func:`check_file` for a
file flag, :func:`check_folder` for a folder flag): the check makes the missing parent
folders, writes and removes a probe file where the output will go, and removes the
folders it made, so a path that cannot be written (a missing parent under a file, a
read-only file system, ``/proc``, a folder where a file is wanted or the reverse) fails
in one line before any compute, and a path that can leaves nothing behind.

A command that owns a run folder (``selfplay``, ``table1``, ``sim2real``) holds
:func:`run_folder_lock` on it for the whole run: an exclusive ``flock`` on the folder,
marked as a run folder by ``FOLDER/.sbnc.lock``, with the holder's pid, host and command
in ``FOLDER/.sbnc.lock.holder``. The kernel drops the lock when its holder dies, so a lock
left by a killed run is taken over by the next one. Taking the lock also removes the
temporaries that killed atomic writes (:func:`sbnc.io.files.write_atomic`) left in the folder.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import fcntl
import json
import os
import re
import socket
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path

from sbnc.io.files import temporary_path, write_json

LOCK_NAME = ".sbnc.lock"
"""The lock file of a run folder."""
HOLDER_NAME = ".sbnc.lock.holder"
"""The sidecar naming the lock's holder (pid, host, command, since), JSON."""

# What sbnc.io.files.write_atomic (and the probe below) name their temporaries:
# .NAME.PID.HEX32.tmp in the target's folder.
TEMPORARY = re.compile(r"\..+\.(\d+)\.[0-9a-f]{32}\.tmp")


class OutputError(ValueError):
    """An output path that cannot be written (a ``ValueError``: bad input, exit code 2)."""


class FolderInUseError(OutputError):
    """A run folder locked by another process."""


def one_line(text: str) -> str:
    """``text`` with line breaks and other control characters escaped (one line)."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


def _reason(err: OSError) -> str:
    return one_line(err.strerror or str(err))


def _probe(folder: Path, name: str = "sbnc-probe") -> None:
    """Make ``folder`` (and missing parents), write and remove a file in it, undo the folders.

    The probe file is named like :func:`sbnc.io.files.write_atomic`'s temporary for ``name``,
    so a name too long for the file system fails here too.

    Raises:
        OSError: whatever stops a file from being written there.
    """
    missing = []
    existing = folder
    while not os.path.lexists(existing):
        missing.append(existing)
        existing = existing.parent
    if not existing.is_dir():
        raise NotADirectoryError(20, "Not a directory", str(existing))
    made = []
    try:
        for path in reversed(missing):
            path.mkdir()
            made.append(path)
        probe = temporary_path(folder / name)
        try:
            with open(probe, "xb") as f:
                f.write(b"probe\n")
                f.flush()
                os.fsync(f.fileno())
        finally:
            # Also when the write failed (a full disk leaves the created file behind); a run
            # taking this folder's lock right now may have removed it already.
            with contextlib.suppress(FileNotFoundError):
                os.unlink(probe)
    finally:
        for path in reversed(made):
            with contextlib.suppress(OSError):
                path.rmdir()


def _raw(flag: str, path: str | Path, kind: str) -> str:
    raw = os.fspath(path)
    if not raw.strip():
        raise OutputError(f"{flag}: needs a {kind} path, got {raw!r}")
    if "\0" in raw:
        raise OutputError(f"{flag} {one_line(raw)}: holds a NUL character")
    return raw


def _cannot(flag: str, shown: str, err: OSError | ValueError, checked: Path) -> OutputError:
    reason = _reason(err) if isinstance(err, OSError) else one_line(str(err))
    where = getattr(err, "filename", None)
    at = f" ({one_line(where)})" if where and not str(where).startswith(str(checked)) else ""
    return OutputError(f"{flag} {shown}: cannot write there: {reason}{at}")


def check_file(flag: str, path: str | Path) -> Path:
    """Check that a file can be written at ``path`` (see the module doc).

    Args:
        flag: the option that named it (for the message), e.g. ``"--json"``.
        path: the file.

    Returns:
        The path.

    Raises:
        OutputError: one line naming the flag, the path and why.
    """
    raw = _raw(flag, path, "file")
    path, shown = Path(raw), one_line(raw)
    if raw.endswith(("/", os.sep)) or path.name in ("", ".", ".."):
        raise OutputError(f"{flag} {shown}: names a folder; give a file path")
    if path.is_symlink():
        # Results are written through a link to its target (sbnc.io.files.write_atomic), which
        # is then the path to check; a link that never reaches a file is refused.
        try:
            os.stat(path)
        except OSError as err:
            if err.errno == errno.ELOOP:
                raise OutputError(f"{flag} {shown}: is a symbolic link loop") from None
        path = Path(os.path.realpath(path))
    if path.is_dir():
        raise OutputError(f"{flag} {shown}: is a folder; give a file path")
    if os.path.lexists(path) and not path.is_file():
        # The atomic write would replace it (a device, a pipe, a socket) with a file.
        raise OutputError(f"{flag} {shown}: exists and is not a regular file")
    try:
        _probe(path.parent, path.name)
    except (OSError, ValueError) as err:
        raise _cannot(flag, shown, err, path.parent) from None
    return Path(raw)


def check_folder(flag: str, path: str | Path) -> Path:
    """Check that ``path`` is (or can be made) a folder that files can be written in.

    Raises:
        OutputError: one line naming the flag, the path and why.
    """
    raw = _raw(flag, path, "folder")
    path, shown = Path(raw), one_line(raw)
    if os.path.lexists(path) and not path.is_dir():
        raise OutputError(f"{flag} {shown}: exists and is not a folder")
    try:
        _probe(path)
    except (OSError, ValueError) as err:
        raise _cannot(flag, shown, err, path) from None
    return path


def check_outputs(
    files: Mapping[str, str | Path | None] | None = None,
    folders: Mapping[str, str | Path | None] | None = None,
) -> None:
    """Check every output of a command at once: each writable, no two the same file.

    Args:
        files: flag -> file path (None: not asked for).
        folders: flag -> folder path (None: not asked for).

    Raises:
        OutputError: for the first path that cannot be written, or two flags naming the
            same file (the second would overwrite the first).
    """
    files, folders = dict(files or {}), dict(folders or {})
    for flag, path in folders.items():
        if path is not None:
            check_folder(flag, path)
    seen: dict[str, str] = {}
    for flag, path in files.items():
        if path is None:
            continue
        check_file(flag, path)
        key = os.path.realpath(os.path.abspath(path))
        if key in seen:
            raise OutputError(
                f"{seen[key]} and {flag} name the same file {one_line(os.fspath(path))}; "
                "give each its own path"
            )
        seen[key] = flag


# ---------------------------------------------------------------------------
# Run-folder locks
# ---------------------------------------------------------------------------


def remove_temporaries(folder: str | Path) -> list[Path]:
    """Remove the temporaries killed atomic writes left under ``folder``; returns them.

    Only files named like :func:`sbnc.io.files.write_atomic`'s temporaries
    (``.NAME.PID.HEX.tmp``) are removed, never those of this process, and subfolders
    that are run folders of their own (they hold a lock file) are left to their owners.
    Call it while holding the folder's lock: no other process then writes there.
    """
    removed = []
    me = str(os.getpid())
    for root, dirs, names in os.walk(folder):
        if Path(root) != Path(folder) and LOCK_NAME in names:
            dirs[:] = []
            continue
        for name in names:
            match = TEMPORARY.fullmatch(name)
            if match and match.group(1) != me:
                path = Path(root) / name
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
                    removed.append(path)
    return removed


def read_holder(folder: str | Path) -> dict | None:
    """The holder record of ``folder``'s lock (pid, host, command, since), if readable."""
    try:
        holder = json.loads((Path(folder) / HOLDER_NAME).read_text())
    except (OSError, ValueError):
        return None
    return holder if isinstance(holder, dict) else None


def describe_holder(holder: dict | None) -> str:
    """A one-line description of a lock holder."""
    if not holder:
        return "another process (it has not named itself yet)"
    parts = [f"pid {holder.get('pid')} on {holder.get('host')}"]
    if holder.get("since"):
        parts.append(f"since {holder['since']}")
    if holder.get("command"):
        parts.append(f"running {holder['command']!s}")
    return one_line(", ".join(parts))


# Locks this process holds, by folder: a nested acquisition (the command line,
# then the library it calls) shares the outer one instead of blocking on itself.
_HELD: dict[str, list] = {}


@contextlib.contextmanager
def run_folder_lock(
    folder: str | Path, flag: str = "--out", command: str | None = None
) -> Iterator[Path]:
    """Hold the exclusive lock on run folder ``folder`` (created if missing).

    The lock is an ``flock`` on the folder itself, so deleting ``.sbnc.lock`` (the marker
    that names a run folder) cannot let a second writer in. On taking it, it removes stale
    temporaries (:func:`remove_temporaries`) and records this process as the holder; on
    leaving it removes the holder record, and a folder it made that holds nothing else
    (a run refused or failed before writing) is removed again. Re-entering it in the
    process that holds it is a no-op.

    Args:
        folder: the run folder.
        flag: the option that named it (for the message).
        command: the holder's command line for the record; default ``sys.argv``.

    Raises:
        FolderInUseError: one line naming the holder, if another process holds the lock.
        OutputError: if the folder cannot be made or locked.
    """
    folder = Path(folder)
    shown = one_line(str(folder))
    # The folder and any missing parents, deepest first: removed again if left empty.
    made = [p for p in (folder, *folder.parents) if not os.path.lexists(p)]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as err:
        raise OutputError(f"{flag} {shown}: cannot make the folder: {_reason(err)}") from None
    key = os.path.realpath(folder)
    held = _HELD.get(key)
    if held is not None:
        os.close(fd)
        held[1] += 1
        try:
            yield folder
        finally:
            held[1] -= 1
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        os.close(fd)
        if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            raise FolderInUseError(
                f"{flag} {shown} is in use by {describe_holder(read_holder(folder))}; "
                "wait for it to finish or choose another folder"
            ) from None
        raise OutputError(f"{flag} {shown}: cannot lock it: {_reason(err)}") from None
    _HELD[key] = [fd, 1]
    holder_path = folder / HOLDER_NAME
    try:
        (folder / LOCK_NAME).touch()
        remove_temporaries(folder)
        record = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": one_line(command if command is not None else " ".join(sys.argv)),
            "since": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        }
        write_json(holder_path, record)
        yield folder
    finally:
        del _HELD[key]
        with contextlib.suppress(OSError):
            holder_path.unlink()
        if made:
            _remove_if_unused(made)
        os.close(fd)  # releases the flock


def _remove_if_unused(made: list[Path]) -> None:
    """Remove the run folder ``made[0]`` if it holds only its lock marker, then its made parents."""
    with contextlib.suppress(OSError):
        if {p.name for p in made[0].iterdir()} <= {LOCK_NAME}:
            (made[0] / LOCK_NAME).unlink(missing_ok=True)
            for path in made:
                path.rmdir()
