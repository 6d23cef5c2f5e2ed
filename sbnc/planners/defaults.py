"""Per-task tuned planner settings: the one table every command reads.

:data:`TUNED` maps task -> planner -> :class:`Tuned`: the constructor arguments and where
they come from. All planners of a task share its N, so they are compared at equal
samples, horizon and iterations; ``noise_level`` is each planner's own noise parameter
(sigma, sigma0, MBD's first sigma, SBNC's theta0). What was measured to choose an entry
is in docs/results.md, under the experiment its source names.
"""

from __future__ import annotations

import warnings
from typing import Any, NamedTuple

from sbnc.planners.sbnc import KEEP_FIRST_ACTIONS, TUNED_SEARCH, TUNED_UCB_C, Search
from sbnc.planners.sbpc import mppi_weights
from sbnc.search.selection import UCB, FirstPlayUCB, best_values
from sbnc.tasks import TASK_NAMES


class Tuned(NamedTuple):
    """One planner's tuned constructor arguments on one task.

    Attributes:
        arguments: constructor fields and their values.
        source: where they come from (a publication, or the experiment that chose them).
    """

    arguments: dict[str, Any]
    source: str


PAPER_SEARCH = Search(UCB(c=TUNED_UCB_C))
"""``sbnc-paper``'s search: Alg. 1 as printed, with the tuned UCB constant."""

