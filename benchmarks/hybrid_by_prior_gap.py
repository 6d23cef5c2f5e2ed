"""pi_SBPC+LM's iterations to pi_SBPC's final cost, by how far the prior's plan starts from it.

Reads finished ``sbnc sim2real`` results. For each run it takes the prior's plan alone over
pi_SBPC's final cost, both re-simulated (pi_LM / pi_SBPC), and the iterations the hybrid needs
to reach pi_SBPC's final cost, read as ``sbnc sim2real``'s "median run" column reads it: the
hybrid's search cost against pi_SBPC's last search cost, a run that never reaches it counting
as T + 1. The runs are binned by the ratio (``--edges``), and each bin prints its runs, their
median iterations and the share within ``--within`` iterations: what a prior would need to get
the hybrid there in that many.

Usage:
    python benchmarks/hybrid_by_prior_gap.py RESULT [RESULT ...] [--edges 0.98,1,1.02,1.05,1.1]
        [--within 10] [--json bins.json]
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path
from typing import Any

import numpy as np
from sim2real_paired import load_run

from sbnc.io.files import write_json
from sbnc_cli.argtypes import positive_int
from sim2real.evaluate import iterations_to_sbpc_final


def runs_of(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Per run of one result: pi_LM / pi_SBPC, and the hybrid's iterations to pi_SBPC's final.

    Raises:
        ValueError: naming the file, if it is not a sim2real result with the hybrid's
            per-run curves.
    """
    run = load_run(path)
    if not {"pi_SBPC", "pi_SBPC+LM"} <= run.get("curves_all", {}).keys():
        raise ValueError(f"{path}: no per-run curves of pi_SBPC and pi_SBPC+LM (curves_all)")
    final = {k: np.asarray(v, float).reshape(-1) for k, v in run["final_all"].items()}
    ratio = final["pi_LM"] / final["pi_SBPC"]
    return ratio, iterations_to_sbpc_final(run["curves_all"], "pi_SBPC+LM")


def bins(
    ratio: np.ndarray, iterations: np.ndarray, edges: list[float], within: int
) -> list[dict[str, Any]]:
    """One row per ratio bin [lo, hi) that holds runs (the outer bins are open)."""
    bounds = [-np.inf, *edges, np.inf]
    rows = []
    for lo, hi in itertools.pairwise(bounds):
        inside = (ratio >= lo) & (ratio < hi)
        if inside.any():
            its = iterations[inside]
            rows.append(
                {
                    "low": None if np.isinf(lo) else lo,
                    "high": None if np.isinf(hi) else hi,
                    "runs": int(inside.sum()),
                    "median_iterations": float(np.median(its)),
                    "share_within": float((its <= within).mean()),
                }
            )
    return rows


def edge_list(text: str) -> list[float]:
    """Increasing comma-separated ratios."""
    try:
        edges = [float(v) for v in text.split(",")]
    except ValueError:
        edges = []
    if not edges or any(not np.isfinite(e) for e in edges) or edges != sorted(set(edges)):
        raise argparse.ArgumentTypeError(f"expected increasing numbers like 1,1.05, got {text!r}")
    return edges


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="+", type=Path, help="sim2real.json files (or .json.gz)")
    parser.add_argument("--edges", type=edge_list, default=[0.98, 1.0, 1.02, 1.05, 1.1])
    parser.add_argument(
        "--within", type=positive_int, default=10, help="iterations counted as quick"
    )
    parser.add_argument("--json", type=Path, help="also write the bins here (new file)")
    args = parser.parse_args(argv)
    if args.json is not None and args.json.exists():
        parser.exit(2, f"hybrid_by_prior_gap.py: {args.json} already exists\n")
    runs = {}
    for path in args.results:
        try:
            runs[path] = runs_of(path)
        except ValueError as error:
            parser.exit(2, f"hybrid_by_prior_gap.py: {error}\n")
    out = {}
    for path, (ratio, iterations) in runs.items():
        rows = bins(ratio, iterations, args.edges, args.within)
        out[str(path)] = {"median_iterations": float(np.median(iterations)), "bins": rows}
        print(f"{path.name}: {ratio.size} runs, the hybrid's median run {np.median(iterations):g}")
        print(f"| pi_LM / pi_SBPC | runs | median iterations | within {args.within} |")
        print("|---|---|---|---|")
        for row in rows:
            low = "" if row["low"] is None else f"{row['low']:g}"
            high = "" if row["high"] is None else f"{row['high']:g}"
            print(
                f"| [{low}, {high}) | {row['runs']} | {row['median_iterations']:g} | "
                f"{row['share_within']:.2f} |"
            )
    if args.json is not None:
        write_json(args.json, {"within": args.within, "results": out})
    return 0


if __name__ == "__main__":
    sys.exit(main())
