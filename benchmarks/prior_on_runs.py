"""The prior's plan alone (pi_LM) of other checkpoints, on the runs of finished sim2real results.

``sbnc sim2real`` plans pi_SBPC and pi_SBPC+LM for 100 iterations per run, which is most of
its time; pi_LM is one forward pass and one rollout. This redraws each result's runs from
its stored settings (the same f_real models, held-out states and observations), costs each
``--checkpoint``'s plan alone on them, re-simulated open loop from the true states under
f_real, and divides by the result's own mean pi_SBPC final cost, which no prior changes.
So one set of committed results scores any number of new priors in a minute or so.

For each result it prints, per checkpoint, pi_LM's mean final cost and its ratio to
pi_SBPC; and against the first checkpoint, the paired mean difference with its 95% interval
(normal, sample standard deviation) and in how many runs the checkpoint is lower. It also
prints the result's stored pi_LM: passing the prior the result was made with (the file as
it was then; the result keeps only its path) checks that the runs were redrawn as the
result drew them, to the engines' difference if ``--backend`` is not the result's. With
``--per-model`` it adds a line per f_real model: each checkpoint's ratio over that model's
runs and what its randomisation drew, e.g. to find which ranges a miss lies beyond.

Usage:
    python benchmarks/prior_on_runs.py --result docs/bench/.../sim2real_*.json.gz \\
        --checkpoint shipped=checkpoints/crane_prior_conditioned.pt \\
        --checkpoint new=runs/new.pt [--backend c] [--per-model] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

import numpy as np
from common import host_metadata
from sim2real_paired import difference, load_run

from sbnc.backends import BACKEND_NAMES
from sbnc.io.files import write_json


def result_config(run: dict[str, Any], checkpoint: str, backend: str) -> Any:
    """The result's ``Sim2RealConfig``, with another checkpoint and engine."""
    from sbnc.tasks.crane import CraneRandomization
    from sim2real.evaluate import Sim2RealConfig

    stored = dict(run["config"])
    known = {f.name for f in dataclasses.fields(Sim2RealConfig)}
    values = {k: v for k, v in stored.items() if k in known}
    values["randomization"] = CraneRandomization(**stored["randomization"])
    return Sim2RealConfig(**{**values, "checkpoint": checkpoint, "backend": backend})


def prior_costs(
    run: dict[str, Any], checkpoints: dict[str, str], backend_name: str
) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    """Per checkpoint, pi_LM's final cost in each of the result's runs, drawn once; and
    per f_real model, in run order, what its randomisation drew (``Task.drawn_values``)."""
    import jax

    from learning import load_prior
    from sbnc.backends import get_backend
    from sbnc.tasks import get_task
    from sim2real.evaluate import draw_runs, prior_plans

    config = result_config(run, next(iter(checkpoints.values())), backend_name)
    task = get_task(config.task_name())
    backend = get_backend(backend_name)
    runs = draw_runs(config, task)
    costs = {}
    for name, checkpoint in checkpoints.items():
        costs[name] = prior_plans(load_prior(checkpoint, task), task, runs, backend)[1]
    # Each model's runs are consecutive, ``config.states`` of them.
    models = [
        task.drawn_values(jax.tree.map(lambda a, m=m: a[m * config.states], runs.params))
        for m in range(config.models)
    ]
    return costs, models


