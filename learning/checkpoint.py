"""Checkpoints of pi_LM and the self-play run: atomic writes, validated reads.

A checkpoint is one ``torch.save`` file holding a plain dictionary (read back with
``weights_only=True``, so loading never runs pickled code):

- ``format``/``format_version``: identify the file as an sbnc prior checkpoint;
- ``task``, ``state_dim``, ``num_knots``, ``nu``, ``hidden``: what the prior is for;
- ``param_dim``: the length of the parameter vector a conditioned prior reads (0, or
  absent in files written before priors could be conditioned, for a prior of the state
  alone);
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
the stated sizes and their values (finite, weights within
:data:`~learning.checkpoint_schema.MAX_ABS_WEIGHT`), and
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
from learning.prior import Prior, PriorNet, check_fits
from sbnc.io.files import write_atomic
from sbnc.io.provenance import git_commit

if TYPE_CHECKING:
    from sbnc.tasks import Task

from learning.checkpoint_schema import (
    FORMAT,
    FORMAT_VERSION,
    CheckpointError,
    CheckpointMismatchError,
    validate_checkpoint,
)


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
        "param_dim": net.param_dim,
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
    """Write a checkpoint dictionary atomically (see :func:`sbnc.io.files.write_atomic`)."""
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
        param_dim=checkpoint.get("param_dim", 0),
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
        checkpoint["state_dim"],
        checkpoint["num_knots"],
        checkpoint["nu"],
        checkpoint["hidden"],
        checkpoint.get("param_dim", 0),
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
