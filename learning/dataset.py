"""Self-play datasets D^l of eq. (12): initial states and the plans SBPC+LM found for them.

States are planned in chunks of a fixed batch size, one jitted ``plan`` call per chunk
(the last chunk is padded, so every call has the same shape and compiles once), which
``plan`` shards over every local device. Finished chunks can be kept in a
:class:`ChunkStore`, so that a run killed in the middle of a long call plans only the
chunks it had not finished. A dataset is saved as an ``.npz`` file together with the
planner configuration and the run configuration that produced it, so that a run can be
audited or re-trained.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from learning.prior import Prior, warm_start
from sbnc.backends import Backend, default_backend
from sbnc.infra.progress import bar
from sbnc.io.files import dumps_json, write_npz
from sbnc.io.outputs import one_line
from sbnc.planners import Planner
from sbnc.tasks import ModelParams, SimState, Task


class Plans(NamedTuple):
    """The outcome of planning a batch of states (host arrays).

    Attributes:
        best_x: best control knots per state, (B, K, m).
        cost: their cost-to-go, re-simulated alone (``PlanResult.cost``), (B,).
        cost_history: the search's best cost-to-go after each iteration, (B, T).
    """

    best_x: np.ndarray
    cost: np.ndarray
    cost_history: np.ndarray


class ChunkStore:
    """Finished chunks of :func:`plan_states` in a folder, read back instead of re-planned.

    A chunk's file is named by a digest of everything its plan depends on: the task, the
    planner's configuration and budget, the backend, the platform and device count, and
    the chunk's states, warm start, models and keys. So a chunk is read back only for
    byte-identical inputs, whichever call or iteration asks, and a run resumed after a
    kill ends where an uninterrupted one ends. Files are written atomically; one that
    cannot be read is planned again.

    Args:
        folder: where the chunks live (made on the first write).
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)

    def __bool__(self) -> bool:
        """Whether the folder holds any finished chunk."""
        return self.folder.is_dir() and any(self.folder.glob("*.npz"))

    @staticmethod
    def digest(setting: dict[str, Any], arrays: Any) -> str:
        """The name of the chunk planned with ``setting`` from the leaves of ``arrays``."""
        h = hashlib.sha256(json.dumps(setting, sort_keys=True).encode())
        for leaf in jax.tree.leaves(arrays):
            a = np.asarray(leaf)
            h.update(f"{a.dtype}{a.shape}".encode())
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()[:32]

    def get(self, name: str) -> tuple[np.ndarray, ...] | None:
        """The arrays of chunk ``name``, or None if it is missing or unreadable."""
        try:
            with np.load(self.folder / f"{name}.npz", allow_pickle=False) as data:
                return tuple(data[field] for field in Plans._fields)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            return None

    def put(self, name: str, arrays: tuple[np.ndarray, ...]) -> None:
        """Keep the arrays of chunk ``name``."""
        write_npz(self.folder / f"{name}.npz", **dict(zip(Plans._fields, arrays, strict=True)))

    def clear(self) -> None:
        """Remove every chunk, and the folder once empty: the calls they belong to are done."""
        for path in self.folder.glob("*.npz"):
            path.unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            self.folder.rmdir()


