"""``sbnc plan``: one plan (or an MPC episode) with one planner, optionally from a prior."""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from sbnc_cli.backend import Shape
from sbnc_cli.command import Command, Outputs, Run

if TYPE_CHECKING:
    from sbnc.backends import Backend
    from sbnc.planners import Planner
    from sbnc.tasks import Task


@dataclass(frozen=True)
class PlanSetup:
    """What ``sbnc plan`` runs: the task, the planner and the backend (None: ``auto``)."""

    task: Task
    planner: Planner
    backend: Backend | None


class Plan(Command[PlanSetup]):
    """``sbnc plan``: returns 1 if the final cost is non-finite."""

    name = "plan"
    description = (
        "Plan from the task's nominal initial state (planning mode, the paper's setting) or "
        "run closed-loop MPC, and report the cost-to-go after every iteration."
    )

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        from sbnc.backends import BACKEND_HELP, BACKEND_NAMES
        from sbnc.planners import PLANNER_NAMES
        from sbnc.tasks import TASK_NAMES
        from sbnc_cli.argtypes import (
            SEED_HELP,
            non_negative_float32,
            nonempty_path,
            positive_float32,
            positive_int,
            seed,
        )

        parser.add_argument("--task", default="crane", choices=TASK_NAMES, help="task name")
        parser.add_argument("--planner", default="mppi", choices=PLANNER_NAMES, help="planner name")
        parser.add_argument(
            "--iterations",
            type=positive_int,
            default=100,
            help="SBPC iterations (planning) or per replan (MPC); default 100",
        )
        parser.add_argument(
            "--theta0",
            type=positive_float32,
            default=None,
            help="initial noise level (the planner's tuned value if omitted)",
        )
        parser.add_argument(
            "--samples",
            type=positive_int,
            default=None,
            help="samples N per iteration (the task's tuned value if omitted)",
        )
        parser.add_argument("--seed", type=seed, default=0, help=f"PRNG seed, {SEED_HELP}")
        parser.add_argument(
            "--backend",
            choices=BACKEND_NAMES,
            default=None,
            help=BACKEND_HELP,
        )
        parser.add_argument(
            "--prior",
            type=nonempty_path,
            default=None,
            help="warm-start from a prior checkpoint, e.g. checkpoints/crane_prior.pt (a prior "
            "conditioned on the model reads the nominal model's parameters)",
        )
        parser.add_argument(
            "--mode",
            choices=("plan", "mpc"),
            default="plan",
            help="plan: open-loop from s0; mpc: replan every control step",
        )
        parser.add_argument(
            "--mpc-steps", type=positive_int, default=20, help="control steps of an MPC episode"
        )
        parser.add_argument(
            "--json",
            dest="json_path",
            type=nonempty_path,
            default=None,
            help="write results as JSON here",
        )
        parser.add_argument(
            "--plot", type=nonempty_path, default=None, help="write a cost-vs-iteration PNG here"
        )
        parser.add_argument(
            "--trace",
            type=nonempty_path,
            default=None,
            help="(sbnc) write the search trace JSON here",
        )
        parser.add_argument(
            "--plot-trace",
            type=nonempty_path,
            default=None,
            help="(sbnc) write the Fig. 4 trace PNG here",
        )
        parser.add_argument(
            "--first-play",
            type=non_negative_float32,
            default=None,
            metavar="R",
            help="(sbnc) first-play urgency R (0.2 measured best), untried actions "
            "keep-first: a deeper tree than Alg. 1's (docs/results.md)",
        )

    def config(self, args: argparse.Namespace) -> PlanSetup:
        from sbnc.backends import get_backend
        from sbnc.planners import make_planner
        from sbnc.tasks import get_task

        sbnc_only = args.trace or args.plot_trace or args.first_play is not None
        if sbnc_only and not args.planner.startswith("sbnc"):
            raise ValueError(
                "--trace/--plot-trace/--first-play need --planner sbnc or sbnc-paper, "
                f"not {args.planner}"
            )
        overrides: dict[str, Any] = {}
        if args.theta0 is not None:
            overrides["noise_level"] = args.theta0
        if args.samples is not None:
            overrides["num_samples"] = args.samples
        planner = make_planner(args.planner, args.task, **overrides)
        if args.first_play is not None:
            planner = planner.with_first_play(args.first_play)
        return PlanSetup(
            task=get_task(args.task),
            planner=planner,
            backend=get_backend(args.backend) if args.backend else None,
        )

    def outputs(self, args: argparse.Namespace, config: PlanSetup) -> Outputs:
        return Outputs(
            files={
                "--json": args.json_path,
                "--plot": args.plot,
                "--trace": args.trace,
                "--plot-trace": args.plot_trace,
            }
        )

    def check(self, args: argparse.Namespace, config: PlanSetup) -> None:
        from sbnc.infra.limits import check_plan_size

        mpc = args.mode == "mpc"
        request = (
            f"sbnc plan --task {args.task} --planner {args.planner} --iterations "
            f"{args.iterations} --samples {config.planner.num_samples}"
            + (f" --mpc-steps {args.mpc_steps}" if mpc else "")
        )
        check_plan_size(
            request,
            config.task,
            config.planner,
            1,
            args.iterations,
            mpc_steps=args.mpc_steps if mpc else 0,
            backend=args.backend,
        )

    def shape(self, config: PlanSetup) -> Shape:
        return config.task.name, 1, config.planner

    def execute(self, args: argparse.Namespace, config: PlanSetup, run: Run) -> int:
        import jax
        import numpy as np

        from sbnc.backends import get_backend
        from sbnc.io.files import write_json
        from sbnc.io.provenance import device_description

        task, planner, backend = config.task, config.planner, config.backend
        key = jax.random.PRNGKey(args.seed)
        x0 = None
        if args.prior:
            from learning import load_prior, warm_start

            prior = load_prior(args.prior, task)
            s0 = jax.tree.map(lambda a: a[None], task.initial_state())
            x0 = warm_start(prior, task, s0)[0]
        payload: dict[str, Any] = {
            "task": args.task,
            "planner": args.planner,
            "mode": args.mode,
            "iterations": args.iterations,
            "seed": args.seed,
            "prior": args.prior,
            "config": planner.config_dict(),
            "device": device_description(),
        }
        payload["backend"] = (backend or get_backend()).name
        start = time.perf_counter()
        if args.mode == "mpc":
            result = planner.mpc(
                task,
                key,
                steps=args.mpc_steps,
                iterations=args.iterations,
                x0=x0,
                backend=backend,
                progress=True,
            )
            payload.update(
                dynamics_evaluations=int(result.dynamics_evaluations),
                cost_history=np.asarray(result.plan_costs).tolist(),
                episode_cost=float(result.episode_cost),
                final_cost=float(result.episode_cost),
                controls=np.asarray(result.controls).tolist(),
            )
            history = np.asarray(result.plan_costs)
            xlabel = "control step"
        else:
            result = planner.plan(
                task,
                key=key,
                iterations=args.iterations,
                x0_batch=None if x0 is None else x0[None],
                backend=backend,
                progress=f"{args.planner} on {args.task}",
            )
            state = jax.tree.map(lambda a: a[0], result.final)
            history = np.asarray(result.cost_history[0])
            payload.update(
                dynamics_evaluations=int(state.evaluations),
                cost_history=history.tolist(),
                final_cost=float(result.cost[0]),
                search_cost=float(result.search_cost[0]),
                best_x=np.asarray(state.best_x).tolist(),
            )
            if args.trace or args.plot_trace:
                from sbnc.planners.trace import plot_search_trace, save_trace, search_trace

                trace = search_trace(state)
                if args.trace:
                    save_trace(trace, args.trace)
                if args.plot_trace:
                    plot_search_trace(trace, args.plot_trace)
            xlabel = "solver iteration"
        payload["wall_s"] = time.perf_counter() - start
        if args.mode == "mpc":
            reading = f"episode cost {payload['final_cost']:.4g} (closed loop)"
        else:
            reading = (
                f"final cost {payload['final_cost']:.4g} (the returned plan re-simulated; the "
                f"search's own {payload['search_cost']:.4g})"
            )
        print(
            f"{args.planner} on {args.task}: {reading} after {args.iterations} iterations, "
            f"{payload['dynamics_evaluations']} simulation steps, {payload['wall_s']:.1f} s"
        )
        if args.json_path:
            write_json(args.json_path, payload)
            print(f"wrote {args.json_path}")
        if args.plot:
            from sbnc.io.plotting import plot_cost_curves

            plot_cost_curves(
                {args.planner: history[None]},
                args.plot,
                xlabel=xlabel,
                title=f"{args.task}: {args.planner}",
            )
            print(f"wrote {args.plot}")
        if not np.isfinite(payload["final_cost"]):
            print(
                f"sbnc plan: error: the final cost is non-finite ({payload['final_cost']}): "
                f"{args.planner} found no finite-cost plan on {args.task}",
                file=sys.stderr,
            )
            return 1
        return 0


COMMAND = Plan()
