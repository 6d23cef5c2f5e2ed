"""Self-play throughput: planned states per second and training samples per second.

Two phases of one learning iteration, each timed after a warm-up call (median of repeats):

- dataset generation: B states drawn from rho, each planned for T iterations by the
  planner warm-started from a prior (chunks of ``--batch-size`` states, one jitted
  ``plan`` call per chunk, as ``sbnc selfplay`` does); reports planned states/s and
  simulation steps/s;
- training: ``--epochs`` epochs of the prior's regression on the planned pairs
  (replicated up to ``--train-samples``); reports training samples/s.

Example:
    python benchmarks/bench_selfplay.py --task crane --states 2048 --batch-size 512 --json b.json
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import numpy as np
import torch
from common import call_times, host_metadata

from learning.dataset import plan_states
from learning.prior import Prior
from learning.train import fit, make_optimizer
from sbnc.backends import BACKEND_NAMES, default_backend, get_backend
from sbnc.io.files import write_json
from sbnc.planners import PLANNER_NAMES, make_planner
from sbnc.tasks import TASK_NAMES, get_task
from sbnc_cli.argtypes import positive_int


def median_seconds(fn, repeats: int) -> float:
    """Median wall time of ``repeats`` calls of ``fn()`` (the caller warms it up first)."""
    return statistics.median(call_times(fn, repeats))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="crane", choices=TASK_NAMES)
    parser.add_argument("--planner", default="sbnc", choices=PLANNER_NAMES)
    parser.add_argument(
        "--states", type=positive_int, default=256, help="states B planned per timed call"
    )
    parser.add_argument(
        "--batch-size", type=positive_int, default=256, help="states per jitted plan call"
    )
    parser.add_argument(
        "--iterations", type=positive_int, default=100, help="planner iterations T per state"
    )
    parser.add_argument(
        "--samples",
        type=positive_int,
        default=None,
        help="planner samples N (the task's tuned value if omitted)",
    )
    parser.add_argument(
        "--backend",
        default=None,
        choices=BACKEND_NAMES,
        help="rollout backend (the planners' default if omitted)",
    )
    parser.add_argument(
        "--hidden",
        type=positive_int,
        nargs="+",
        default=[256, 256],
        help="hidden layer widths of the prior",
    )
    parser.add_argument(
        "--train-samples",
        type=positive_int,
        default=16384,
        help="training set size (planned pairs, replicated)",
    )
    parser.add_argument("--train-batch-size", type=positive_int, default=256)
    parser.add_argument("--epochs", type=positive_int, default=5, help="epochs per timed fit")
    parser.add_argument("--device", default=None, help="torch device (cuda if available)")
    parser.add_argument("--repeats", type=positive_int, default=3)
    parser.add_argument("--json", default=None, help="write the results and metadata here")
    args = parser.parse_args()

    task = get_task(args.task)
    overrides = {} if args.samples is None else {"num_samples": args.samples}
    planner = make_planner(args.planner, args.task, **overrides)
    backend = default_backend() if args.backend is None else get_backend(args.backend)
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    prior = Prior.zero(task, args.hidden, device=device)
    s0 = task.sample_initial_states(jax.random.PRNGKey(0), args.states)

    def generate(seed: int = 0):
        return plan_states(
            planner,
            task,
            prior,
            s0,
            jax.random.PRNGKey(seed),
            args.iterations,
            args.batch_size,
            backend=backend,
        )

    start = time.perf_counter()
    plans = generate()
    first_s = time.perf_counter() - start
    seeds = iter(range(1, args.repeats + 1))
    plan_s = median_seconds(lambda: generate(next(seeds)), args.repeats)
    steps = args.states * (planner.num_samples + 1) * task.horizon_steps * args.iterations

    reps = -(-args.train_samples // args.states)
    states = np.tile(np.asarray(task.state_vector(s0)), (reps, 1))[: args.train_samples]
    targets = np.tile(plans.best_x, (reps, 1, 1))[: args.train_samples]
    optimizer = make_optimizer(prior.net, 1e-3)

    def train():
        # patience > epochs: every timed fit runs all its epochs.
        fit(
            prior.net,
            optimizer,
            (states, targets),
            (states[:256], targets[:256]),
            torch.Generator().manual_seed(0),
            max_epochs=args.epochs,
            batch_size=args.train_batch_size,
            patience=args.epochs + 1,
        )
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    train()
    train_s = median_seconds(train, args.repeats)

    result = dict(
        task=args.task,
        planner=args.planner,
        backend=backend.name,
        states=args.states,
        batch_size=args.batch_size,
        iterations=args.iterations,
        samples=planner.num_samples,
        first_call_s=first_s,
        generate_s=plan_s,
        planned_states_per_s=args.states / plan_s,
        sim_steps_per_s=steps / plan_s,
        train_samples=args.train_samples,
        epochs=args.epochs,
        train_s=train_s,
        train_samples_per_s=args.train_samples * args.epochs / train_s,
        torch_device=str(device),
        torch=torch.__version__,
        repeats=args.repeats,
        **host_metadata(),
    )
    print(
        f"{args.planner} on {args.task} ({backend.name}, {result['device']}): "
        f"{args.states} states x {args.iterations} iterations x N={planner.num_samples} in "
        f"{plan_s:.2f} s = {result['planned_states_per_s']:.3g} planned states/s "
        f"({result['sim_steps_per_s']:.3g} sim steps/s; first call {first_s:.1f} s)"
    )
    print(
        f"training ({device}): {args.train_samples} samples x {args.epochs} epochs in "
        f"{train_s:.2f} s = {result['train_samples_per_s']:.3g} samples/s"
    )
    if args.json:
        write_json(args.json, result)


if __name__ == "__main__":
    main()
