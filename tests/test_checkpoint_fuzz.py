"""Damaged, foreign and tampered checkpoints: one CheckpointError naming the file, never more.

A valid pendulum checkpoint is built once with the code in ``learning`` and mutated:
truncated at random offsets, replaced by random bytes, bit-flipped, given non-finite or
absurd weights, wrong metadata types, wrong shapes, another task. Every case must raise
:class:`~learning.checkpoint.CheckpointError` (a ValueError) whose one-line message names
the file; through the command line, ``sbnc plan --prior`` must exit 2 with that one line
on stderr and no traceback.
"""

from __future__ import annotations

import copy
import io
import pickle
import zipfile

import numpy as np
import pytest
import torch

from learning import CheckpointError, CheckpointMismatchError, Prior, load_prior, read_checkpoint
from learning.checkpoint import make_checkpoint, save_checkpoint
from learning.checkpoint_schema import MAX_ABS_WEIGHT
from learning.prior import PriorNet
from learning.train import fit, make_optimizer
from sbnc.tasks import get_task
from sbnc_cli import main

SEED = 20240611


@pytest.fixture(scope="module")
def valid(tmp_path_factory, pendulum):
    """(path, bytes, dictionary) of a small trained pendulum checkpoint with its optimiser."""
    prior = Prior.zero(pendulum, (8,), seed=0)
    optimizer = make_optimizer(prior.net, 1e-2)
    rng = np.random.default_rng(0)
    states = rng.normal(size=(12, 2)).astype(np.float32)
    plans = rng.uniform(-0.5, 0.5, size=(12, 10, 1)).astype(np.float32)
    fit(
        prior.net,
        optimizer,
        (states[:8], plans[:8]),
        (states[8:], plans[8:]),
        torch.Generator().manual_seed(0),
        max_epochs=2,
        batch_size=4,
    )
    path = tmp_path_factory.mktemp("valid") / "prior.pt"
    save_checkpoint(path, make_checkpoint(prior, 1, optimizer))
    return path, path.read_bytes(), torch.load(path, map_location="cpu", weights_only=True)


def write(tmp_path, name, content):
    """Write bytes, or ``torch.save`` anything else, to ``tmp_path / name``."""
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        torch.save(content, path)
    return path


def assert_refused(path, task=None, error=CheckpointError):
    """``load_prior`` raises ``error``: a ValueError, one line, naming the file.

    Returns the message without the file's path, whose test-named folder would otherwise
    match the words a caller looks for.
    """
    with pytest.raises(error) as caught:
        load_prior(path, task)
    message = str(caught.value)
    assert isinstance(caught.value, ValueError)
    assert str(path) in message, message
    assert "\n" not in message, message
    assert "Weights only load failed" not in message and "PyTorch 2.6" not in message
    return message.replace(str(path), "<file>")


def mutated(checkpoint, **changes):
    """A deep copy of a checkpoint with fields replaced (``None`` values kept as None)."""
    out = copy.deepcopy(checkpoint)
    out.update(changes)
    return out


def with_tensor(checkpoint, name, change):
    out = copy.deepcopy(checkpoint)
    change(out["model"][name])
    return out


def test_the_valid_checkpoint_loads(valid, pendulum):
    path, _, checkpoint = valid
    prior = load_prior(path, pendulum)
    assert prior.task_name == "pendulum" and read_checkpoint(path)["iteration"] == 1
    assert checkpoint["optimizer"] is not None


def test_state_shapes_are_the_networks(valid):
    _, _, checkpoint = valid
    for hidden in ((), (8,), (4, 6, 5)):
        net = PriorNet(3, 4, 2, hidden)
        shapes = {k: tuple(v.shape) for k, v in net.state_dict().items()}
        assert PriorNet.state_shapes(3, 4, 2, hidden) == shapes
    assert set(PriorNet.state_shapes(2, 10, 1, [8])) == set(checkpoint["model"])


def test_truncations_at_random_offsets(valid, tmp_path):
    _, good, _ = valid
    rng = np.random.default_rng(SEED)
    offsets = {0, 1, 4, 30, len(good) - 22, len(good) - 1, *rng.integers(1, len(good), 60)}
    for offset in sorted(offsets):
        message = assert_refused(write(tmp_path, f"cut_{offset}.pt", good[:offset]))
        assert ("empty" if offset == 0 else "truncated") in message or "not a zip" in message


def test_random_bytes(tmp_path):
    rng = np.random.default_rng(SEED)
    for i, size in enumerate((1, 7, 100, 4096, 65536)):
        assert_refused(write(tmp_path, f"random_{i}.pt", rng.bytes(size)))
        # Random bytes behind a zip or pickle header are caught as well.
        assert_refused(write(tmp_path, f"zip_head_{i}.pt", b"PK\x03\x04" + rng.bytes(size)))
        assert_refused(write(tmp_path, f"pickle_head_{i}.pt", b"\x80\x02" + rng.bytes(size)))


