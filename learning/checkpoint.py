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
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

import sbnc
from learning.prior import Prior, PriorNet, check_fits
from sbnc.io import write_atomic
from sbnc.provenance import git_commit

if TYPE_CHECKING:
    from sbnc.tasks import Task

FORMAT = "sbnc-prior-checkpoint"
FORMAT_VERSION = 1
REQUIRED_KEYS = ("task", "state_dim", "num_knots", "nu", "hidden", "model", "iteration")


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
    """Read and structurally validate a checkpoint file.

    Raises:
        CheckpointError: if the file is missing, truncated, not a torch file, or a
            torch file that is not an sbnc prior checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint file at {path}")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch reports damage as RuntimeError, EOFError, pickle errors...
        detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"{path} is not a readable checkpoint (truncated or not a checkpoint file): {detail}"
        ) from None
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an sbnc prior checkpoint")
    if checkpoint.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format version {checkpoint.get('format_version')!r}; "
            f"this code reads version {FORMAT_VERSION}"
        )
    missing = [k for k in REQUIRED_KEYS if k not in checkpoint]
    if missing:
        raise CheckpointError(f"{path} lacks checkpoint fields: {', '.join(missing)}")
    return checkpoint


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
    """Rebuild the prior a checkpoint holds.

    Raises:
        CheckpointError: if the stored weights do not fit the stored sizes.
    """
    net = PriorNet(
        checkpoint["state_dim"], checkpoint["num_knots"], checkpoint["nu"], checkpoint["hidden"]
    )
    try:
        net.load_state_dict(checkpoint["model"])
    except (RuntimeError, KeyError, TypeError) as err:
        first = str(err).strip().splitlines()[0]
        raise CheckpointError(f"{path} holds weights that do not fit its sizes: {first}") from None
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
