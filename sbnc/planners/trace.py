"""The SBNC search trace: the tree as JSON and the paper's Fig. 4 (iteration vs theta, psi).

A trace is plain Python data::

    {"nodes": [{"id", "parent", "action", "depth", "theta", "psi", "visits", "value",
                "cost"}, ...],
     "best_path": [node ids from the root to the lowest-cost node]}

``parent`` and ``action`` are -1 for the root; ``action`` indexes ``SBNC.actions``.
``value`` is the mean finite cost-to-go backed up through the node and ``cost`` the
node's own cost (see :class:`sbnc.planners.sbnc.SBNC`); either is None where no finite
number exists (e.g. the root's cost before the first expansion).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sbnc.io.files import finite_or_none, write_atomic, write_json
from sbnc.planners.state import PlannerState


def search_trace(state: PlannerState) -> dict[str, Any]:
    """The search trace of one (unbatched) final SBNC planner state.

    Args:
        state: an SBNC ``PlannerState``, e.g. ``jax.tree.map(lambda a: a[0], result.final)``
            for the first state of a batched ``PlanResult``.

    Returns:
        The trace dictionary described in the module docstring.
    """
    tree = state.aux.tree
    if np.ndim(tree.num_nodes) != 0:
        raise ValueError("search_trace takes one unbatched state; index the batch first")
    n = int(tree.num_nodes)
    parent, action, depth, visits, count = (
        np.asarray(a)[:n]
        for a in (tree.parent, tree.action, tree.depth, tree.visits, tree.value_count)
    )
    value_sum, cost = np.asarray(tree.value_sum)[:n], np.asarray(tree.cost)[:n]
    theta, psi = np.asarray(tree.data.theta)[:n], np.asarray(tree.data.psi)[:n]
    nodes = [
        {
            "id": i,
            "parent": int(parent[i]),
            "action": int(action[i]),
            "depth": int(depth[i]),
            "theta": float(theta[i]),
            "psi": float(psi[i]),
            "visits": int(visits[i]),
            "value": finite_or_none(value_sum[i] / count[i]) if count[i] > 0 else None,
            "cost": finite_or_none(cost[i]),
        }
        for i in range(n)
    ]
    # The lowest-cost node; np.argmin takes the first (shallowest-created) of ties.
    best = int(np.argmin(np.where(np.isfinite(cost), cost, np.inf)))
    path = [best]
    while parent[path[-1]] >= 0:
        path.append(int(parent[path[-1]]))
    return {"nodes": nodes, "best_path": path[::-1]}


def save_trace(trace: dict[str, Any], path: str | Path) -> None:
    """Write a trace as strict JSON, atomically (creating parent folders)."""
    write_json(path, trace)


def plot_search_trace(
    trace: dict[str, Any], path: str | Path, params: tuple[str, ...] = ("theta", "psi")
) -> None:
    """Draw Fig. 4: solver iteration (node depth) vs each noise parameter, log y axis.

    One row per parameter: on the left the best path, on the right every tree edge
    coloured by the child's visit count relative to the root's.

    Args:
        trace: a trace from :func:`search_trace` (or loaded from its JSON).
        path: the PNG to write, atomically (parent folders are created).
        params: which parameters to draw, any of ``"theta"`` and ``"psi"``.
    """
    # The object-oriented API draws without pyplot: no global backend, no figure manager.
    import matplotlib
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    labels = {"theta": r"$\theta$", "psi": r"$\psi$"}
    if not params or any(p not in labels for p in params):
        raise ValueError(f"params must be a non-empty subset of {tuple(labels)}, got {params!r}")
    nodes = trace["nodes"]
    depth = np.array([node["depth"] for node in nodes])
    visits = np.array([node["visits"] for node in nodes], dtype=float)
    parent = np.array([node["parent"] for node in nodes])
    children = np.flatnonzero(parent >= 0)
    # Draw rarely visited edges first so the well-visited ones stay on top.
    children = children[np.argsort(visits[children], kind="stable")]
    relative = visits / max(visits[0], 1.0)
    best = np.array(trace["best_path"])
    norm = Normalize(0.0, 1.0)
    cmap = matplotlib.colormaps["viridis"]

    fig = Figure(figsize=(10, 3.6 * len(params)))
    axes = fig.subplots(len(params), 2, squeeze=False, sharex=True)
    for row, param in zip(axes, params, strict=True):
        values = np.array([node[param] for node in nodes])
        left, right = row
        left.plot(depth[best], values[best], "o-", color="C3")
        left.set_title(f"best path: {labels[param]}")
        segments = [
            [(depth[parent[c]], values[parent[c]]), (depth[c], values[c])] for c in children
        ]
        right.add_collection(
            LineCollection(segments, colors=cmap(norm(relative[children])), linewidths=1.5)
        )
        right.scatter(depth, values, c=relative, cmap=cmap, norm=norm, s=10, zorder=3)
        right.set_title(f"search tree: {labels[param]}")
        fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=right, label="relative visit count")
        for ax in row:
            ax.set_yscale("log")
            ax.set_ylabel(labels[param])
            ax.grid(True, which="both", alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("solver iteration (node depth)")
    fig.tight_layout()
    write_atomic(path, lambda f: fig.savefig(f, format="png", dpi=120))
