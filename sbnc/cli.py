"""The ``sbnc`` command line: ``sbnc plan`` and the experiment subcommands."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

# MJX prints a notice when its optional Warp backend is missing; it is not ours to show.
with contextlib.redirect_stdout(io.StringIO()):
    import mujoco.mjx  # noqa: F401

from sbnc.backends import BACKEND_NAMES
from sbnc.planners import PLANNER_NAMES
from sbnc.provenance import device_description
from sbnc.tasks import TASK_NAMES


class OneLineErrorParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (exit code 2), no usage dump."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _finite_float(text: str, minimum: float, strict: bool) -> float:
    """A finite float above ``minimum`` (or at it unless ``strict``); NaN and inf fail."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and (value > minimum or (not strict and value == minimum))):
        bound = f"{'>' if strict else '>='} {minimum:g}"
        raise argparse.ArgumentTypeError(f"must be a finite number {bound}, got {text}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite float > 0 (rejects NaN and inf)."""
    return _finite_float(text, 0.0, strict=True)


def non_negative_float(text: str) -> float:
    """argparse type: a finite float >= 0 (rejects NaN and inf)."""
    return _finite_float(text, 0.0, strict=False)


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


def with_flags(config: Any, args: argparse.Namespace, fields: tuple[str, ...]) -> Any:
    """A frozen dataclass ``config`` with each of ``fields`` set from ``args`` where given.

    A flag left at None keeps the preset's (or the class default's) value.
    """
    changes = {f: getattr(args, f) for f in fields if getattr(args, f) is not None}
    return dataclasses.replace(config, **changes)


def configure_jax() -> None:
    """Process-wide JAX settings for command-line runs (never done at import).

    On an accelerator a persistent compilation cache lets a second run of the same
    command skip the XLA compile (tens of seconds for the contact-rich MJX models). On
    the CPU it stays off: XLA:CPU logs machine-feature errors on every cache hit, and
    the C rollout backend compiles little.
    """
    import jax

    if jax.default_backend() == "cpu":
        return
    cache = Path.home() / ".cache" / "sbnc" / "jax"
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def write_json(path: str | Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` as indented JSON, creating parent folders."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2) + "\n")


# ---------------------------------------------------------------------------
# sbnc plan
# ---------------------------------------------------------------------------


def add_plan_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help="plan from one initial state with one planner",
        description="Plan from the task's nominal initial state (planning mode, the paper's "
        "setting) or run closed-loop MPC, and report the cost-to-go after every iteration.",
    )
    p.add_argument("--task", default="crane", choices=TASK_NAMES, help="task name")
    p.add_argument("--planner", default="mppi", choices=PLANNER_NAMES, help="planner name")
    p.add_argument("--iterations", type=positive_int, default=100,
                   help="SBPC iterations (planning) or per replan (MPC); default 100")
    p.add_argument("--theta0", type=positive_float, default=None,
                   help="initial noise level (the planner's tuned value if omitted)")
    p.add_argument("--samples", type=positive_int, default=None,
                   help="samples N per iteration (the task's tuned value if omitted)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed")
    p.add_argument("--backend", choices=BACKEND_NAMES, default=None,
                   help="rollout engine (default auto: MJX with a GPU, MuJoCo's C engine without)")
    p.add_argument("--prior", default=None,
                   help="warm-start from a prior checkpoint, e.g. checkpoints/crane_prior.pt")
    p.add_argument("--mode", choices=("plan", "mpc"), default="plan",
                   help="plan: open-loop from s0; mpc: replan every control step")
    p.add_argument("--mpc-steps", type=positive_int, default=20,
                   help="control steps of an MPC episode")
    p.add_argument("--json", dest="json_path", default=None, help="write results as JSON here")
    p.add_argument("--plot", default=None, help="write a cost-vs-iteration PNG here")
    p.add_argument("--trace", default=None, help="(sbnc) write the search trace JSON here")
    p.add_argument("--plot-trace", default=None, help="(sbnc) write the Fig. 4 trace PNG here")
    p.add_argument("--first-play", type=non_negative_float, default=None, metavar="R",
                   help="(sbnc) first-play urgency R (0.2 measured best), untried actions "
                   "keep-first: a deeper tree than Alg. 1's (docs/results.md)")
    p.set_defaults(func=run_plan)


def run_plan(args: argparse.Namespace) -> int:
    import jax
    import numpy as np
    from tqdm.auto import trange

    from sbnc.backends import get_backend
    from sbnc.planners import make_planner
    from sbnc.tasks import get_task

    if (args.trace or args.plot_trace or args.first_play is not None) and (
            args.planner != "sbnc"):
        print("sbnc plan: --trace/--plot-trace/--first-play need --planner sbnc",
              file=sys.stderr)
        return 2
    task = get_task(args.task)
    backend = get_backend(args.backend) if args.backend else None
    overrides: dict[str, Any] = {}
    if args.theta0 is not None:
        overrides["noise_level"] = args.theta0
    if args.samples is not None:
        overrides["num_samples"] = args.samples
    if args.first_play is not None:
        from sbnc.planners.sbnc import KEEP_FIRST_ACTIONS

        overrides.update(first_play=args.first_play, actions=KEEP_FIRST_ACTIONS)
    planner = make_planner(args.planner, args.task, **overrides).with_budget(args.iterations)
    key = jax.random.PRNGKey(args.seed)
    x0 = None
    if args.prior:
        from learning import load_prior

        prior = load_prior(args.prior, task)
        x0 = prior(task.state_vector(task.initial_state())[None])[0]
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
    payload["backend"] = planner.init(task, backend=backend).backend.name
    start = time.perf_counter()
    if args.mode == "mpc":
        result = planner.mpc(task, key=key, steps=args.mpc_steps, iterations=args.iterations,
                             x0=x0, backend=backend, progress=True)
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
        # The same computation as Planner.plan for one state (key split the same way),
        # stepped from Python so the bar can follow each iteration.
        state = planner.init(task, x0, jax.random.split(key, 1)[0], backend=backend)
        step = jax.jit(planner.step)
        history = np.empty(args.iterations)
        for i in trange(args.iterations, desc=f"{args.planner} on {args.task}"):
            state = step(state)
            history[i] = float(state.best_cost)
        payload.update(
            dynamics_evaluations=int(state.evaluations),
            cost_history=history.tolist(),
            final_cost=float(state.best_cost),
            best_x=np.asarray(state.best_x).tolist(),
        )
        if args.trace or args.plot_trace:
            from sbnc.trace import plot_search_trace, save_trace, search_trace

            trace = search_trace(state)
            if args.trace:
                save_trace(trace, args.trace)
            if args.plot_trace:
                plot_search_trace(trace, args.plot_trace)
        xlabel = "solver iteration"
    payload["wall_s"] = time.perf_counter() - start
    print(f"{args.planner} on {args.task}: final cost {payload['final_cost']:.4g} after "
          f"{args.iterations} iterations, {payload['dynamics_evaluations']} simulation steps, "
          f"{payload['wall_s']:.1f} s")
    if args.json_path:
        write_json(args.json_path, payload)
        print(f"wrote {args.json_path}")
    if args.plot:
        from sbnc.plotting import plot_cost_curves

        plot_cost_curves({args.planner: history[None]}, args.plot, xlabel=xlabel,
                         title=f"{args.task}: {args.planner}")
        print(f"wrote {args.plot}")
    return 0


# ---------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    """The ``sbnc`` parser with every subcommand."""
    from learning.cli import add_selfplay_parser
    from sbnc.experiments.table1 import add_table1_parser
    from sim2real.evaluate import add_sim2real_parser

    parser = OneLineErrorParser(
        prog="sbnc",
        description="Sampling-based predictive control with search-based noise control.",
    )
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=OneLineErrorParser
    )
    add_plan_parser(sub)
    add_table1_parser(sub)
    add_selfplay_parser(sub)
    add_sim2real_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``sbnc`` command; returns the exit code (2 for bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_jax()
    try:
        return args.func(args)
    except ValueError as err:
        # Bad input found past argparse (e.g. a checkpoint for another task): one line.
        print(f"sbnc {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
