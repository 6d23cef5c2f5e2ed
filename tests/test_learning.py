"""The learned prior and self-play: training, logs, checkpoints, resume, warm starts."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from learning import (
    CheckpointError,
    CheckpointMismatchError,
    Dataset,
    Prior,
    SelfPlay,
    load_dataset,
    load_prior,
    preset,
    read_checkpoint,
    run_selfplay,
    save_dataset,
    warm_start,
)
from learning.checkpoint import make_checkpoint, save_checkpoint
from learning.prior import to_torch
from learning.train import fit, make_optimizer
from sbnc.planners import PLANNER_NAMES, make_planner
from sbnc.tasks import get_task
from sbnc_cli import build_parser

# A run small enough for CI: pendulum, MPPI, a few states and planner iterations.
TINY = preset(
    "quick",
    task="pendulum",
    planner="mppi",
    num_samples=8,
    planner_iterations=5,
    learning_iterations=2,
    states_per_iteration=32,
    batch_size=16,
    eval_states=16,
    hidden=(32, 32),
    max_epochs=40,
    train_batch_size=16,
    patience=10,
    randomize=False,
)


def tensors_equal(a, b) -> bool:
    """Bit-for-bit equality of two nested structures of tensors and plain values."""
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(tensors_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(tensors_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def untimed(history: list[dict]) -> list[dict]:
    return [
        {k: v for k, v in h.items() if not k.startswith(("time/", "throughput/"))} for h in history
    ]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """An uninterrupted two-iteration run: (folder, summary)."""
    out = tmp_path_factory.mktemp("full")
    return out, run_selfplay(TINY, out, progress=False)


def test_selfplay_lowers_validation_loss_and_writes_tensorboard(full_run):
    out, summary = full_run
    history = summary["history"]
    assert len(history) == TINY.learning_iterations + 1
    assert history[0]["heldout/reached_fraction"] == 1.0  # the threshold's own run
    for metrics in history[1:]:
        assert metrics["loss/val"] < metrics["loss/val_before"]
    assert history[-1]["loss/val"] < history[1]["loss/val_before"]

    events = EventAccumulator(str(out / "tb"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    for tag in (
        "loss/train",
        "loss/val",
        "dataset/planned_cost",
        "heldout/prior_cost",
        "heldout/hybrid_cost",
        "heldout/iterations_to_threshold",
    ):
        assert tag in tags, tag
    assert [e.step for e in events.Scalars("loss/val")] == [1, 2]
    assert [e.step for e in events.Scalars("heldout/prior_cost")] == [0, 1, 2]
    logged = [e.value for e in events.Scalars("loss/val")]
    np.testing.assert_allclose(logged, [h["loss/val"] for h in history[1:]], rtol=1e-6)

    epochs = EventAccumulator(str(out / "tb" / "epochs"))
    epochs.Reload()
    assert len(epochs.Scalars("epoch/val_loss")) >= 2

    names = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert names == ["best.pt", "iter_000.pt", "iter_001.pt", "iter_002.pt", "latest.pt"]
    dataset, meta = load_dataset(out / "datasets" / "dataset_002.npz")
    assert dataset.plans.shape == (TINY.states_per_iteration, 10, 1)
    assert meta["planner_config"]["planner"] == "mppi" and meta["iteration"] == 2
    assert meta["selfplay_config"] == TINY.to_dict()


def test_killed_run_resumes_to_the_uninterrupted_result(full_run, tmp_path):
    out, summary = full_run
    # "Killed" after its first learning iteration: the same run with N_l = 1, resumed.
    run_selfplay(dataclasses.replace(TINY, learning_iterations=1), tmp_path, progress=False)
    resumed = run_selfplay(TINY, tmp_path, resume=True, progress=False)
    a = read_checkpoint(out / "checkpoints" / "latest.pt")
    b = read_checkpoint(tmp_path / "checkpoints" / "latest.pt")
    assert a["iteration"] == b["iteration"] == 2
    assert tensors_equal(a["model"], b["model"])
    assert tensors_equal(a["optimizer"], b["optimizer"])
    assert untimed(resumed["history"]) == untimed(summary["history"])
    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    assert [e.step for e in events.Scalars("heldout/prior_cost")] == [0, 1, 2]


class KilledError(Exception):
    """What the planner raises in place of the signal that kills a run."""


def count_plans(monkeypatch, planner, kill_at: int | None = None) -> list[int]:
    """The batch sizes of ``planner``'s ``plan`` calls; call ``kill_at`` raises KilledError."""
    plan, sizes = type(planner).plan, []

    def counted(self, task, s0, *args, **kwargs):
        if kill_at is not None and len(sizes) + 1 == kill_at:
            raise KilledError
        sizes.append(int(s0.qpos.shape[0]))
        return plan(self, task, s0, *args, **kwargs)

    monkeypatch.setattr(type(planner), "plan", counted)
    return sizes


