"""``sbnc refit``: a fresh prior fitted once on every dataset of a self-play run."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sbnc_cli.backend import Shape
from sbnc_cli.command import Command, Outputs, Run

if TYPE_CHECKING:
    from learning.config import SelfPlayConfig

_OVERRIDES: dict[str, str] = {
    "hidden": "hidden",
    "learning_rate": "learning_rate",
    "epochs": "max_epochs",
    "patience": "patience",
    "train_batch_size": "train_batch_size",
}
"""Command-line option -> the run's training setting it replaces."""


def training_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The training settings that ``sbnc refit``'s parsed ``args`` name, by field."""
    return {
        field: getattr(args, option)
        for option, field in _OVERRIDES.items()
        if getattr(args, option) is not None
    }


class Refit(Command["SelfPlayConfig"]):
    """``sbnc refit``: reads a run folder, writes one prior checkpoint."""

    name = "refit"
    description = (
        "Fit a fresh prior once on all the datasets a self-play run wrote (D^1 ... D^L, "
        "with their validation split), with the run's input normalisation and training "
        "settings unless overridden here, e.g. a wider network; --with-run adds the datasets "
        "of further runs, e.g. one planned over ranges the first did not cover. Writes one "
        "checkpoint that sim2real --checkpoint and plan --prior read. The run folders are only "
        "read, and an existing file is never overwritten."
    )

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        from sbnc_cli.argtypes import (
            SEED_HELP,
            layer_widths,
            nonempty_path,
            positive_float32,
            positive_int,
            seed,
            torch_device,
        )

        parser.add_argument("run", type=nonempty_path, help="the self-play run folder to read")
        parser.add_argument(
            "--with-run",
            type=nonempty_path,
            action="append",
            default=[],
            metavar="RUN",
            help="another self-play run of the same task, conditioned alike, whose datasets "
            "are added (repeatable); the first run alone sets the settings and the input "
            "normalisation",
        )
        parser.add_argument(
            "--out", type=nonempty_path, required=True, help="the checkpoint file to write"
        )
        parser.add_argument(
            "--hidden",
            type=layer_widths,
            default=None,
            help="hidden layer widths, comma-separated (e.g. 512,512,512); default the run's",
        )
        parser.add_argument(
            "--learning-rate", type=positive_float32, default=None, help="Adam's step size"
        )
        parser.add_argument("--epochs", type=positive_int, default=None, help="most epochs")
        parser.add_argument(
            "--patience",
            type=positive_int,
            default=None,
            help="epochs without a validation improvement before stopping",
        )
        parser.add_argument(
            "--train-batch-size", type=positive_int, default=None, help="minibatch size"
        )
        parser.add_argument(
            "--seed",
            type=seed,
            default=0,
            help=f"seed of the initial weights and minibatch order, {SEED_HELP} (default 0)",
        )
        parser.add_argument(
            "--device",
            type=torch_device,
            default="cpu",
            help="torch device to train on: cpu (default), cuda or cuda:N",
        )

    def config(self, args: argparse.Namespace) -> SelfPlayConfig:
        from learning.refit import refit_config

        return refit_config(Path(args.run), training_overrides(args))

    def outputs(self, args: argparse.Namespace, config: SelfPlayConfig) -> Outputs:
        return Outputs(files={"--out": args.out})

    def check(self, args: argparse.Namespace, config: SelfPlayConfig) -> None:
        from learning.refit import extra_datasets
        from sbnc_cli.selfplay import check_device

        out = Path(args.out)
        if out.exists():
            raise ValueError(f"--out {out} already exists; choose a new file")
        first = Path(args.run)
        for run in (first, *extra_datasets(config, first, args.with_run)):
            if os.path.realpath(out.parent) == os.path.realpath(run / "checkpoints"):
                raise ValueError(
                    f"--out {out} is inside the checkpoints of {run}, where a resume would "
                    "read it; write it elsewhere"
                )
        # The datasets are read, and a damaged one refused, when the refit starts, before
        # it trains.
        check_device(args.device)

    def shape(self, config: SelfPlayConfig) -> Shape:
        return config.task, config.batch_size, config.make_planner()

    def execute(self, args: argparse.Namespace, config: SelfPlayConfig, run: Run) -> int:
        from learning.checkpoint import make_checkpoint, save_checkpoint
        from learning.refit import refit, refit_provenance

        overrides = {f: getattr(config, f) for f in _OVERRIDES.values()}
        result = refit(
            args.run, overrides, args.seed, args.device, desc="refit", extra=args.with_run
        )
        fitted = result.fit
        metrics = {
            "loss/val_before": fitted.initial_val_loss,
            "loss/val": fitted.best_val_loss,
            "loss/train": fitted.train_loss,
            "train/epochs": float(fitted.epochs),
            "train/samples": float(result.samples),
        }
        provenance = refit_provenance(config, args.run, args.seed, args.with_run)
        checkpoint = make_checkpoint(
            result.prior, result.datasets, config=provenance, metrics=metrics
        )
        save_checkpoint(args.out, checkpoint)
        hidden = "x".join(map(str, config.hidden))
        print(
            f"refit {config.task}: a fresh {hidden} prior on {result.datasets} datasets "
            f"({result.samples} training plans); val loss {fitted.initial_val_loss:.4g} -> "
            f"{fitted.best_val_loss:.4g} at epoch {fitted.best_epoch} of {fitted.epochs}; "
            f"wrote {args.out}; {run.elapsed():.1f} s"
        )
        return 0


COMMAND = Refit()
