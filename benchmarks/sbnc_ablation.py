"""SBNC ablation: final cost-to-go vs the UCB constant, first-play urgency and rollouts.

Runs the Table I sweep for SBNC alone with each variant and prints mean final cost per
theta0, the average and its spread across theta0 (as in Table I).

Example:
    python benchmarks/sbnc_ablation.py --task crane --thetas 0.075 0.3 1.2 --seeds 3 \\
        --ucb-c 1 0.01 0 --rollout-depth 0 4 --first-play none 0.05 --json ablation.json
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from sbnc.io import write_json
from sbnc.experiments.table1 import Table1Config, run_sweep
from sbnc.planners.sbnc import DEFAULT_ACTIONS


def first_play_value(text: str) -> float | None:
    """``none`` (Alg. 1's rule) or a first-play reduction r >= 0."""
    return None if text.lower() == "none" else float(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="crane")
    parser.add_argument("--thetas", nargs="+", type=float, default=[0.075, 0.3, 1.2])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--samples", type=int, default=None)
    parser.add_argument("--ucb-c", nargs="+", type=float, default=[1.0, 0.01, 0.0])
    parser.add_argument("--rollout-depth", nargs="+", type=int, default=[0])
    parser.add_argument("--first-play", nargs="+", type=first_play_value, default=[None],
                        help="first-play reductions r, or 'none' for Alg. 1's rule")
    parser.add_argument("--actions-first", nargs=2, type=float, default=None,
                        metavar=("A1", "A2"),
                        help="move this action to the front of A (tried first)")
    parser.add_argument("--backend", default="auto")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    config = Table1Config(task=args.task, thetas=tuple(args.thetas), seeds=args.seeds,
                          iterations=args.iterations, samples=args.samples,
                          planners=("sbnc",), backend=args.backend)
    rows = []
    base = {}
    if args.actions_first is not None:
        first = tuple(args.actions_first)
        if first not in DEFAULT_ACTIONS:
            parser.error(f"--actions-first must be one of {DEFAULT_ACTIONS}")
        base["actions"] = (first, *(a for a in DEFAULT_ACTIONS if a != first))
    print(f"{'ucb_c':>6} {'depth':>5} {'fpu':>5} " + " ".join(f"{t:>9g}" for t in args.thetas)
          + f" {'average':>9} {'spread':>9} {'max depth':>9}")
    for c, depth, fpu in itertools.product(args.ucb_c, args.rollout_depth, args.first_play):
        variant = {**base, "ucb_c": c, "rollout_depth": depth, "first_play": fpu}
        raw = run_sweep(config, progress=False, overrides={"sbnc": variant})
        means = np.asarray(raw["final"]["sbnc"]).mean(axis=1)
        max_depth = max(node["depth"] for node in raw["trace"]["nodes"])
        row = dict(ucb_c=c, rollout_depth=depth, first_play=fpu,
                   actions=[list(a) for a in base.get("actions", DEFAULT_ACTIONS)],
                   thetas=args.thetas, means=means.tolist(), average=float(means.mean()),
                   spread=float(means.std()), trace_max_depth=max_depth)
        rows.append(row)
        print(f"{c:>6g} {depth:>5d} {'-' if fpu is None else f'{fpu:g}':>5} "
              + " ".join(f"{m:>9.4g}" for m in means)
              + f" {row['average']:>9.4g} {row['spread']:>9.3g} {max_depth:>9d}", flush=True)
    if args.json:
        write_json(args.json, dict(config=config.__dict__, rows=rows))


if __name__ == "__main__":
    main()