def plan_states(
    planner: Planner,
    task: Task,
    prior: Prior | None,
    s0: SimState,
    key: jax.Array,
    iterations: int,
    batch_size: int,
    backend: Backend | None = None,
    desc: str | None = None,
    devices: Sequence[jax.Device] | None = None,
    params: ModelParams | None = None,
    store: ChunkStore | None = None,
) -> Plans:
    """Plan every state with ``planner`` warm-started from ``prior``, chunk by chunk.

    Args:
        planner: the SBPC planner (pi_SBPC; with the prior it is pi_SBPC+LM).
        task: the task.
        prior: the warm-start source; None for the nominal plan.
        s0: initial states, leading batch axis B.
        key: PRNG key, split into one key per state.
        iterations: SBPC iterations T per state.
        batch_size: states per ``plan`` call; fewer states than that are planned in one
            call of their own size rather than padded.
        backend: rollout backend; None for the planner's default.
        desc: progress-bar label; None hides the bar.
        devices: the devices each chunk is sharded over (see ``Planner.plan``); default
            every local device. ``batch_size`` need not be a multiple of their number.
        params: model parameters per state (leading axis B) to plan under; None for the
            nominal model f_sim.
        store: where finished chunks are kept and read back from; None keeps none.

    Returns:
        Host arrays with batch axis B.
    """
    total = s0.qpos.shape[0]
    batch_size = min(batch_size, total)
    # One key per state, so a state's plan does not depend on the chunk it falls in.
    keys = jax.random.split(key, total)
    setting = {
        "task": task.name,
        "planner": planner.config_dict(),
        "iterations": iterations,
        "backend": (backend or default_backend()).name,
        "platform": jax.default_backend(),
        "devices": len(devices) if devices is not None else jax.local_device_count(),
    }
    outputs = []
    starts = range(0, total, batch_size)
    for start in bar(starts, desc=desc, disable=desc is None, leave=False):
        # Pad the last chunk with repeats of its first state, dropped afterwards.
        positions = np.arange(start, start + batch_size)
        idx = jnp.asarray(np.where(positions < total, positions, start))
        chunk = jax.tree.map(lambda a, idx=idx: a[idx], s0)
        chunk_params = None if params is None else jax.tree.map(lambda a, idx=idx: a[idx], params)
        x0 = warm_start(prior, task, chunk, chunk_params)
        name = arrays = None
        if store is not None:
            name = store.digest(setting, (chunk, x0, chunk_params, keys[idx]))
            arrays = store.get(name)
        if arrays is None:
            result = planner.plan(
                task,
                chunk,
                x0,
                iterations=iterations,
                params_batch=chunk_params,
                backend=backend,
                keys=keys[idx],
                devices=devices,
            )
            arrays = tuple(np.asarray(a) for a in (result.best_x, result.cost, result.cost_history))
            if name is not None:
                store.put(name, arrays)
        keep = min(batch_size, total - start)
        outputs.append(tuple(a[:keep] for a in arrays))
    return Plans(*(np.concatenate(parts) for parts in zip(*outputs, strict=True)))


class Dataset(NamedTuple):
    """D^l: initial states, their planned sequences and a fixed validation split.

    Attributes:
        states: flat state vectors s0, (N, state_dim).
        plans: planned control knots x (best_x), (N, K, m).
        costs: their cost-to-go J(s0, x), re-simulated alone, (N,).
        cost_history: the planner's best cost after each iteration, (N, T).
        val_mask: True for the samples held out for validation, (N,).
        params: the parameter vector (``task.param_vector``) of the model each state
            was planned under, (N, param_dim): f_sim's, or its own draw under
            randomised self-play. A conditioned prior trains on ``[states, params]``.
    """

    states: np.ndarray
    plans: np.ndarray
    costs: np.ndarray
    cost_history: np.ndarray
    val_mask: np.ndarray
    params: np.ndarray

    @classmethod
    def concatenate(cls, datasets: list[Dataset]) -> Dataset:
        """One dataset of all samples (e.g. D^1 u ... u D^l), each keeping its split."""
        return cls(*(np.concatenate(parts) for parts in zip(*datasets, strict=True)))


def validation_mask(num: int, fraction: float, key: jax.Array) -> np.ndarray:
    """A random split with round(fraction * num) validation samples (at least one).

    Args:
        num: dataset size (>= 2).
        fraction: share of samples held out, in (0, 1).
        key: PRNG key of the split.
    """
    num_val = min(max(1, round(fraction * num)), num - 1)
    mask = np.zeros(num, bool)
    mask[np.asarray(jax.random.permutation(key, num))[:num_val]] = True
    return mask


