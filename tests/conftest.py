"""Shared fixtures: tasks are built once per session (their MJX models are reused)."""

from __future__ import annotations

import sys

import pytest

from sbnc.tasks import Task, get_task


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread() -> None:
    """Run PyTorch's CPU kernels on one thread, as the command line does.

    The library leaves the thread count to its caller; the test session is that caller.
    On a busy CPU, threads of the prior's small kernels wait on each other, and one thread
    fixes the summation order, so results do not depend on the machine's core count.
    Collection has imported every test module by now, so torch is loaded if any needs it.
    """
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


@pytest.fixture(scope="session")
def pendulum() -> Task:
    return get_task("pendulum")


@pytest.fixture(scope="session")
def point_mass() -> Task:
    return get_task("point_mass")


@pytest.fixture(scope="session")
def small() -> Task:
    """A short-horizon point mass: the tree tests need many steps, not a long horizon."""
    return get_task("point_mass", num_knots=5, steps_per_knot=4)
