"""pi_SBPC+LM with other search settings for its warm start, on the sim-to-real runs.

The hybrid starts its search from the prior's plan, which is already close to pi_SBPC's
final cost; the tuned SBNC was tuned for a start from the nominal plan. This runs the
open-loop sim-to-real evaluation's runs (the same f_real models, held-out states and keys as
``sbnc sim2real`` with the same settings), plans pi_SBPC once with the tuned SBNC, then
plans the hybrid once per ``--variant``: the tuned SBNC with some fields replaced, e.g.
``noise_level=0.1`` (a smaller theta0) or ``from_depth=0`` (first-play urgency from the
root, so the search follows the best noise level at once instead of trying all nine).
``base`` is the hybrid as ``sbnc sim2real`` runs it.

For each variant it prints the hybrid's final cost (the returned plans, re-simulated alone
on f_real), the median run's iterations to its own pi_SBPC final cost (the search's own
cost, as ``sbnc sim2real`` reads it), the share of runs that reach it in 10 iterations, and
the median ratio of the hybrid's cost to that target at iterations 1, 10 and the last.

Example (the wider f_real of docs/results.md):
    python benchmarks/hybrid_warm_start.py --checkpoint checkpoints/crane_prior_conditioned.pt \\
        --models 4 --states 8 --seed 1000 --backend c --range payload_mass=0.15,4 \\
        --range kp_offset=-9,9 --range kv=0.3,3 --range cable_damping=0,1.5 \\
        --range hoist_force=0.4,1 --variant base --variant noise_level=0.1 --json out.json
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from typing import Any

import numpy as np
from common import host_metadata

from learning import load_prior, warm_start
from learning.heldout import iterations_to_threshold
from sbnc.backends import get_backend
from sbnc.io.files import write_json
from sbnc.planners import Planner, make_planner
from sbnc.tasks import get_task
from sbnc.tasks.crane import PUBLISHED_RANDOMIZATION
from sbnc_cli import argtypes
from sim2real.evaluate import Sim2RealConfig, draw_runs, plan_runs, prior_plans

SEARCH_FIELDS = ("from_depth", "urgency")
"""Variant fields of the tuned search's selection rule; any other field is the planner's."""


def variant_item(text: str) -> dict[str, float]:
    """``base`` or ``FIELD=VALUE[,FIELD=VALUE...]`` of ``--variant``."""
    if text == "base":
        return {}
    fields: dict[str, float] = {}
    for item in text.split(","):
        name, sep, value = item.partition("=")
        try:
            fields[name] = float(value)
        except ValueError:
            sep = ""
        if not (sep and name):
            raise argparse.ArgumentTypeError(f"expected base or FIELD=NUMBER,..., got {text!r}")
    return fields


def variant_planner(task: str, fields: dict[str, float]) -> Planner:
    """The tuned SBNC of ``task`` with ``fields`` replaced.

    Raises:
        ValueError: for a field the planner does not take (from :func:`make_planner`), or a
            ``from_depth`` that is not a whole number >= 0.
    """
    base = make_planner("sbnc", task)
    selection = {k: v for k, v in fields.items() if k in SEARCH_FIELDS}
    overrides: dict[str, Any] = {k: v for k, v in fields.items() if k not in SEARCH_FIELDS}
    if "from_depth" in selection:
        depth = selection["from_depth"]
        if depth != int(depth) or depth < 0:
            raise ValueError(f"from_depth must be a whole number >= 0, got {depth:g}")
        selection["from_depth"] = int(depth)
    if selection:
        search = base.search
        overrides["search"] = dataclasses.replace(
            search, selection=dataclasses.replace(search.selection, **selection)
        )
    return make_planner("sbnc", task, **overrides)


def summary(curve: np.ndarray, target: np.ndarray, final: np.ndarray) -> dict[str, float]:
    """The hybrid's numbers against each run's pi_SBPC final cost ``target``."""
    its = iterations_to_threshold(curve, target)
    ratio = curve / target[:, None]
    return {
        "final_cost": float(final.mean()),
        "median_run_iterations": float(np.median(its)),
        "share_within_10": float((its <= 10).mean()),
        "median_ratio_at_1": float(np.median(ratio[:, 0])),
        "median_ratio_at_10": float(np.median(ratio[:, min(9, curve.shape[1] - 1)])),
        "median_ratio_at_last": float(np.median(ratio[:, -1])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default=Sim2RealConfig.checkpoint)
    parser.add_argument("--models", type=argtypes.positive_int, default=4)
    parser.add_argument("--states", type=argtypes.positive_int, default=8)
    parser.add_argument("--iterations", type=argtypes.positive_int, default=100)
    parser.add_argument("--samples", type=argtypes.positive_int, help="N (the tuned one)")
    parser.add_argument("--seed", type=argtypes.seed, default=1000)
    parser.add_argument("--backend", default="auto")
    argtypes.add_range_flag(parser, "--range", "ranges", "a range of f_real")
    parser.add_argument(
        "--variant", type=variant_item, action="append", dest="variants", required=True
    )
    parser.add_argument("--json", help="write every run's numbers here")
    args = parser.parse_args()
    try:
        config = Sim2RealConfig(
            checkpoint=args.checkpoint,
            models=args.models,
            states=args.states,
            iterations=args.iterations,
            samples=args.samples,
            randomization=argtypes.with_ranges(PUBLISHED_RANDOMIZATION, args.ranges),
            mpc_steps=0,
            seed=args.seed,
            backend=args.backend,
        )
        name = config.task_name()
        sample_fields = {} if args.samples is None else {"num_samples": args.samples}
        planners = [variant_planner(name, fields | sample_fields) for fields in args.variants]
    except (OSError, ValueError, TypeError) as error:
        parser.exit(2, f"hybrid_warm_start.py: error: {error}\n")

    task = get_task(name)
    prior = load_prior(config.checkpoint, task)
    backend = get_backend(config.backend)
    runs = draw_runs(config, task)

    start = time.perf_counter()
    reference, reference_final = plan_runs(
        config.make_planner(name),
        task,
        runs,
        warm_start(None, task, runs.observed),
        config.iterations,
        backend,
    )
    target = reference[:, -1]
    x_lm, lm = prior_plans(prior, task, runs, backend)
    print(
        f"pi_SBPC {reference_final.mean():.4f}, pi_LM {lm.mean():.4f} "
        f"({lm.mean() / reference_final.mean():.3f} x), {time.perf_counter() - start:.0f} s",
        flush=True,
    )
    result: dict[str, Any] = {
        "meta": host_metadata(engine=backend.name),
        "config": dataclasses.asdict(config),
        "pi_SBPC": {"final": reference_final.tolist(), "curve": reference.tolist()},
        "pi_LM": {"final": lm.tolist()},
        "variants": [],
    }
    for fields, planner in zip(args.variants, planners, strict=True):
        start = time.perf_counter()
        curve, final = plan_runs(planner, task, runs, x_lm, config.iterations, backend)
        row = {"fields": fields, "planner": planner.config_dict()} | summary(curve, target, final)
        label = ",".join(f"{k}={v:g}" for k, v in fields.items()) or "base"
        print(
            f"{label}: final {row['final_cost']:.4f}, median run "
            f"{row['median_run_iterations']:g} iterations, {row['share_within_10']:.0%} within "
            f"10; cost / target at 1, 10, last: {row['median_ratio_at_1']:.3f}, "
            f"{row['median_ratio_at_10']:.3f}, {row['median_ratio_at_last']:.3f}; "
            f"{time.perf_counter() - start:.0f} s",
            flush=True,
        )
        result["variants"].append(row | {"final": final.tolist(), "curve": curve.tolist()})
        if args.json:
            write_json(args.json, result)


if __name__ == "__main__":
    main()
