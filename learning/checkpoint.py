"""Checkpoints of pi_LM and the self-play run: atomic writes, validated reads.

A checkpoint is one ``torch.save`` file holding a plain dictionary (read back with
``weights_only=True``, so loading never runs pickled code):

- ``format``/``format_version``: identify the file as an sbnc prior checkpoint;
- ``task``, ``state_dim``, ``num_knots``, ``nu``, ``hidden``: what the prior is for;
- ``model``: the :class:`~learning.prior.PriorNet` state dict (weights, normalisation
  statistics, nominal plan and control bounds);
- ``optimizer``: the Adam state dict (None for a prior saved outside training);
- ``config``: the full self-play configuration, as JSON-compatible values;
- ``sbnc_version``, ``git_commit``: the code that wrote it;
- ``iteration``, ``metrics``: the learning iteration and its evaluation;
- ``run_state``: what a resumed run needs beyond the weights (the l = 0 baseline, the
  per-iteration history, the best iteration so far).

Every file is written to a temporary file in its folder, flushed, fsynced and renamed
over the target, so a reader sees either the previous complete file or the new one.

Reading trusts nothing in the file: :func:`read_checkpoint` checks the archive (its end
record and every member's CRC-32), the fields and their types, the tensors' shapes against
the stated sizes and their values (finite, weights within :data:`MAX_ABS_WEIGHT`), and
:func:`prior_from_checkpoint` that the rebuilt network's output is finite. Every problem
is one :class:`CheckpointError` (a ValueError) whose one-line message names the file and
what is wrong with it, which the command line prints as its error (exit status 2).
"""

from __future__ import annotations

import io
import re
import warnings
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

import sbnc
from learning.prior import STD_FLOOR, Prior, PriorNet, check_fits
from sbnc.io import write_atomic
from sbnc.provenance import git_commit

if TYPE_CHECKING:
    from sbnc.tasks import Task

FORMAT = "sbnc-prior-checkpoint"
FORMAT_VERSION = 1
REQUIRED_KEYS = ("task", "state_dim", "num_knots", "nu", "hidden", "model", "iteration")

MAX_ABS_WEIGHT = 1e6
"""The largest weight or bias magnitude a checkpoint may hold.

Trained weights of pi_LM are O(1): they start within 1/sqrt(fan-in) and Adam moves each
by about the learning rate (1e-3) per step, so 1e6 is far beyond anything training makes,
and what is above it is damage or tampering. The bound also keeps the float32 forward pass
finite for the networks this code trains: a layer's pre-activation is at most
fan-in x max|w| x max|h| + max|b| (SiLU never grows a magnitude), so with |w| <= 1e6,
fan-ins up to 1e3 and normalised states up to 1e2, the output of two hidden layers and the
output layer (the default) is below 1e2 x (1e9)^3 = 1e29, well inside float32's 3.4e38;
weights of 1e30 overflow in the first layer. Deeper or wider networks can overflow within
the bound, so :func:`prior_from_checkpoint` also checks the forward pass itself."""
STD_FLOOR_F32 = torch.tensor(STD_FLOOR, dtype=torch.float32)


class CheckpointError(ValueError):
    """A checkpoint file that is missing, unreadable, or not one (truncated, foreign)."""


class CheckpointMismatchError(CheckpointError):
    """A valid checkpoint that does not fit what it is loaded for (task, sizes, config)."""