# TINY's plan calls, in order: l = 0's evaluation (held-out, then out-of-distribution f_real,
# one call of 16 states each), then per iteration D^l (two chunks of 16) and its evaluation.
CALLS = [16, 16] + [16, 16, 16, 16] * TINY.learning_iterations


@pytest.mark.parametrize("kill_at", [2, 4], ids=["in the first evaluation", "in the middle of D^1"])
def test_a_run_killed_inside_an_iteration_replans_only_the_chunks_it_had_not_finished(
    full_run, tmp_path, monkeypatch, kill_at
):
    out, summary = full_run
    killed = count_plans(monkeypatch, TINY.make_planner(), kill_at)
    with pytest.raises(KilledError):
        run_selfplay(TINY, tmp_path, progress=False)
    assert killed == CALLS[: kill_at - 1]
    # The chunk planned since the last checkpoint is kept (l = 0's were done with at iter_000).
    assert len(list((tmp_path / "chunks").glob("*.npz"))) == 1
    if kill_at == 2:
        # Nothing but a planned chunk is in the folder: still work a fresh start would lose.
        assert not (tmp_path / "checkpoints").exists()
        with pytest.raises(CheckpointError, match="--resume"):
            SelfPlay(TINY, tmp_path)
    monkeypatch.undo()
    resumed_calls = count_plans(monkeypatch, TINY.make_planner())
    resumed = run_selfplay(TINY, tmp_path, resume=True, progress=False)
    # The call the kill cut and every one after it; the chunk before it is read back.
    assert resumed_calls == CALLS[kill_at - 1 :]
    a = read_checkpoint(out / "checkpoints" / "latest.pt")
    b = read_checkpoint(tmp_path / "checkpoints" / "latest.pt")
    assert tensors_equal(a["model"], b["model"])
    assert untimed(resumed["history"]) == untimed(summary["history"])
    for i in (1, 2):
        name = f"datasets/dataset_{i:03d}.npz"
        np.testing.assert_array_equal(
            load_dataset(out / name)[0].plans, load_dataset(tmp_path / name)[0].plans
        )
    assert not (tmp_path / "chunks").exists()


def test_a_chunk_is_read_back_only_for_the_same_inputs_and_a_damaged_one_is_replanned(
    tmp_path, monkeypatch
):
    from learning.dataset import ChunkStore, plan_states

    task, planner = get_task("pendulum"), TINY.make_planner()
    s0 = task.sample_initial_states(jax.random.PRNGKey(0), 6)
    store = ChunkStore(tmp_path / "chunks")
    calls = count_plans(monkeypatch, planner)

    def plan(states=s0, key=0, iterations=3, store=store):
        return plan_states(
            planner, task, None, states, jax.random.PRNGKey(key), iterations, 4, store=store
        )

    def assert_same(a, b):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)

    first = plan()
    assert calls == [4, 4] and len(first.cost) == 6
    names = sorted(p.name for p in store.folder.glob("*.npz"))
    assert len(names) == 2
    assert_same(plan(), first)
    assert calls == [4, 4]
    plan(key=1)
    plan(iterations=4)
    assert calls == [4] * 6 and len(list(store.folder.glob("*.npz"))) == 6
    (store.folder / names[0]).write_bytes((store.folder / names[0]).read_bytes()[:100])
    assert_same(plan(), first)
    assert calls == [4] * 7
    store.clear()
    assert not store and not store.folder.exists()
    # Fewer states than a batch are planned in one call of their own size, not padded.
    fewer = plan(states=jax.tree.map(lambda a: a[:3], s0), store=None)
    assert calls[-1] == 3 and len(fewer.cost) == 3 and not store