def test_flipped_bits_in_the_stored_data_fail_the_crc(valid, tmp_path):
    _, good, _ = valid
    archive = zipfile.ZipFile(io.BytesIO(good))
    rng = np.random.default_rng(SEED)
    for info in archive.infolist():
        header = good[info.header_offset : info.header_offset + 30]
        start = info.header_offset + 30 + int.from_bytes(header[26:28], "little")
        start += int.from_bytes(header[28:30], "little")
        if info.file_size == 0:
            continue
        offset = start + int(rng.integers(info.file_size))
        damaged = bytearray(good)
        damaged[offset] ^= 1 << int(rng.integers(8))
        message = assert_refused(write(tmp_path, "flipped.pt", bytes(damaged)))
        assert "CRC-32" in message and info.filename in message


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf"), 1e30, -2e6])
@pytest.mark.parametrize("name", ["layers.0.weight", "layers.0.bias", "layers.1.weight"])
def test_non_finite_or_absurd_weights(valid, tmp_path, name, value):
    _, _, checkpoint = valid

    def poison(tensor):
        tensor.view(-1)[tensor.numel() // 2] = value

    message = assert_refused(write(tmp_path, "poisoned.pt", with_tensor(checkpoint, name, poison)))
    assert repr(name) in message
    assert ("NaN" in message) if np.isnan(value) or np.isinf(value) else ("bound" in message)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("state_mean", float("nan")),
        ("state_mean", float("inf")),
        ("state_std", 0.0),
        ("state_std", -1.0),
        ("state_std", 1e-30),
        ("state_std", float("nan")),
        ("nominal", float("inf")),
        ("scale", 0.0),
        ("scale", float("nan")),
        ("u_min", float("nan")),
        ("u_max", float("nan")),
        ("u_min", 1e3),  # above u_max
    ],
)
def test_unusable_buffers(valid, tmp_path, name, value):
    _, _, checkpoint = valid
    bad = with_tensor(checkpoint, name, lambda t: t.fill_(value))
    assert_refused(write(tmp_path, "buffer.pt", bad))


def test_unbounded_controls_are_fine(valid, tmp_path, pendulum):
    """Infinite bounds load, and the prior's plans are then its network's, unclipped."""
    _, _, checkpoint = valid
    ok = with_tensor(checkpoint, "u_max", lambda t: t.fill_(float("inf")))
    ok = with_tensor(ok, "u_min", lambda t: t.fill_(-float("inf")))
    # An output layer that aims far beyond the task's bounds, which a bounded prior clips.
    biases = [k for k in checkpoint["model"] if k.startswith("layers.") and k.endswith(".bias")]
    last = max(biases, key=lambda k: int(k.split(".")[1]))
    ok = with_tensor(ok, last, lambda t: t.fill_(10.0))
    prior = load_prior(write(tmp_path, "unbounded.pt", ok), pendulum)
    states = np.random.default_rng(0).normal(size=(4, 2)).astype(np.float32)
    plans = np.asarray(prior(states))
    net = prior.net
    with torch.no_grad():
        raw = (net.nominal + net.scale * net.offset(torch.as_tensor(states))).numpy()
    assert np.isfinite(plans).all() and plans.shape == (4, pendulum.num_knots, pendulum.nu)
    np.testing.assert_allclose(plans, raw, rtol=1e-6)
    assert np.all(plans > np.asarray(pendulum.u_max))


def test_weights_within_the_bound_that_overflow_together(valid, tmp_path):
    """Each weight at the bound, five layers deep: finite alone, inf together."""
    _, _, checkpoint = valid
    hidden = [8] * 5
    model = {
        name: torch.full(shape, MAX_ABS_WEIGHT if name.startswith("layers.") else 1.0)
        for name, shape in PriorNet.state_shapes(2, 10, 1, hidden).items()
    }
    model["state_mean"].zero_()
    bad = mutated(checkpoint, hidden=hidden, model=model, optimizer=None)
    assert "overflows" in assert_refused(write(tmp_path, "overflow.pt", bad))


FIELDS = ("task", "state_dim", "num_knots", "nu", "hidden", "model", "iteration")


@pytest.mark.parametrize("field", [*FIELDS, "format", "format_version"])
@pytest.mark.parametrize("value", ["x", "64", 2.5, None, True, -1, 0, [1, "a"], {"a": 1}])
def test_wrong_metadata_types(valid, tmp_path, field, value):
    _, _, checkpoint = valid
    if field == "iteration" and value == 0 and type(value) is int:
        pytest.skip("iteration 0 is valid (the untrained prior)")
    assert_refused(write(tmp_path, f"{field}.pt", mutated(checkpoint, **{field: value})))