def per_model(
    costs: dict[str, np.ndarray], sbpc: np.ndarray, models: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """Per f_real model: its drawn values, pi_SBPC's mean final cost over its runs and each
    checkpoint's pi_LM over that, so a miss can be placed against the training ranges."""
    # Each model's runs are consecutive and equally many: one row of the reshape each.
    base = sbpc.reshape(len(models), -1).mean(axis=1)
    lm = {name: c.reshape(len(models), -1).mean(axis=1) for name, c in costs.items()}
    return [
        {
            "model": m,
            "drawn": {k: np.round(v, 4).tolist() for k, v in values.items()},
            "pi_SBPC": float(base[m]),
            "ratio": {name: float(mean[m] / base[m]) for name, mean in lm.items()},
        }
        for m, values in enumerate(models)
    ]


def model_line(row: dict[str, Any]) -> str:
    """One printed line of :func:`per_model`'s row."""
    drawn = ", ".join(f"{k} {v}" for k, v in row["drawn"].items())
    ratios = ", ".join(f"{name} {r:.3f}" for name, r in row["ratio"].items())
    return f"    model {row['model']}: {ratios} x pi_SBPC ({row['pi_SBPC']:.4f}); {drawn}"


def score(
    path: Path, checkpoints: dict[str, str], backend: str, models: bool = False
) -> tuple[dict[str, Any], list[str]]:
    """One result's row per checkpoint (and, with ``models``, per f_real model), and the
    lines that print it."""
    run = load_run(path)
    sbpc = float(np.mean(run["final_all"]["pi_SBPC"]))
    stored = np.asarray(run["final_all"]["pi_LM"])
    lines = [
        f"{path.name}: {stored.size} runs on the {run.get('engine', '?')} engine, pi_SBPC "
        f"{sbpc:.4f}, pi_LM of its own prior {stored.mean():.4f}"
    ]
    rows, first = {}, None
    costs_by_name, drawn = prior_costs(run, checkpoints, backend)
    for name, costs in costs_by_name.items():
        row = {"pi_LM": float(costs.mean()), "ratio": float(costs.mean()) / sbpc}
        line = f"  {name}: pi_LM {row['pi_LM']:.4f} ({row['ratio']:.3f} x pi_SBPC)"
        if first is None:
            first = costs
        else:
            row["minus_first"] = p = difference(costs, first)
            line += (
                f", minus {next(iter(checkpoints))} {p['mean_difference']:+.4f} ± "
                f"{p['ci95']:.4f} (lower in {p['new_lower']} of {p['runs']})"
            )
        rows[name] = {**row, "costs": costs.tolist()}
        lines.append(line)
    result = {
        "pi_SBPC": sbpc,
        "stored_pi_LM": float(stored.mean()),
        "checkpoints": rows,
    }
    if models:
        result["models"] = per_model(costs_by_name, np.asarray(run["final_all"]["pi_SBPC"]), drawn)
        lines += [model_line(row) for row in result["models"]]
    return result, lines


def parse_checkpoint(text: str) -> tuple[str, str]:
    """``NAME=PATH`` of ``--checkpoint``."""
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=PATH, got {text!r}")
    return name, path


def main(argv: list[str] | None = None) -> int:
    """Score the checkpoints on every result; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--result",
        type=Path,
        nargs="+",
        action="extend",
        required=True,
        metavar="FILE",
        help="sbnc sim2real JSON results (.json or .json.gz); repeatable",
    )
    parser.add_argument(
        "--checkpoint",
        type=parse_checkpoint,
        action="append",
        required=True,
        metavar="NAME=PATH",
        help="a prior to score; repeatable, and the first is the one the others are paired with",
    )
    parser.add_argument(
        "--backend",
        default="c",
        choices=BACKEND_NAMES,
        help="engine that re-simulates each plan (default: c)",
    )
    parser.add_argument(
        "--per-model",
        action="store_true",
        help="also print and store each f_real model's ratios and what its randomisation "
        "drew (the crane's multipliers and offsets), to place a miss against the ranges",
    )
    parser.add_argument(
        "--json", type=Path, metavar="FILE", help="write every cost here (new file)"
    )
    args = parser.parse_args(argv)
    checkpoints = dict(args.checkpoint)
    if len(checkpoints) != len(args.checkpoint):
        parser.error("each --checkpoint needs its own NAME")
    missing = [p for p in (*args.result, *map(Path, checkpoints.values())) if not p.is_file()]
    if missing:
        parser.error(f"no such file: {missing[0]}")
    if args.json is not None and args.json.exists():
        parser.error(f"{args.json} exists; it is not overwritten")
    results = {}
    for path in args.result:
        try:
            results[str(path)], lines = score(path, checkpoints, args.backend, args.per_model)
        except ValueError as error:
            print(f"prior_on_runs: {error}", file=sys.stderr)
            return 2
        print("\n".join(lines), flush=True)
    if args.json is not None:
        write_json(args.json, {"host": host_metadata(backend=args.backend), "results": results})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
