"""Experiment 1's command on the pendulum: every file, the table's shape, valid figures."""

from __future__ import annotations

import csv
import itertools
import json

import numpy as np
import pytest

from sbnc.experiments.table1 import column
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
    planners = ["DIAL", "MBD", "MPPI", "PS", "SBNC", "SBNC-paper"]
    extra = [f"{p}_{k}" for k in ("std", "search", "gap") for p in planners]
    assert list(rows[0]) == ["theta0", *planners, *extra]
    assert [r["theta0"] for r in rows] == ["0.15", "0.3", "0.6", "Average", "Median"]
    results = json.loads((out / "results.json").read_text())
    for key in ("command", "commit", "device", "seeds", "final", "history", "trace"):
        assert key in results
    assert results["engine"] == "c"  # auto on a CPU-only machine
    for planner, finals in results["final"].items():
        assert len(finals) == 3 and all(len(f) == 2 for f in finals), planner
        col = column(planner)
        means = [sum(f) / 2 for f in finals]
        for row, mean in zip(rows[:3], means, strict=True):
            assert abs(float(row[col]) - mean) < 1e-4 * max(1.0, abs(mean))
        assert abs(float(rows[3][col]) - sum(means) / 3) < 1e-4 * max(1.0, abs(means[0]))
        runs = sorted(c for f in finals for c in f)
        assert abs(float(rows[4][col]) - (runs[2] + runs[3]) / 2) < 1e-4 * max(1.0, runs[2])
        assert rows[4][f"{col}_std"] == ""  # a median has no std over theta0
        # Histories are the search's best-so-far curves; they end at its final cost, which
        # on the C engine is the re-simulated one up to float32 rounding of the sum.
        searched = results["search_final"][planner]
        np.testing.assert_allclose(finals, searched, rtol=1e-6, atol=0, err_msg=planner)
        assert all(float(r[f"{col}_gap"]) < 1e-6 for r in rows), planner
        for hist, final in zip(results["history"][planner], searched, strict=True):
            for h, f in zip(hist, final, strict=True):
                assert len(h) == 6 and h[-1] == f
                assert all(b <= a for a, b in itertools.pairwise(h))
    # Different theta0 give different runs (the sweep really changes the noise level).
    assert results["final"]["mppi"][0] != results["final"]["mppi"][2]
    assert "| Average |" in (out / "table1.md").read_text()


TINY = ["table1", "--task", "pendulum", "--seeds", "1", "--iterations", "2", "--samples", "4"]


def run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_repeated_thetas_run_once_with_a_note(tmp_path, capsys):
    out = tmp_path / "t1"
    argv = [*TINY, "--planners", "mppi", "--thetas", "0.3", "0.6", "0.3", "0.30000001"]
    code, _, err = run([*argv, "--out", str(out)], capsys)
    assert code == 0, err
    notes = [line for line in err.splitlines() if "note:" in line]
    assert len(notes) == 1 and "merged 2 repeated --thetas" in notes[0], err
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["thetas"] == [0.3, 0.6]
    assert len(results["final"]["mppi"]) == 2


