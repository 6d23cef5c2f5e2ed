"""The scripts that prepare and run the GPU measurements: they parse, refuse bad input, and run
what they are asked for."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from benchmark_scripts import REPO, run_benchmark

SCRIPTS = ("gpu_stage.sh", "gpu_carry.sh")

needs_bash = pytest.mark.skipif(shutil.which("bash") is None, reason="bash is not installed")


@needs_bash
@pytest.mark.parametrize("script", SCRIPTS)
def test_script_parses(script: str) -> None:
    done = subprocess.run(
        ["bash", "-n", str(REPO / "benchmarks" / script)], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr


@needs_bash
def test_carry_refuses_an_unknown_part_before_touching_anything(tmp_path: Path) -> None:
    # A copy, so that the check cannot remove this checkout's .whl/ or .warp/.
    (tmp_path / "benchmarks").mkdir()
    shutil.copy(REPO / "benchmarks" / "gpu_carry.sh", tmp_path / "benchmarks")
    (tmp_path / ".whl").mkdir()
    (tmp_path / ".whl" / "kept.whl").write_text("x")
    done = subprocess.run(
        ["bash", str(tmp_path / "benchmarks" / "gpu_carry.sh"), "whl", "wheels"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == ["gpu_carry.sh: unknown part 'wheels' (whl or warp)"]
    assert (tmp_path / ".whl" / "kept.whl").read_text() == "x"


def _warp_installed() -> bool:
    from mujoco.mjx import warp as mjx_warp

    return bool(mjx_warp.WARP_INSTALLED)


@pytest.mark.skipif(not _warp_installed(), reason="warp-lang is not installed")
def test_warp_agreement_runs_only_the_variants_asked_for(tmp_path: Path) -> None:
    out = tmp_path / "rows.json"
    done = run_benchmark(
        "warp_agreement.py",
        "--graph-modes",
        "default",
        "--sequences",
        "2",
        "--variants",
        "alone",
        "--json",
        str(out),
    )
    assert done.returncode == 0, done.stderr
    rows = json.loads(out.read_text())["rows"]
    assert [row["variant"] for row in rows] == ["alone"]
    assert rows[0]["departure"]["qvel"]["at_last"] == 0.0


def test_warp_agreement_refuses_a_variant_the_task_lacks() -> None:
    done = run_benchmark("warp_agreement.py", "--task", "cube", "--variants", "euler")
    assert done.returncode == 2
    last = done.stderr.strip().splitlines()[-1]
    assert last.endswith("--variants euler: only the crane has an Euler variant")
