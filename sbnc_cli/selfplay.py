"""``sbnc selfplay``: train the learned prior pi_LM by self-play (eq. (11)-(13))."""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from sbnc_cli.backend import Shape
from sbnc_cli.command import Command, Outputs, Run

if TYPE_CHECKING:
    from learning.config import SelfPlayConfig

_OVERRIDES: dict[str, str] = {
    "task": "task",
    "planner": "planner",
    "iterations": "learning_iterations",
    "states": "states_per_iteration",
    "planner_iterations": "planner_iterations",
    "samples": "num_samples",
    "theta0": "noise_level",
    "batch_size": "batch_size",
    "eval_states": "eval_states",
    "epochs": "max_epochs",
    "seed": "seed",
    "backend": "backend",
    "aggregate": "aggregate",
    "ddp": "ddp",
}
"""Command-line option -> SelfPlayConfig field, for the options that override a preset."""


class SelfPlay(Command["SelfPlayConfig"]):
    """``sbnc selfplay``: the run folder holds checkpoints, datasets and logs."""

    name = "selfplay"
    description = (
        "Self-play (eq. (11)-(13)): plan N_D states drawn from rho with the planner "
        "warm-started from the current prior under f_sim, regress the prior onto the plans, "
        "evaluate on held-out states, checkpoint; repeat N_l times. Writes checkpoints "
        "(OUT/checkpoints: iter_NNN.pt, latest.pt, best.pt), datasets (OUT/datasets), "
        "TensorBoard logs (OUT/tb) and OUT/summary.json. Options left out take the preset's "
        "value."
    )

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        from learning.config import PRESETS
        from sbnc.backends import BACKEND_HELP, BACKEND_NAMES
        from sbnc.planners import PLANNER_NAMES
        from sbnc.tasks import TASK_NAMES
        from sbnc_cli.argtypes import (
            RANGE_HELP,
            SEED_HELP,
            add_range_flag,
            nonempty_path,
            positive_float32,
            positive_int,
            seed,
            torch_device,
        )

        parser.add_argument("--task", default="crane", choices=TASK_NAMES, help="task name (crane)")
        parser.add_argument(
            "--preset",
            default="quick",
            choices=tuple(PRESETS),
            help="quick: 2 CPU cores, < 10 min; robust: 2 CPU cores, ~15 min, a prior "
            "conditioned on the model over the wide ranges; paper: one GPU, N_D = 1024, N_l = 5",
        )
        parser.add_argument(
            "--out",
            type=nonempty_path,
            required=True,
            help="run folder, e.g. runs/crane (locked for the run: one writer at a time)",
        )
        parser.add_argument(
            "--resume",
            action="store_true",
            help="continue the run in --out from its latest checkpoint (starts fresh "
            "if it has none); the configuration must match, except --iterations",
        )
        parser.add_argument(
            "--iterations", type=positive_int, default=None, help="learning iterations N_l"
        )
        parser.add_argument(
            "--states",
            type=positive_int,
            default=None,
            help="states N_D planned per learning iteration",
        )
        parser.add_argument(
            "--planner-iterations",
            type=positive_int,
            default=None,
            help="SBPC iterations T per planned state",
        )
        parser.add_argument(
            "--planner", default=None, choices=PLANNER_NAMES, help="the planner pi_SBPC (sbnc)"
        )
        parser.add_argument("--samples", type=positive_int, default=None, help="planner samples N")
        parser.add_argument(
            "--theta0",
            type=positive_float32,
            default=None,
            help="the planner's initial noise level (its tuned value if omitted)",
        )
        parser.add_argument(
            "--batch-size", type=positive_int, default=None, help="states per jitted plan call"
        )
        parser.add_argument(
            "--eval-states",
            type=positive_int,
            default=None,
            help="held-out states of the evaluation",
        )
        parser.add_argument(
            "--epochs",
            type=positive_int,
            default=None,
            help="most training epochs per learning iteration",
        )
        parser.add_argument(
            "--aggregate",
            default=None,
            action=argparse.BooleanOptionalAction,
            help="train on every dataset so far (default) or on the newest only",
        )
        parser.add_argument(
            "--seed", type=seed, default=None, help=f"seed of every random stream, {SEED_HELP}"
        )
        parser.add_argument(
            "--randomize",
            action=argparse.BooleanOptionalAction,
            default=None,
            help="plan the self-play data under randomised f_sim, each state under its own "
            "draw from the ranges (--range), or under the nominal model (default: the "
            "preset's; quick and robust randomise, paper does not)",
        )
        parser.add_argument(
            "--conditioned",
            action=argparse.BooleanOptionalAction,
            default=None,
            help="give the prior the model's parameters as input, next to the state: each "
            "dataset state's own draw in training, the evaluated f_real in evaluation "
            "(needs --randomize; default: the preset's, on only in robust)",
        )
        add_range_flag(
            parser,
            "--range",
            "ranges",
            RANGE_HELP + " (the self-play data's f_sim, with --randomize; the robust preset "
            "starts from the wide ranges instead)",
        )
        add_range_flag(
            parser,
            "--ood-range",
            "ood_ranges",
            "the same, for the out-of-distribution evaluation's f_real (ood/* metrics; "
            "default wider than the published ranges)",
        )
        parser.add_argument(
            "--backend",
            default=None,
            choices=BACKEND_NAMES,
            help=BACKEND_HELP,
        )
        parser.add_argument(
            "--ddp",
            default=None,
            action=argparse.BooleanOptionalAction,
            help="train the prior with DDP over every GPU when several are visible "
            "(default) or on one device",
        )
        parser.add_argument(
            "--device",
            type=torch_device,
            default=None,
            help="torch device of the prior: cpu, cuda or cuda:N (default cuda if available, "
            "else cpu)",
        )
        parser.add_argument(
            "--json",
            dest="json_path",
            type=nonempty_path,
            default=None,
            help="also write the run summary (config, metrics per iteration) here",
        )

    def config(self, args: argparse.Namespace) -> SelfPlayConfig:
        from learning.config import preset
        from sbnc_cli.argtypes import with_ranges

        overrides: dict[str, Any] = {
            field: getattr(args, option)
            for option, field in _OVERRIDES.items()
            if getattr(args, option) is not None
        }
        config = preset(args.preset, **overrides)
        return replace(
            config,
            randomize=config.randomize if args.randomize is None else args.randomize,
            conditioned=config.conditioned if args.conditioned is None else args.conditioned,
            randomization=with_ranges(config.randomization, args.ranges),
            ood_randomization=with_ranges(config.ood_randomization, args.ood_ranges),
        )

    def outputs(self, args: argparse.Namespace, config: SelfPlayConfig) -> Outputs:
        return Outputs(files={"--json": args.json_path}, folder=("--out", args.out))

    def check(self, args: argparse.Namespace, config: SelfPlayConfig) -> None:
        from sbnc.infra.limits import FLOAT, Footprint, check_plan_size
        from sbnc.tasks import get_task

        check_device(args.device)
        task = get_task(config.task)
        planner = config.make_planner()
        steps = config.planner_iterations
        # A dataset row: the state, its model, the plan, its cost, its cost history; with
        # aggregation the last iteration trains on every dataset at once (and PyTorch holds
        # a copy).
        row = (task.state_dim + task.param_dim + task.num_knots * task.nu + 1 + steps) * FLOAT
        sets = config.learning_iterations if config.aggregate else 1
        states = max(config.states_per_iteration, config.eval_states)
        datasets = Footprint(
            2 * sets * states * row, f"{sets} datasets x {states} states x {row // FLOAT} floats"
        )
        request = (
            f"sbnc selfplay --task {config.task} --planner {config.planner} --batch-size "
            f"{config.batch_size} --planner-iterations {steps} --samples {planner.num_samples} "
            f"--states {config.states_per_iteration} --iterations {config.learning_iterations}"
        )
        check_plan_size(
            request,
            task,
            planner,
            config.batch_size,
            steps,
            extra=datasets,
            backend=config.backend,
        )

    def shape(self, config: SelfPlayConfig) -> Shape:
        return config.task, config.batch_size, config.make_planner()

    def execute(self, args: argparse.Namespace, config: SelfPlayConfig, run: Run) -> int:
        import learning.selfplay
        from sbnc.io.files import write_json
        from sbnc.io.provenance import device_description

        summary = learning.selfplay.run_selfplay(
            config, args.out, resume=args.resume, progress=True, device=args.device
        )
        wall = run.elapsed()
        first, last = summary["history"][0], summary["history"][-1]
        print(
            f"selfplay {config.task}: {len(summary['history']) - 1} learning iterations in "
            f"{args.out}; held-out prior cost {first['heldout/prior_cost']:.4g} -> "
            f"{last['heldout/prior_cost']:.4g}, iterations to threshold "
            f"{first['heldout/iterations_to_threshold']:.3g} -> "
            f"{last['heldout/iterations_to_threshold']:.3g}; best iteration "
            f"{summary['best_iteration']}; {wall:.1f} s"
        )
        if args.json_path:
            write_json(
                args.json_path,
                {
                    **summary,
                    "wall_s": wall,
                    "device": device_description(),
                    "preset": args.preset,
                    "out": str(args.out),
                },
            )
            print(f"wrote {args.json_path}")
        return 0


def check_device(device: str | None) -> None:
    """Refuse a CUDA device that this PyTorch build or machine does not have (one line)."""
    if device is None or device == "cpu":
        return
    import torch

    if not torch.cuda.is_available():
        build = f"CUDA {torch.version.cuda}" if torch.version.cuda else "a CPU-only build"
        raise ValueError(
            f"--device {device}: CUDA is not available (PyTorch {torch.__version__}, {build}); "
            "use --device cpu"
        )
    index = int(device.partition(":")[2] or 0)
    if index >= torch.cuda.device_count():
        raise ValueError(
            f"--device {device}: this machine has {torch.cuda.device_count()} CUDA device(s) "
            f"(cuda:0 ... cuda:{torch.cuda.device_count() - 1})"
        )


COMMAND = SelfPlay()