def test_unwritable_out_is_refused_before_the_sweep(tmp_path, capsys, monkeypatch):
    from sbnc.experiments import table1

    def forbidden(*args, **kwargs):
        raise AssertionError("swept before refusing the output folder")

    monkeypatch.setattr(table1, "run_sweep", forbidden)
    (tmp_path / "a_file").write_text("x\n")
    for out, reason in (
        (tmp_path / "a_file", "not a folder"),
        (tmp_path / "a_file" / "t1", "Not a directory"),
        ("/proc/self/t1", "cannot write there"),
    ):
        code, _, err = run([*TINY, "--out", str(out)], capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert "--out" in err and reason in err, err


def test_seeds_past_the_machine_are_refused_before_the_sweep(capsys, monkeypatch):
    import sbnc.infra.limits
    from sbnc.experiments import table1

    monkeypatch.setattr(sbnc.infra.limits, "host_memory", lambda: 16 * 2**30)
    monkeypatch.setattr(table1, "run_sweep", lambda *a, **k: pytest.fail("swept"))
    code, _, err = run(["table1", "--task", "pendulum", "--seeds", "1000000"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "--seeds 1000000" in err and "GiB of memory" in err


def test_every_run_of_a_planner_non_finite_exits_1_naming_it(tmp_path, capsys, monkeypatch):
    import jax

    from sbnc.tasks.pendulum import Pendulum

    jax.clear_caches()
    monkeypatch.setattr(
        Pendulum, "terminal_cost", lambda self, qpos, qvel, sensordata: qpos[0] * float("nan")
    )
    try:
        out = tmp_path / "t1"
        argv = [*TINY, "--planners", "mppi", "ps", "--thetas", "0.3", "--out", str(out)]
        code, _, err = run(argv, capsys)
    finally:
        jax.clear_caches()
    assert code == 1, err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1, err
    assert "every run of MPPI, PS" in errors[0] and "non-finite" in errors[0]
    assert (out / "results.json").is_file()


def test_summary_of_non_finite_runs_keeps_them_non_finite_without_warnings():
    import math
    import warnings

    from sbnc.experiments.table1 import summarise

    inf = float("inf")
    finals = {"mppi": [[inf, inf], [1.0, 3.0]], "ps": [[1.0, 1.0], [2.0, 4.0]]}
    raw = {"final": finals, "search_final": finals}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rows = summarise(raw, [0.3, 0.6])
    assert rows[0]["MPPI"] == inf and math.isnan(rows[0]["MPPI_std"])
    assert rows[0]["MPPI_gap"] == 0.0  # diverged in the search and re-simulated alike
    assert rows[1]["MPPI"] == 2.0 and rows[1]["MPPI_std"] == 1.0
    assert rows[2]["theta0"] == "Average" and rows[2]["MPPI"] == inf
    assert rows[2]["PS"] == 2.0 and rows[2]["PS_std"] == 1.0
    # The median of every run: two of MPPI's four runs diverged, so its median did too.
    assert rows[3]["theta0"] == "Median" and rows[3]["MPPI"] == inf and rows[3]["PS"] == 1.5


def test_cells_whose_search_cost_is_off_the_re_simulated_one_are_marked(tmp_path):
    from sbnc.experiments.table1 import Table1Config, summarise, write_outputs

    raw = {
        "engine": "mjx",
        "final": {"mppi": [[1.0, 3.0], [2.0, 2.0]], "ps": [[1.0, 1.0], [2.0, 4.0]]},
        # MPPI's second run at theta0 0.3 was scored 2.9 in the search: 3.4% off.
        "search_final": {"mppi": [[1.0, 2.9], [2.0, 2.0]], "ps": [[1.0, 1.0], [2.0, 4.0]]},
        "history": {
            "mppi": [[[1.0], [2.9]], [[2.0], [2.0]]],
            "ps": [[[1.0], [1.0]], [[2.0], [4.0]]],
        },
    }
    rows = summarise(raw, [0.3, 0.6])
    assert rows[0]["MPPI"] == 2.0 and rows[0]["MPPI_search"] == pytest.approx(1.95)
    assert rows[0]["MPPI_gap"] == pytest.approx(0.1 / 2.9)
    assert rows[1]["MPPI_gap"] == 0.0 and rows[2]["MPPI_gap"] == rows[0]["MPPI_gap"]
    config = Table1Config(task="pendulum", thetas=(0.3, 0.6), seeds=2, iterations=1)
    write_outputs(tmp_path, config, raw, rows, {})
    lines = (tmp_path / "table1.md").read_text().splitlines()
    assert "mjx engine" in lines[0] and "re-simulated" in lines[0]
    body = {line.split(" | ")[0]: line for line in lines if line.startswith("| ")}
    assert body["| 0.3"].count("†") == 1 and body["| 0.3"].split(" | ")[1].endswith("†")
    assert "†" not in body["| 0.6"]
    assert body["| Average"].split(" | ")[1].endswith("†")
    # The Median row gives one number per column, no spread, and keeps the column's mark.
    assert body["| Median"] == "| Median | 2 † | **1.5** |"


def test_table1_resume_keeps_finished_planners(tmp_path, capsys):
    """A sweep killed after some planners resumes from partial.json without replanning them."""
    import dataclasses

    from sbnc.experiments.table1 import PARTIAL, Table1Config, _config_json, run_sweep
    from sbnc.io.files import write_json

    config = Table1Config(
        task="pendulum", thetas=(0.3,), seeds=1, iterations=2, samples=4, planners=("mppi", "ps")
    )
    first = run_sweep(dataclasses.replace(config, planners=("mppi",)), progress=False)
    first["wall_s"]["mppi"] = 12345.0  # a marker: replanning would overwrite it
    out = tmp_path / "t1"
    write_json(out / PARTIAL, {"config": _config_json(config), **first})
    argv = [
        "table1",
        "--task",
        "pendulum",
        "--thetas",
        "0.3",
        "--seeds",
        "1",
        "--iterations",
        "2",
        "--samples",
        "4",
        "--planners",
        "mppi",
        "ps",
        "--out",
        str(out),
    ]
    assert main([*argv, "--resume"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["wall_s"]["mppi"] == 12345.0 and set(results["final"]) == {"mppi", "ps"}
    assert results["final"]["mppi"] == first["final"]["mppi"]
    assert not (out / PARTIAL).exists(), "the finished sweep removes its partial file"
    # A partial file without the search's costs (older code) or from another engine is
    # planned again.
    for stale in ({"search_final": {}}, {"engine": "mjx"}):
        write_json(out / PARTIAL, {"config": _config_json(config), **first, **stale})
        assert main([*argv, "--resume"]) == 0
        assert json.loads((out / "results.json").read_text())["wall_s"]["mppi"] != 12345.0
    # Without --resume, or for another configuration, the partial file is ignored.
    write_json(out / PARTIAL, {"config": _config_json(config), **first})
    assert main(argv) == 0
    assert json.loads((out / "results.json").read_text())["wall_s"]["mppi"] != 12345.0


SMALL = ["--task", "pendulum", "--thetas", "0.3", "--seeds", "1", "--iterations", "2"]
SMALL += ["--samples", "4", "--planners", "mppi", "ps"]


def _partial(out, **changes):
    import dataclasses

    from sbnc.experiments.table1 import PARTIAL, Table1Config, run_sweep, write_partial

    config = Table1Config(
        task="pendulum", thetas=(0.3,), seeds=1, iterations=2, samples=4, planners=("mppi", "ps")
    )
    raw = run_sweep(dataclasses.replace(config, planners=("mppi",)), progress=False)
    for field, value in changes.items():
        raw[field] = {**raw[field], "mppi": value}
    write_partial(out / PARTIAL, config, raw)
    return out / PARTIAL


def test_a_resumed_sweep_with_a_diverged_run_reports_it_instead_of_crashing(tmp_path, capsys):
    out = tmp_path / "t1"
    partial = _partial(out, final=[[float("nan")]])
    assert '"final": {\n    "mppi": [\n      [\n        null' in partial.read_text()
    # Its only run diverged: the sweep finishes, keeps it non-finite and says so (exit 1).
    assert main(["table1", *SMALL, "--out", str(out), "--resume"]) == 1
    assert "every run of MPPI ended with a non-finite cost" in capsys.readouterr().err
    results = json.loads((out / "results.json").read_text())
    assert results["final"]["mppi"] == [[None]] and results["final"]["ps"][0][0] is not None
    assert not partial.exists()


@pytest.mark.parametrize(
    ("change", "fault"),
    [
        ({"final": [[1.0], [2.0], [3.0]]}, "final of planner 'mppi': has 3 entries"),
        ({"history": [[[1.0]]]}, "history of planner 'mppi'"),
        ({"final": [["abc"]]}, "'abc' is not a cost"),
    ],
)
def test_an_untrustworthy_partial_exits_2_before_compute(tmp_path, capsys, change, fault):
    out = tmp_path / "t1"
    partial = _partial(out, **change)
    before = partial.read_text()
    from sbnc.experiments import table1

    def forbidden(*args, **kwargs):
        raise AssertionError("swept before refusing the partial file")

    orig, table1.run_sweep = table1.run_sweep, forbidden
    try:
        code = main(["table1", *SMALL, "--out", str(out), "--resume"])
    finally:
        table1.run_sweep = orig
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "partial.json" in err[0] and fault in err[0], err[0]
    assert partial.read_text() == before, "the refused file is left as it was"


def test_a_folder_where_a_result_file_goes_exits_2_before_compute(tmp_path, capsys):
    from sbnc.experiments import table1

    for name in ("partial.json", "partial_state.npz", "results.json", "fig3.png"):
        out = tmp_path / name.replace(".", "_")
        (out / name).mkdir(parents=True)
        orig, table1.run_sweep = table1.run_sweep, lambda *a, **k: pytest.fail("swept")
        try:
            code = main(["table1", *SMALL, "--out", str(out)])
        finally:
            table1.run_sweep = orig
        err = capsys.readouterr().err
        assert code == 2 and name in err and "is a folder" in err, err


CUT = ["--task", "pendulum", "--thetas", "0.3", "1.0", "--seeds", "1", "--iterations", "5"]
CUT += ["--samples", "4", "--planners", "mppi", "sbnc", "--snapshot-every", "2"]


def test_a_sweep_killed_inside_a_planner_resumes_there_with_the_same_results(tmp_path, monkeypatch):
    """Killed after SBNC's first snapshot, --resume goes on from it, not from iteration 0."""
    from sbnc.experiments import table1

    whole = tmp_path / "whole"
    assert main(["table1", *CUT, "--out", str(whole)]) == 0
    out = tmp_path / "cut"
    write = table1.write_partial_state

    def write_then_kill(path, config, progress):
        write(path, config, progress)
        if progress.planner == "sbnc":
            raise KeyboardInterrupt

    monkeypatch.setattr(table1, "write_partial_state", write_then_kill)
    assert main(["table1", *CUT, "--out", str(out)]) == 130
    monkeypatch.undo()
    assert set(json.loads((out / table1.PARTIAL).read_text())["final"]) == {"mppi"}
    read, kept = table1.read_partial_state, []
    monkeypatch.setattr(table1, "read_partial_state", lambda *a: kept.append(read(*a)) or kept[-1])
    assert main(["table1", *CUT, "--out", str(out), "--resume"]) == 0
    assert kept[0].planner == "sbnc" and kept[0].snapshot.done == 2, kept
    assert not (out / table1.PARTIAL_STATE).exists() and not (out / table1.PARTIAL).exists()
    a, b = (json.loads((d / "results.json").read_text()) for d in (whole, out))
    for field in ("final", "search_final", "history"):
        assert a[field] == b[field], field


@pytest.fixture(scope="module")
def partial_state(tmp_path_factory):
    """A sound snapshot of MPPI cut after 1 of 3 iterations, and its sweep's flags."""
    from sbnc.experiments import table1

    config = table1.Table1Config(
        task="pendulum", thetas=(0.3,), seeds=1, iterations=3, samples=4, planners=("mppi",)
    )
    kept = []
    table1.run_sweep(config, progress=False, snapshot_every=1, on_snapshot=kept.append)
    path = tmp_path_factory.mktemp("state") / table1.PARTIAL_STATE
    table1.write_partial_state(path, config, kept[0])
    flags = ["--task", "pendulum", "--thetas", "0.3", "--seeds", "1", "--iterations", "3"]
    return path, config, kept[0], [*flags, "--samples", "4", "--planners", "mppi"]


@pytest.mark.parametrize(
    ("damage", "fault"),
    [
        ("bytes", "not a readable snapshot"),
        ("config", "was written for another sweep"),
        ("leaf", "array 0 is"),
        ("done", "has done 3 iterations, not 1 to 2"),
    ],
)
def test_an_untrustworthy_partial_state_exits_2_before_compute(
    tmp_path, capsys, monkeypatch, partial_state, damage, fault
):
    import dataclasses

    import numpy as np

    from sbnc.experiments import table1

    sound, config, progress, flags = partial_state
    path = tmp_path / table1.PARTIAL_STATE
    snap = progress.snapshot
    if damage == "bytes":
        path.write_bytes(sound.read_bytes()[:100])
    elif damage == "config":
        table1.write_partial_state(path, dataclasses.replace(config, seeds=2), progress)
    elif damage == "leaf":
        leaves = (np.zeros((7,), np.float32), *snap.leaves[1:])
        bad = progress._replace(snapshot=snap._replace(leaves=leaves))
        table1.write_partial_state(path, config, bad)
    else:
        table1.write_partial_state(path, config, progress._replace(snapshot=snap._replace(done=3)))
    before = path.read_bytes()
    monkeypatch.setattr(table1, "run_sweep", lambda *a, **k: pytest.fail("swept"))
    assert main(["table1", *flags, "--out", str(tmp_path), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and table1.PARTIAL_STATE in err[0] and fault in err[0], err
    assert path.read_bytes() == before, "the refused file is left as it was"
