"""The files of a self-play run folder: dataset paths, the run's configuration and data
read back, the checkpoint to resume from, the checks a resume makes before compute,
TensorBoard writers, and each iteration's line."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from learning.checkpoint import (
    CheckpointError,
    CheckpointMismatchError,
    check_compatible,
    read_checkpoint,
)
from learning.config import SelfPlayConfig
from learning.dataset import Dataset, load_dataset
from sbnc.tasks import Task
from sbnc.tasks.crane import CraneRandomization


def dataset_path(out: Path, iteration: int) -> Path:
    """D^l's file in run folder ``out``."""
    return out / "datasets" / f"dataset_{iteration:03d}.npz"


def run_config(out: Path) -> SelfPlayConfig:
    """The configuration of the run in folder ``out``, rebuilt from its ``summary.json``.

    Raises:
        ValueError: one line, if the folder holds no readable summary of a run.
    """
    path = out / "summary.json"
    try:
        raw = json.loads(path.read_text())["config"]
        fields = {f.name for f in dataclasses.fields(SelfPlayConfig)}
        values = {k: v for k, v in raw.items() if k in fields}
        for name in ("randomization", "ood_randomization"):
            if name in values:
                values[name] = CraneRandomization(**raw[name])
        values["hidden"] = tuple(values.get("hidden", SelfPlayConfig.hidden))
        return SelfPlayConfig(**values)
    except FileNotFoundError:
        raise ValueError(f"{out} is not a self-play run folder (no summary.json)") from None
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise ValueError(f"{path}: not a self-play run summary ({err})") from None


def aggregated(out: Path, task: Task | None = None) -> tuple[Dataset, int]:
    """Every dataset D^1, D^2, ... the run in ``out`` wrote, concatenated, and their count.

    Raises:
        ValueError: if the folder holds no ``dataset_001.npz``, or (from
            :func:`~learning.dataset.load_dataset`) one of them is unreadable or does not
            fit ``task``.
    """
    found = []
    while dataset_path(out, len(found) + 1).exists():
        found.append(load_dataset(dataset_path(out, len(found) + 1), task)[0])
    if not found:
        raise ValueError(f"{out} holds no datasets ({dataset_path(out, 1)} is missing)")
    return Dataset.concatenate(found), len(found)


def check_resumable(
    checkpoint: dict[str, Any], path: Path, task: Task, config: SelfPlayConfig
) -> None:
    """Raise CheckpointMismatchError unless ``config`` continues the stored run."""
    check_compatible(checkpoint, path, task)
    stored, now = checkpoint.get("config", {}), config.to_dict()
    # A field newer than the stored run held its default there.
    defaults = SelfPlayConfig().to_dict()
    # Neither the run's length nor how the prior is trained (DDP or not) defines the run.
    diffs = [
        f"{k} {stored.get(k, defaults[k])!r} (checkpoint) vs {v!r} (now)"
        for k, v in now.items()
        if k not in ("learning_iterations", "ddp") and stored.get(k, defaults[k]) != v
    ]
    if diffs:
        raise CheckpointMismatchError(
            f"cannot resume from {path}: its run configuration differs: {'; '.join(diffs)}"
        )


def event_writer(writer_type: Any, log_dir: Path, purge_step: int) -> Any:
    """A TensorBoard writer whose event file sorts after every existing one.

    TensorBoard replays a folder's event files in name order, and a name starts with
    the creation second, then the host, pid and a per-process counter. A run resumed
    within the second of the previous file could sort before it (the counter compares
    as text), and its purge marker would then hide the older steps instead of the
    newer ones; waiting for the next second keeps the order.
    """
    stamps = (p.name.split(".")[3] for p in log_dir.glob("events.out.tfevents.*"))
    newest = max((int(s) for s in stamps if s.isdigit()), default=-1)
    while int(time.time()) <= newest:
        time.sleep(0.05)
    return writer_type(log_dir, purge_step=purge_step)


def resume_point(checkpoints: Path) -> Path:
    """The checkpoint to resume from: ``latest.pt``, or the newest complete iteration.

    Every checkpoint is written atomically, and ``iter_NNN.pt`` before ``latest.pt``; a
    run killed (or out of disk) between the two leaves an iteration newer than
    ``latest.pt``, or no ``latest.pt`` at all, and resumes from that iteration.

    Raises:
        CheckpointError: if the folder holds no complete checkpoint.
    """
    latest = checkpoints / "latest.pt"
    iterations = sorted(
        (int(p.stem[5:]), p) for p in checkpoints.glob("iter_*.pt") if p.stem[5:].isdigit()
    )
    if latest.exists():
        newest = iterations[-1][0] if iterations else -1
        if int(read_checkpoint(latest)["iteration"]) >= newest:
            return latest
    if not iterations:
        raise CheckpointError(
            f"{checkpoints} holds no complete checkpoint to resume from (no latest.pt or "
            "iter_NNN.pt); remove the folder or choose another to start afresh"
        )
    return iterations[-1][1]


def check_datasets(out: Path, task: Task, config: SelfPlayConfig, done: int) -> None:
    """Read back, before any compute, every dataset a resumed run will train on again."""
    if config.aggregate:
        for i in range(1, done + 1):
            load_dataset(dataset_path(out, i), task)


def describe(iteration: int, metrics: dict[str, float]) -> str:
    """The one progress line of learning iteration ``iteration``."""
    return (
        f"l={iteration}: val loss {metrics['loss/val_before']:.4g} -> "
        f"{metrics['loss/val']:.4g}, dataset cost {metrics['dataset/planned_cost']:.4g}, "
        f"prior cost {metrics['heldout/prior_cost']:.4g}, hybrid cost "
        f"{metrics['heldout/hybrid_cost']:.4g}, iterations to threshold "
        f"{metrics['heldout/iterations_to_threshold']:.3g}; out of distribution: prior cost "
        f"{metrics['ood/prior_cost']:.4g}, hybrid cost {metrics['ood/hybrid_cost']:.4g}"
    )
