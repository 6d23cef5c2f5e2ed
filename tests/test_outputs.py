"""Output files and run-folder locks under hostile conditions: full disks, links, lost locks."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import time

import pytest

from sbnc.io import outputs
from sbnc.io.files import write_json
from sbnc.io.outputs import (
    HOLDER_NAME,
    LOCK_NAME,
    FolderInUseError,
    OutputError,
    check_file,
    run_folder_lock,
)


@pytest.fixture
def full_disk(monkeypatch):
    """Every fsync fails as on a full disk (the write itself was buffered)."""

    def fsync(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", fsync)


def test_a_probe_on_a_full_disk_leaves_no_temporary(tmp_path, full_disk):
    with pytest.raises(OutputError, match="No space left on device"):
        check_file("--json", tmp_path / "x.json")
    assert list(tmp_path.iterdir()) == []


def test_a_write_on_a_full_disk_names_the_file_and_leaves_the_old_content(tmp_path, monkeypatch):
    target = tmp_path / "results.json"
    write_json(target, {"old": 1})

    def fsync(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", fsync)
    with pytest.raises(OSError) as info:
        write_json(target, {"new": 2})
    assert info.value.errno == errno.ENOSPC
    assert info.value.filename == str(target)
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]
    assert '"old": 1' in target.read_text()


def test_a_symbolic_link_is_written_through_and_stays_a_link(tmp_path):
    target = tmp_path / "target.json"
    target.write_text("{}\n")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    assert check_file("--json", link) == link
    write_json(link, {"a": 1})
    assert link.is_symlink()
    assert '"a": 1' in target.read_text()


def test_a_dangling_link_creates_its_target(tmp_path):
    link = tmp_path / "link.json"
    link.symlink_to(tmp_path / "new.json")
    check_file("--json", link)
    write_json(link, [1])
    assert link.is_symlink() and (tmp_path / "new.json").read_text().startswith("[")


def test_a_symbolic_link_loop_is_refused_in_one_line(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.symlink_to(b)
    b.symlink_to(a)
    with pytest.raises(OutputError, match="symbolic link loop") as info:
        check_file("--json", a)
    assert "\n" not in str(info.value)
    with pytest.raises(OSError) as err:
        write_json(a, {})
    assert err.value.errno == errno.ELOOP and err.value.filename == str(a)


HOLD = """
import sys, time
from sbnc.io.outputs import run_folder_lock
with run_folder_lock(sys.argv[1], command="holder"):
    print("held", flush=True)
    time.sleep(60)
"""


def test_deleting_the_lock_marker_does_not_let_a_second_writer_in(tmp_path):
    folder = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        (folder / LOCK_NAME).unlink()
        (folder / HOLDER_NAME).unlink()
        with pytest.raises(FolderInUseError, match="is in use by"), run_folder_lock(folder):
            pass
    finally:
        holder.kill()
        holder.wait()
    # The kernel drops a killed holder's lock: the folder can be taken over.
    deadline = time.monotonic() + 10
    while True:
        try:
            with run_folder_lock(folder):
                break
        except FolderInUseError:
            assert time.monotonic() < deadline
            time.sleep(0.1)


def test_a_refused_run_leaves_no_folder_it_made(tmp_path):
    folder = tmp_path / "new" / "run"
    with pytest.raises(ValueError, match="refused"), run_folder_lock(folder):
        raise ValueError("refused")
    assert list(tmp_path.iterdir()) == []


def test_a_folder_that_existed_or_got_results_is_kept(tmp_path):
    existing = tmp_path / "existing"
    existing.mkdir()
    with run_folder_lock(existing):
        pass
    assert existing.is_dir()
    made = tmp_path / "made"
    with run_folder_lock(made):
        write_json(made / "results.json", {})
    assert sorted(p.name for p in made.iterdir()) == [LOCK_NAME, "results.json"]


def test_a_nested_lock_is_shared_by_its_process(tmp_path):
    with run_folder_lock(tmp_path / "run") as folder:
        with run_folder_lock(folder):
            assert (folder / HOLDER_NAME).is_file()
        assert (folder / HOLDER_NAME).is_file()
    assert outputs._HELD == {}
