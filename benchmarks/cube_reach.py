"""Is the cube's goal reachable in one plan? Plan long and report where the cube ends.

Plans the cube task from its nominal start with a large budget and reports, for the best
plan of each seed: the cost-to-go, the turn still needed at the end of the horizon
(degrees), the largest horizontal distance of the cube from the grasp site over the
horizon and the cube's height change (whether it stayed in the grasp).

Example:
    python benchmarks/cube_reach.py --task cube --planner sbnc --iterations 300 --samples 256 \\
        --seeds 4 --json cube_reach.json
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from common import host_metadata

from sbnc.backends import get_backend
from sbnc.io.files import write_json
from sbnc.planners import PLANNER_NAMES, make_planner
from sbnc.tasks import get_task
from sbnc_cli.argtypes import positive_int


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="cube", choices=("cube", "cube_quarter"))
    parser.add_argument("--planner", default="sbnc", choices=PLANNER_NAMES)
    parser.add_argument("--iterations", type=positive_int, default=300)
    parser.add_argument("--samples", type=positive_int, default=256)
    parser.add_argument("--seeds", type=positive_int, default=4)
    parser.add_argument("--backend", default="auto")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    task = get_task(args.task)
    backend = get_backend(args.backend)
    planner = make_planner(args.planner, args.task, num_samples=args.samples)
    s0 = jax.tree.map(lambda a: jnp.broadcast_to(a, (args.seeds, *a.shape)), task.initial_state())
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(args.seeds))
    start = time.perf_counter()
    result = planner.plan(task, s0, iterations=args.iterations, backend=backend, keys=keys)
    wall = time.perf_counter() - start

    def readings(s, plan):
        traj = backend.rollout(task, task.nominal_params(), s, task.knots_to_controls(plan)[None])
        qpos = traj.qpos[0]
        turn = jnp.linalg.norm(task.orientation_error(qpos[-1]))
        xy = jnp.linalg.norm(task.cube_position(qpos)[:, :2] - task.grasp_pos[:2], axis=-1)
        dz = task.cube_position(qpos[-1])[2] - task.cube_position(s.qpos)[2]
        return jnp.rad2deg(turn), jnp.max(xy), dz

    turn, xy, dz = jax.jit(jax.vmap(readings))(s0, result.best_x)
    start_turn = float(np.rad2deg(np.linalg.norm(task.orientation_error(task.home_qpos))))
    rows = [
        dict(
            seed=i,
            cost=float(result.cost[i]),
            final_turn_deg=float(turn[i]),
            max_xy_from_grasp_m=float(xy[i]),
            height_change_m=float(dz[i]),
        )
        for i in range(args.seeds)
    ]
    print(
        f"{args.task}, {args.planner}, {args.iterations} iterations x {args.samples} samples, "
        f"start {start_turn:.0f} deg from the goal, {wall:.0f} s"
    )
    for r in rows:
        print(
            f"seed {r['seed']}: cost {r['cost']:.3f}, turn left {r['final_turn_deg']:.1f} deg, "
            f"max xy from grasp {100 * r['max_xy_from_grasp_m']:.2f} cm, height change "
            f"{100 * r['height_change_m']:.2f} cm"
        )
    if args.json:
        write_json(
            args.json,
            dict(
                host_metadata(), args=vars(args), start_turn_deg=start_turn, rows=rows, wall_s=wall
            ),
        )


if __name__ == "__main__":
    main()
