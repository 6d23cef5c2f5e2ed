"""Command-line fuzz: random and hostile argument vectors over every subcommand.

The property, for every vector: the exit code is 0 or 2 (1 only for a run whose every
final cost is non-finite), nothing escapes ``main`` (no traceback), an error is one line,
and no file or folder lands outside the output paths the vector names (each example runs
in a fresh empty folder). Valid vectors are tiny (pendulum or point mass, 1-2 iterations,
a few samples); hostile values are the ones the command must refuse before it computes,
so huge sizes never run. Then the run-folder lock: a second ``sbnc selfplay`` on a folder
in use exits 2 naming the holder, and a killed holder's folder is taken over.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir

from learning import Prior
from learning.checkpoint import make_checkpoint, save_checkpoint
from sbnc.io.outputs import HOLDER_NAME
from sbnc.planners import PLANNER_NAMES
from sbnc.tasks import get_task
from sbnc_cli import main

# Hypothesis keeps caches in ./.hypothesis; the fuzz leaves the checkout as it found it,
# and the temporary home is removed when the session ends.
_HYPOTHESIS_HOME = tempfile.TemporaryDirectory(prefix="sbnc-hypothesis-")
set_hypothesis_home_dir(_HYPOTHESIS_HOME.name)

FUZZ = settings(
    max_examples=30,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# ---------------------------------------------------------------------------
# Values
# ---------------------------------------------------------------------------

HUGE_INTS = ["2147483648", "99999999999", "99999999999999999999", "1" + "0" * 50]
BAD_INTS = ["0", "-1", "-7", "1.5", "1e3", "", "abc", "nan", "³", " ", *HUGE_INTS]
BAD_FLOATS = ["0", "-1", "-0.0", "nan", "inf", "-inf", "1e308", "1e-300", "1e-40", "", "x"]
BAD_SEEDS = ["-1", "4294967296", "99999999999999999999", "0x10", "", "1.0", "seed"]
GOOD_SEEDS = ["0", "7", "4294967295"]
GOOD_FLOATS = ["0.3", "1e-3", "2", "1e30"]
# Relative paths land in the example's folder; the fixture holds a_file and a_folder.
GOOD_FILES = ["out.json", "sub/deeper/out.json", "résumé ü/ñ.json", "a b.png", "a_folder/o.json"]
BAD_FILES = [
    "",
    " ",
    ".",
    "a_folder",
    "sub/",
    "a_file/x.json",
    "a_file/deeper/x.json",
    "/proc/self/sbnc.json",
    "/sys/sbnc.json",
    "n" * 300,
    "a\x00b.json",
]
GOOD_FOLDERS = ["out", "sub/deeper/out", "résumé ü", "a_folder"]
BAD_FOLDERS = ["", " ", "a_file", "a_file/run", "/proc/self/run", "/sys/run", "n" * 300, "a\x00b"]
JUNK = st.sampled_from(["--bogus", "-x", "positional", "--help-me", "\n", "ü", ""]) | st.text(
    alphabet=st.characters(blacklist_characters="-"), max_size=6
)


def pick(values) -> st.SearchStrategy[str]:
    return st.sampled_from([str(v) for v in values])


def vector(
    good: dict, bad: dict, flags: tuple[str, ...] = (), always_hostile: bool = False
) -> st.SearchStrategy:
    """An argv tail from per-flag good and bad value strategies.

    A valid vector (a third of them, unless ``always_hostile``) takes every flag from
    ``good``; a hostile one takes at least one value from ``bad``, and maybe a junk
    argument. ``flags`` are switches drawn alongside.
    """

    @st.composite
    def build(draw):
        hostile = always_hostile or draw(st.sampled_from([False, True, True]))
        names = sorted(good)
        chosen = draw(st.lists(st.sampled_from(names), unique=True, max_size=4))
        values = {name: draw(good[name]) for name in chosen}
        if hostile:
            bad_names = sorted(bad)
            for name in draw(st.lists(st.sampled_from(bad_names), min_size=1, max_size=2)):
                values[name] = draw(bad[name])
        tail = []
        for name, value in values.items():
            tail += [name, *value] if isinstance(value, list) else [name, value]
        if flags:
            tail += draw(st.lists(st.sampled_from(flags), max_size=2, unique=True))
        if hostile and draw(st.integers(0, 3)) == 0:
            tail.append(draw(JUNK))
        return tail

    return build()


# ---------------------------------------------------------------------------
# Running one vector
# ---------------------------------------------------------------------------


def snapshot(root: Path) -> set[Path]:
    return {p.relative_to(root) for p in root.rglob("*")}


def outputs_named(argv: list[str]) -> tuple[list[Path], list[Path]]:
    """(files, folders) the vector names (the last value of each flag wins), with defaults."""
    files, folders = [], []
    values: dict[str, str] = {}
    for flag, value in itertools.pairwise(argv):
        if flag.startswith("--"):
            values[flag] = value
    for flag in ("--json", "--plot", "--trace", "--plot-trace"):
        if flag in values:
            files.append(Path(values[flag]))
    if "--out" in values:
        folders.append(Path(values["--out"]))
    command = argv[0]
    if command == "table1" and "--out" not in values:
        folders.append(Path("results"))  # results/table1-TASK
    if command == "sim2real" and "--out" not in values:
        folders.append(Path("results") / "sim2real")
    return files, folders


def allowed(path: Path, files: list[Path], folders: list[Path]) -> bool:
    """Whether a new ``path`` (relative to the example's folder) is an output or holds one."""
    for target in files:
        if path == target or path in target.parents:
            return True
    return any(path == f or f in path.parents or path in f.parents for f in folders)


def check(argv: list[str]) -> int:
    """Run ``sbnc argv`` in a fresh folder and check the property; returns the exit code."""
    home = Path.cwd()
    folder = Path(tempfile.mkdtemp(prefix="sbnc-fuzz-"))
    (folder / "a_file").write_text("a file, not a folder\n")
    (folder / "a_folder").mkdir()
    before = snapshot(folder)
    out, err = io.StringIO(), io.StringIO()
    try:
        os.chdir(folder)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as exc:  # argparse: --help, bad flags
                code = exc.code
        after = snapshot(folder)
    finally:
        os.chdir(home)
        shutil.rmtree(folder, ignore_errors=True)
    text = err.getvalue()
    assert "Traceback" not in text, (argv, text)
    assert code in (0, 1, 2), (argv, code, text)
    if code == 1:
        assert "non-finite" in text, (argv, text)
    if code == 2 and "--help" not in argv:
        errors = [line for line in text.splitlines() if "error" in line]
        assert len(errors) == 1, (argv, text)
    files, folders = outputs_named(argv)
    new = after - before
    if code == 2:
        # Refused before anything was written: not even a folder is left.
        assert not new, (argv, text, sorted(map(str, new)))
    else:
        stray = sorted(str(p) for p in new if not allowed(p, files, folders))
        assert not stray, (argv, stray)
    return code


# ---------------------------------------------------------------------------
# The subcommands
# ---------------------------------------------------------------------------

PLAN_BASE = ["--task", "pendulum", "--iterations", "1", "--samples", "4", "--mpc-steps", "1"]
PLAN_BASE += ["--backend", "c"]

PLAN_GOOD = {
    "--task": pick(["pendulum", "point_mass"]),
    "--planner": pick(PLANNER_NAMES),
    "--iterations": pick([1, 2]),
    "--samples": pick([4]),
    "--theta0": pick(GOOD_FLOATS),
    "--seed": pick(GOOD_SEEDS),
    "--mode": pick(["plan", "mpc"]),
    "--mpc-steps": pick([1, 2]),
    "--json": pick(GOOD_FILES),
    "--plot": pick(["fig.png", "plots/f.png"]),
}
PLAN_BAD = {
    "--task": pick(["nope", "", "Pendulum", "ü"]),
    "--planner": pick(["nope", ""]),
    # Sizes the planners' int32 counter (or memory) refuses, and non-counts.
    "--iterations": pick([*BAD_INTS, "2147483647"]),
    "--samples": pick([*BAD_INTS, "2147483647"]),
    "--theta0": pick(BAD_FLOATS),
    "--first-play": pick(BAD_FLOATS[1:]),
    "--seed": pick(BAD_SEEDS),
    "--mode": pick(["", "MPC", "closed"]),
    "--backend": pick(["", "gpu", "nope"]),
    "--json": pick(BAD_FILES),
    "--plot": pick(BAD_FILES),
    "--trace": pick(BAD_FILES),
    "--plot-trace": pick(BAD_FILES),
    "--prior": pick(["", "missing.pt", "a_file", "a_folder"]),
}


@settings(FUZZ, max_examples=30)
@given(vector(PLAN_GOOD, PLAN_BAD))
@example(["--planner", "sbnc", "--trace", "t/trace.json", "--plot-trace", "t/fig4.png"])
@example(["--mode", "mpc", "--mpc-steps", "2147483647"])  # the int32 counter refuses
def test_plan_fuzz(tail):
    check(["plan", *PLAN_BASE, *tail])


TABLE1_BASE = ["--task", "pendulum", "--thetas", "0.3", "--seeds", "1", "--iterations", "1"]
TABLE1_BASE += ["--samples", "4", "--planners", "mppi", "--backend", "c"]

TABLE1_GOOD = {
    "--task": pick(["pendulum"]),
    "--thetas": st.lists(pick(["0.3", "0.6", "0.30000001", "1e-3"]), min_size=1, max_size=3),
    "--seeds": pick([1, 2]),
    "--planners": st.lists(pick(["mppi", "ps", "sbnc"]), min_size=1, max_size=2),
    "--out": pick(GOOD_FOLDERS),
    "--preset": pick(["quick", "paper"]),
}
TABLE1_BAD = {
    "--task": pick(["nope", ""]),
    "--thetas": st.lists(pick(["0.3", *BAD_FLOATS]), min_size=1, max_size=3).filter(
        lambda v: any(x != "0.3" for x in v)
    ),
    "--seeds": pick([*BAD_INTS, "2147483647", "1000000000"]),
    "--iterations": pick([*BAD_INTS, "2147483647"]),
    "--samples": pick([*BAD_INTS, "2147483647"]),
    "--planners": pick(["nope", ""]),
    "--preset": pick(["nope", ""]),
    "--out": pick(BAD_FOLDERS),
}


@settings(FUZZ, max_examples=20)
@given(vector(TABLE1_GOOD, TABLE1_BAD))
@example(["--thetas", "0.3", "0.3"])  # merged, with a note
def test_table1_fuzz(tail):
    check(["table1", *TABLE1_BASE, *tail])


SELFPLAY_BASE = ["--task", "pendulum", "--planner", "mppi", "--samples", "4"]
SELFPLAY_BASE += ["--planner-iterations", "2", "--iterations", "1", "--states", "8"]
SELFPLAY_BASE += ["--batch-size", "8", "--eval-states", "4", "--epochs", "2", "--backend", "c"]
SELFPLAY_BASE += ["--out", "run"]
NO_CUDA = [] if torch.cuda.is_available() else ["cuda", "cuda:0"]

VALID_SELFPLAY = ["--json", "summary/run.json", "--seed", "4294967295"]
# selfplay is slow: hostile vectors only (every good value keeps the run tiny), and one
# tiny valid run as an explicit example.
SELFPLAY_GOOD = {
    "--seed": pick(GOOD_SEEDS),
    "--theta0": pick(GOOD_FLOATS),
    "--json": pick(GOOD_FILES),
    "--out": pick(GOOD_FOLDERS),
}
SELFPLAY_BAD = {
    "--task": pick(["nope", ""]),
    "--preset": pick(["nope", ""]),
    "--planner": pick(["nope"]),
    "--iterations": pick(BAD_INTS),
    "--states": pick(["1", *BAD_INTS]),
    "--planner-iterations": pick(BAD_INTS),
    "--samples": pick([*BAD_INTS, "2147483647"]),
    "--batch-size": pick([*BAD_INTS, "2147483647"]),
    "--eval-states": pick(BAD_INTS),
    "--epochs": pick(BAD_INTS),
    "--theta0": pick(BAD_FLOATS),
    "--seed": pick(BAD_SEEDS),
    "--device": pick(["bogus", "", "cuda:x", "CPU", "gpu", *NO_CUDA]),
    "--backend": pick(["nope"]),
    "--out": pick(BAD_FOLDERS),
    "--json": pick(BAD_FILES),
}


@settings(FUZZ, max_examples=30)
@given(vector(SELFPLAY_GOOD, SELFPLAY_BAD, ("--resume", "--no-aggregate"), always_hostile=True))
@example(VALID_SELFPLAY)
def test_selfplay_fuzz(tail):
    argv = ["selfplay", *SELFPLAY_BASE, *tail]
    code = check(argv)
    if tail != VALID_SELFPLAY:  # only the explicit example may run
        assert code == 2, argv


@pytest.fixture(scope="module")
def prior_checkpoint(tmp_path_factory) -> str:
    prior = Prior.zero(get_task("pendulum"), hidden=(8,), seed=0)
    path = tmp_path_factory.mktemp("fuzz-ckpt") / "prior.pt"
    save_checkpoint(path, make_checkpoint(prior, iteration=1))
    return str(path)


VALID_SIM2REAL = ["--state-noise", "--seed", "4294967295", "--out", "résumé ü/s2r"]
"""The one tiny valid run (open loop only: the closed loop is tests/test_sim2real.py's)."""
SIM2REAL_GOOD = {
    "--seed": pick(GOOD_SEEDS),
    "--out": pick(GOOD_FOLDERS),
}
SIM2REAL_BAD = {
    "--checkpoint": pick(["", "missing.pt", "a_file", "a_folder", "/proc/self/status"]),
    "--models": pick([*BAD_INTS, "2147483647"]),
    "--states": pick([*BAD_INTS, "2147483647"]),
    "--iterations": pick([*BAD_INTS, "2147483647"]),
    "--samples": pick([*BAD_INTS, "2147483647"]),
    "--mpc-steps": pick(["-1", "1.5", "", "2147483648", "2147483647"]),
    "--mpc-iterations": pick(BAD_INTS),
    "--seed": pick(BAD_SEEDS),
    "--preset": pick(["nope", ""]),
    "--backend": pick(["nope"]),
    "--mpc-hybrid-start": pick(["nope", ""]),
    "--out": pick(BAD_FOLDERS),
}


@settings(FUZZ, max_examples=30)
@given(
    tail=vector(
        SIM2REAL_GOOD, SIM2REAL_BAD, ("--no-randomize", "--state-noise"), always_hostile=True
    )
)
@example(tail=VALID_SIM2REAL)
def test_sim2real_fuzz(prior_checkpoint, tail):
    base = ["--checkpoint", prior_checkpoint, "--models", "1", "--states", "2"]
    base += ["--iterations", "1", "--samples", "4", "--mpc-steps", "0", "--backend", "c"]
    argv = ["sim2real", *base, "--out", "s2r", *tail]
    code = check(argv)
    if tail != VALID_SIM2REAL:  # only the explicit example may run
        assert code == 2, argv


# ---------------------------------------------------------------------------
# The run-folder lock, across processes
# ---------------------------------------------------------------------------


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"the holder exited early: {proc.communicate()}")
        if time.monotonic() > deadline:
            raise AssertionError(f"{path} did not appear")
        time.sleep(0.2)


