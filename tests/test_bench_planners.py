"""The planner benchmark runs as a user runs it and writes consistent rows."""

from __future__ import annotations

import json

import pytest
from benchmark_scripts import run_benchmark


@pytest.mark.timeout(300)
def test_bench_planners_times_the_rollout_the_evaluation_and_each_planner_and_its_loop(tmp_path):
    out = tmp_path / "bench.json"
    done = run_benchmark(
        "bench_planners.py",
        *("--tasks", "pendulum", "--samples", "4", "--iterations", "2", "--repeats", "1"),
        *("--backend", "c", "--planners", "mppi", "sbnc", "--loop", "--json", str(out)),
    )
    assert done.returncode == 0, done.stderr
    data = json.loads(out.read_text())
    rows = data["rows"]
    assert [r["planner"] for r in rows] == [
        *("rollout", "evaluate", "mppi-loop", "mppi", "sbnc-loop", "sbnc")
    ]
    assert data["meta"]["iterations"] == 2 and data["meta"]["loop"] is True
    rollout_s = rows[0]["iteration_s"]
    for row in rows:
        assert (row["task"], row["samples"], row["backend"]) == ("pendulum", 4, "c")
        assert row["iteration_s"] > 0 and row["compile_s"] >= 0
        assert row["ratio"] == pytest.approx(row["iteration_s"] / rollout_s)
        # Every row counts the same N + 1 sequences over the horizon.
        assert row["steps_per_s"] * row["iteration_s"] == pytest.approx(
            rows[0]["steps_per_s"] * rollout_s
        )
    assert "evaluate" in done.stdout
