"""The command line: bad input exits 2 with one line; a plan writes its JSON and plot."""

from __future__ import annotations

import json
import os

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
        "search_cost",
        "wall_s",
    ):
        assert key in data
    assert data["task"] == "pendulum" and data["iterations"] == 5
    assert len(data["cost_history"]) == 5
    # The C engine (auto on this CPU) re-simulates the returned plan to its search cost,
    # up to float32 rounding of the horizon sum.
    assert data["backend"] == "c"
    assert data["final_cost"] == pytest.approx(data["search_cost"], rel=1e-6)
    assert data["search_cost"] == data["cost_history"][-1] == min(data["cost_history"])
    assert "re-simulated" in capsys.readouterr().out
    assert data["dynamics_evaluations"] == 5 * 9 * 50
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_first_play_grows_a_deeper_tree(tmp_path):
    depths = {}
    # sbnc-paper is Alg. 1 as printed (the tuned sbnc already uses first-play urgency).
    alg1 = ["--planner", "sbnc-paper"]
    for name, extra in (("alg1", alg1), ("first_play", [*alg1, "--first-play", "0.2"])):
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
    assert config["search"]["selection"]["urgency"] == 0.2 and config["actions"][0] == [1.0, 1.0]
    # Alg. 1 fills a node's 9 actions before descending, so a node at depth d needs
    # 9 (d - 1) + 1 expansions: 30 reach depth 4 at most.
    assert depths["alg1"] <= 4 < depths["first_play"], depths


# ---------------------------------------------------------------------------
# Hardening: every bad input is one line and exit code 2, before any compute.
# ---------------------------------------------------------------------------

TINY_PLAN = ["plan", "--task", "pendulum", "--planner", "mppi", "--iterations", "2"]
TINY_PLAN += ["--samples", "4", "--backend", "c"]
TINY_SELFPLAY = ["selfplay", "--task", "pendulum", "--planner", "mppi", "--samples", "4"]
TINY_SELFPLAY += ["--planner-iterations", "2", "--iterations", "1", "--states", "8"]
TINY_SELFPLAY += ["--batch-size", "8", "--eval-states", "4", "--epochs", "2", "--backend", "c"]


def run(argv, capsys) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``sbnc argv`` run in-process."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code, err, *needles):
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture
def no_compute(monkeypatch):
    """Fail the test if anything plans, sweeps, trains or evaluates."""
    import learning.selfplay
    import sim2real.evaluate
    from sbnc.experiments import table1
    from sbnc.planners.base import Planner

    def forbidden(*args, **kwargs):
        raise AssertionError("computed before refusing bad input")

    monkeypatch.setattr(Planner, "plan", forbidden)
    monkeypatch.setattr(Planner, "mpc", forbidden)
    monkeypatch.setattr(table1, "run_sweep", forbidden)
    monkeypatch.setattr(learning.selfplay, "run_selfplay", forbidden)
    monkeypatch.setattr(sim2real.evaluate, "evaluate", forbidden)


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["plan", "--seed", "99999999999999999999"], ["--seed", "2**32", "4294967295"]),
        (["plan", "--seed", "4294967296"], ["--seed", "4294967295"]),
        (["plan", "--seed", "-1"], ["--seed"]),
        (["plan", "--iterations", "99999999999"], ["--iterations", "2147483647"]),
        (["plan", "--samples", str(2**31)], ["--samples", "2147483647"]),
        (["plan", "--theta0", "1e308"], ["--theta0", "inf"]),
        (["plan", "--theta0", "1e-300"], ["--theta0", "0"]),
        (["plan", "--planner", "sbnc", "--first-play", "1e300"], ["--first-play", "inf"]),
        (["plan", "--prior", ""], ["--prior", "empty"]),
        (["plan", "--json", ""], ["--json", "empty"]),
        (["table1", "--out", ""], ["--out", "empty"]),
        (["table1", "--thetas", "0.3", "1e308"], ["--thetas", "inf"]),
        (["table1", "--seeds", "0"], ["--seeds"]),
        (["sim2real", "--seed", "4294967296"], ["--seed"]),
        (["sim2real", "--mpc-steps", "-1"], ["--mpc-steps"]),
        (["sim2real", "--checkpoint", ""], ["--checkpoint", "empty"]),
        (["selfplay", "--out", ""], ["--out", "empty"]),
        (["selfplay", "--out", "x", "--seed", "4294967296"], ["--seed"]),
        (["selfplay", "--out", "x", "--theta0", "1e308"], ["--theta0"]),
        (["selfplay", "--out", "x", "--device", "bogus"], ["--device", "cpu, cuda or cuda:N"]),
        (["selfplay", "--out", "x", "--json", ""], ["--json", "empty"]),
    ],
)
def test_out_of_range_values_exit_2_with_one_line(argv, needles, capsys, no_compute):
    code, _, err = run(argv, capsys)
    assert_one_line_error(code, err, *needles)


