"""SBNC ablation: Table I's theta0 sweep for SBNC alone under named search options.

Each variant is a set of SBNC constructor fields over the task's tuned ``sbnc-paper``
settings (Alg. 1 as printed, with the tuned UCB constant). For every variant and task it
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
from typing import Any

import numpy as np
from common import host_metadata

from sbnc.argtypes import positive_int
from sbnc.experiments.table1 import PAPER_THETAS, Table1Config, run_sweep
from sbnc.io import write_json
from sbnc.planners.sbnc import FINE_KEEP_FIRST_ACTIONS, KEEP_FIRST_ACTIONS

FPU: dict[str, Any] = {"first_play": 0.2, "actions": KEEP_FIRST_ACTIONS}
# MBD's weights with MBD's published temperature (tau = 0.1 on standardised rewards).
STD: dict[str, Any] = {"weights": "standardized", "temperature": 0.1}
# The tuned SBNC's search options (with the task's own weights).
TUNED: dict[str, Any] = {**FPU, "backup": "max", "anneal": 3.0, "first_play_depth": 2}
VARIANTS: dict[str, dict[str, Any]] = {
    "paper": {},
    "c1": {"ucb_c": 1.0},
    "max": {"backup": "max"},
    "fpu": FPU,
    "fpu_max": {**FPU, "backup": "max"},
    "pw_max": {"backup": "max", "widening": (1.0, 0.5), "actions": KEEP_FIRST_ACTIONS},
    "anneal_fpu_max": {**FPU, "backup": "max", "anneal": 3.0},
    "anneal_floor_fpu_max": {**FPU, "backup": "max", "anneal": 3.0, "theta_floor": 0.5},
    "fine_anneal_fpu_max": {
        **FPU,
        "backup": "max",
        "anneal": 3.0,
        "actions": FINE_KEEP_FIRST_ACTIONS,
    },
    "variance_anneal_fpu_max": {**FPU, "backup": "max", "anneal": 3.0, "noise_reading": "variance"},
    "batched_max": {"expansion": "batched", "backup": "max", "actions": KEEP_FIRST_ACTIONS},
    "batched_max_anneal": {
        "expansion": "batched",
        "backup": "max",
        "anneal": 3.0,
        "actions": KEEP_FIRST_ACTIONS,
    },
    "std_fpu_max": {**FPU, **STD, "backup": "max"},
    "std_fpu_max_anneal": {**FPU, **STD, "backup": "max", "anneal": 3.0},
    "std_fpu_max_anneal_floor": {**FPU, **STD, "backup": "max", "anneal": 3.0, "theta_floor": 0.5},
    "std_fpu": {**FPU, **STD},
    "std_fpu_anneal": {**FPU, **STD, "anneal": 3.0},
    "std_fpu_anneal_c0": {**FPU, **STD, "anneal": 3.0, "ucb_c": 0.0},
    "std_paper": {**STD},
    "std_paper_max": {**STD, "backup": "max"},
    "std_batched": {**STD, "expansion": "batched", "actions": KEEP_FIRST_ACTIONS},
    "std_fpu_max_d1": {**FPU, **STD, "backup": "max", "first_play_depth": 1},
    "std_fpu_max_anneal_d1": {**FPU, **STD, "backup": "max", "anneal": 3.0, "first_play_depth": 1},
    "std_fpu_max_anneal_d2": {**FPU, **STD, "backup": "max", "anneal": 3.0, "first_play_depth": 2},
    "fpu_max_d1": {**FPU, "backup": "max", "first_play_depth": 1},
    "fpu_max_anneal_d2": TUNED,
    "fpu_max_d2": {**FPU, "backup": "max", "first_play_depth": 2},
    "fpu_max_anneal1_d2": {**FPU, "backup": "max", "anneal": 1.0, "first_play_depth": 2},
    # The urgency moved both ways: 0.05 tries siblings sooner, 0.5 commits harder.
    "fpu005_max_anneal_d2": {**TUNED, "first_play": 0.05},
    "fpu05_max_anneal_d2": {**TUNED, "first_play": 0.5},
    "std_fpu_max_d2": {**FPU, **STD, "backup": "max", "first_play_depth": 2},
    "std_batched_max": {
        **STD,
        "expansion": "batched",
        "backup": "max",
        "actions": KEEP_FIRST_ACTIONS,
    },
    "std_batched_max_anneal": {
        **STD,
        "expansion": "batched",
        "backup": "max",
        "anneal": 3.0,
        "actions": KEEP_FIRST_ACTIONS,
    },
    "batched_max_anneal_fine": {
        "expansion": "batched",
        "backup": "max",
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

    rows = []
    for task in args.tasks:
        config = Table1Config(
            task=task,
            thetas=tuple(args.thetas),
            seeds=args.seeds,
            iterations=args.iterations,
            samples=args.samples,
            planners=("sbnc-paper",),
            backend=args.backend,
        )
        print(
            f"{task}: {'variant':<26} "
            + " ".join(f"{t:>8g}" for t in args.thetas)
            + f" {'average':>8} {'spread':>8} {'depth':>5} {'s':>6}"
        )
        for name in args.variants:
            start = time.perf_counter()
            raw = run_sweep(config, progress=False, overrides={"sbnc-paper": VARIANTS[name]})
            wall = time.perf_counter() - start
            means = np.asarray(raw["final"]["sbnc-paper"]).mean(axis=1)
            depth = max(node["depth"] for node in raw["trace"]["nodes"])
            row = dict(
                task=task,
                variant=name,
                fields=VARIANTS[name],
                thetas=args.thetas,
                means=means.tolist(),
                average=float(means.mean()),
                spread=float(means.std()),
                trace_max_depth=depth,
                wall_s=wall,
                final=raw["final"]["sbnc-paper"],
                search_final=raw["search_final"]["sbnc-paper"],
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
