"""Tests of what the installed package carries: its MJCF scenes and its provenance stamp."""

from __future__ import annotations

import fnmatch
import os
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

import sbnc
from sbnc.io import provenance
from sbnc.tasks.base import MODELS_DIR, Task

REPO = Path(__file__).resolve().parents[1]
SCENES = ("crane.xml", "cube.xml", "pendulum.xml", "point_mass.xml")

needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")
IDENTITY = ("-c", "user.name=t", "-c", "user.email=t@example.com", "-c", "commit.gpgsign=false")


def _git(cwd: Path, *args: str) -> str:
    """Run git in ``cwd`` with a throwaway identity, isolated from the outer environment."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}
    out = subprocess.run(
        ["git", *IDENTITY, *args], cwd=cwd, env=env, capture_output=True, text=True, check=True
    )
    return out.stdout.strip()


def _repo_with_commit(root: Path) -> str:
    """Make ``root`` a git work tree with one commit; returns the commit id."""
    root.mkdir(parents=True, exist_ok=True)
    _git(root, "init", "-q")
    _git(root, "commit", "-q", "--allow-empty", "-m", "init")
    return _git(root, "rev-parse", "HEAD")


def _package(root: Path, project_name: str | None) -> Path:
    """Make a fake ``sbnc`` package folder under ``root``; returns the package folder.

    A ``pyproject.toml`` naming ``project_name`` goes beside it, none if that is None.
    """
    package_dir = root / "sbnc"
    package_dir.mkdir(parents=True)
    (package_dir / "__init__.py").write_text("")
    if project_name is not None:
        (root / "pyproject.toml").write_text(f'[project]\nname = "{project_name}"\n')
    return package_dir


# Scenes ---------------------------------------------------------------------


def test_every_scene_is_package_data_and_compiles_alone():
    files = sorted(p.name for p in MODELS_DIR.iterdir() if p.is_file())
    assert files == sorted(SCENES)
    for name in SCENES:
        text = (MODELS_DIR / name).read_text()
        # load_model hands MuJoCo one extracted file: a scene must not pull in others.
        assert "<include" not in text and "file=" not in text, name
        assert Task.load_model(name).nq > 0


def test_package_data_patterns_cover_the_models_folder():
    config = tomllib.loads((REPO / "pyproject.toml").read_text())
    patterns = config["tool"]["setuptools"]["package-data"]["sbnc"]
    for path in MODELS_DIR.iterdir():
        relative = f"models/{path.name}"
        assert any(fnmatch.fnmatch(relative, p) for p in patterns), f"{relative} is not shipped"


def test_top_level_models_folder_is_the_package_folder():
    # The repository shows models/ at the top; it must be the same files the wheel ships.
    top = REPO / "models"
    if not top.exists():
        pytest.skip("not running from the repository checkout")
    assert top.resolve() == Path(str(MODELS_DIR)).resolve()


# Provenance -----------------------------------------------------------------


@needs_git
def test_commit_of_this_projects_checkout(tmp_path):
    commit = _repo_with_commit(tmp_path / "checkout")
    package_dir = _package(tmp_path / "checkout", "sbnc")
    assert provenance.project_checkout(package_dir) == (tmp_path / "checkout").resolve()
    assert provenance.git_commit(package_dir) == commit
    assert provenance.code_version(package_dir) == f"{sbnc.__version__}+g{commit[:12]}"


@needs_git
def test_no_commit_when_installed_inside_another_repository(tmp_path):
    # A user's repository with a virtual environment inside it: the package's parent is
    # site-packages, which has no pyproject.toml.
    _repo_with_commit(tmp_path / "user")
    package_dir = _package(tmp_path / "user" / ".venv" / "lib" / "site-packages", None)
    assert provenance.project_checkout(package_dir) is None
    assert provenance.git_commit(package_dir) is None
    assert provenance.code_version(package_dir) == sbnc.__version__


@needs_git
def test_no_commit_when_copied_to_the_top_of_another_project(tmp_path):
    _repo_with_commit(tmp_path / "user")
    package_dir = _package(tmp_path / "user", "someone-elses-project")
    assert provenance.git_commit(package_dir) is None


@needs_git
def test_no_commit_when_a_checkout_copy_is_nested_in_another_repository(tmp_path):
    # A copy of the whole project (pyproject.toml included) vendored as a plain folder: the
    # git work tree around it is the user's, not this project's.
    _repo_with_commit(tmp_path / "user")
    package_dir = _package(tmp_path / "user" / "vendor" / "sbnc-src", "sbnc")
    assert provenance.git_commit(package_dir) is None


def test_no_commit_outside_git(tmp_path):
    package_dir = _package(tmp_path / "unpacked", "sbnc")
    assert provenance.git_commit(package_dir) is None


def test_default_is_the_running_package():
    """Without arguments, the checkout (and commit) of the sbnc package that is imported."""
    package_root = Path(sbnc.__file__).resolve().parents[1]
    # Decided here without provenance's code: a checkout is a git top level whose
    # pyproject.toml names this project.
    pyproject = package_root / "pyproject.toml"
    try:
        toplevel = _git(package_root, "rev-parse", "--show-toplevel")
    except (OSError, subprocess.CalledProcessError):
        toplevel = None
    in_checkout = (
        toplevel is not None
        and pyproject.is_file()
        and Path(toplevel).resolve() == package_root
        and 'name = "sbnc"' in pyproject.read_text()
    )
    if not in_checkout:
        assert provenance.project_checkout() is None and provenance.git_commit() is None
        return
    assert provenance.project_checkout() == package_root
    assert provenance.git_commit() == _git(package_root, "rev-parse", "HEAD")