def make_checkpoint(
    prior: Prior,
    iteration: int,
    optimizer: torch.optim.Optimizer | None = None,
    config: dict[str, Any] | None = None,
    metrics: dict[str, Any] | None = None,
    run_state: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The checkpoint dictionary of a prior (and, in training, its optimiser and run).

    Args:
        prior: the prior.
        iteration: learning iteration l (0 for the untrained prior).
        optimizer: the optimiser whose state to keep, if any.
        config: the run configuration (JSON-compatible values).
        metrics: this iteration's evaluation.
        run_state: what a resumed run needs beyond the weights.
    """
    net = prior.net
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "task": prior.task_name,
        "state_dim": net.state_dim,
        "num_knots": net.num_knots,
        "nu": net.nu,
        "hidden": list(net.hidden),
        # Tensors are stored on the CPU so that a GPU run's checkpoint loads anywhere.
        "model": to_cpu(net.state_dict()),
        "optimizer": None if optimizer is None else to_cpu(optimizer.state_dict()),
        "config": config or {},
        "sbnc_version": sbnc.__version__,
        "git_commit": git_commit(),
        "iteration": int(iteration),
        "metrics": metrics or {},
        "run_state": run_state or {},
    }


def to_cpu(tree: Any) -> Any:
    """A (nested) state dict with every tensor copied to the CPU.

    The tensors are copies even when they already are on the CPU, so the result is a
    snapshot that later training steps do not change.

    Args:
        tree: tensors in nested dicts, lists and tuples (other leaves are kept as they are).
    """
    if isinstance(tree, torch.Tensor):
        return tree.detach().cpu().clone()
    if isinstance(tree, dict):
        return {k: to_cpu(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return type(tree)(to_cpu(v) for v in tree)
    return tree


def save_checkpoint(path: str | Path, checkpoint: dict[str, Any]) -> None:
    """Write a checkpoint dictionary atomically (see :func:`sbnc.io.write_atomic`)."""
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    write_atomic(path, lambda f: f.write(buffer.getbuffer()))


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read and validate a checkpoint file.

    Every problem is reported as one line that names the file and says what is wrong
    with it. The checks, in order:

    - the path is a readable, non-empty regular file;
    - it is an intact zip archive (what ``torch.save`` writes): truncation loses the
      archive's end record, and every member's CRC-32 is verified, so a flipped bit in
      the weights is caught rather than loaded;
    - the archive is a torch file that unpickles with ``weights_only=True`` (tensors and
      plain values only);
    - it holds an sbnc prior checkpoint of this format version, every field with its
      type (:func:`validate_checkpoint`);
    - its tensors are finite where they must be, and its weights within
      :data:`MAX_ABS_WEIGHT`.

    Raises:
        CheckpointError: (a ValueError) naming the file and the problem.
    """
    path = Path(path)
    data = _read_bytes(path)
    _check_archive(path, data)
    try:
        # Unusual pickles make the unpickler warn (e.g. about its protocol) before it
        # fails; the failure is what is reported.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            checkpoint = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:  # torch reports damage as RuntimeError, EOFError, pickle errors...
        raise CheckpointError(f"{path} {_load_failure(err)}") from None
    validate_checkpoint(checkpoint, path)
    return checkpoint


def _read_bytes(path: Path) -> bytes:
    """The file's bytes; CheckpointError for a missing, unreadable or empty file."""
    if not path.exists():
        raise CheckpointError(f"no checkpoint file at {path}")
    if path.is_dir():
        raise CheckpointError(f"{path} is a folder, not a checkpoint file")
    if not path.is_file():
        raise CheckpointError(f"{path} is not a regular file, so not a checkpoint")
    try:
        data = path.read_bytes()
    except OSError as err:
        raise CheckpointError(f"{path} cannot be read: {err.strerror or err}") from None
    if not data:
        raise CheckpointError(f"{path} is empty (0 bytes), not a checkpoint")
    return data


def _check_archive(path: Path, data: bytes) -> None:
    """CheckpointError unless ``data`` is an intact zip archive laid out as a torch file."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, OSError, ValueError, EOFError):
        if data.startswith(b"PK\x03\x04"):
            raise CheckpointError(
                f"{path} is truncated or damaged: a zip archive without its end record "
                f"({len(data)} bytes; an interrupted write or copy?)"
            ) from None
        if data[:1] == b"\x80":
            raise CheckpointError(
                f"{path} is a pickle (or a legacy-format torch file), not a checkpoint: "
                "checkpoints are the zip archives torch.save writes"
            ) from None
        raise CheckpointError(
            f"{path} is not a checkpoint: not a zip archive, the format torch.save writes"
        ) from None
    with archive:
        try:
            bad = archive.testzip()
        except Exception as err:  # damaged headers or compressed data: zlib, struct, zip
            raise CheckpointError(
                f"{path} is damaged: its archive does not read back ({type(err).__name__})"
            ) from None
        if bad is not None:
            raise CheckpointError(
                f"{path} is damaged: archive member {bad} fails its CRC-32 check"
            ) from None
        names = archive.namelist()
    if not any(name.endswith("/data.pkl") for name in names):
        raise CheckpointError(f"{path} is a zip archive but not a torch file (no data.pkl)")


def _load_failure(err: Exception) -> str:
    """What a failed ``torch.load`` says about the file, as the end of a sentence."""
    text = str(err)
    unsupported = re.search(r"Unsupported global: GLOBAL (\S+)", text)
    if unsupported:
        return (
            f"holds a Python object of type {unsupported.group(1)}; a checkpoint holds "
            "only tensors and plain values, so it is not loaded"
        )
    unpickler = re.search(r"WeightsUnpickler error:(.*?)(?:Check the documentation|$)", text, re.S)
    if unpickler and unpickler.group(1).strip():
        detail = " ".join(unpickler.group(1).split())
    else:
        # torch's own first lines tell of itself ("Weights only load failed. In PyTorch
        # 2.6, we changed..."), not of the file, so they are left out.
        lines = [line.strip() for line in text.splitlines() if line.strip()]
        first = lines[0] if lines else ""
        detail = first if first and "torch" not in first.lower() else type(err).__name__
    return f"is damaged: it is a torch file that does not unpickle ({detail})"


def _kind(value: Any) -> str:
    return "None" if value is None else type(value).__name__


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def validate_checkpoint(checkpoint: Any, path: str | Path) -> None:
    """Raise :class:`CheckpointError` unless ``checkpoint`` is a well-formed checkpoint.

    Checks the format and version, that every required field is there with its type
    (task a name; state_dim, num_knots, nu positive integers; hidden positive widths;
    iteration a non-negative integer; model a state dict), the optional fields' types,
    the model's tensors against the stated sizes (:meth:`PriorNet.state_shapes
    <learning.prior.PriorNet.state_shapes>`) and their values (:func:`check_weights`),
    and that the optimiser state is finite.

    Args:
        checkpoint: what ``torch.load`` returned.
        path: its file, for the messages.
    """
    if not isinstance(checkpoint, dict):
        raise CheckpointError(
            f"{path} is a torch file but not an sbnc prior checkpoint (it holds a "
            f"{_kind(checkpoint)}, not a dictionary)"
        )
    if "format" not in checkpoint:
        raise CheckpointError(
            f"{path} is a torch file but not an sbnc prior checkpoint (no 'format' field)"
        )
    if checkpoint["format"] != FORMAT:
        raise CheckpointError(
            f"{path} is not an sbnc prior checkpoint: its format is "
            f"{_short(checkpoint['format'])}, not {FORMAT!r}"
        )
    version = checkpoint.get("format_version")
    if not _is_int(version) or version != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format version {_short(version)}; "
            f"this code reads version {FORMAT_VERSION}"
        )
    missing = [k for k in REQUIRED_KEYS if k not in checkpoint]
    if missing:
        raise CheckpointError(f"{path} lacks checkpoint fields: {', '.join(missing)}")

    def wrong(field: str, want: str) -> CheckpointError:
        return CheckpointError(
            f"{path} has an invalid {field!r} field: {_short(checkpoint[field])} "
            f"({_kind(checkpoint[field])}), expected {want}"
        )

    if not (isinstance(checkpoint["task"], str) and checkpoint["task"]):
        raise wrong("task", "a task name")
    from sbnc.tasks import TASK_NAMES  # the task registry (jax and MuJoCo), needed here only

    if checkpoint["task"] not in TASK_NAMES:
        raise CheckpointMismatchError(
            f"{path} is for task {_short(checkpoint['task'])}, which this code does not "
            f"know (tasks: {', '.join(TASK_NAMES)})"
        )
    for field in ("state_dim", "num_knots", "nu"):
        if not (_is_int(checkpoint[field]) and checkpoint[field] >= 1):
            raise wrong(field, "a positive integer")
    hidden = checkpoint["hidden"]
    if not (isinstance(hidden, list | tuple) and all(_is_int(h) and h >= 1 for h in hidden)):
        raise wrong("hidden", "a list of positive layer widths")
    if not (_is_int(checkpoint["iteration"]) and checkpoint["iteration"] >= 0):
        raise wrong("iteration", "a non-negative integer")
    for field, types, want in (
        ("optimizer", (dict, type(None)), "an optimiser state dict or None"),
        ("config", (dict,), "a dictionary"),
        ("metrics", (dict,), "a dictionary"),
        ("run_state", (dict,), "a dictionary"),
        ("sbnc_version", (str,), "a version string"),
        ("git_commit", (str, type(None)), "a commit hash or None"),
    ):
        if field in checkpoint and not isinstance(checkpoint[field], types):
            raise wrong(field, want)

    model = checkpoint["model"]
    if not isinstance(model, dict):
        raise wrong("model", "a state dict of tensors")
    expected = PriorNet.state_shapes(
        checkpoint["state_dim"], checkpoint["num_knots"], checkpoint["nu"], hidden
    )
    sizes = (
        f"state_dim {checkpoint['state_dim']}, num_knots {checkpoint['num_knots']}, "
        f"nu {checkpoint['nu']}, hidden {_short(list(hidden))}"
    )
    extra = sorted(str(k) for k in model if k not in expected)
    absent = [k for k in expected if k not in model]
    if extra or absent:
        parts = ([f"lacks {_names(absent)}"] if absent else []) + (
            [f"has unexpected {_names(extra)}"] if extra else []
        )
        raise CheckpointError(
            f"{path} holds a model state dict that does not fit its sizes ({sizes}): "
            f"{'; '.join(parts)}"
        )
    for name, shape in expected.items():
        tensor = model[name]
        if not isinstance(tensor, torch.Tensor):
            raise CheckpointError(
                f"{path} holds a model entry {name!r} that is a {_kind(tensor)}, not a tensor"
            )
        if tensor.layout != torch.strided or tensor.dtype != torch.float32:
            raise CheckpointError(
                f"{path} holds a model tensor {name!r} of dtype {tensor.dtype} "
                f"({tensor.layout}); checkpoints store dense torch.float32 tensors"
            )
        if tuple(tensor.shape) != shape:
            raise CheckpointError(
                f"{path} holds a model tensor {name!r} of shape {tuple(tensor.shape)}, "
                f"but its sizes ({sizes}) make it {shape}"
            )
    check_weights(model, path)

    optimizer = checkpoint.get("optimizer")
    if optimizer is not None:
        groups = optimizer.get("param_groups")
        if not (
            isinstance(optimizer.get("state"), dict)
            and isinstance(groups, list)
            and all(isinstance(g, dict) and isinstance(g.get("params"), list) for g in groups)
        ):
            raise CheckpointError(
                f"{path} has an invalid 'optimizer' field: not an optimiser state dict "
                "(its 'state' and 'param_groups')"
            )
        parameters = sum(1 for name in expected if name.startswith("layers."))
        listed = sum(len(g["params"]) for g in groups)
        if listed != parameters:
            raise CheckpointError(
                f"{path} holds optimiser state for {listed} parameters, but its model "
                f"has {parameters}"
            )
        if not all(torch.isfinite(t).all() for t in _tensors(optimizer)):
            raise CheckpointError(f"{path} holds optimiser state with NaN or infinite values")


def _names(names: list[str], limit: int = 6) -> str:
    """The first ``limit`` names, comma-separated, and how many more, for messages."""
    shown = ", ".join(_short(n, 40).strip("'") for n in names[:limit])
    return shown if len(names) <= limit else f"{shown} and {len(names) - limit} more"


def _short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters and one line, for messages."""
    text = repr(value).replace("\n", " ")
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _tensors(tree: Any) -> list[torch.Tensor]:
    """Every tensor in nested dicts, lists and tuples."""
    if isinstance(tree, torch.Tensor):
        return [tree]
    if isinstance(tree, dict):
        return [t for v in tree.values() for t in _tensors(v)]
    if isinstance(tree, list | tuple):
        return [t for v in tree for t in _tensors(v)]
    return []


def check_weights(model: dict[str, torch.Tensor], path: str | Path) -> None:
    """Raise :class:`CheckpointError` unless a PriorNet state dict's values are usable.

    Weights and biases must be finite and at most :data:`MAX_ABS_WEIGHT` in magnitude;
    the state mean, nominal plan and control scale finite; the state std finite and at
    least :data:`~learning.prior.STD_FLOOR` (what :func:`~learning.prior.state_statistics`
    guarantees; a smaller one divides the state into overflow); the scale positive; the
    control bounds not NaN (infinite means unbounded) and ordered.

    Args:
        model: the state dict, with the entries and shapes
            :meth:`PriorNet.state_shapes <learning.prior.PriorNet.state_shapes>` gives.
        path: its file, for the message.
    """

    def fail(name: str, tensor: torch.Tensor, problem: str) -> CheckpointError:
        return CheckpointError(f"{path} holds a model tensor {name!r} with {problem}")

    for name, tensor in model.items():
        values = tensor.detach()
        if name.startswith("layers."):
            if not torch.isfinite(values).all():
                raise fail(name, values, _nonfinite(values))
            largest = float(values.abs().max()) if values.numel() else 0.0
            if largest > MAX_ABS_WEIGHT:
                raise fail(
                    name,
                    values,
                    f"a weight of magnitude {largest:.3g}, above the bound {MAX_ABS_WEIGHT:.0e} "
                    "that keeps the float32 forward pass finite",
                )
        elif name in ("u_min", "u_max"):
            if torch.isnan(values).any():
                raise fail(name, values, "NaN values")
        elif not torch.isfinite(values).all():
            raise fail(name, values, _nonfinite(values))
    if not (model["state_std"] >= STD_FLOOR_F32).all():
        raise fail(
            "state_std",
            model["state_std"],
            f"a standard deviation of {float(model['state_std'].min()):.3g}, below the "
            f"floor {STD_FLOOR:g}",
        )
    if not (model["scale"] > 0).all():
        raise fail("scale", model["scale"], "a non-positive control scale")
    if (model["u_min"] > model["u_max"]).any():
        raise CheckpointError(f"{path} holds control bounds with u_min above u_max")


def _nonfinite(values: torch.Tensor) -> str:
    nan = int(torch.isnan(values).sum())
    inf = int(torch.isinf(values).sum())
    return f"{nan} NaN and {inf} infinite values"


def check_compatible(checkpoint: dict[str, Any], path: str | Path, task: Task) -> None:
    """Raise :class:`CheckpointMismatchError` unless ``checkpoint`` fits ``task``.

    The check of :meth:`Prior.check_task <learning.prior.Prior.check_task>`
    (:func:`~learning.prior.check_fits`), made before the weights are loaded.

    Args:
        checkpoint: a dictionary from :func:`read_checkpoint`.
        path: its file, for the message.
        task: the task whose name, state size, K and m must match.
    """
    check_fits(
        task,
        checkpoint["task"],
        checkpoint["state_dim"],
        checkpoint["num_knots"],
        checkpoint["nu"],
        source=f"checkpoint {path}",
        error=CheckpointMismatchError,
    )


def prior_from_checkpoint(
    checkpoint: dict[str, Any], path: str | Path, device: torch.device | str = "cpu"
) -> Prior:
    """Rebuild the prior a checkpoint holds (a dictionary from :func:`read_checkpoint`).

    The rebuilt network is run on probe states (the stored state mean and the mean +- 3
    standard deviations): its raw output must be finite there, so weights that are each
    within :data:`MAX_ABS_WEIGHT` but overflow together are refused too (the output
    clamp to the control bounds would otherwise turn an overflow into saturated plans).

    Raises:
        CheckpointError: if the stored weights do not fit the stored sizes or the forward
            pass is not finite.
    """
    net = PriorNet(
        checkpoint["state_dim"], checkpoint["num_knots"], checkpoint["nu"], checkpoint["hidden"]
    )
    try:
        net.load_state_dict(checkpoint["model"])
    except (RuntimeError, KeyError, TypeError) as err:
        first = str(err).strip().splitlines()[0]
        raise CheckpointError(f"{path} holds weights that do not fit its sizes: {first}") from None
    with torch.inference_mode():
        mean, std = net.state_mean, net.state_std
        probe = torch.stack([mean, mean - 3 * std, mean + 3 * std])
        if not torch.isfinite(net.offset(probe)).all():
            raise CheckpointError(
                f"{path} holds weights whose float32 forward pass overflows (non-finite "
                "output at the stored state statistics)"
            )
    return Prior(checkpoint["task"], net, device)


def load_prior(
    path: str | Path, task: Task | None = None, device: torch.device | str = "cpu"
) -> Prior:
    """Load pi_LM from a checkpoint (any iteration's file, ``latest.pt`` or ``best.pt``).

    Args:
        path: the checkpoint file.
        task: if given, the task the prior must fit (name, state size, K, m); the error
            names what differs.
        device: torch device to run the prior on.

    Raises:
        CheckpointError: (a ValueError) for a missing, truncated or foreign file;
            :class:`CheckpointMismatchError` if it is for another task or other sizes.
    """
    checkpoint = read_checkpoint(path)
    if task is not None:
        check_compatible(checkpoint, path, task)
    return prior_from_checkpoint(checkpoint, path, device)
