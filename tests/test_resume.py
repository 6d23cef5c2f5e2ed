"""A sweep's resume file is checked against the sweep before compute, and never trusted blindly."""

from __future__ import annotations

import json
import math

import pytest

from sbnc.experiments.resume import ResumeError, check_partial, finished_planners

CONFIG = {"task": "pendulum", "thetas": [0.3], "seeds": 1, "iterations": 2}
SWEEP = dict(config_json=CONFIG, planners=("mppi", "dial"), thetas=1, seeds=1, iterations=2)


def good() -> dict:
    return {
        "config": CONFIG,
        "engine": "c",
        "final": {"mppi": [[1.5]]},
        "search_final": {"mppi": [[1.25]]},
        "history": {"mppi": [[[2.0, 1.25]]]},
        "configs": {"mppi": {"planner": "mppi"}},
        "wall_s": {"mppi": 3.0},
    }


def read(tmp_path, payload=None, text=None):
    path = tmp_path / "partial.json"
    path.write_text(text if text is not None else json.dumps(payload))
    return check_partial(path, **SWEEP)


def test_a_sound_file_is_kept_and_a_missing_one_is_none(tmp_path):
    assert check_partial(tmp_path / "partial.json", **SWEEP) is None
    assert read(tmp_path, good())["final"] == {"mppi": [[1.5]]}


def test_a_null_cost_comes_back_as_nan(tmp_path):
    payload = good()
    payload["final"]["mppi"] = [[None]]
    payload["history"]["mppi"] = [[[None, None]]]
    raw = read(tmp_path, payload)
    assert math.isnan(raw["final"]["mppi"][0][0])
    assert all(math.isnan(v) for v in raw["history"]["mppi"][0][0])


def test_a_planner_without_the_search_cost_is_not_kept_or_checked(tmp_path):
    payload = good()
    payload["search_final"] = {}
    payload["history"] = {}
    raw = read(tmp_path, payload)
    assert raw["final"] == {"mppi": [[1.5]]}
    assert finished_planners(raw) == []


def damaged(field, value):
    payload = good()
    if field is None:
        return value
    payload[field] = value if not isinstance(payload[field], dict) else {**payload[field], **value}
    return payload


@pytest.mark.parametrize(
    ("payload", "text", "fault"),
    [
        ([], None, "holds a list, not a resume record"),
        (None, '{"config": ', "not a readable resume file"),
        (None, '{"final": {"mppi": [[NaN]]}}', "NaN is not JSON"),
        (damaged("final", {"mppi": [[1.0, 2.0, 3.0]]}), None, "has 3 entries where the sweep has"),
        (damaged("final", {"mppi": [["abc"]]}), None, "'abc' is not a cost"),
        (damaged("final", {"mppi": [[True]]}), None, "True is not a cost"),
        (damaged("history", {"mppi": [[[1.0]]]}), None, "history of planner 'mppi'"),
        ({k: v for k, v in good().items() if k != "history"}, None, "has no history"),
        (
            good() | {"final": {"ps": [[1.0]]}, "search_final": {"ps": [[1.0]]}},
            None,
            "planner 'ps', which this sweep does not run",
        ),
        (damaged("config", {"seeds": 3}), None, "another sweep (differs in seeds)"),
        (damaged("engine", 7), None, "names no engine"),
        (good() | {"final": []}, None, "final is not a mapping"),
    ],
)
def test_a_damaged_file_is_one_line_naming_file_and_fault(tmp_path, payload, text, fault):
    with pytest.raises(ResumeError) as err:
        read(tmp_path, payload, text)
    message = str(err.value)
    assert fault in message, message
    assert "partial.json" in message and "\n" not in message


def test_a_folder_in_its_place_is_refused(tmp_path):
    (tmp_path / "partial.json").mkdir()
    with pytest.raises(ResumeError, match="is not a file"):
        check_partial(tmp_path / "partial.json", **SWEEP)