def test_seed_help_states_its_range(capsys):
    for command in ("plan", "selfplay", "refit", "sim2real"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        help_text = " ".join(capsys.readouterr().out.split())
        assert "[0, 2**32)" in help_text, command


def test_selfplay_cuda_without_cuda_exits_2(tmp_path, capsys, no_compute):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    code, _, err = run([*TINY_SELFPLAY, "--out", str(tmp_path / "run"), "--device", "cuda"], capsys)
    assert_one_line_error(code, err, "--device cuda", "CUDA is not available")
    assert not (tmp_path / "run").exists()


def _unwritable(tmp_path, case):
    """A path that cannot be written for a file flag, honestly so even for root."""
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder\n")
    folder = tmp_path / "a_folder"
    folder.mkdir(exist_ok=True)
    fifo = tmp_path / "a_fifo"
    if not fifo.exists():
        os.mkfifo(fifo)
    return {
        "under_a_file": (str(blocker / "sub" / "out.x"), "Not a directory"),
        "proc": ("/proc/self/sbnc-out.x", "cannot write there"),
        "sys": ("/sys/sbnc-out.x", "cannot write there"),
        "a_folder": (str(folder), "is a folder"),
        "a_fifo": (str(fifo), "not a regular file"),
        "too_long": (str(tmp_path / ("n" * 250)), "cannot write there"),
    }[case]


FILE_CASES = ("under_a_file", "proc", "sys", "a_folder", "a_fifo", "too_long")


@pytest.mark.parametrize("case", FILE_CASES)
@pytest.mark.parametrize("flag", ["--json", "--plot", "--trace", "--plot-trace"])
def test_unwritable_plan_outputs_exit_2_before_compute(flag, case, tmp_path, capsys, no_compute):
    path, reason = _unwritable(tmp_path, case)
    before = sorted(tmp_path.rglob("*"))
    argv = [*TINY_PLAN, "--planner", "sbnc", flag, path]
    code, _, err = run(argv, capsys)
    assert_one_line_error(code, err, flag, reason)
    assert sorted(tmp_path.rglob("*")) == before  # the probe left nothing behind


@pytest.mark.parametrize("case", ["under_a_file", "proc", "a_file"])
@pytest.mark.parametrize("command", ["table1", "selfplay", "sim2real"])
def test_unwritable_out_folders_exit_2_before_compute(command, case, tmp_path, capsys, no_compute):
    if case == "a_file":
        path, reason = str(tmp_path / "a_file"), "not a folder"
        (tmp_path / "a_file").write_text("x\n")
    else:
        path, reason = _unwritable(tmp_path, case)
    argv = {
        "table1": ["table1", "--task", "pendulum", "--seeds", "1", "--iterations", "1"],
        "selfplay": TINY_SELFPLAY,
        "sim2real": ["sim2real", "--checkpoint", "checkpoints/crane_prior.pt"],
    }[command]
    code, _, err = run([*argv, "--out", path], capsys)
    assert_one_line_error(code, err, "--out", reason)


def test_selfplay_unwritable_json_exits_2_before_compute(tmp_path, capsys, no_compute):
    path, _ = _unwritable(tmp_path, "under_a_file")
    code, _, err = run([*TINY_SELFPLAY, "--out", str(tmp_path / "run"), "--json", path], capsys)
    assert_one_line_error(code, err, "--json", "Not a directory")
    assert not (tmp_path / "run").exists()


def test_two_flags_naming_one_file_exit_2(tmp_path, capsys, no_compute):
    same = str(tmp_path / "out.json")
    code, _, err = run([*TINY_PLAN, "--json", same, "--plot", same], capsys)
    assert_one_line_error(code, err, "--json and --plot", "same file")


def test_output_folders_are_made_when_missing(tmp_path, capsys):
    out = tmp_path / "new" / "deeper" / "out.json"
    code, _, _ = run([*TINY_PLAN, "--json", str(out)], capsys)
    assert code == 0 and json.loads(out.read_text())["task"] == "pendulum"


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["plan", "--task", "pendulum", "--samples", "100000000"], ["--samples 100000000", "GiB"]),
        (
            ["plan", "--task", "pendulum", "--iterations", "2000000000", "--samples", "4"],
            ["--iterations 2000000000", "int32"],
        ),
        (
            [
                "plan",
                "--task",
                "pendulum",
                "--mode",
                "mpc",
                "--iterations",
                "1000",
                "--samples",
                "4",
                "--mpc-steps",
                "100000000",
            ],
            ["--mpc-steps 100000000", "int32"],
        ),
        (["table1", "--task", "pendulum", "--seeds", "1000000"], ["--seeds 1000000", "GiB"]),
        (
            [*TINY_SELFPLAY, "--out", "run", "--states", "100000000", "--batch-size", "10000000"],
            ["--states 100000000", "GiB"],
        ),
    ],
)
def test_sizes_past_the_machine_exit_2_before_compute(
    argv, needles, capsys, no_compute, monkeypatch
):
    import sbnc.infra.limits

    # A 16 GiB machine, so the outcome does not depend on this one's memory.
    monkeypatch.setattr(sbnc.infra.limits, "host_memory", lambda: 16 * 2**30)
    monkeypatch.setattr(sbnc.infra.limits, "device_memory", lambda: None)
    code, _, err = run(argv, capsys)
    assert_one_line_error(code, err, "more than", *needles)


