"""The suite's set-up: unoptimised XLA compiles, the ``default_xla`` mark, shared fixtures."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

# Most of this suite's time is XLA:CPU compiling small programs that then run briefly, and
# LLVM's optimisation passes are most of each compile, so the suite compiles without them
# unless XLA_FLAGS is already set (set before JAX makes its CPU client, which reads it).
# Tests of exact bits carry the ``default_xla`` mark and run in a child process under XLA's
# default optimisation, the one users get: at level 0 two programs of the same step can round
# differently, and the committed reference numbers were written at the default.
UNOPTIMISED = "--xla_backend_optimization_level=0"
DEFAULT_XLA_CHILD = "SBNC_TESTS_DEFAULT_XLA"
if DEFAULT_XLA_CHILD not in os.environ:
    os.environ.setdefault("XLA_FLAGS", UNOPTIMISED)

from sbnc.tasks import Task, get_task  # noqa: E402 - after XLA_FLAGS, on purpose


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "default_xla: run in a child process under XLA's default optimisation"
    )


def pytest_pyfunc_call(pyfuncitem: pytest.Function) -> bool | None:
    """Run a ``default_xla`` test in a child pytest without the suite's XLA_FLAGS."""
    if pyfuncitem.get_closest_marker("default_xla") is None or DEFAULT_XLA_CHILD in os.environ:
        return None
    env = dict(os.environ, **{DEFAULT_XLA_CHILD: "1"})
    if env.get("XLA_FLAGS") == UNOPTIMISED:
        del env["XLA_FLAGS"]
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "--timeout", "300", pyfuncitem.nodeid],
        cwd=pyfuncitem.config.rootpath,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    if done.returncode != 0 or "1 passed" not in done.stdout:
        flags = env.get("XLA_FLAGS", "")
        pytest.fail(f"in a child with XLA_FLAGS={flags!r}:\n{done.stdout[-4000:]}", pytrace=False)
    return True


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
