"""SBNC ablation: Table I's theta0 sweep for SBNC alone under named search options.

Each variant is a set of constructor fields of the experimental SBNC
(:mod:`sbnc.planners.sbnc_experimental`, which also takes the rejected options) over the
task's tuned ``sbnc-paper`` settings (Alg. 1 as printed, with the tuned UCB constant). For
every variant and task it
prints the mean final cost (of the returned plans, re-simulated; ``--json`` also keeps the
search's own) per theta0, the average over theta0 and its spread (the
standard deviation of the per-theta0 means, Table I's robustness measure), and the
deepest node of the seed-0 trace; ``--json`` keeps every number.

Example:
    python benchmarks/sbnc_ablation.py --tasks crane point_mass --seeds 5 \\
        --variants paper max fpu_max anneal_fpu_max batched_max --json ablation.json
"""

from __future__ import annotations

import argparse
import time
import warnings
from typing import Any

import numpy as np
from common import host_metadata

from sbnc.experiments.table1 import PAPER_THETAS, Table1Config, run_sweep
from sbnc.io.files import write_json
from sbnc.planners.defaults import tuned_settings
from sbnc.planners.sbnc import KEEP_FIRST_ACTIONS, TUNED_UCB_C, Search
from sbnc.planners.sbnc_experimental import FINE_KEEP_FIRST_ACTIONS
from sbnc.planners.sbpc import standardized_weights
from sbnc.search.selection import UCB, FirstPlayUCB, Widened, best_values, mean_values
from sbnc.search.tree import ValueTransform
from sbnc_cli.argtypes import positive_int

PLANNER = "sbnc-experimental"
"""The SBNC that takes every option below (the rejected ones included)."""
C = TUNED_UCB_C
BEST = Search(UCB(C), best_values)


def fpu(
    urgency: float = 0.2, depth: int = 0, value: ValueTransform = best_values, **weights: Any
) -> dict[str, Any]:
    """First-play urgency with the keep action first, over ``value`` (and ``weights``)."""
    return {
        "actions": KEEP_FIRST_ACTIONS,
        "search": Search(FirstPlayUCB(C, urgency, depth), value, **weights),
    }


