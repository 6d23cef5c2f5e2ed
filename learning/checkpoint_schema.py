"""What a prior checkpoint must hold, checked field by field, tensor by tensor.

:func:`validate_checkpoint` trusts nothing in a loaded dictionary: the format and version,
every field and its type, the model's tensors against the stated sizes and their values
(:func:`check_weights`). Every problem is one :class:`CheckpointError` (a ValueError)
whose one-line message names the file and what is wrong with it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from learning.prior import STD_FLOOR, PriorNet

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


def _kind(value: Any) -> str:
    return "None" if value is None else type(value).__name__


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def validate_checkpoint(checkpoint: Any, path: str | Path) -> None:
    """Raise :class:`CheckpointError` unless ``checkpoint`` is a well-formed checkpoint.

    Checks the format and version, that every required field is there with its type
    (task a name; state_dim, num_knots, nu positive integers; hidden positive widths;
    iteration a non-negative integer; model a state dict), the optional fields' types
    (``param_dim`` a non-negative integer, 0 when absent),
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
    param_dim = checkpoint.get("param_dim", 0)
    if not (_is_int(param_dim) and param_dim >= 0):
        raise wrong("param_dim", "a non-negative integer")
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
        checkpoint["state_dim"], checkpoint["num_knots"], checkpoint["nu"], hidden, param_dim
    )
    sizes = (
        f"state_dim {checkpoint['state_dim']}, num_knots {checkpoint['num_knots']}, "
        f"nu {checkpoint['nu']}, hidden {_short(list(hidden))}"
        + (f", param_dim {param_dim}" if param_dim else "")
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
