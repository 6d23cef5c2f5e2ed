"""Shared fixtures: tasks are built once per session (their MJX models are reused)."""

from __future__ import annotations

import pytest

from sbnc.tasks import get_task


@pytest.fixture(scope="session")
def pendulum():
    return get_task("pendulum")


@pytest.fixture(scope="session")
def point_mass():
    return get_task("point_mass")