def test_resumed_event_file_replays_after_the_killed_ones(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    from learning.run_files import event_writer

    killed = SummaryWriter(tmp_path, purge_step=0)
    for step, value in enumerate([5.0, 4.0, 99.0]):  # step 2 was never checkpointed
        killed.add_scalar("cost", value, step)
    killed.close()
    # Its per-process counter as text sorts after a resumed writer's in the same second.
    (old,) = tmp_path.glob("events.out.tfevents.*")
    old.rename(old.with_name(old.name.rsplit(".", 1)[0] + ".99999"))
    resumed = event_writer(SummaryWriter, tmp_path, purge_step=2)
    resumed.add_scalar("cost", 3.0, 2)
    resumed.close()
    events = EventAccumulator(str(tmp_path))
    events.Reload()
    assert [(e.step, e.value) for e in events.Scalars("cost")] == [(0, 5.0), (1, 4.0), (2, 3.0)]


def test_checkpoint_round_trips_bit_for_bit(pendulum, tmp_path):
    stats = (np.array([0.1, -0.2], np.float32), np.array([0.3, 2.0], np.float32))
    prior = Prior.zero(pendulum, (16,), seed=3, state_stats=stats)
    optimizer = make_optimizer(prior.net, 1e-2)
    rng = np.random.default_rng(0)
    states = rng.normal(size=(24, 2)).astype(np.float32)
    plans = rng.uniform(-0.5, 0.5, size=(24, 10, 1)).astype(np.float32)
    fit(
        prior.net,
        optimizer,
        (states[:20], plans[:20]),
        (states[20:], plans[20:]),
        torch.Generator().manual_seed(0),
        max_epochs=3,
        batch_size=8,
    )
    path = tmp_path / "prior.pt"
    save_checkpoint(path, make_checkpoint(prior, 1, optimizer, {"note": "test"}, {"m": 1.5}))
    loaded = read_checkpoint(path)
    assert tensors_equal(loaded["model"], prior.net.state_dict())
    assert tensors_equal(loaded["optimizer"], optimizer.state_dict())
    assert loaded["config"] == {"note": "test"} and loaded["metrics"] == {"m": 1.5}
    assert loaded["task"] == "pendulum" and loaded["iteration"] == 1
    restored = load_prior(path, pendulum)
    np.testing.assert_array_equal(np.asarray(restored.net.state_mean), stats[0])
    x = jax.numpy.asarray(states)
    np.testing.assert_array_equal(np.asarray(restored(x)), np.asarray(prior(x)))
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind


@pytest.mark.parametrize("name", PLANNER_NAMES)
def test_zero_prior_plans_exactly_like_no_prior(pendulum, name):
    planner = make_planner(name, "pendulum", num_samples=4)
    s0 = pendulum.sample_initial_states(jax.random.PRNGKey(0), 2)
    prior = Prior.zero(pendulum, (8, 8), seed=1)
    x0 = warm_start(prior, pendulum, s0)
    assert isinstance(x0, jax.Array) and x0.shape == (2, 10, 1)
    key = jax.random.PRNGKey(5)
    with_prior = planner.plan(pendulum, s0, x0, key, 3)
    without = planner.plan(pendulum, s0, None, key, 3)
    np.testing.assert_array_equal(np.asarray(with_prior.best_x), np.asarray(without.best_x))
    np.testing.assert_array_equal(
        np.asarray(with_prior.cost_history), np.asarray(without.cost_history)
    )


def test_zero_prior_is_the_nominal_plan_and_crosses_dlpack_without_copy():
    crane = get_task("crane")
    prior = Prior.zero(crane, (8,))
    s0 = crane.sample_initial_states(jax.random.PRNGKey(0), 3)
    vectors = crane.state_vector(s0)
    x0 = prior(vectors)
    np.testing.assert_array_equal(
        np.asarray(x0), np.broadcast_to(np.asarray(crane.nominal_controls()), (3, 8, 3))
    )
    assert to_torch(vectors, torch.device("cpu")).data_ptr() == vectors.unsafe_buffer_pointer()
    with pytest.raises(ValueError, match="17"):
        prior(vectors[:, :5])


def test_a_copy_across_memory_spaces_is_the_tensors_own(monkeypatch):
    # The path of a GPU array handed to a prior on the CPU (or the reverse), forced here.
    monkeypatch.setattr("learning.prior._shares_memory_space", lambda array, device: False)
    vectors = jnp.arange(6.0, dtype=jnp.float32).reshape(2, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tensor = to_torch(vectors, torch.device("cpu"))
    tensor += 1.0
    np.testing.assert_array_equal(np.asarray(vectors), np.arange(6.0).reshape(2, 3))
    np.testing.assert_array_equal(tensor.numpy(), np.arange(1.0, 7.0).reshape(2, 3))


def test_mismatched_checkpoints_raise_clear_errors(full_run, pendulum):
    out, _ = full_run
    best = out / "checkpoints" / "best.pt"
    with pytest.raises(CheckpointMismatchError, match=r"'pendulum', not 'crane'"):
        load_prior(best, get_task("crane"))
    with pytest.raises(CheckpointMismatchError, match=r"num_knots 10 .* vs 4"):
        load_prior(best, get_task("pendulum", num_knots=4))
    prior = load_prior(best)
    with pytest.raises(ValueError, match="pendulum"):
        warm_start(
            prior,
            get_task("point_mass"),
            get_task("point_mass").sample_initial_states(jax.random.PRNGKey(0), 1),
        )


def test_resume_refuses_another_run_and_writes_nothing(full_run):
    out, _ = full_run

    def snapshot():
        return sorted(
            (str(p), p.stat().st_mtime_ns, p.stat().st_size) for p in out.rglob("*") if p.is_file()
        )

    before = snapshot()
    with pytest.raises(CheckpointMismatchError, match="'pendulum', not 'point_mass'"):
        SelfPlay(dataclasses.replace(TINY, task="point_mass"), out, resume=True)
    with pytest.raises(CheckpointMismatchError, match=r"planner_iterations 5 .* vs 6"):
        SelfPlay(dataclasses.replace(TINY, planner_iterations=6), out, resume=True)
    with pytest.raises(CheckpointError, match="--resume"):
        SelfPlay(TINY, out)
    assert snapshot() == before


def test_damaged_files_raise_checkpoint_errors(full_run, tmp_path):
    out, _ = full_run
    good = (out / "checkpoints" / "latest.pt").read_bytes()
    cases = {
        "truncated.pt": good[: len(good) // 2],
        "random.pt": np.random.default_rng(0).bytes(4096),
        "empty.pt": b"",
    }
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    for name in (*cases, "foreign.pt", "missing.pt"):
        with pytest.raises(CheckpointError) as err:
            load_prior(tmp_path / name)
        assert isinstance(err.value, ValueError)
        assert name in str(err.value) and "\n" not in str(err.value)


def test_cli_parses_overrides_and_reports_mismatch(full_run):
    out, _ = full_run
    argv = ["selfplay", "--task", "crane", "--out", str(out), "--resume"]
    args = build_parser().parse_args(argv)
    with pytest.raises(CheckpointMismatchError, match="'pendulum', not 'crane'"):
        args.func(args)


def test_importing_learning_loads_no_framework():
    code = "import sys, learning; print(','.join(m for m in ('torch', 'jax') if m in sys.modules))"
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )
    assert result.stdout.strip() == ""


def test_a_run_stopped_between_its_iteration_and_latest_checkpoint_resumes(full_run, tmp_path):
    out, summary = full_run
    short = dataclasses.replace(TINY, learning_iterations=1)
    for case in ("no latest.pt", "latest.pt one iteration behind"):
        folder = tmp_path / case.replace(" ", "_")
        run_selfplay(short, folder, progress=False)
        checkpoints = folder / "checkpoints"
        # A full disk (or a kill) after iter_001.pt was written but before latest.pt was.
        if case == "no latest.pt":
            (checkpoints / "latest.pt").unlink()
        else:
            shutil.copyfile(checkpoints / "iter_000.pt", checkpoints / "latest.pt")
        assert SelfPlay(TINY, folder, resume=True).resume_path.name == "iter_001.pt"
        resumed = run_selfplay(TINY, folder, resume=True, progress=False)
        a = read_checkpoint(out / "checkpoints" / "latest.pt")
        b = read_checkpoint(checkpoints / "latest.pt")
        assert tensors_equal(a["model"], b["model"]), case
        assert untimed(resumed["history"]) == untimed(summary["history"]), case


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [
        ("batch_size", True, "batch_size must be an integer >= 1, got True"),
        ("seed", True, "seed must be an integer >= 0, got True"),
        ("num_samples", 2.5, "num_samples must be an integer >= 1, got 2.5"),
        ("states_per_iteration", 1, "states_per_iteration must be an integer >= 2, got 1"),
        ("learning_rate", float("inf"), "learning_rate must be a finite number > 0, got inf"),
        ("noise_level", float("nan"), "noise_level must be a finite number > 0, got nan"),
        ("val_fraction", 1.0, "val_fraction must be in (0, 1), got 1.0"),
        ("hidden", (32, True), "hidden layer width must be an integer >= 1, got True"),
        ("hidden", (), "hidden must be positive layer widths, got ()"),
    ],
)
def test_a_self_play_configuration_refuses_what_the_planners_refuse(field, value, needle):
    with pytest.raises(ValueError) as err:
        dataclasses.replace(TINY, **{field: value})
    assert str(err.value) == needle


def test_a_folder_without_a_complete_checkpoint_says_so(tmp_path):
    checkpoints = tmp_path / "checkpoints"
    checkpoints.mkdir()
    (checkpoints / "notes.txt").write_text("not a checkpoint\n")
    with pytest.raises(CheckpointError, match="no complete checkpoint to resume from"):
        SelfPlay(TINY, tmp_path, resume=True)


@pytest.mark.parametrize("damage", ["truncated", "nan plans", "wrong task shape"])
def test_a_damaged_dataset_stops_a_resume_before_compute(full_run, tmp_path, damage, monkeypatch):
    out, _ = full_run
    folder = tmp_path / "run"
    shutil.copytree(out, folder)
    path = folder / "datasets" / "dataset_001.npz"
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[:100])
    else:
        dataset, meta = load_dataset(path)
        if damage == "nan plans":
            plans = dataset.plans.copy()
            plans[3] = np.nan
            dataset = dataset._replace(plans=plans)
        else:
            dataset = dataset._replace(plans=dataset.plans[:, :, :0])
        np.savez(path, **dataset._asdict(), meta=np.array(json.dumps(meta)))
    monkeypatch.setattr(
        "learning.selfplay.plan_states", lambda *a, **k: pytest.fail("planned before checking")
    )
    with pytest.raises(ValueError) as err:
        SelfPlay(dataclasses.replace(TINY, learning_iterations=3), folder, resume=True)
    message = str(err.value)
    assert "dataset_001.npz" in message and "\n" not in message
    assert {
        "truncated": "not a readable",
        "nan plans": "1 of 32 samples have non-finite plans",
        "wrong task shape": "do not belong to the pendulum task",
    }[damage] in message