def test_the_size_check_counts_the_engine_asked_for(capsys, no_compute, monkeypatch):
    import sbnc.infra.limits
    from sbnc.infra.limits import plan_footprint
    from sbnc.planners import make_planner
    from sbnc.tasks import get_task

    task, planner = get_task("pendulum"), make_planner("sbnc", "pendulum", num_samples=100_000)
    mjx, c = (plan_footprint(task, planner, 1, 100, name).bytes for name in ("mjx", "c"))
    # A machine between the two estimates: MJX's plan fits, the C engine's does not.
    monkeypatch.setattr(sbnc.infra.limits, "host_memory", lambda: (mjx + c) // 2)
    monkeypatch.setattr(sbnc.infra.limits, "device_memory", lambda: None)
    argv = ["plan", "--task", "pendulum", "--samples", "100000", "--iterations", "100"]
    for engine in ("c", "auto"):
        code, _, err = run([*argv, "--backend", engine], capsys)
        assert_one_line_error(code, err, "--samples 100000", "more than")
    with pytest.raises(AssertionError, match="computed before refusing"):
        main([*argv, "--backend", "mjx"])


def test_a_size_past_any_machine_is_refused_against_this_ones_memory(capsys, no_compute):
    argv = ["plan", "--task", "pendulum", "--samples", str(2**31 - 1)]
    code, _, err = run(argv, capsys)
    assert_one_line_error(code, err, "--samples 2147483647", "TiB of memory", "more than")


@pytest.mark.parametrize(
    "error",
    [
        OSError(28, "No space left on device"),
        PermissionError(13, "Permission denied", "out.json"),
        MemoryError(),
        "xla",
    ],
)
def test_errors_during_a_run_are_one_line_not_a_traceback(error, monkeypatch, capsys):
    from sbnc.planners.base import Planner

    if error == "xla":
        import jax

        error = jax.errors.JaxRuntimeError(
            "RESOURCE_EXHAUSTED: Out of memory while trying to allocate 8 GiB.\nmore lines"
        )

    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(Planner, "plan", fail)
    code, _, err = run(TINY_PLAN, capsys)
    assert_one_line_error(code, err, "sbnc plan: error:")


def test_version_prints_the_version(capsys):
    import sbnc

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"sbnc {sbnc.__version__}") and len(out.splitlines()) == 1


