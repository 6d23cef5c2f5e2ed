"""``sbnc sim2real``: pi_LM, pi_SBPC and pi_SBPC+LM on domain-randomised dynamics (Fig. 6)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sbnc_cli.backend import Shape
from sbnc_cli.command import Command, Outputs, Run

if TYPE_CHECKING:
    from sim2real.evaluate import Sim2RealConfig

_FLAGS = (
    "checkpoint",
    "models",
    "states",
    "iterations",
    "samples",
    "planner",
    "mpc_steps",
    "mpc_iterations",
    "mpc_hybrid_start",
    "seed",
    "backend",
)
"""The flags that override the preset's field of the same name."""


class Sim2Real(Command["Sim2RealConfig"]):
    """``sbnc sim2real``: the open-loop results are written before the closed-loop stage."""

    name = "sim2real"
    description = (
        "Plan from held-out states under M domain-randomised models (f_real) with the "
        "learned prior alone, SBNC alone and SBNC warm-started from the prior; write "
        "fig6.png, sim2real.md/.csv/.json. A preset fills the defaults; flags override it."
    )

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        from sbnc.backends import BACKEND_HELP, BACKEND_NAMES
        from sbnc.planners import PLANNER_NAMES
        from sbnc_cli.argtypes import (
            RANGE_HELP,
            SEED_HELP,
            add_range_flag,
            non_negative_int,
            nonempty_path,
            positive_int,
            seed,
        )
        from sim2real.evaluate import HYBRID_STARTS, PRESETS

        parser.add_argument(
            "--preset",
            choices=tuple(PRESETS),
            default=None,
            help="quick: 2 CPU cores, < 10 min; paper: the GPU run",
        )
        parser.add_argument(
            "--checkpoint",
            type=nonempty_path,
            default=None,
            help="prior checkpoint (its task is used); a prior conditioned on the model reads "
            "each run's f_real parameters, as pi_SBPC plans with them",
        )
        parser.add_argument("--models", type=positive_int, default=None, help="M f_real models")
        parser.add_argument("--states", type=positive_int, default=None, help="S held-out states")
        parser.add_argument(
            "--iterations", type=positive_int, default=None, help="planner iterations"
        )
        parser.add_argument("--samples", type=positive_int, default=None, help="planner samples N")
        parser.add_argument(
            "--planner",
            choices=PLANNER_NAMES,
            default=None,
            help="the planner of pi_SBPC and pi_SBPC+LM, with the task's tuned settings "
            "(sbnc; sbnc-paper is Alg. 1 as printed)",
        )
        parser.add_argument(
            "--mpc-steps", type=non_negative_int, default=None, help="closed-loop steps (0: none)"
        )
        parser.add_argument(
            "--mpc-iterations",
            type=positive_int,
            default=None,
            help="planner iterations per closed-loop replan",
        )
        parser.add_argument(
            "--mpc-hybrid-start",
            choices=HYBRID_STARTS,
            default=None,
            help="where pi_SBPC+LM's closed loop warm-starts each replan: better (per run, "
            "the lower-cost of the prior's plan and its own shifted plan; the default) or "
            "prior (the prior's plan alone)",
        )
        parser.add_argument("--no-randomize", action="store_true", help="f_real = f_sim (a check)")
        add_range_flag(parser, "--range", "ranges", RANGE_HELP + " (f_real and the estimate noise)")
        parser.add_argument(
            "--state-noise",
            action="store_true",
            help="policies observe states with the task's estimate noise",
        )
        parser.add_argument(
            "--seed",
            type=seed,
            default=None,
            help=f"seed of f_real, the held-out states and the planners' keys, {SEED_HELP}",
        )
        parser.add_argument("--backend", choices=BACKEND_NAMES, default=None, help=BACKEND_HELP)
        parser.add_argument(
            "--out",
            type=nonempty_path,
            default="results/sim2real",
            help="output folder, locked for the run",
        )

    def config(self, args: argparse.Namespace) -> Sim2RealConfig:
        from sbnc_cli.argtypes import with_flags, with_ranges
        from sim2real.evaluate import PRESETS, Sim2RealConfig

        config = PRESETS[args.preset] if args.preset else Sim2RealConfig()
        config = with_flags(config, args, _FLAGS)
        config = replace(
            config,
            randomize=not args.no_randomize,
            state_noise=args.state_noise or config.state_noise,
            randomization=with_ranges(config.randomization, args.ranges),
        )
        checkpoint = Path(config.checkpoint)
        if checkpoint.is_dir():
            raise ValueError(f"checkpoint {config.checkpoint!r} is a folder, not a checkpoint file")
        if not checkpoint.is_file():
            raise ValueError(f"checkpoint {config.checkpoint!r} does not exist")
        return config

    def outputs(self, args: argparse.Namespace, config: Sim2RealConfig) -> Outputs:
        return Outputs(folder=("--out", Path(args.out)))

    def check(self, args: argparse.Namespace, config: Sim2RealConfig) -> None:
        from sbnc.infra.limits import FLOAT, PY_FLOAT, Footprint, check_plan_size
        from sbnc.tasks import get_task

        task_name = config.task_name()
        task = get_task(task_name)
        planner = config.make_planner(task_name)
        batch, steps = config.models * config.states, config.iterations
        request = (
            f"sbnc sim2real --models {config.models} --states {config.states} --iterations "
            f"{steps} --samples {planner.num_samples}"
        )
        # Three policies' cost curves, as arrays and as Python floats for the result files.
        curves = Footprint(
            3 * batch * steps * (FLOAT + PY_FLOAT), f"3 policies x {batch} runs x {steps} costs"
        )
        check_plan_size(request, task, planner, batch, steps, extra=curves, backend=config.backend)
        if config.mpc_steps:
            check_plan_size(
                f"{request} --mpc-steps {config.mpc_steps} "
                f"--mpc-iterations {config.mpc_iterations}",
                task,
                planner,
                batch,
                config.mpc_iterations,
                mpc_steps=config.mpc_steps,
                backend=config.backend,
            )

    def shape(self, config: Sim2RealConfig) -> Shape:
        task_name = config.task_name()
        return task_name, config.models * config.states, config.make_planner(task_name)

    def execute(self, args: argparse.Namespace, config: Sim2RealConfig, run: Run) -> int:
        from sim2real import evaluate

        out_dir = Path(args.out)

        def write(raw: dict[str, Any]) -> list[Path]:
            complete = bool(raw["closed_loop"]) or not config.mpc_steps
            meta = run.meta(wall_s=run.elapsed(), complete=complete)
            return evaluate.write_outputs(out_dir, raw, evaluate.summarise(raw), meta)

        def write_open_loop(raw: dict[str, Any]) -> None:
            # An interrupted closed-loop stage still leaves the open-loop figure and table.
            write(raw)
            if config.mpc_steps:
                # Progress, on stderr: the one "wrote" line (stdout) comes at the end.
                print(
                    f"sbnc sim2real: open loop done, closed loop next; its results so far are "
                    f"in {out_dir}",
                    file=sys.stderr,
                    flush=True,
                )

        written = write(evaluate.evaluate(config, progress=True, on_open_loop=write_open_loop))
        print((out_dir / "sim2real.md").read_text())
        print("wrote " + ", ".join(str(p) for p in written))
        return 0


COMMAND = Sim2Real()