def test_a_dataset_with_nan_plans_is_never_written(tmp_path):
    n = 4
    dataset = Dataset(
        states=np.zeros((n, 2), np.float32),
        plans=np.full((n, 10, 1), np.nan, np.float32),
        costs=np.zeros(n, np.float32),
        cost_history=np.zeros((n, 5), np.float32),
        val_mask=np.array([True, False, False, False]),
        params=np.zeros((n, 3), np.float32),
    )
    with pytest.raises(ValueError, match="4 of 4 samples have non-finite plans"):
        save_dataset(tmp_path / "d.npz", dataset, {})
    assert list(tmp_path.iterdir()) == []


def test_heldout_evaluation_also_reports_the_out_of_distribution_gap(full_run):
    out, _ = full_run
    summary_file = json.loads((out / "summary.json").read_text())
    assert summary_file["config"]["ood_randomization"] == TINY.to_dict()["ood_randomization"]
    events = EventAccumulator(str(out / "tb"))
    events.Reload()
    for step, metrics in enumerate(summary_file["history"]):
        for name in ("prior_cost", "hybrid_cost", "iterations_to_threshold", "reached_fraction"):
            value = metrics[f"ood/{name}"]
            assert np.isfinite(value)
            logged = [e.value for e in events.Scalars(f"ood/{name}")]
            assert logged[step] == pytest.approx(value, rel=1e-6)
    # f_real differs from f_sim: the same prior and states cost differently there.
    first = summary_file["history"][0]
    assert first["ood/reached_fraction"] == 1.0  # the zero prior sets the threshold
    assert first["ood/prior_cost"] != first["heldout/prior_cost"]


