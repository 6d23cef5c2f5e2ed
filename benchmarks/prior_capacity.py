"""Is a self-play prior limited by its data or by its network? Retrain a run's data.

Takes a finished (or cut) self-play run folder, reads its aggregated datasets D^1..D^L
(the plans every learning iteration produced, with their validation split), and fits a
fresh prior of each width in ``--hidden`` on them (:func:`learning.refit.refit`, as
``sbnc refit`` does), with the run's own optimiser, epochs, batch and patience and the
same input normalisation. Each prior, and the run's own
``best.pt`` (fine-tuned across the iterations) for reference, is then scored by the cost
of its plans alone, re-simulated open loop from ``--states`` held-out initial states, each
under one model drawn from the run's training ranges (``train``) and one drawn from its
out-of-distribution ranges (``ood``). States and models are seeded by ``--seed`` and are
the same for every prior, so the differences are paired.

If the wider networks score no better than the run's own width, the prior is data-bound
(more self-play, not more parameters, is the lever); if they score better, it is
capacity-bound.

Example:
    python benchmarks/prior_capacity.py runs/robust_t100_wider --hidden 128,128 256,256 \\
        --json docs/bench/prior_capacity.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
import torch
from common import host_metadata

from learning.checkpoint import load_prior, make_checkpoint, save_checkpoint
from learning.heldout import draw_params
from learning.prior import Prior, warm_start
from learning.refit import refit, refit_provenance
from learning.run_files import aggregated, dataset_path, run_config
from sbnc.backends import get_backend
from sbnc.backends.rollout import open_loop_cost
from sbnc.infra.argtypes import layer_widths
from sbnc.io.files import write_json
from sbnc.tasks import get_task

GROUPS = ("train", "ood")
"""Where the evaluation's models come from: the run's training ranges, or its OOD ranges."""


def scores(prior: Prior, task: Any, s0: Any, params: dict[str, Any], backend: Any) -> dict:
    """Per group, the mean and per-state cost of the prior's plans, re-simulated alone."""
    out = {}
    for group in GROUPS:
        x = warm_start(prior, task, s0, params[group])
        cost = np.asarray(open_loop_cost(task, s0, x, backend=backend, params_batch=params[group]))
        out[group] = {"mean": float(cost.mean()), "per_state": cost.tolist()}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="self-play run folder (summary.json, datasets/)")
    parser.add_argument(
        "--hidden",
        nargs="+",
        default=["128,128", "256,256", "256,256,256"],
        help="widths to retrain, each as comma-separated layer sizes",
    )
    parser.add_argument(
        "--train-seeds", type=int, nargs="+", default=[0], help="seeds of each width's fits"
    )
    parser.add_argument("--states", type=int, default=256, help="evaluation states per group")
    parser.add_argument("--seed", type=int, default=2024, help="seed of the evaluation draws")
    parser.add_argument("--backend", default="c", help="rollout engine of the evaluation")
    parser.add_argument("--json", type=Path, help="write the results here")
    parser.add_argument(
        "--save", type=Path, help="folder to write each refitted prior to, as WIDTHS_sSEED.pt"
    )
    args = parser.parse_args()
    # One thread: the fastest for these small layers, and a fixed summation order.
    torch.set_num_threads(1)
    try:
        widths = [layer_widths(h) for h in args.hidden]
    except ValueError as err:
        parser.error(f"--hidden {err}")
    if not (args.run / "summary.json").is_file():
        parser.error(f"{args.run} has no summary.json")
    if not dataset_path(args.run, 1).is_file():
        parser.error(f"{args.run} holds no datasets")

    config = run_config(args.run)
    task = get_task(config.task)
    backend = get_backend(args.backend)
    data, num = aggregated(args.run, task)
    k_states, k_train, k_ood = jax.random.split(jax.random.PRNGKey(args.seed), 3)
    s0 = task.sample_initial_states(k_states, args.states)
    params = {
        "train": draw_params(task, k_train, args.states, config.randomization),
        "ood": draw_params(task, k_ood, args.states, config.ood_randomization),
    }
    rows: list[dict[str, Any]] = []
    report = host_metadata(run=str(args.run), datasets=num, samples=len(data.states), rows=rows)

    def record(name: str, prior: Prior, seconds: float) -> None:
        rows.append({"prior": name, "train_s": seconds, **scores(prior, task, s0, params, backend)})
        row = rows[-1]
        print(
            f"{name:>22}: train {row['train']['mean']:.4f}, ood {row['ood']['mean']:.4f} "
            f"({seconds:.0f} s)",
            flush=True,
        )
        if args.json:
            write_json(args.json, report)

    record("run best.pt", load_prior(args.run / "checkpoints" / "best.pt", task), 0.0)
    for hidden in widths:
        for seed in args.train_seeds:
            start = time.perf_counter()
            fitted = refit(args.run, {"hidden": hidden}, seed)
            prior = fitted.prior
            name = f"{'x'.join(map(str, hidden))} seed {seed}"
            record(name, prior, time.perf_counter() - start)
            if args.save:
                provenance = refit_provenance(fitted.config, args.run, seed)
                checkpoint = make_checkpoint(prior, num, config=provenance)
                save_checkpoint(args.save / f"{'x'.join(map(str, hidden))}_s{seed}.pt", checkpoint)


if __name__ == "__main__":
    main()
