"""Tasks are found in their modules: a new task is its module, its scene and its table rows."""

from __future__ import annotations

import sys
import textwrap

import pytest

from sbnc.tasks import TASK_NAMES, find_tasks, get_task


def _package(tmp_path, monkeypatch, name, modules):
    root = tmp_path / name
    root.mkdir()
    (root / "__init__.py").write_text("")
    for module, source in modules.items():
        (root / f"{module}.py").write_text(textwrap.dedent(source))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    return name, [str(root)]


def test_a_task_module_is_all_a_new_task_needs(tmp_path, monkeypatch):
    package, path = _package(
        tmp_path,
        monkeypatch,
        "extra_tasks",
        {
            "swing": """
                from sbnc.tasks.pendulum import Pendulum

                class _Shared(Pendulum):  # no name of its own: a base, not a task
                    pass

                class Swing(_Shared):
                    name = "swing"

                class LongSwing(Swing):
                    name = "long_swing"
            """,
        },
    )
    found = find_tasks(package, path)
    # The imported Pendulum and the unnamed base are not tasks of this package.
    assert list(found) == ["swing", "long_swing"]
    assert found["long_swing"]().name == "long_swing"


def test_two_tasks_with_one_name_are_refused(tmp_path, monkeypatch):
    twin = """
        from sbnc.tasks.pendulum import Pendulum

        class Twin(Pendulum):
            name = "twin"
    """
    package, path = _package(tmp_path, monkeypatch, "twin_tasks", {"a": twin, "b": twin})
    with pytest.raises(RuntimeError, match="two tasks are named 'twin'"):
        find_tasks(package, path)


def test_the_shipped_tasks_are_found_by_name():
    assert TASK_NAMES == ("crane", "cube", "cube_quarter", "pendulum", "point_mass")
    assert all(get_task(name).name == name for name in TASK_NAMES)
