"""Paired differences between two ``sbnc sim2real`` runs on the same cells.

Two priors evaluated with the same models, states, seed, ranges and planner face the same
f_real and initial states run for run, so their costs can be compared per run: the open
loop's final costs, or with ``--measure`` the closed loop's episode cost or final error. For
each policy this prints the mean of NEW - OLD with its 95% interval (normal, sample standard
deviation), and in how many runs NEW is lower. Runs whose settings differ in anything but the
checkpoint and the hybrid's closed-loop start (``mpc_hybrid_start``) are refused, since their
runs would not pair.

Usage:
    python benchmarks/sim2real_paired.py NEW.json OLD.json [--measure M] [--json paired.json]

Either file may be gzipped (``.json.gz``).
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sbnc.io.files import write_json


def load_run(path: Path) -> dict[str, Any]:
    """A ``sim2real.json``, plain or gzipped.

    Raises:
        ValueError: naming the file, if it cannot be read or is not a sim2real result.
    """
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt") as f:
            run = json.load(f)
    except (OSError, ValueError) as error:
        raise ValueError(f"{path}: not a readable JSON file ({error})") from None
    if not isinstance(run, dict) or not {"config", "final_all"} <= run.keys():
        raise ValueError(f"{path}: not a sim2real result (no config and final_all)")
    return run


FREE = ("checkpoint", "mpc_hybrid_start")
"""Settings two paired runs may differ in: neither changes f_real, the states or the keys."""

MEASURES = ("final", "episode_cost", "final_error")
"""What is paired: the open loop's final cost, or one of the closed loop's numbers."""


def values(run: dict[str, Any], measure: str) -> dict[str, Any]:
    """Per policy, the runs' ``measure``.

    Raises:
        ValueError: for a closed-loop measure of a run without a closed loop or without that
            number.
    """
    if measure == "final":
        return run["final_all"]
    if not run.get("closed_loop"):
        raise ValueError(f"{measure} is a closed-loop number, and a run has no closed loop")
    try:
        return {policy: loop[measure] for policy, loop in run["closed_loop"].items()}
    except (KeyError, TypeError):
        raise ValueError(f"a run's closed loop has no {measure}") from None


def difference(new: np.ndarray, old: np.ndarray) -> dict[str, Any]:
    """NEW - OLD run for run: its mean, its 95% half-width (normal, sample std), and in how
    many runs NEW is lower."""
    diff = np.asarray(new, float).ravel() - np.asarray(old, float).ravel()
    half = 1.96 * diff.std(ddof=1) / np.sqrt(diff.size) if diff.size > 1 else float("nan")
    return {
        "mean_difference": float(diff.mean()),
        "ci95": float(half),
        "new_lower": int((diff < 0).sum()),
        "runs": int(diff.size),
    }


def paired(
    new: dict[str, Any], old: dict[str, Any], measure: str = "final"
) -> list[dict[str, Any]]:
    """Per policy, NEW - OLD of ``measure`` over the runs both share.

    Raises:
        ValueError: if the two runs' settings differ in more than :data:`FREE`, their
            policies or run counts differ, or one lacks the closed loop ``measure`` reads.
    """
    mine, theirs = ({k: v for k, v in r["config"].items() if k not in FREE} for r in (new, old))
    if mine != theirs:
        changed = ", ".join(
            sorted(k for k in mine.keys() | theirs.keys() if mine.get(k) != theirs.get(k))
        )
        raise ValueError(f"the runs are not on the same cells (they differ in {changed})")
    ours, others = values(new, measure), values(old, measure)
    if ours.keys() != others.keys():
        raise ValueError("the runs evaluated different policies")
    rows = []
    for policy in ours:
        a, b = (np.asarray(v[policy], float).ravel() for v in (ours, others))
        if a.shape != b.shape:
            raise ValueError(f"{policy}: {a.size} runs against {b.size}")
        rows.append(
            {"policy": policy, "new": float(a.mean()), "old": float(b.mean()), **difference(a, b)}
        )
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table."""
    lines = [
        "| policy | new | old | new - old (95%) | new lower in |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['policy']} | {r['new']:.4g} | {r['old']:.4g} | "
            f"{r['mean_difference']:+.3g} ± {r['ci95']:.2g} | {r['new_lower']} of {r['runs']} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("new", type=Path, help="the sim2real.json of the prior compared")
    parser.add_argument("old", type=Path, help="the sim2real.json it is compared against")
    parser.add_argument(
        "--measure",
        choices=MEASURES,
        default="final",
        help="the open loop's final cost (default), or the closed loop's episode cost or "
        "final error",
    )
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = parser.parse_args(argv)
    try:
        new, old = load_run(args.new), load_run(args.old)
        rows = paired(new, old, args.measure)
    except ValueError as error:
        print(f"sim2real_paired.py: {error}", file=sys.stderr)
        return 2
    print(table(rows))
    if args.json is not None:
        write_json(
            args.json,
            {"new": str(args.new), "old": str(args.old), "measure": args.measure, "rows": rows},
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