def _spy_on_planned_params(monkeypatch, num_states: int) -> list:
    """Record the model parameters of every planning call for ``num_states`` states."""
    import learning.selfplay

    seen = []
    plan = learning.selfplay.plan_states

    def spy(planner, task, prior, s0, *args, params=None, **kwargs):
        if s0.qpos.shape[0] == num_states:
            seen.append(params)
        return plan(planner, task, prior, s0, *args, params=params, **kwargs)

    monkeypatch.setattr(learning.selfplay, "plan_states", spy)
    return seen


def test_randomised_conditioned_selfplay_plans_each_state_under_its_own_draw_and_resumes(
    full_run, tmp_path, monkeypatch
):
    randomised = dataclasses.replace(TINY, randomize=True, conditioned=True)
    # The datasets' states outnumber the held-out ones, which tells the calls apart.
    assert TINY.states_per_iteration != TINY.eval_states
    seen = _spy_on_planned_params(monkeypatch, TINY.states_per_iteration)
    full = tmp_path / "full"
    result = run_selfplay(randomised, full, progress=False)
    assert len(seen) == 2
    for params in seen:
        damping = np.asarray(params["dof_damping"])[:, 0]
        assert damping.shape == (TINY.states_per_iteration,)
        assert len(np.unique(damping)) == TINY.states_per_iteration
    assert not np.array_equal(seen[0]["dof_damping"], seen[1]["dof_damping"])
    nominal_plans = load_dataset(full_run[0] / "datasets" / "dataset_001.npz")[0].plans
    dataset = load_dataset(full / "datasets" / "dataset_001.npz")[0]
    assert not np.array_equal(nominal_plans, dataset.plans)
    # Each dataset records the model of each state, which the conditioned prior reads.
    task = get_task("pendulum")
    np.testing.assert_array_equal(dataset.params, np.asarray(jax.vmap(task.param_vector)(seen[0])))
    prior = load_prior(full / "checkpoints" / "latest.pt", task)
    assert prior.param_dim == task.param_dim
    s0 = task.sample_initial_states(jax.random.PRNGKey(0), 4)
    first, second = (
        warm_start(prior, task, s0, jax.tree.map(lambda a: a[:4], draws)) for draws in seen
    )
    assert not np.array_equal(np.asarray(first), np.asarray(second))

    # Killed after one iteration and resumed: bit for bit the uninterrupted run.
    killed = tmp_path / "killed"
    run_selfplay(dataclasses.replace(randomised, learning_iterations=1), killed, progress=False)
    resumed = run_selfplay(randomised, killed, resume=True, progress=False)
    a = read_checkpoint(full / "checkpoints" / "latest.pt")
    b = read_checkpoint(killed / "checkpoints" / "latest.pt")
    assert tensors_equal(a["model"], b["model"]) and tensors_equal(a["optimizer"], b["optimizer"])
    assert untimed(resumed["history"]) == untimed(result["history"])
    with pytest.raises(CheckpointMismatchError, match="randomize True"):
        SelfPlay(TINY, killed, resume=True, progress=False)
    unconditioned = dataclasses.replace(randomised, conditioned=False)
    with pytest.raises(CheckpointMismatchError, match="conditioned True"):
        SelfPlay(unconditioned, killed, resume=True, progress=False)


