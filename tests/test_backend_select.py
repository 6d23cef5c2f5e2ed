"""``auto``'s backend choice: untimed on a CPU, measured and cached on an accelerator."""

from __future__ import annotations

import json

import pytest

from sbnc.backends import get_backend, resolving_auto
from sbnc.backends.select import CACHE_FILE, bucket, choose_backend, time_rollouts
from sbnc.tasks import get_task


@pytest.fixture(scope="module")
def task():
    return get_task("crane")


def fake_measure(seconds: dict[str, float], calls: list[str]):
    def measure(backend, task, states, sequences):
        calls.append(backend.name)
        return seconds[backend.name]

    return measure


def test_cpu_picks_c_without_timing(task, tmp_path):
    calls: list[str] = []
    choice = choose_backend(
        task, 1, 129, measure=fake_measure({}, calls), platform="cpu", cache=tmp_path
    )
    assert choice.name == "c" and "CPU" in choice.reason
    assert calls == [] and not (tmp_path / CACHE_FILE).exists()


@pytest.mark.parametrize("fast", ["mjx", "c"])
def test_calibration_picks_the_faster_and_caches_it(task, tmp_path, fast):
    seconds = {"mjx": 0.05, "c": 0.05}
    seconds[fast] = 0.01
    calls: list[str] = []
    measure = fake_measure(seconds, calls)
    kw = dict(measure=measure, platform="gpu", device_kind="H100", cache=tmp_path)
    first = choose_backend(task, 1, 129, **kw)
    assert first.name == fast and first.reason.startswith("measured on H100")
    assert sorted(calls) == ["c", "mjx"]
    # 128 + 1 and 128 sequences share a bucket: the second call is a cache hit.
    second = choose_backend(task, 1, 128, **kw)
    assert second.name == fast and second.reason.startswith("cached calibration")
    assert len(calls) == 2
    # Another shape bucket or device is measured again.
    choose_backend(task, 1024, 65, **kw)
    choose_backend(task, 1, 129, **{**kw, "device_kind": "H200"})
    assert len(calls) == 6
    entries = json.loads((tmp_path / CACHE_FILE).read_text())["entries"]
    assert len(entries) == 3


def test_corrupt_cache_is_measured_over_and_rewritten(task, tmp_path):
    (tmp_path / CACHE_FILE).write_text("{not json")
    calls: list[str] = []
    kw = dict(platform="gpu", device_kind="H100", cache=tmp_path)
    choice = choose_backend(task, 1, 129, measure=fake_measure({"mjx": 2, "c": 1}, calls), **kw)
    assert choice.name == "c" and "unreadable" in choice.reason
    assert choose_backend(task, 1, 129, measure=None, **kw).reason.startswith("cached")


def test_unwritable_cache_still_chooses(task, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    calls: list[str] = []
    choice = choose_backend(
        task,
        1,
        129,
        measure=fake_measure({"mjx": 1, "c": 2}, calls),
        platform="gpu",
        device_kind="H100",
        cache=blocker / "sub",
    )
    assert choice.name == "mjx" and "not cached" in choice.reason


def test_failing_candidate_loses(task, tmp_path):
    def measure(backend, task, states, sequences):
        if backend.name == "mjx":
            raise RuntimeError("RESOURCE_EXHAUSTED")
        return 1.0

    choice = choose_backend(
        task, 1, 129, measure=measure, platform="gpu", device_kind="H100", cache=tmp_path
    )
    assert choice.name == "c" and "mjx failed" in choice.reason


def test_resolving_auto_runs_once_and_only_inside(task):
    calls: list[int] = []

    def resolve() -> str:
        calls.append(1)
        return "mjx"

    with resolving_auto(resolve):
        assert get_backend("auto").name == "mjx"
        assert get_backend().name == "mjx" and get_backend("c").name == "c"
    assert calls == [1]
    assert get_backend("auto").name == "c"  # this CPU's default


def test_bucket():
    assert [bucket(n) for n in (1, 129, 128, 65, 1025, 1000)] == [1, 128, 128, 64, 1024, 1024]


def test_time_rollouts_runs_both_candidates():
    # The real timer, on a tiny shape, for both engines (the accelerator path's code); the
    # pendulum, since compiling the crane's MJX rollout alone takes most of half a minute.
    pendulum = get_task("pendulum")
    for name in ("mjx", "c"):
        assert time_rollouts(get_backend(name), pendulum, 2, 3) > 0


def test_cli_prints_the_choice(capsys):
    from sbnc_cli.main import main

    assert main(["plan", "--task", "crane", "--iterations", "1", "--samples", "4"]) == 0
    err = capsys.readouterr().err
    assert "backend: c (CPU-only JAX" in err
