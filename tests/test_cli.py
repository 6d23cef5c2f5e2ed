"""The command line: bad input exits 2 with one line; a plan writes its JSON and plot."""

from __future__ import annotations

import json

import pytest

from sbnc.cli import main


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["plan", "--task", "nope"], "crane"),
        (["plan", "--planner", "nope"], "mppi"),
        (["plan", "--theta0", "0"], "theta0"),
        (["plan", "--theta0", "-1"], "theta0"),
        (["plan", "--theta0", "nan"], "theta0"),
        (["plan", "--iterations", "0"], "iterations"),
        (["plan", "--planner", "mppi", "--trace", "t.json"], "sbnc"),
    ],
)
def test_bad_input_exits_2_with_one_line(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        code = main(argv)
        raise SystemExit(code)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert needle in err
    assert len(err.splitlines()) == 1, err


def test_plan_writes_json_and_plot(tmp_path, capsys):
    out, png = tmp_path / "out.json", tmp_path / "out.png"
    code = main(["plan", "--task", "pendulum", "--planner", "mppi", "--iterations", "5",
                 "--samples", "8", "--json", str(out), "--plot", str(png)])
    assert code == 0
    data = json.loads(out.read_text())
    for key in ("task", "planner", "iterations", "dynamics_evaluations", "cost_history",
                "final_cost", "wall_s"):
        assert key in data
    assert data["task"] == "pendulum" and data["iterations"] == 5
    assert len(data["cost_history"]) == 5
    assert data["final_cost"] == data["cost_history"][-1] == min(data["cost_history"])
    assert data["dynamics_evaluations"] == 5 * 9 * 50
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