def test_a_second_writer_exits_2_naming_the_holder_and_a_killed_holder_is_taken_over(
    tmp_path, capsys
):
    out = tmp_path / "run"
    # The holder: a real `sbnc selfplay` long enough to be caught mid-run.
    holder_argv = [*SELFPLAY_BASE[:-2], "--iterations", "1000", "--out", str(out)]
    holder = subprocess.Popen(
        [sys.executable, "-m", "sbnc_cli", "selfplay", *holder_argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for(out / HOLDER_NAME, holder)
        for argv in (
            ["selfplay", *SELFPLAY_BASE[:-2], "--out", str(out), "--resume"],
            ["table1", *TABLE1_BASE, "--out", str(out)],
        ):
            try:
                code = main(argv)
            except SystemExit as exc:
                code = exc.code
            err = capsys.readouterr().err
            assert code == 2, err
            lines = [line for line in err.splitlines() if "error" in line]
            assert len(lines) == 1, err
            assert f"is in use by pid {holder.pid}" in lines[0], lines[0]
            assert "sbnc selfplay" in lines[0], lines[0]
        # A write the holder will never finish, then the holder killed outright: the
        # kernel drops its flock, and the next run takes the folder over and cleans up.
        stale = out / f".summary.json.{holder.pid}.{'ab' * 16}.tmp"
        stale.write_bytes(b"partial")
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()
    assert (out / HOLDER_NAME).exists()  # the killed holder's record is left behind
    code = main(["selfplay", *SELFPLAY_BASE[:-2], "--out", str(out), "--resume"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert not stale.exists()
    assert not (out / HOLDER_NAME).exists()
    assert (out / "checkpoints" / "latest.pt").is_file()