@pytest.fixture
def nan_costs(monkeypatch):
    """The pendulum's costs are NaN (compiled afresh, and dropped afterwards)."""
    import jax

    from sbnc.tasks.pendulum import Pendulum

    jax.clear_caches()
    monkeypatch.setattr(
        Pendulum, "terminal_cost", lambda self, qpos, qvel, sensordata: qpos[0] * float("nan")
    )
    yield
    jax.clear_caches()


def test_plan_with_every_cost_non_finite_exits_1(nan_costs, tmp_path, capsys):
    out = tmp_path / "out.json"
    code, _, err = run([*TINY_PLAN, "--json", str(out)], capsys)
    assert code == 1, err
    errors = [line for line in err.splitlines() if "error" in line]
    assert len(errors) == 1 and "non-finite" in errors[0], err
    assert json.loads(out.read_text())["final_cost"] is None  # written, as strict JSON


# ---------------------------------------------------------------------------
# selfplay: resume opens no TensorBoard writer with nothing to do; leftovers go.
# ---------------------------------------------------------------------------


def test_selfplay_resume_cleans_leftovers_and_opens_no_idle_writer(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [*TINY_SELFPLAY, "--out", str(out)]
    code, _, err = run(argv, capsys)
    assert code == 0, err

    def events():
        return sorted(p.relative_to(out) for p in (out / "tb").rglob("events.out.tfevents.*"))

    before = events()
    # What a killed atomic write leaves (sbnc.io.files.write_atomic's naming), and a file that
    # only looks like one.
    leftovers = [
        out / "checkpoints" / ".latest.pt.99999.0123456789abcdef0123456789abcdef.tmp",
        out / ".summary.json.4242.fedcba9876543210fedcba9876543210.tmp",
    ]
    for path in leftovers:
        path.write_bytes(b"partial")
    keep = out / "checkpoints" / ".notes.tmp"
    keep.write_text("mine\n")
    code, _, err = run([*argv, "--resume"], capsys)
    assert code == 0, err
    assert events() == before  # no new event file: nothing was left to do
    assert not any(p.exists() for p in leftovers)
    assert keep.exists()
    assert not (out / ".sbnc.lock.holder").exists()  # the holder record goes with the lock


# ---------------------------------------------------------------------------
# Progress output in a log (not a terminal): plain lines, no cursor codes.
# ---------------------------------------------------------------------------


def test_progress_bars_print_plain_lines_outside_a_terminal():
    import io

    from sbnc.infra.progress import bar

    log = io.StringIO()  # not a TTY
    for _ in bar(range(3), desc="outer", leave=False, file=log):
        inner = bar(total=50, desc="inner", leave=False, file=log)
        for _ in range(50):
            inner.update()
        inner.close()
    text = log.getvalue()
    assert "\x1b[" not in text and "\r" not in text, repr(text)
    assert text.isascii()
    lines = text.splitlines()
    assert lines and all(line.startswith("outer") for line in lines), lines  # inner is silent
    assert "3/3" in lines[-1]


def test_a_long_nested_bar_reports_in_a_log_after_its_outer_bar(monkeypatch):
    import io
    import time

    from sbnc.infra import progress

    monkeypatch.setattr(progress, "NESTED_INTERVAL", 0.05)
    log = io.StringIO()
    outer = progress.bar(total=2, desc="self-play", file=log)
    outer.update()
    inner = progress.bar(total=3, desc="plan D^2", file=log)
    for _ in range(3):
        time.sleep(0.06)
        inner.update()
    inner.close()
    outer.update()
    outer.close()
    lines = log.getvalue().splitlines()
    nested = [line for line in lines if "plan D^2" in line]
    # No line for the nested bar's opening count; its later counts name the outer bar.
    assert nested and all(line.startswith("self-play 1/2 > plan D^2:") for line in nested), lines
    assert not any("0/3" in line for line in nested), nested
    assert any("3/3" in line for line in nested), nested
    assert "2/2" in lines[-1] and lines[-1].startswith("self-play"), lines
    assert "\x1b[" not in log.getvalue() and "\r" not in log.getvalue()


def test_progress_in_a_log_has_no_cursor_codes(tmp_path):
    import subprocess
    import sys

    # table1 nests each planner's bar inside its own: tqdm moves nested bars with ESC[A.
    argv = ["table1", "--task", "pendulum", "--planners", "mppi", "ps", "--thetas", "0.3"]
    argv += ["--seeds", "1", "--iterations", "2", "--samples", "4", "--out", "t1"]
    result = subprocess.run(
        [sys.executable, "-m", "sbnc_cli", *argv], capture_output=True, cwd=tmp_path, check=True
    )
    assert b"\x1b[" not in result.stderr and b"\r" not in result.stderr, result.stderr
    # Each count is printed once: the bar's close at 100% repeats no line.
    counts = [line.split("[")[0] for line in result.stderr.decode().splitlines() if "|" in line]
    assert counts and len(counts) == len(set(counts)), counts


# ---------------------------------------------------------------------------
# The command line's start: --version and --help load no framework.
# ---------------------------------------------------------------------------

LOADED_AFTER = """\
import runpy, sys
sys.argv = ["sbnc", *sys.argv[1:]]
try:
    runpy.run_module("sbnc_cli", run_name="__main__")
except SystemExit as exit:
    assert exit.code == 0, exit.code
print("loaded:", ",".join(m for m in ("jax", "jaxlib", "torch", "mujoco") if m in sys.modules))
"""
"""Runs ``sbnc ARGS`` and prints which frameworks it imported."""


@pytest.mark.parametrize(("flag", "shows"), [("--version", "sbnc 0."), ("--help", "sim2real")])
def test_version_and_help_import_no_framework(flag, shows):
    import subprocess
    import sys

    result = subprocess.run(
        [sys.executable, "-c", LOADED_AFTER, flag], capture_output=True, text=True, check=True
    )
    *output, loaded = result.stdout.splitlines()
    assert shows in "\n".join(output)
    assert loaded == "loaded: ", loaded


# ---------------------------------------------------------------------------
# An environment JAX cannot start with: one line and exit 2, not a traceback or an abort.
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("variable", "value", "needles"),
    [
        ("JAX_PLATFORMS", "gpu", ["JAX_PLATFORMS=gpu", "Unable to initialize backend"]),
        ("JAX_PLATFORMS", "cuda", ["JAX_PLATFORMS=cuda", "none of its platforms"]),
        ("XLA_FLAGS", "--nonsense", ["XLA_FLAGS", "Unknown flag", "--nonsense"]),
    ],
)
def test_an_environment_jax_cannot_start_with_exits_2(variable, value, needles, tmp_path):
    import subprocess
    import sys

    import jax

    if variable == "JAX_PLATFORMS" and jax.default_backend() != "cpu":
        pytest.skip("this machine has a GPU")
    result = subprocess.run(
        [sys.executable, "-m", "sbnc_cli", *TINY_PLAN, "--json", "out.json"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, variable: value},
    )
    assert_one_line_error(result.returncode, result.stderr, "sbnc plan: error:", *needles)
    assert not (tmp_path / "out.json").exists()


def test_xla_flags_with_a_value_xla_cannot_read_exit_2(monkeypatch, capsys, no_compute):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=many")
    code, _, err = run(TINY_PLAN, capsys)
    assert_one_line_error(code, err, "XLA_FLAGS", "value many", "device_count")


def test_xla_flags_xla_knows_are_accepted(monkeypatch, capsys):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    code, _, err = run(TINY_PLAN, capsys)
    assert code == 0, err