def test_iterations_to_threshold_counts_from_one_and_marks_misses():
    from learning.heldout import iterations_to_threshold

    history = np.array([[5.0, 4.0, 3.0, 3.0], [5.0, 5.0, 5.0, 5.0], [1.0, 0.5, 0.2, 0.1]])
    threshold = np.array([3.0, 4.9, 2.0])
    # First iteration at or below the threshold, 1-based; a miss is T + 1.
    np.testing.assert_array_equal(iterations_to_threshold(history, threshold), [3, 5, 1])


def test_stream_keys_differ_by_purpose_and_iteration_and_repeat():
    from learning.heldout import EVAL_PLAN, PLAN, stream_key, stream_seed

    keys = [stream_key(0, 1, PLAN), stream_key(0, 2, PLAN), stream_key(0, 1, EVAL_PLAN)]
    raw = [tuple(np.asarray(jax.random.key_data(k)).ravel()) for k in keys]
    assert len(set(raw)) == 3
    assert np.array_equal(jax.random.key_data(stream_key(0, 1, PLAN)), jax.random.key_data(keys[0]))
    assert stream_seed(3, 1, PLAN) == stream_seed(3, 1, PLAN) != stream_seed(4, 1, PLAN)


# ---------------------------------------------------------------------------
# sbnc refit: a fresh prior fitted once on every dataset of a run
# ---------------------------------------------------------------------------


