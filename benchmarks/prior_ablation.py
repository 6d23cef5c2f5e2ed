"""The prior's ablation: nominal-, randomised- and conditioned-trained self-play, in and out
of distribution.

For every training seed it runs self-play with one preset (``quick`` by default) once per
variant (``--variants``): ``nominal`` plans every state under the nominal f_sim,
``randomised`` under a draw per state from the training ranges (``randomize``; the
published ones unless ``--train-range`` changes them), and ``conditioned`` does the same
with a prior that also reads each state's model (``conditioned``; in evaluation it reads
f_real's). Each run's ``best.pt`` is evaluated with the sim-to-real evaluation (open loop)
on two f_real distributions:

- ``in``: the published ranges;
- ``ood``: :data:`sbnc.tasks.crane.WIDE_RANDOMIZATION`, wider in payload mass, kp, the
  servos' kv, the cable's damping and the hoist's force (``--ood-range`` changes it).

``--checkpoint NAME=PATH`` adds a prior trained elsewhere (e.g. the shipped one). Each
evaluation reports the three policies' final costs (the returned plans, re-simulated
alone on f_real) and the iterations pi_SBPC+LM needs to reach pi_SBPC's final cost, on
the mean curve and for the median run. Self-play runs live in ``--out`` and resume there;
``--json`` is rewritten after every evaluation.

Example:
    python benchmarks/prior_ablation.py --train-seeds 0 1 --models 8 --states 8 \\
        --out runs/prior_ablation --json docs/results/prior_ablation.json
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import Any

from common import host_metadata

from learning import preset
from learning.selfplay import SelfPlay
from sbnc.io.files import write_json
from sbnc.tasks.crane import PUBLISHED_RANDOMIZATION, WIDE_RANDOMIZATION
from sbnc_cli import argtypes
from sim2real.evaluate import PRESETS as EVAL_PRESETS
from sim2real.evaluate import evaluate, summarise

DISTRIBUTIONS = {"in": PUBLISHED_RANDOMIZATION, "ood": WIDE_RANDOMIZATION}
"""The f_real distributions of the evaluation."""

VARIANTS = {
    "nominal": {"randomize": False, "conditioned": False},
    "randomised": {"randomize": True, "conditioned": False},
    "conditioned": {"randomize": True, "conditioned": True},
}
"""The self-play settings each variant trains its prior with; both are named, since a preset
(``robust``) may itself be conditioned."""


def train(name: str, seed: int, args: argparse.Namespace) -> Path:
    """Self-play of ``args.preset`` (resumed where its folder has a run); its best.pt."""
    config = preset(args.preset, seed=seed, **VARIANTS[name])
    config = dataclasses.replace(
        config, randomization=argtypes.with_ranges(config.randomization, args.train_ranges)
    )
    out = args.out / f"{name}-seed{seed}"
    SelfPlay(config, out, resume=True, progress=args.progress).run()
    return out / "checkpoints" / "best.pt"


def evaluate_prior(checkpoint: Path, ranges: Any, seed: int, args: argparse.Namespace) -> dict:
    """The open-loop sim-to-real evaluation of one prior on one f_real distribution."""
    base = EVAL_PRESETS[args.eval_preset]
    config = dataclasses.replace(
        base,
        checkpoint=str(checkpoint),
        models=args.models or base.models,
        states=args.states or base.states,
        iterations=args.iterations or base.iterations,
        randomization=ranges,
        mpc_steps=0,
        seed=seed,
    )
    start = time.perf_counter()
    raw = evaluate(config, progress=args.progress)
    rows = {row["policy"]: row for row in summarise(raw)}
    return {
        "config": dataclasses.asdict(config),
        "seconds": time.perf_counter() - start,
        "final_cost": {name: row["final_cost"] for name, row in rows.items()},
        "final_cost_ci95": {name: row["final_cost_ci95"] for name, row in rows.items()},
        "mean_curve_iterations": rows["pi_SBPC+LM"]["iterations_to_pi_SBPC_final"],
        "median_run_iterations": rows["pi_SBPC+LM"]["median_run_iterations_to_pi_SBPC_final"],
    }


def table(cells: list[dict]) -> str:
    """The results as a markdown table."""

    def its(value: Any) -> str:
        return "never" if value is None else f"{value:g}"

    lines = [
        "| prior | train seed | f_real | eval seed | π_LM | π_SBPC | π_SBPC+LM | π_LM / π_SBPC "
        "| iterations (mean curve) | iterations (median run) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        cost = c["final_cost"]
        lines.append(
            f"| {c['prior']} | {c['train_seed']} | {c['f_real']} | {c['eval_seed']} | "
            f"{cost['pi_LM']:.3f} | {cost['pi_SBPC']:.3f} | {cost['pi_SBPC+LM']:.3f} | "
            f"{cost['pi_LM'] / cost['pi_SBPC']:.2f} | {its(c['mean_curve_iterations'])} | "
            f"{its(c['median_run_iterations'])} |"
        )
    return "\n".join(lines)


def checkpoint_item(text: str) -> tuple[str, Path]:
    """``NAME=PATH`` of ``--checkpoint``."""
    name, sep, path = text.partition("=")
    if not (sep and name and path):
        raise argparse.ArgumentTypeError(f"expected NAME=PATH, got {text!r}")
    return name, Path(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="quick", help="self-play preset (quick)")
    parser.add_argument("--eval-preset", default="quick", choices=sorted(EVAL_PRESETS))
    parser.add_argument("--train-seeds", type=argtypes.seed, nargs="*", default=[0])
    parser.add_argument("--eval-seeds", type=argtypes.seed, nargs="+", default=[1000])
    parser.add_argument("--models", type=argtypes.positive_int, help="M f_real models (preset's)")
    parser.add_argument("--states", type=argtypes.positive_int, help="S held-out states (preset's)")
    parser.add_argument(
        "--iterations", type=argtypes.positive_int, help="SBNC iterations (preset's)"
    )
    parser.add_argument("--checkpoint", type=checkpoint_item, action="append", default=[])
    parser.add_argument(
        "--variants", nargs="+", choices=sorted(VARIANTS), default=["nominal", "randomised"]
    )
    argtypes.add_range_flag(
        parser, "--train-range", "train_ranges", "a training range of the randomised variants"
    )
    argtypes.add_range_flag(parser, "--ood-range", "ood_ranges", "a range of the ood f_real")
    parser.add_argument(
        "--where", nargs="+", choices=sorted(DISTRIBUTIONS), default=sorted(DISTRIBUTIONS)
    )
    parser.add_argument("--out", type=Path, default=Path("runs/prior_ablation"))
    parser.add_argument("--json", type=Path)
    parser.add_argument("--progress", action="store_true", help="show progress bars")
    args = parser.parse_args()

    priors = [(name, "-", Path(path)) for name, path in args.checkpoint]
    cells: list[dict] = []
    distributions = {
        "in": DISTRIBUTIONS["in"],
        "ood": argtypes.with_ranges(DISTRIBUTIONS["ood"], args.ood_ranges),
    }
    meta = host_metadata(
        preset=args.preset,
        train_ranges=args.train_ranges,
        ood=dataclasses.asdict(distributions["ood"]),
    )
    result = {"meta": meta, "cells": cells}
    for seed in args.train_seeds:
        for name in args.variants:
            start = time.perf_counter()
            checkpoint = train(name, seed, args)
            print(
                f"trained {name} (seed {seed}) in {time.perf_counter() - start:.0f} s", flush=True
            )
            priors.append((name, seed, checkpoint))
    for name, seed, checkpoint in priors:
        for where in args.where:
            ranges = distributions[where]
            for eval_seed in args.eval_seeds:
                cell = evaluate_prior(checkpoint, ranges, eval_seed, args)
                cells.append(
                    {"prior": name, "train_seed": seed, "f_real": where, "eval_seed": eval_seed}
                    | cell
                )
                print(table(cells[-1:]).splitlines()[-1], flush=True)
                if args.json:
                    write_json(args.json, result)
    print(table(cells))


if __name__ == "__main__":
    main()