# MBD's weights with MBD's published temperature (tau = 0.1 on standardised rewards).
STD: dict[str, Any] = {"weights": standardized_weights}
STD_T: dict[str, Any] = {"temperature": 0.1}
MEAN = mean_values
VARIANTS: dict[str, dict[str, Any]] = {
    "paper": {},
    "c1": {"search": Search(UCB(1.0))},
    "max": {"search": BEST},
    "fpu": fpu(value=MEAN),
    "fpu_max": fpu(),
    "pw_max": {
        "search": Search(Widened(UCB(C), 1.0, 0.5), best_values),
        "actions": KEEP_FIRST_ACTIONS,
    },
    "anneal_fpu_max": {**fpu(), "anneal": 3.0},
    "anneal_floor_fpu_max": {**fpu(), "anneal": 3.0, "theta_floor": 0.5},
    "fine_anneal_fpu_max": {**fpu(), "anneal": 3.0, "actions": FINE_KEEP_FIRST_ACTIONS},
    "variance_anneal_fpu_max": {**fpu(), "anneal": 3.0, "noise_reading": "variance"},
    "batched_max": {"expansion": "batched", "search": BEST, "actions": KEEP_FIRST_ACTIONS},
    "batched_max_anneal": {
        "expansion": "batched",
        "search": BEST,
        "anneal": 3.0,
        "actions": KEEP_FIRST_ACTIONS,
    },
    "std_fpu_max": {**fpu(**STD), **STD_T},
    "std_fpu_max_anneal": {**fpu(**STD), **STD_T, "anneal": 3.0},
    "std_fpu_max_anneal_floor": {**fpu(**STD), **STD_T, "anneal": 3.0, "theta_floor": 0.5},
    "std_fpu": {**fpu(value=MEAN, **STD), **STD_T},
    "std_fpu_anneal": {**fpu(value=MEAN, **STD), **STD_T, "anneal": 3.0},
    "std_fpu_anneal_c0": {
        "actions": KEEP_FIRST_ACTIONS,
        "search": Search(FirstPlayUCB(0.0, 0.2), MEAN, standardized_weights),
        **STD_T,
        "anneal": 3.0,
    },
    "std_paper": {"search": Search(UCB(C), **STD), **STD_T},
    "std_paper_max": {"search": Search(UCB(C), best_values, **STD), **STD_T},
    "std_batched": {
        "search": Search(UCB(C), **STD),
        **STD_T,
        "expansion": "batched",
        "actions": KEEP_FIRST_ACTIONS,
    },
    "std_fpu_max_d1": {**fpu(depth=1, **STD), **STD_T},
    "std_fpu_max_anneal_d1": {**fpu(depth=1, **STD), **STD_T, "anneal": 3.0},
    "std_fpu_max_anneal_d2": {**fpu(depth=2, **STD), **STD_T, "anneal": 3.0},
    "fpu_max_d1": fpu(depth=1),
    "fpu_max_anneal_d2": {**fpu(depth=2), "anneal": 3.0},
    "fpu_max_d2": fpu(depth=2),
    "fpu_max_anneal1_d2": {**fpu(depth=2), "anneal": 1.0},
    # The urgency moved both ways: 0.05 tries siblings sooner, 0.5 commits harder.
    "fpu005_max_anneal_d2": {**fpu(0.05, depth=2), "anneal": 3.0},
    "fpu05_max_anneal_d2": {**fpu(0.5, depth=2), "anneal": 3.0},
    "std_fpu_max_d2": {**fpu(depth=2, **STD), **STD_T},
    "std_batched_max": {
        "search": Search(UCB(C), best_values, **STD),
        **STD_T,
        "expansion": "batched",
        "actions": KEEP_FIRST_ACTIONS,
    },
    "std_batched_max_anneal": {
        "search": Search(UCB(C), best_values, **STD),
        **STD_T,
        "expansion": "batched",
        "anneal": 3.0,
        "actions": KEEP_FIRST_ACTIONS,
    },
    "batched_max_anneal_fine": {
        "expansion": "batched",
        "search": BEST,
        "anneal": 3.0,
        "actions": FINE_KEEP_FIRST_ACTIONS,
    },
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["crane"])
    parser.add_argument("--variants", nargs="+", choices=tuple(VARIANTS), default=["paper"])
    parser.add_argument("--thetas", nargs="+", type=float, default=list(PAPER_THETAS))
    parser.add_argument("--seeds", type=positive_int, default=5)
    parser.add_argument("--iterations", type=positive_int, default=100)
    parser.add_argument("--samples", type=positive_int, default=None)
    parser.add_argument("--backend", default="auto")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    # Every variant is passed sbnc-paper's tuned settings, which the experimental SBNC has
    # no table entry of its own for.
    warnings.filterwarnings("ignore", message=f"no tuned settings for {PLANNER}")
    rows = []
    for task in args.tasks:
        paper = tuned_settings(task, "sbnc-paper")
        if args.samples is not None:
            paper["num_samples"] = args.samples
        config = Table1Config(
            task=task,
            thetas=tuple(args.thetas),
            seeds=args.seeds,
            iterations=args.iterations,
            samples=args.samples,
            planners=(PLANNER,),
            backend=args.backend,
        )
        print(
            f"{task}: {'variant':<26} "
            + " ".join(f"{t:>8g}" for t in args.thetas)
            + f" {'average':>8} {'spread':>8} {'depth':>5} {'s':>6}"
        )
        for name in args.variants:
            start = time.perf_counter()
            fields = {**paper, **VARIANTS[name]}
            raw = run_sweep(config, progress=False, overrides={PLANNER: fields})
            wall = time.perf_counter() - start
            means = np.asarray(raw["final"][PLANNER]).mean(axis=1)
            depth = max(node["depth"] for node in raw["trace"]["nodes"])
            row = dict(
                task=task,
                variant=name,
                config=raw["configs"][PLANNER],
                thetas=args.thetas,
                means=means.tolist(),
                average=float(means.mean()),
                spread=float(means.std()),
                trace_max_depth=depth,
                wall_s=wall,
                final=raw["final"][PLANNER],
                search_final=raw["search_final"][PLANNER],
                engine=raw["engine"],
            )
            rows.append(row)
            print(
                f"{task}: {name:<26} "
                + " ".join(f"{m:>8.4g}" for m in means)
                + f" {row['average']:>8.4g} {row['spread']:>8.3g} {depth:>5d} {wall:>6.0f}",
                flush=True,
            )
            if args.json:
                write_json(
                    args.json,
                    dict(host_metadata(), command="sbnc_ablation", args=vars(args), rows=rows),
                )


if __name__ == "__main__":
    main()
