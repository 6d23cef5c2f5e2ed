"""Experiment 1's command on the pendulum: every file, the table's shape, valid figures."""

from __future__ import annotations

import csv
import itertools
import json

from sbnc_cli import main

PNG = b"\x89PNG\r\n\x1a\n"


def test_table1_quick_path_writes_every_file(tmp_path):
    out = tmp_path / "t1"
    code = main(
        [
            "table1",
            "--task",
            "pendulum",
            "--thetas",
            "0.15",
            "0.3",
            "0.6",
            "--seeds",
            "2",
            "--iterations",
            "6",
            "--samples",
            "8",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    for name in (
        "table1.md",
        "table1.csv",
        "fig3.png",
        "fig4_theta.png",
        "fig4_psi.png",
        "results.json",
    ):
        assert (out / name).is_file(), name
    for name in ("fig3.png", "fig4_theta.png", "fig4_psi.png"):
        assert (out / name).read_bytes()[:8] == PNG
    with (out / "table1.csv").open() as f:
        rows = list(csv.DictReader(f))
    planners = ["DIAL", "MBD", "MPPI", "PS", "SBNC"]
    assert list(rows[0]) == ["theta0", *planners, *[f"{p}_std" for p in planners]]
    assert [r["theta0"] for r in rows] == ["0.15", "0.3", "0.6", "Average"]
    results = json.loads((out / "results.json").read_text())
    for key in ("command", "commit", "device", "seeds", "final", "history", "trace"):
        assert key in results
    for planner, finals in results["final"].items():
        assert len(finals) == 3 and all(len(f) == 2 for f in finals), planner
        col = {"dial": "DIAL", "mbd": "MBD", "mppi": "MPPI", "ps": "PS", "sbnc": "SBNC"}[planner]
        means = [sum(f) / 2 for f in finals]
        for row, mean in zip(rows[:3], means, strict=True):
            assert abs(float(row[col]) - mean) < 1e-4 * max(1.0, abs(mean))
        assert abs(float(rows[3][col]) - sum(means) / 3) < 1e-4 * max(1.0, abs(means[0]))
        # Histories are best-so-far curves that end at the reported final cost.
        for hist, final in zip(results["history"][planner], finals, strict=True):
            for h, f in zip(hist, final, strict=True):
                assert len(h) == 6 and h[-1] == f
                assert all(b <= a for a, b in itertools.pairwise(h))
    # Different theta0 give different runs (the sweep really changes the noise level).
    assert results["final"]["mppi"][0] != results["final"]["mppi"][2]
    assert "| Average |" in (out / "table1.md").read_text()
