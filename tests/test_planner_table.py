"""The tuned table and ``make_planner``: every entry builds, unknown names and keys are
refused by name, and a planner names itself in result files and tables."""

from __future__ import annotations

import json
import warnings

import pytest

from sbnc.planners import PLANNER_NAMES, make_planner
from sbnc.planners.dial import DIAL


def test_make_planner_names_what_it_refuses(monkeypatch):
    from sbnc.planners import defaults

    with pytest.raises(ValueError, match="choose one of"):
        make_planner("nope")
    with pytest.raises(ValueError, match="unknown task 'nope'; choose one of: crane, cube"):
        make_planner("mppi", "nope")
    # A typo at the call site names the planner, the key and where it came from...
    with pytest.raises(ValueError, match="mppi: unknown argument 'temprature' \\(from the call"):
        make_planner("mppi", "cube", temprature=0.5)
    # ...and so does one in the table, with the entry's source.
    typo = defaults.Tuned({"num_samples": 8, "nosie_level": 0.1}, "a test entry")
    monkeypatch.setitem(defaults.TUNED, "cube", {**defaults.TUNED["cube"], "mppi": typo})
    with pytest.raises(ValueError, match=r"mppi: unknown argument 'nosie_level'.*a test entry"):
        make_planner("mppi", "cube")


def test_a_task_without_an_entry_gets_the_class_defaults(monkeypatch):
    from sbnc.planners import defaults

    monkeypatch.delitem(defaults.TUNED, "pendulum")
    with pytest.warns(UserWarning, match="no tuned settings for dial on pendulum"):
        planner = make_planner("dial", "pendulum", noise_level=0.2)
    assert planner == DIAL(noise_level=0.2)


def test_every_table_entry_builds_its_planner():
    """Each (task, planner) of the table names a registered task and planner and builds
    without a warning; call-site arguments replace the table's."""
    from sbnc.planners.defaults import TUNED
    from sbnc.tasks import TASK_NAMES

    assert set(TUNED) <= set(TASK_NAMES)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for task, entries in TUNED.items():
            assert set(entries) <= set(PLANNER_NAMES), task
            for name, entry in entries.items():
                planner = make_planner(name, task)
                assert all(getattr(planner, k) == v for k, v in entry.arguments.items())
                assert make_planner(name, task, num_samples=3).num_samples == 3
            # Planners of a task are compared at equal samples.
            assert len({make_planner(name, task).num_samples for name in entries}) == 1, task


def test_display_names_and_config_dicts_come_from_the_planner():
    from sbnc.experiments.table1 import column

    for name in PLANNER_NAMES:
        planner = make_planner(name, "point_mass")
        config = planner.config_dict()
        assert config["planner"] == name == planner.name
        assert planner.display_name == column(name)
        # Plain data: a result file holds it as strict JSON and reads it back the same.
        assert json.loads(json.dumps(config, allow_nan=False)) == json.loads(json.dumps(config))
    search = make_planner("sbnc", "point_mass").config_dict()["search"]
    assert search["selection"] == {
        "type": "FirstPlayUCB",
        "c": 0.01,
        "urgency": 0.2,
        "from_depth": 2,
    }
    assert (search["value"], search["weights"]) == ("best_values", "standardized_weights")