TUNED: dict[str, dict[str, Tuned]] = {
    "crane": {
        "mppi": Tuned(
            {"num_samples": 128, "noise_level": 0.05, "temperature": 0.1},
            "published crane PS sigma; lambda at the scale of the crane's cost differences "
            "between samples, chosen here; N = 128 nominal rollouts (the published PS uses "
            "8 x 32 randomised ones)",
        ),
        "dial": Tuned(
            {
                "num_samples": 128,
                "noise_level": 0.05,
                "temperature": 0.1,
                "beta1": 1.0,
                "beta2": 1.0,
            },
            "published DIAL beta1 = beta2 = 1 (legged MPC); sigma0 and lambda as crane MPPI",
        ),
        "mbd": Tuned(
            {"num_samples": 128, "noise_level": 0.05, "temperature": 0.1},
            "published MBD schedule and tau (the class defaults); first sigma as crane MPPI",
        ),
        "ps": Tuned({"num_samples": 128, "noise_level": 0.05}, "published crane PS sigma"),
        "sbnc": Tuned(
            {
                "num_samples": 128,
                "temperature": 0.1,
                "actions": KEEP_FIRST_ACTIONS,
                "anneal": 3.0,
                "search": TUNED_SEARCH,
            },
            "docs/results.md, SBNC ablation (crane, point mass): std_fpu_max_anneal_d2",
        ),
        "sbnc-paper": Tuned(
            {"num_samples": 128, "temperature": 0.1, "search": PAPER_SEARCH},
            "Alg. 1; lambda as crane MPPI; c from docs/results.md, the UCB constant (point mass)",
        ),
    },
    "cube": {
        "mppi": Tuned(
            {"num_samples": 128, "noise_level": 0.2, "temperature": 0.001},
            "published cube MPPI (N, sigma, lambda)",
        ),
        "dial": Tuned(
            {
                "num_samples": 128,
                "noise_level": 0.2,
                "temperature": 0.001,
                "beta1": 1.0,
                "beta2": 1.0,
            },
            "published DIAL beta1 = beta2 = 1 (legged MPC); sigma0 and lambda as cube MPPI",
        ),
        "mbd": Tuned(
            {"num_samples": 128, "noise_level": 0.2, "temperature": 0.1},
            "published MBD schedule and tau (the class defaults); first sigma as cube MPPI",
        ),
        "ps": Tuned({"num_samples": 128, "noise_level": 0.2}, "published cube PS sigma"),
        "sbnc": Tuned(
            {
                "num_samples": 128,
                "temperature": 0.001,
                "actions": KEEP_FIRST_ACTIONS,
                "anneal": 3.0,
                "search": Search(
                    FirstPlayUCB(c=TUNED_UCB_C, urgency=0.5, from_depth=2),
                    best_values,
                    mppi_weights,
                ),
            },
            "docs/results.md, SBNC ablation: fpu_max_anneal_d2 (MPPI's weights with the "
            "published lambda), urgency from Table I's cube grid (fpu05_max_anneal_d2)",
        ),
        "sbnc-paper": Tuned(
            {"num_samples": 128, "temperature": 0.001, "search": PAPER_SEARCH},
            "Alg. 1; lambda as cube MPPI; c from docs/results.md, the UCB constant (point mass)",
        ),
    },
    "cube_quarter": {
        "mppi": Tuned(
            {"num_samples": 128, "noise_level": 0.2, "temperature": 0.001}, "as the cube"
        ),
        "dial": Tuned(
            {
                "num_samples": 128,
                "noise_level": 0.2,
                "temperature": 0.001,
                "beta1": 1.0,
                "beta2": 1.0,
            },
            "as the cube",
        ),
        "mbd": Tuned({"num_samples": 128, "noise_level": 0.2, "temperature": 0.1}, "as the cube"),
        "ps": Tuned({"num_samples": 128, "noise_level": 0.2}, "as the cube"),
        "sbnc": Tuned(
            {
                "num_samples": 128,
                "temperature": 0.001,
                "actions": KEEP_FIRST_ACTIONS,
                "anneal": 3.0,
                "search": Search(
                    FirstPlayUCB(c=TUNED_UCB_C, urgency=0.2, from_depth=2),
                    best_values,
                    mppi_weights,
                ),
            },
            "docs/results.md, SBNC ablation: fpu_max_anneal_d2 (the cube's lambda)",
        ),
        "sbnc-paper": Tuned(
            {"num_samples": 128, "temperature": 0.001, "search": PAPER_SEARCH}, "as the cube"
        ),
    },
    "pendulum": {
        "mppi": Tuned(
            {"num_samples": 64, "noise_level": 0.3, "temperature": 0.1},
            "test task, chosen here: small N, the paper's nominal theta0 and lambda",
        ),
        "dial": Tuned({"num_samples": 64}, "test task, chosen here: small N"),
        "mbd": Tuned({"num_samples": 64}, "test task, chosen here: small N"),
        "ps": Tuned({"num_samples": 64}, "test task, chosen here: small N"),
        "sbnc": Tuned(
            {
                "num_samples": 64,
                "temperature": 0.1,
                "actions": KEEP_FIRST_ACTIONS,
                "anneal": 3.0,
                "search": TUNED_SEARCH,
            },
            "test task: the crane's and point mass's tuned SBNC",
        ),
        "sbnc-paper": Tuned(
            {"num_samples": 64, "temperature": 0.1, "search": PAPER_SEARCH},
            "test task: Alg. 1 with the point mass's UCB constant",
        ),
    },
    "point_mass": {
        "mppi": Tuned(
            {"num_samples": 64, "noise_level": 0.3, "temperature": 0.1},
            "Table I's trap task, chosen here: small N, the paper's nominal theta0 and lambda",
        ),
        "dial": Tuned({"num_samples": 64}, "Table I's trap task, chosen here: small N"),
        "mbd": Tuned({"num_samples": 64}, "Table I's trap task, chosen here: small N"),
        "ps": Tuned({"num_samples": 64}, "Table I's trap task, chosen here: small N"),
        "sbnc": Tuned(
            {
                "num_samples": 64,
                "temperature": 0.1,
                "actions": KEEP_FIRST_ACTIONS,
                "anneal": 3.0,
                "search": TUNED_SEARCH,
            },
            "docs/results.md, SBNC ablation (crane, point mass): std_fpu_max_anneal_d2",
        ),
        "sbnc-paper": Tuned(
            {"num_samples": 64, "temperature": 0.1, "search": PAPER_SEARCH},
            "Alg. 1; c from docs/results.md, the UCB constant (point mass, theta0 = 0.3/8)",
        ),
    },
}


def tuned_entry(task: str, planner: str) -> Tuned | None:
    """The tuned entry of ``planner`` on ``task``, or None (with a warning) if it has none.

    Raises:
        ValueError: for a task that is not registered (the message lists the known ones).
    """
    if task not in TASK_NAMES:
        raise ValueError(f"unknown task {task!r}; choose one of: {', '.join(TASK_NAMES)}")
    entry = TUNED.get(task, {}).get(planner)
    if entry is None:
        warnings.warn(
            f"no tuned settings for {planner} on {task}: {planner} uses its class defaults",
            stacklevel=3,
        )
    return entry


def tuned_settings(task: str, planner: str) -> dict[str, Any]:
    """The tuned constructor arguments of ``planner`` on ``task`` ({} if it has none)."""
    entry = tuned_entry(task, planner)
    return {} if entry is None else dict(entry.arguments)