def folder_bytes(folder) -> dict[str, bytes]:
    """Every file under ``folder`` by relative path, with its contents."""
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def test_refit_fits_a_fresh_prior_of_the_asked_width_on_every_dataset(full_run, tmp_path):
    from learning.refit import refit
    from sbnc_cli import main

    out, _ = full_run
    before = folder_bytes(out)
    path = tmp_path / "refit.pt"
    assert main(["refit", str(out), "--hidden", "16,16,16", "--out", str(path)]) == 0
    assert folder_bytes(out) == before, "refit must only read the run folder"

    stored = read_checkpoint(path)
    assert stored["hidden"] == [16, 16, 16]
    assert stored["iteration"] == TINY.learning_iterations
    # Both datasets, less their validation split.
    expected = sum(
        int((~load_dataset(out / "datasets" / f"dataset_{i:03d}.npz")[0].val_mask).sum())
        for i in (1, 2)
    )
    assert stored["metrics"]["train/samples"] == expected
    assert stored["metrics"]["loss/val"] < stored["metrics"]["loss/val_before"]
    assert stored["config"]["refit_of"] == str(out)
    prior = load_prior(path, get_task("pendulum"))
    assert prior.net.hidden == (16, 16, 16)

    # The same seed refits to the same weights; another seed does not.
    again = refit(out, {"hidden": (16, 16, 16)}, seed=0).prior.net.state_dict()
    assert tensors_equal(again, stored["model"])
    other = refit(out, {"hidden": (16, 16, 16)}, seed=1).prior.net.state_dict()
    assert not tensors_equal(other, stored["model"])


