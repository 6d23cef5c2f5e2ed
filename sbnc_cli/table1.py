"""``sbnc table1``: Experiment 1, every planner under a theta0 sweep (Table I, Fig. 3, 4)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from sbnc_cli.backend import Shape
from sbnc_cli.command import Command, Outputs, Run

if TYPE_CHECKING:
    from sbnc.experiments.table1 import Table1Config


class Table1(Command["Table1Config"]):
    """``sbnc table1``: returns 1 if every run of some planner ended with a non-finite cost."""

    name = "table1"
    description = (
        "Plan with every planner from the same initial state under a theta0 sweep and write "
        "table1.md/.csv, fig3.png, fig4_theta.png, fig4_psi.png and results.json. A preset "
        "fills the defaults; flags override it."
    )

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        from sbnc.backends import BACKEND_HELP, BACKEND_NAMES
        from sbnc.experiments.table1 import PARTIAL, PARTIAL_STATE, PRESETS, SNAPSHOT_EVERY
        from sbnc.planners import PLANNER_NAMES
        from sbnc.tasks import TASK_NAMES
        from sbnc_cli.argtypes import nonempty_path, positive_float32, positive_int

        parser.add_argument(
            "--preset",
            choices=tuple(PRESETS),
            default=None,
            help="quick: crane, 2 CPU cores, < 10 min; paper: the full sweep (GPU)",
        )
        parser.add_argument("--task", choices=TASK_NAMES, default=None)
        parser.add_argument(
            "--thetas",
            nargs="+",
            type=positive_float32,
            default=None,
            help="theta0 sweep (float32 > 0; a repeated value runs once, with a note on stderr)",
        )
        parser.add_argument("--seeds", type=positive_int, default=None, help="seeds per theta0")
        parser.add_argument("--iterations", type=positive_int, default=None, help="SBPC iterations")
        parser.add_argument("--samples", type=positive_int, default=None, help="samples N")
        parser.add_argument("--planners", nargs="+", choices=PLANNER_NAMES, default=None)
        parser.add_argument("--backend", choices=BACKEND_NAMES, default=None, help=BACKEND_HELP)
        parser.add_argument(
            "--out",
            type=nonempty_path,
            default=None,
            help="output folder (default results/table1-TASK), locked for the run",
        )
        parser.add_argument(
            "--resume",
            action="store_true",
            help=f"keep the planners already finished in --out's {PARTIAL} (written after each "
            f"planner), and go on with the one cut midway from its {PARTIAL_STATE}; a file "
            "that was written for another configuration, or is damaged, is refused before "
            "the sweep",
        )
        parser.add_argument(
            "--snapshot-every",
            type=positive_int,
            default=SNAPSHOT_EVERY,
            help=f"SBPC iterations between two writes of the planner in progress to "
            f"{PARTIAL_STATE} (default {SNAPSHOT_EVERY}); the results do not depend on it",
        )

    def config(self, args: argparse.Namespace) -> Table1Config:
        import numpy as np

        from sbnc.experiments.table1 import PRESETS, Table1Config
        from sbnc_cli.argtypes import with_flags

        config = PRESETS[args.preset] if args.preset else Table1Config()
        config = with_flags(config, args, ("task", "seeds", "iterations", "samples", "backend"))
        if args.thetas is not None:
            # theta0 values equal in float32 (what the planners use) would run twice.
            unique: dict[float, float] = {}
            for theta in args.thetas:
                unique.setdefault(float(np.float32(theta)), theta)
            merged = list(unique.values())
            if len(merged) < len(args.thetas):
                dropped = len(args.thetas) - len(merged)
                print(
                    f"sbnc table1: note: merged {dropped} repeated --thetas value(s); running "
                    + " ".join(f"{t:g}" for t in merged),
                    file=sys.stderr,
                )
            config = replace(config, thetas=tuple(merged))
        if args.planners is not None:
            config = replace(config, planners=tuple(dict.fromkeys(args.planners)))
        return config

    def outputs(self, args: argparse.Namespace, config: Table1Config) -> Outputs:
        from sbnc.experiments.table1 import PARTIAL, PARTIAL_STATE, RESULT_FILES

        out_dir = _out_dir(args, config)
        # Every file the run will write, so that one it cannot (a folder in its place, a
        # full disk) is found before the sweep, not after it.
        names = (*RESULT_FILES, PARTIAL, PARTIAL_STATE)
        files = {f"--out's {name}": out_dir / name for name in names}
        return Outputs(files=files, folder=("--out", out_dir))

    def check(self, args: argparse.Namespace, config: Table1Config) -> None:
        from sbnc.infra.limits import PY_FLOAT, Footprint, check_plan_size
        from sbnc.tasks import get_task

        task = get_task(config.task)
        batch, steps = len(config.thetas) * config.seeds, config.iterations
        # Every planner's cost histories stay in memory as Python floats for results.json.
        results = Footprint(
            len(config.planners) * batch * steps * PY_FLOAT,
            f"{len(config.planners)} planners x {batch} runs x {steps} costs as Python floats",
        )
        for name in config.planners:
            planner = config.make_planner(name)
            request = (
                f"sbnc table1 --task {config.task} --planners {name} --thetas "
                f"({len(config.thetas)} values) --seeds {config.seeds} --iterations {steps} "
                f"--samples {planner.num_samples}"
            )
            check_plan_size(
                request, task, planner, batch, steps, extra=results, backend=config.backend
            )

    def shape(self, config: Table1Config) -> Shape:
        batch = len(config.thetas) * config.seeds
        return config.task, batch, config.make_planner(config.planners[0])

    def execute(self, args: argparse.Namespace, config: Table1Config, run: Run) -> int:
        import numpy as np

        from sbnc.experiments import table1

        out_dir = _out_dir(args, config)
        partial, state = out_dir / table1.PARTIAL, out_dir / table1.PARTIAL_STATE
        done = table1.read_partial(partial, config) if args.resume else None
        started = table1.read_partial_state(state, config, done) if args.resume else None

        def finished(sofar: dict) -> None:
            table1.write_partial(partial, config, sofar)
            # Its planner is in partial.json now; the next one writes its own.
            state.unlink(missing_ok=True)

        raw = table1.run_sweep(
            config,
            done=done,
            on_planner=finished,
            snapshot_every=args.snapshot_every,
            on_snapshot=lambda progress: table1.write_partial_state(state, config, progress),
            started=started,
            progress=True,
        )
        meta = run.meta(seeds=list(range(config.seeds)), total_wall_s=run.elapsed())
        rows = table1.summarise(raw, list(config.thetas))
        written = table1.write_outputs(out_dir, config, raw, rows, meta)
        partial.unlink(missing_ok=True)
        state.unlink(missing_ok=True)
        print((out_dir / "table1.md").read_text())
        print("wrote " + ", ".join(str(p) for p in written))
        failed = [
            table1.column(name)
            for name, finals in raw["final"].items()
            if not np.isfinite(np.asarray(finals, dtype=float)).any()
        ]
        if failed:
            print(
                f"sbnc table1: error: every run of {', '.join(failed)} ended with a non-finite "
                "cost (see results.json)",
                file=sys.stderr,
            )
            return 1
        return 0


def _out_dir(args: argparse.Namespace, config: Table1Config) -> Path:
    return Path(args.out or f"results/table1-{config.task}")


COMMAND = Table1()
