"""Figures shared by the commands: cost-to-go curves with a band over runs."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from sbnc.io import write_atomic


def plot_cost_curves(
    curves: Mapping[str, np.ndarray],
    path: str | Path,
    xlabel: str = "solver iteration",
    ylabel: str = "cost-to-go",
    title: str | None = None,
    band: str = "std",
    log_y: bool = False,
) -> None:
    """Plot cost curves, one line per name, as the mean over runs with a band.

    Args:
        curves: name -> array (runs, T) of costs after each iteration (or (T,)).
        path: the PNG to write, atomically (parent folders are created).
        xlabel: x-axis label.
        ylabel: y-axis label.
        title: optional figure title.
        band: "std" for mean +- one standard deviation, "ci95" for a 95% interval of
            the mean (1.96 standard errors), "none" for lines only.
        log_y: logarithmic y axis.
    """
    # The object-oriented API draws without pyplot, so no global backend is chosen and no
    # figure is registered with a GUI manager.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0), dpi=120)
    ax = fig.subplots()
    for name, values in curves.items():
        runs = np.atleast_2d(np.asarray(values, dtype=float))
        mean = runs.mean(axis=0)
        x = np.arange(1, runs.shape[1] + 1)
        (line,) = ax.plot(x, mean, label=name, lw=1.8)
        if band != "none" and runs.shape[0] > 1:
            spread = runs.std(axis=0)
            if band == "ci95":
                spread = 1.96 * spread / np.sqrt(runs.shape[0])
            ax.fill_between(x, mean - spread, mean + spread, color=line.get_color(), alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if log_y:
        ax.set_yscale("log")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    write_atomic(path, lambda f: fig.savefig(f, format="png"))