def test_refit_adds_the_datasets_of_further_runs(full_run, tmp_path):
    from sbnc_cli import main

    out, _ = full_run
    added = tmp_path / "added"
    shutil.copytree(out, added)
    one, both = tmp_path / "one.pt", tmp_path / "both.pt"
    assert main(["refit", str(out), "--hidden", "16", "--out", str(one)]) == 0
    argv = ["refit", str(out), "--hidden", "16", "--with-run", str(added), "--out", str(both)]
    assert main(argv) == 0
    alone, together = read_checkpoint(one), read_checkpoint(both)
    assert together["metrics"]["train/samples"] == 2 * alone["metrics"]["train/samples"]
    assert together["iteration"] == 2 * alone["iteration"]
    assert together["config"]["refit_with"] == [str(added)]
    assert "refit_with" not in alone["config"]
    # The same settings and normalisation, other data: other weights.
    assert together["hidden"] == alone["hidden"] == [16]
    assert tensors_equal(together["model"]["state_std"], alone["model"]["state_std"])
    assert not tensors_equal(together["model"], alone["model"])


def test_refit_keeps_the_runs_settings_unless_overridden(full_run):
    from learning.refit import refit_config

    out, _ = full_run
    assert refit_config(out) == TINY
    changed = refit_config(out, {"hidden": [64], "patience": 3})
    assert changed == dataclasses.replace(TINY, hidden=(64,), patience=3)
    with pytest.raises(ValueError, match="can change only"):
        refit_config(out, {"planner_iterations": 3})


@pytest.mark.parametrize(
    ("case", "needle"),
    [
        ("exists", "already exists"),
        ("in_checkpoints", "inside the checkpoints of"),
        ("in_added_checkpoints", "inside the checkpoints of"),
        ("no_run", "not a self-play run folder"),
        ("no_added_run", "not a self-play run folder"),
        ("added_other_task", "is a run of point_mass"),
        ("added_twice", "is read twice"),
        ("no_datasets", "holds no datasets"),
        ("damaged_dataset", "not a readable self-play dataset"),
        ("bad_width", "comma-separated positive integers"),
    ],
)
def test_refit_refuses_bad_input_in_one_line_before_training(
    full_run, tmp_path, capsys, monkeypatch, case, needle
):
    from test_cli import assert_one_line_error
    from test_cli import run as run_cli

    import learning.refit

    def forbidden(*args, **kwargs):
        raise AssertionError("trained before refusing bad input")

    monkeypatch.setattr(learning.refit, "fit", forbidden)
    run = tmp_path / "run"
    shutil.copytree(full_run[0], run)
    out = tmp_path / "prior.pt"
    argv = ["refit", str(run), "--out", str(out)]
    if case == "exists":
        out.write_bytes(b"keep me")
    elif case == "in_checkpoints":
        argv[-1] = str(run / "checkpoints" / "refit.pt")
    elif case == "in_added_checkpoints":
        shutil.copytree(run, tmp_path / "added")
        argv[-1] = str(tmp_path / "added" / "checkpoints" / "refit.pt")
        argv += ["--with-run", str(tmp_path / "added")]
    elif case == "no_run":
        argv[1] = str(tmp_path / "nowhere")
    elif case == "no_added_run":
        argv += ["--with-run", str(tmp_path / "nowhere")]
    elif case == "added_twice":
        argv += ["--with-run", str(run)]
    elif case == "added_other_task":
        added = tmp_path / "added"
        shutil.copytree(run, added)
        summary = json.loads((added / "summary.json").read_text())
        summary["config"]["task"] = "point_mass"
        (added / "summary.json").write_text(json.dumps(summary))
        argv += ["--with-run", str(added)]
    elif case == "no_datasets":
        shutil.rmtree(run / "datasets")
    elif case == "damaged_dataset":
        path = run / "datasets" / "dataset_002.npz"
        path.write_bytes(path.read_bytes()[:100])
    else:
        argv += ["--hidden", "32,0"]
    code, _, err = run_cli(argv, capsys)
    assert_one_line_error(code, err, needle)
    if case == "exists":
        assert out.read_bytes() == b"keep me"
    else:
        assert not out.exists()
        assert not (run / "checkpoints" / "refit.pt").exists()
