"""A fresh prior fitted once on every dataset a self-play run wrote.

Self-play fine-tunes one network from each learning iteration to the next. Once a run
holds a few thousand plans, a fresh network fitted once on all of them, wider if asked,
can regress them more closely than the fine-tuned one. The run's input normalisation,
validation split and (unless overridden) training settings are kept, so the refit differs
from the run's own prior only in its weights' history and the settings named.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import torch

from learning.config import SelfPlayConfig
from learning.dataset import Dataset
from learning.heldout import input_statistics, stream_seed
from learning.prior import Prior, prior_inputs
from learning.run_files import aggregated, run_config
from learning.train import FitResult, fit, make_optimizer
from sbnc.tasks import get_task

TRAINING_FIELDS = ("hidden", "learning_rate", "max_epochs", "patience", "train_batch_size")
"""The run's settings a refit may change; everything else is the run's."""

REFIT_STREAM = 0
"""The stream (of the refit's seed) that orders the minibatches."""


class Refit(NamedTuple):
    """A refitted prior and what it was fitted on.

    Attributes:
        prior: the fresh prior, at its best validation epoch.
        fit: its losses (:class:`~learning.train.FitResult`).
        config: the run's configuration with the refit's training settings.
        datasets: how many datasets it was fitted on (D^1 ... D^L of each run read).
        samples: training samples (the validation split excluded).
    """

    prior: Prior
    fit: FitResult
    config: SelfPlayConfig
    datasets: int
    samples: int


def with_training(
    config: SelfPlayConfig, overrides: Mapping[str, Any] | None = None
) -> SelfPlayConfig:
    """``config`` with ``overrides`` (fields of :data:`TRAINING_FIELDS`).

    Raises:
        ValueError: one line, for an unknown field or a value
            :class:`~learning.config.SelfPlayConfig` refuses.
    """
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(TRAINING_FIELDS))
    if unknown:
        raise ValueError(
            f"a refit can change only {', '.join(TRAINING_FIELDS)}; got {', '.join(unknown)}"
        )
    if "hidden" in overrides:
        overrides["hidden"] = tuple(overrides["hidden"])
    return dataclasses.replace(config, **overrides)


def refit_config(run: Path, overrides: Mapping[str, Any] | None = None) -> SelfPlayConfig:
    """The run's configuration with ``overrides`` (:func:`with_training`).

    Raises:
        ValueError: one line, for a folder that is not a run, an unknown field or a
            value :class:`~learning.config.SelfPlayConfig` refuses.
    """
    return with_training(run_config(run), overrides)


def refit_provenance(
    config: SelfPlayConfig, run: str | Path, seed: int, extra: Sequence[str | Path] = ()
) -> dict[str, Any]:
    """The configuration a refit's checkpoint stores: the refit's ``config``
    (:attr:`Refit.config`), the run folders it read and its seed."""
    stored = {**config.to_dict(), "refit_of": str(run), "refit_seed": seed}
    if extra:
        stored["refit_with"] = [str(r) for r in extra]
    return stored


def extra_datasets(
    config: SelfPlayConfig, run: str | Path, extra: Sequence[str | Path]
) -> list[Path]:
    """The folders of further runs whose datasets a refit of ``config``'s ``run`` adds.

    Each must be a self-play run of the same task, conditioned alike (its plans' inputs
    are the same vectors), and read once; its own ranges and planner may differ, which is
    the point.

    Raises:
        ValueError: one line, for a folder that is not such a run or is read twice.
    """
    folders = [Path(r) for r in extra]
    seen = {os.path.realpath(run)}
    for folder in folders:
        if os.path.realpath(folder) in seen:
            raise ValueError(f"{folder} is read twice; name each run once")
        seen.add(os.path.realpath(folder))
        other = run_config(folder)
        if (other.task, other.conditioned) != (config.task, config.conditioned):
            raise ValueError(
                f"{folder} is a run of {other.task}, conditioned={other.conditioned}; the "
                f"refit's run is of {config.task}, conditioned={config.conditioned}"
            )
    return folders


def refit(
    run: str | Path,
    overrides: Mapping[str, Any] | None = None,
    seed: int = 0,
    device: torch.device | str = "cpu",
    desc: str | None = None,
    extra: Sequence[str | Path] = (),
) -> Refit:
    """Fit a fresh prior once on all of the run's datasets.

    Args:
        run: the self-play run folder (its ``summary.json`` and ``datasets/``).
        overrides: training settings to change (:data:`TRAINING_FIELDS`), e.g.
            ``{"hidden": (512, 512, 512)}``.
        seed: draws the initial weights and the minibatch order.
        device: torch device to train on.
        desc: progress-bar label; None hides the bar.
        extra: further run folders whose datasets are added (:func:`extra_datasets`),
            e.g. a run planned over ranges the first did not cover. The first run alone
            sets the configuration and the input normalisation.

    Raises:
        ValueError: one line, for a folder without a run or its datasets, or bad
            overrides; all checked before training.
    """
    run = Path(run)
    config = refit_config(run, overrides)
    task = get_task(config.task)
    parts = [aggregated(folder, task) for folder in (run, *extra_datasets(config, run, extra))]
    data, num = Dataset.concatenate([d for d, _ in parts]), sum(n for _, n in parts)
    stats, fixed = input_statistics(config, task)
    prior = Prior.zero(task, config.hidden, seed, stats, device, config.conditioned)
    prior.net.ignore_inputs(fixed)
    inputs = prior_inputs(data.states, data.params if config.conditioned else None)
    train, val = ~data.val_mask, data.val_mask
    result = fit(
        prior.net,
        make_optimizer(prior.net, config.learning_rate),
        (inputs[train], data.plans[train]),
        (inputs[val], data.plans[val]),
        torch.Generator().manual_seed(stream_seed(seed, 1, REFIT_STREAM)),
        max_epochs=config.max_epochs,
        batch_size=config.train_batch_size,
        patience=config.patience,
        desc=desc,
    )
    return Refit(prior, result, config, num, int(train.sum()))