def check_dataset(dataset: Dataset, where: str, task: Task | None = None) -> None:
    """Raise a one-line ``ValueError`` unless ``dataset`` is fit to train on.

    Its arrays must agree on the number of samples, hold finite states, plans and
    parameters (a NaN plan would silently poison the regression), a boolean split with
    samples on both sides, and, given ``task``, the task's state, plan and parameter
    shapes.

    Args:
        dataset: the samples.
        where: what to name in the message (the file, or the iteration that planned it).
        task: the task the samples must belong to; None skips the shape check.
    """
    n = len(dataset.states)
    shapes = {name: np.shape(getattr(dataset, name)) for name in Dataset._fields}
    bad = [name for name, shape in shapes.items() if not shape or shape[0] != n]
    if bad or dataset.states.ndim != 2 or dataset.plans.ndim != 3 or dataset.params.ndim != 2:
        raise ValueError(f"{where}: inconsistent dataset arrays {shapes}")
    if task is not None:
        want = {
            "states": (task.state_dim,),
            "plans": (task.num_knots, task.nu),
            "params": (task.param_dim,),
        }
        for name, tail in want.items():
            if shapes[name][1:] != tail:
                raise ValueError(
                    f"{where}: {name} of shape {shapes[name]} do not belong to the {task.name} "
                    f"task (want (N, {', '.join(map(str, tail))}))"
                )
    if dataset.val_mask.dtype != bool or dataset.val_mask.all() or not dataset.val_mask.any():
        raise ValueError(f"{where}: val_mask must be boolean with samples on both sides")
    for name in ("states", "plans", "params"):
        array = getattr(dataset, name)
        if not np.issubdtype(array.dtype, np.floating):
            raise ValueError(f"{where}: {name} are {array.dtype}, not floating point")
        rows = ~np.isfinite(array.reshape(n, -1)).all(axis=1)
        if rows.any():
            raise ValueError(
                f"{where}: {int(rows.sum())} of {n} samples have non-finite {name} "
                f"(first at index {int(np.argmax(rows))})"
            )


def save_dataset(path: str | Path, dataset: Dataset, meta: dict[str, Any]) -> None:
    """Check a dataset (:func:`check_dataset`) and write it with its provenance as ``.npz``.

    Args:
        path: the target file (written atomically).
        dataset: the samples.
        meta: JSON-compatible provenance (planner config, run config, iteration, ...),
            stored as one JSON string under ``meta``.

    Raises:
        ValueError: if the samples are not fit to train on; nothing is written then.
    """
    check_dataset(dataset, str(path))
    write_npz(path, **dataset._asdict(), meta=np.array(dumps_json(meta)))


def load_dataset(path: str | Path, task: Task | None = None) -> tuple[Dataset, dict[str, Any]]:
    """Read and check (:func:`check_dataset`) a dataset written by :func:`save_dataset`.

    Args:
        path: the ``.npz`` file.
        task: the task its samples must belong to; None skips the shape check.

    Returns:
        The dataset and its provenance dictionary.

    Raises:
        ValueError: one line naming the file, if it is missing, damaged (a truncated
            file, say), lacks dataset fields or holds samples unfit to train on.
    """
    names = (*Dataset._fields, "meta")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in names if name in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        reason = one_line(str(err)) or type(err).__name__
        raise ValueError(f"{path} is not a readable self-play dataset: {reason}") from None
    missing = [name for name in names if name not in arrays]
    if missing == ["params"]:
        raise ValueError(
            f"{path} was written by an earlier sbnc, whose datasets do not record the model "
            "each state was planned under; start a new run"
        )
    if missing:
        raise ValueError(
            f"{path} is not a readable self-play dataset: it lacks {', '.join(missing)}"
        )
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except ValueError as err:
        raise ValueError(
            f"{path} is not a readable self-play dataset: its meta is not JSON ({err})"
        ) from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path} is not a readable self-play dataset: its meta is not a mapping")
    dataset = Dataset(**arrays)
    check_dataset(dataset, str(path), task)
    return dataset, meta
