"""The command line: bad input exits 2 with one line; a plan writes its JSON and plot."""

from __future__ import annotations

import json

import pytest

from sbnc_cli import main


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
        (["plan", "--planner", "mppi", "--first-play", "0.2"], "sbnc"),
        (["plan", "--planner", "sbnc", "--first-play", "-0.1"], "first-play"),
        (["plan", "--planner", "sbnc", "--first-play", "nan"], "first-play"),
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
    code = main(
        [
            "plan",
            "--task",
            "pendulum",
            "--planner",
            "mppi",
            "--iterations",
            "5",
            "--samples",
            "8",
            "--json",
            str(out),
            "--plot",
            str(png),
        ]
    )
    assert code == 0
    data = json.loads(out.read_text())
    for key in (
        "task",
        "planner",
        "iterations",
        "dynamics_evaluations",
        "cost_history",
        "final_cost",
        "wall_s",
    ):
        assert key in data
    assert data["task"] == "pendulum" and data["iterations"] == 5
    assert len(data["cost_history"]) == 5
    assert data["final_cost"] == data["cost_history"][-1] == min(data["cost_history"])
    assert data["dynamics_evaluations"] == 5 * 9 * 50
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_first_play_grows_a_deeper_tree(tmp_path):
    depths = {}
    for name, extra in (("alg1", []), ("first_play", ["--first-play", "0.2"])):
        out, trace = tmp_path / f"{name}.json", tmp_path / f"{name}_trace.json"
        code = main(
            [
                "plan",
                "--task",
                "pendulum",
                "--planner",
                "sbnc",
                "--iterations",
                "30",
                "--samples",
                "8",
                "--backend",
                "c",
                "--json",
                str(out),
                "--trace",
                str(trace),
                *extra,
            ]
        )
        assert code == 0
        config = json.loads(out.read_text())["config"]
        depths[name] = max(n["depth"] for n in json.loads(trace.read_text())["nodes"])
    assert config["first_play"] == 0.2 and config["actions"][0] == [1.0, 1.0]
    # Alg. 1 fills a node's 9 actions before descending, so a node at depth d needs
    # 9 (d - 1) + 1 expansions: 30 reach depth 4 at most.
    assert depths["alg1"] <= 4 < depths["first_play"], depths
