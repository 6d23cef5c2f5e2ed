"""The memory estimate against measured peaks: it must cover a run's growth, with little waste."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from sbnc.infra.limits import plan_footprint
from sbnc.planners import make_planner
from sbnc.tasks import get_task

PEAK = """
import sys
import jax, jax.numpy as jnp
from sbnc.backends import get_backend
from sbnc.planners import make_planner
from sbnc.tasks import get_task

task_name, planner_name, backend, batch = sys.argv[1:5]
task, batch = get_task(task_name), int(batch)
s0 = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch, *a.shape)), task.initial_state())
keys = jax.random.split(jax.random.PRNGKey(0), batch)
result = make_planner(planner_name, task_name).plan(
    task, s0, None, iterations=2, backend=get_backend(backend), keys=keys
)
jax.block_until_ready(result.best_x)
# VmHWM, this program's own peak: ru_maxrss would keep the peak of the process it was
# forked from (the test runner, gigabytes late in a suite) across the exec.
with open("/proc/self/status") as status:
    print([int(line.split()[1]) * 1024 for line in status if line.startswith("VmHWM")][0])
"""


def peak_bytes(task: str, planner: str, backend: str, batch: int) -> int:
    """Peak resident memory of a fresh process that plans ``batch`` states."""
    # A clean environment: variables other tests set (XLA flags, thread counts) would
    # change what is measured.
    env = {k: v for k, v in os.environ.items() if k in ("PATH", "HOME", "PYTHONPATH", "TMPDIR")}
    out = subprocess.run(
        [sys.executable, "-c", PEAK, task, planner, backend, str(batch)],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
        check=True,
    )
    return int(out.stdout.split()[-1])


# MJX on the point mass: its crane program takes minutes to compile on a CPU.
@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads Linux's VmHWM")
# MJX's peak moves by some 20 MB between runs of one program (XLA's compile), more than its
# growth from 16 to 96 states: its large batch is big enough for the growth to stand out.
@pytest.mark.parametrize(
    ("backend", "task", "large"), [("c", "crane", 96), ("mjx", "point_mass", 1024)]
)
def test_the_estimate_covers_the_measured_growth_of_a_plan(backend, task, large):
    # The growth between two batch sizes cancels the process's fixed cost (the runtime,
    # the compiled program), leaving what the estimate models.
    planner, small = "mppi", 16
    measured = peak_bytes(task, planner, backend, large) - peak_bytes(task, planner, backend, small)
    model = get_task(task)
    p = make_planner(planner, task)

    def estimate(batch: int) -> int:
        return plan_footprint(model, p, batch, 2, backend).bytes

    estimated = estimate(large) - estimate(small)
    assert measured > 0
    assert estimated >= measured, (estimated, measured)
    if backend == "c":
        # On the C engine the estimate is calibrated, not only a bound: no more than 2x.
        assert estimated <= 2 * measured, (estimated, measured)


def test_the_c_engine_is_counted_as_the_larger_where_the_engine_is_unknown():
    task, planner = get_task("cube"), make_planner("sbnc", "cube")
    c = plan_footprint(task, planner, 8, 10)
    mjx = plan_footprint(task, planner, 8, 10, "mjx")
    assert c.bytes > mjx.bytes > 0
    for unknown in ("auto", "warp"):
        assert plan_footprint(task, planner, 8, 10, unknown).bytes == c.bytes
    assert plan_footprint(task, planner, 16, 10).bytes > c.bytes
