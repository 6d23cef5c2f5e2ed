"""Figures shared by the commands: cost-to-go curves with a band over runs."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sbnc.io.files import write_atomic

if TYPE_CHECKING:
    from matplotlib.axes import Axes

BAND_ALPHA = 0.12
"""Opacity of a band's tint: light enough that two or three overlapping bands stay apart."""
BAND_HATCHES = ("////", "\\\\\\\\", "....", "||||", "----", "++++")
"""Hatching of the first, second, ... band (each curve's own, so overlaps read as both)."""
TICK_MANTISSAS = (
    (1.0,),
    (1.0, 2.0, 5.0),
    (1.0, 1.5, 2.0, 3.0, 5.0, 7.0),
    (1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0),
)
"""Candidate log-axis tick mantissas, coarse to fine: the first that puts at least three
ticks inside the axis is used (1, 1.5, 2, 3 on a 1-3 range), labelled as plain numbers."""


def _readable_log_ticks(ax: Axes) -> None:
    """Plain-number ticks (0.8, 1, 1.5, 2, 3) on a log y axis instead of 9x10^-1.

    Cost curves span under a decade in most figures, where the default log locator
    leaves one labelled decade and labels minor ticks in scientific notation. Ticks are
    picked from :data:`TICK_MANTISSAS` per decade, coarse to fine, and labelled as plain
    numbers; a range too narrow for even the finest mantissas gets evenly spaced ticks.
    """
    from matplotlib.ticker import FixedLocator, FuncFormatter, MaxNLocator, NullFormatter

    lo, hi = ax.get_ylim()
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
        return
    decades = np.arange(np.floor(np.log10(lo)), np.ceil(np.log10(hi)) + 1)
    ticks: np.ndarray = np.array([])
    for mantissas in TICK_MANTISSAS:
        candidates = np.array([m * 10.0**d for d in decades for m in mantissas])
        inside = candidates[(candidates >= lo) & (candidates <= hi)]
        if len(inside) >= 3 or (mantissas == (1.0,) and len(inside) >= 2):
            ticks = inside
            break
    if len(ticks) < 3:
        ticks = MaxNLocator(nbins=4).tick_values(lo, hi)
        ticks = ticks[(ticks >= lo) & (ticks <= hi) & (ticks > 0)]
    ax.yaxis.set_major_locator(FixedLocator(ticks))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.6g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())


def plot_cost_curves(
    curves: Mapping[str, np.ndarray],
    path: str | Path,
    xlabel: str = "solver iteration",
    ylabel: str = "cost-to-go",
    title: str | None = None,
    band: str = "std",
    log_y: bool = False,
    finals: Mapping[str, np.ndarray] | None = None,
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
        log_y: logarithmic y axis (linear if no plotted value is positive and finite).
        finals: name -> (runs,) costs of the returned plans, re-simulated (what a table
            reports), drawn as a diamond with its std at the last iteration in the curve's
            colour; the curves themselves are the search's own costs.
    """
    # The object-oriented API draws without pyplot, so no global backend is chosen and no
    # figure is registered with a GUI manager.
    from matplotlib.colors import to_rgba
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    fig = Figure(figsize=(6.4, 4.0), dpi=120)
    ax = fig.subplots()
    drawn: list[np.ndarray] = []  # every plotted value, for the y axis's limits
    for i, (name, values) in enumerate(curves.items()):
        runs = np.atleast_2d(np.asarray(values, dtype=float))
        mean = runs.mean(axis=0)
        x = np.arange(1, runs.shape[1] + 1)
        (line,) = ax.plot(x, mean, label=name, lw=1.8, zorder=3)
        drawn.append(mean)
        if band != "none" and runs.shape[0] > 1:
            spread = runs.std(axis=0)
            if band == "ci95":
                spread = 1.96 * spread / np.sqrt(runs.shape[0])
            color = line.get_color()
            # Overlapping bands stay apart: each is a light tint with its own hatching
            # and its edges drawn in its line's colour, so where two overlap both edges
            # and both hatchings show instead of one blended block.
            ax.fill_between(
                x,
                mean - spread,
                mean + spread,
                facecolor=to_rgba(color, BAND_ALPHA),
                edgecolor=to_rgba(color, 0.45),
                hatch=BAND_HATCHES[i % len(BAND_HATCHES)],
                linewidth=0.0,
                zorder=1,
            )
            for edge in (mean - spread, mean + spread):
                ax.plot(x, edge, color=color, lw=0.8, alpha=0.8, zorder=2)
                drawn.append(edge)
        final = np.asarray(finals[name] if finals and name in finals else [], dtype=float)
        # A run that diverged has no finite mean to draw (the table shows it as inf).
        if final.size and np.isfinite(final).all():
            final = final.ravel()
            ax.errorbar(
                x[-1:],
                [final.mean()],
                yerr=[final.std()],
                fmt="D",
                color=line.get_color(),
                markeredgecolor="black",
                capsize=3,
                zorder=4,
            )
            drawn.append(np.array([final.mean() - final.std(), final.mean() + final.std()]))
    # Iterations are whole numbers: ticks at 1-2-5 steps (0, 20, ..., 100), never 2.5.
    ax.xaxis.set_major_locator(MaxNLocator(integer=True, steps=[1, 2, 5, 10]))
    # Says what the diamonds are without a legend entry per planner.
    ax.set_xlabel(f"{xlabel}   (◆ returned plan, re-simulated)" if finals else xlabel)
    ax.set_ylabel(ylabel)
    values = np.concatenate(drawn) if drawn else np.array([])
    values = values[np.isfinite(values)]
    if not values.size:  # every run diverged (inf costs): an empty axis, not an error
        ax.set_ylim(0.0, 1.0)
    elif log_y and (values > 0).any():  # a log axis needs a positive value to show
        ax.set_yscale("log")
        _readable_log_ticks(ax)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    if curves:
        ax.legend()
    fig.tight_layout()
    write_atomic(path, lambda f: fig.savefig(f, format="png"))
