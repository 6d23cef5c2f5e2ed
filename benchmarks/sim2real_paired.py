"""Paired differences between two ``sbnc sim2real`` runs on the same cells.

Two priors evaluated with the same models, states, seed, ranges and planner face the same
f_real and initial states run for run, so their final costs can be compared per run. For each
policy this prints the mean of NEW - OLD with its 95% interval (normal, sample standard
deviation), and in how many runs NEW is lower. Runs whose settings differ in anything but
the checkpoint are refused, since their runs would not pair.

Usage:
    python benchmarks/sim2real_paired.py NEW.json OLD.json [--json paired.json]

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


def paired(new: dict[str, Any], old: dict[str, Any]) -> list[dict[str, Any]]:
    """Per policy, NEW - OLD over the runs both share.

    Raises:
        ValueError: if the two runs' settings differ in more than the checkpoint, or their
            policies or run counts differ.
    """
    mine, theirs = ({k: v for k, v in r["config"].items() if k != "checkpoint"} for r in (new, old))
    if mine != theirs:
        changed = ", ".join(
            sorted(k for k in mine.keys() | theirs.keys() if mine.get(k) != theirs.get(k))
        )
        raise ValueError(f"the runs are not on the same cells (they differ in {changed})")
    if new["final_all"].keys() != old["final_all"].keys():
        raise ValueError("the runs evaluated different policies")
    rows = []
    for policy in new["final_all"]:
        a, b = (np.asarray(r["final_all"][policy], float).ravel() for r in (new, old))
        if a.shape != b.shape:
            raise ValueError(f"{policy}: {a.size} runs against {b.size}")
        diff = a - b
        half = 1.96 * diff.std(ddof=1) / np.sqrt(diff.size) if diff.size > 1 else float("nan")
        rows.append(
            {
                "policy": policy,
                "new": float(a.mean()),
                "old": float(b.mean()),
                "mean_difference": float(diff.mean()),
                "ci95": float(half),
                "new_lower": int((diff < 0).sum()),
                "runs": int(diff.size),
            }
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
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = parser.parse_args(argv)
    try:
        new, old = load_run(args.new), load_run(args.old)
        rows = paired(new, old)
    except ValueError as error:
        print(f"sim2real_paired.py: {error}", file=sys.stderr)
        return 2
    print(table(rows))
    if args.json is not None:
        write_json(args.json, {"new": str(args.new), "old": str(args.old), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