@pytest.mark.parametrize("field", [*FIELDS, "format", "format_version"])
def test_missing_fields(valid, tmp_path, field):
    _, _, checkpoint = valid
    bad = copy.deepcopy(checkpoint)
    del bad[field]
    message = assert_refused(write(tmp_path, "missing_field.pt", bad))
    # The message names the field ("format_version" reads "format version").
    assert field.replace("_", " ") in message.replace("_", " "), message


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("optimizer", "adam"),
        ("optimizer", {"state": {}, "param_groups": [{"params": [0]}]}),
        ("config", [1]),
        ("metrics", 3.0),
        ("run_state", "x"),
        ("sbnc_version", 1),
        ("git_commit", 5),
    ],
)
def test_wrong_optional_fields(valid, tmp_path, field, value):
    _, _, checkpoint = valid
    assert_refused(write(tmp_path, "optional.pt", mutated(checkpoint, **{field: value})))


def test_non_finite_optimiser_state(valid, tmp_path):
    _, _, checkpoint = valid
    bad = copy.deepcopy(checkpoint)
    state = next(iter(bad["optimizer"]["state"].values()))
    state["exp_avg"].view(-1)[0] = float("nan")
    assert "optimiser" in assert_refused(write(tmp_path, "adam.pt", bad))


def test_wrong_shapes_keys_and_dtypes(valid, tmp_path):
    _, _, checkpoint = valid
    cases = {
        "shape.pt": with_tensor(checkpoint, "layers.0.weight", lambda t: None),
        "sizes.pt": mutated(checkpoint, hidden=[16]),
        "knots.pt": mutated(checkpoint, num_knots=4),
    }
    model = cases["shape.pt"]["model"]
    model["layers.0.weight"] = torch.zeros(3, 3)
    extra = copy.deepcopy(checkpoint)
    extra["model"]["surprise"] = torch.zeros(1)
    lacking = copy.deepcopy(checkpoint)
    del lacking["model"]["u_max"]
    doubled = copy.deepcopy(checkpoint)
    doubled["model"]["nominal"] = doubled["model"]["nominal"].double()
    not_tensor = copy.deepcopy(checkpoint)
    not_tensor["model"]["scale"] = [1.0]
    cases.update(
        {"extra.pt": extra, "lacking.pt": lacking, "f64.pt": doubled, "list.pt": not_tensor}
    )
    for name, content in cases.items():
        assert_refused(write(tmp_path, name, content))


def test_wrong_task(valid, tmp_path):
    path, _, checkpoint = valid
    message = assert_refused(path, get_task("crane"), CheckpointMismatchError)
    assert "'pendulum', not 'crane'" in message
    unknown = write(tmp_path, "unknown.pt", mutated(checkpoint, task="no_such_task"))
    assert "does not know" in assert_refused(unknown, error=CheckpointMismatchError)


def test_files_that_are_no_checkpoints(valid, tmp_path):
    _, _, checkpoint = valid
    archive = io.BytesIO()
    with zipfile.ZipFile(archive, "w") as z:
        z.writestr("notes.txt", "not a torch file")
    legacy = io.BytesIO()
    torch.save(checkpoint, legacy, _use_new_zipfile_serialization=False)
    paths = [
        write(tmp_path, "empty.pt", b""),
        write(tmp_path, "zip.pt", archive.getvalue()),
        write(tmp_path, "pickle.pt", pickle.dumps({"format": "sbnc-prior-checkpoint"})),
        write(tmp_path, "legacy.pt", legacy.getvalue()),
        write(tmp_path, "text.pt", b"format = sbnc-prior-checkpoint\n"),
        write(tmp_path, "foreign.pt", {"weights": torch.zeros(2)}),
        write(tmp_path, "list.pt", [1, 2, 3]),
        write(tmp_path, "tensor.pt", torch.zeros(3)),
        write(tmp_path, "code.pt", mutated(checkpoint, metrics={"x": np.zeros(2)})),
        tmp_path / "missing.pt",
        tmp_path,  # a folder
    ]
    for path in paths:
        assert_refused(path)


@pytest.mark.parametrize("case", ["nan", "truncated", "random", "wrong_task", "folder"])
def test_cli_plan_reports_one_line_and_exits_2(valid, tmp_path, capsys, case):
    _, good, checkpoint = valid
    if case == "nan":
        bad = with_tensor(checkpoint, "layers.0.weight", lambda t: t.fill_(float("nan")))
        path = write(tmp_path, "nan.pt", bad)
    elif case == "truncated":
        path = write(tmp_path, "truncated.pt", good[: len(good) // 3])
    elif case == "random":
        path = write(tmp_path, "random.pt", np.random.default_rng(SEED).bytes(2048))
    elif case == "wrong_task":
        path = write(tmp_path, "crane.pt", mutated(checkpoint, task="crane"))
    else:
        path = tmp_path
    capsys.readouterr()
    argv = ["plan", "--task", "pendulum", "--iterations", "2", "--samples", "4"]
    assert main([*argv, "--prior", str(path)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert str(path) in lines[0] and "Traceback" not in captured.err
    assert "final cost" not in captured.out
