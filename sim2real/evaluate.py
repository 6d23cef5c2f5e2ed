"""Sim-to-real evaluation (Fig. 6): pi_LM vs pi_SBPC vs pi_SBPC+LM on f_real.

f_sim is the nominal model; f_real is a seeded set of M models drawn with the task's
domain randomisation. The prior was trained under f_sim (nominal or randomised). Each
policy is run from held-out initial states under every f_real model (a batch of M x S
runs):

- pi_LM: the prior's sequence, rolled out open loop on f_real (a flat curve); a prior
  conditioned on the model reads the run's f_real parameters, the same system
  identification pi_SBPC plans with;
- pi_SBPC: SBNC from the nominal (zero-prior) plan, its rollouts on f_real (the paper
  assumes runtime system identification);
- pi_SBPC+LM: SBNC warm-started from the prior, its rollouts on f_real.

The closed-loop (MPC) version replans every control step on f_real with a small budget
and applies the first knot; pi_LM then acts as a feedback policy (its plan's first
knot), pi_SBPC warm-starts from its shifted plan and pi_SBPC+LM, per run, from the
lower-cost of the prior's plan and its own shifted plan (or from the prior's alone).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import jax

    from sbnc.planners import Planner
    from sbnc.tasks import ModelParams, Task

from sbnc.tasks.crane import PUBLISHED_RANDOMIZATION, CraneRandomization

POLICIES = ("pi_LM", "pi_SBPC", "pi_SBPC+LM")

HYBRID_STARTS = ("prior", "better")
"""Where pi_SBPC+LM's closed loop warm-starts each replan (``mpc_hybrid_start``)."""


@dataclass(frozen=True)
class Sim2RealConfig:
    """One evaluation (presets fill it; flags override).

    Attributes:
        checkpoint: the prior's checkpoint (its task is the evaluation's task).
        models: M, f_real draws.
        states: S, held-out initial states from rho.
        iterations: planner iterations of the open-loop (planning) evaluation.
        samples: N of the planner (None: the task's tuned value).
        planner: pi_SBPC's planner, with the task's tuned settings: ``"sbnc"`` (the tuned
            SBNC) or any other name of :data:`sbnc.planners.PLANNER_NAMES`, e.g.
            ``"sbnc-paper"`` for Alg. 1 as printed.
        randomize: draw f_real with the task's randomisation; False makes f_real = f_sim.
        state_noise: add the task's state-estimate noise to what the policies observe.
        randomization: the crane's ranges of f_real and its estimate noise's std (the
            published ones by default, whose damping range scales a joint damping of 1e-4
            and so changes nearly nothing); the other tasks' randomisations are fixed.
        mpc_steps: control steps of a closed-loop episode (0 skips closed loop).
        mpc_iterations: SBNC iterations per replan in closed loop.
        mpc_hybrid_start: where pi_SBPC+LM's closed loop warm-starts each replan:
            ``"better"`` (the default), per run, the lower-cost of the prior's plan for the
            state reached and the hybrid's own shifted plan, both rolled out on the
            planner's model from the observed state (two rollouts more per run and step,
            not counted in its evaluations); ``"prior"``, the prior's plan alone, as the
            open loop starts.
        seed: seeds f_real, the held-out states and the planners' keys.
        backend: rollout backend name.
    """

    checkpoint: str = "checkpoints/crane_prior.pt"
    models: int = 16
    states: int = 16
    iterations: int = 100
    samples: int | None = None
    planner: str = "sbnc"
    randomize: bool = True
    state_noise: bool = False
    randomization: CraneRandomization = PUBLISHED_RANDOMIZATION
    mpc_steps: int = 20
    mpc_iterations: int = 5
    mpc_hybrid_start: str = "better"
    seed: int = 1000
    backend: str = "auto"

    def __post_init__(self) -> None:
        if self.mpc_hybrid_start not in HYBRID_STARTS:
            raise ValueError(
                f"mpc_hybrid_start must be one of {', '.join(HYBRID_STARTS)}, "
                f"got {self.mpc_hybrid_start!r}"
            )

    def task_name(self) -> str:
        """The evaluation's task: the one the checkpoint's prior was trained on."""
        from learning import read_checkpoint

        return read_checkpoint(self.checkpoint)["task"]

    def make_planner(self, task: str) -> Planner:
        """pi_SBPC's planner on ``task``: N = ``samples`` if set."""
        from sbnc.planners import make_planner

        fields = {} if self.samples is None else {"num_samples": self.samples}
        return make_planner(self.planner, task, **fields)


PRESETS: dict[str, Sim2RealConfig] = {
    # 2 CPU cores, under 10 minutes.
    "quick": Sim2RealConfig(
        models=4, states=4, iterations=40, samples=32, mpc_steps=10, mpc_iterations=3
    ),
    # The GPU run reported in docs/results.md.
    "paper": Sim2RealConfig(models=16, states=16, iterations=100, mpc_steps=20, mpc_iterations=5),
}


def draw_f_real(
    task: Task,
    key: jax.Array,
    models: int,
    randomize: bool,
    ranges: CraneRandomization | None = None,
) -> ModelParams:
    """M parameter sets: draws from ``ranges``, or M copies of the nominal (f_sim) values."""
    from learning.heldout import draw_params
    from sbnc.infra.trees import batched

    if not randomize:
        return batched(task.nominal_params(), models)
    return draw_params(task, key, models, ranges)


@dataclass(frozen=True)
class Runs:
    """An evaluation's M x S runs: run b is f_real model b // S from held-out state b % S.

    Attributes:
        s0: the true initial states, batched (M S); costs are measured from them.
        observed: what the policies see of ``s0`` (with estimate noise if configured).
        params: each run's f_real parameters, batched.
        keys: each run's planner key, (M S, 2).
        noise_key: the key of the closed loop's estimate noise.
        mpc_key: the closed loop's key.
    """

    s0: Any
    observed: Any
    params: Any
    keys: Any
    noise_key: Any
    mpc_key: Any


def draw_runs(config: Sim2RealConfig, task: Task) -> Runs:
    """The seeded runs of ``config`` on ``task``: its f_real models, held-out states and keys."""
    import jax
    import jax.numpy as jnp

    m, s = config.models, config.states
    k_models, k_states, k_noise, k_plan, k_mpc = jax.random.split(
        jax.random.PRNGKey(config.seed), 5
    )
    ranges = config.randomization
    real = draw_f_real(task, k_models, m, config.randomize, ranges)
    params = jax.tree.map(lambda a: jnp.repeat(a, s, axis=0), real)
    s0 = jax.tree.map(
        lambda a: jnp.tile(a, (m,) + (1,) * (a.ndim - 1)), task.sample_initial_states(k_states, s)
    )
    observed = s0
    if config.state_noise:
        observed = jax.vmap(lambda k, x: task.state_noise(k, x, ranges))(
            jax.random.split(k_noise, m * s), s0
        )
    return Runs(s0, observed, params, jax.random.split(k_plan, m * s), k_noise, k_mpc)


def plan_runs(
    planner: Planner, task: Task, runs: Runs, x0: Any, iterations: int, backend: Any
) -> tuple[Any, Any]:
    """Plan every run from the warm starts ``x0`` (B, K, m) on its f_real, open loop.

    Returns:
        The search's cost curves, (B, iterations), and the returned plans' costs
        re-simulated alone from the true states, (B,), as numpy arrays.
    """
    import numpy as np

    from sbnc.backends.rollout import open_loop_cost

    result = planner.plan(
        task,
        runs.observed,
        x0,
        iterations=iterations,
        params_batch=runs.params,
        backend=backend,
        keys=runs.keys,
    )
    final = open_loop_cost(task, runs.s0, result.best_x, backend, runs.params)
    return np.asarray(result.cost_history), np.asarray(final)


def prior_plans(prior: Any, task: Task, runs: Runs, backend: Any) -> tuple[Any, Any]:
    """pi_LM on every run: the prior's plans from the observed states, and their costs.

    A conditioned prior reads each run's f_real, the model pi_SBPC plans with; the costs are
    the plans re-simulated alone from the true states under f_real, as numpy.
    """
    import numpy as np

    from learning import warm_start
    from sbnc.backends.rollout import open_loop_cost

    plans = warm_start(prior, task, runs.observed, runs.params)
    return plans, np.asarray(open_loop_cost(task, runs.s0, plans, backend, runs.params))


def lower_cost_plans(
    task: Task, backend: Any, states: Any, mine: Any, theirs: Any, params: Any
) -> Any:
    """Per run, ``mine`` where it costs less than ``theirs`` from the run's state, else ``theirs``.

    Both plans, (B, K, m), are scored side by side as a search scores its samples: this
    picks a start, and a batch of one per plan would serialise the runs on MJX.
    """
    import jax.numpy as jnp

    from sbnc.backends.rollout import batch_costs

    costs = batch_costs(task, backend, states, jnp.stack([mine, theirs], 1), params)
    return jnp.where((costs[:, 0] < costs[:, 1])[:, None, None], mine, theirs)


def evaluate(
    config: Sim2RealConfig,
    progress: bool = False,
    on_open_loop: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run the open-loop and closed-loop evaluations; returns every raw number.

    Args:
        config: the evaluation.
        progress: show a progress bar.
        on_open_loop: called with the raw numbers (``closed_loop`` still empty) once the
            open-loop stage is done, so a caller can write them before the longer
            closed-loop stage starts.
    """
    import jax
    import numpy as np

    from learning import load_prior, warm_start
    from sbnc.backends import get_backend
    from sbnc.infra.progress import bar as progress_bar
    from sbnc.mpc import run_mpc
    from sbnc.tasks import get_task

    task_name = config.task_name()
    task = get_task(task_name)
    prior = load_prior(config.checkpoint, task)
    backend = get_backend(config.backend)
    runs = draw_runs(config, task)
    s0, observed, params, keys = runs.s0, runs.observed, runs.params, runs.keys
    ranges = config.randomization
    planner = config.make_planner(task_name)

    bar = progress_bar(
        total=3 + (3 if config.mpc_steps else 0), desc="sim2real", disable=not progress
    )
    x_lm, lm_cost = prior_plans(prior, task, runs, backend)
    curves = {"pi_LM": np.repeat(lm_cost[:, None], config.iterations, axis=1)}
    bar.update()
    finals = {"pi_LM": lm_cost}
    for name, x0 in (("pi_SBPC", warm_start(None, task, observed)), ("pi_SBPC+LM", x_lm)):
        curves[name], finals[name] = plan_runs(planner, task, runs, x0, config.iterations, backend)
        bar.update()
    closed: dict[str, dict[str, np.ndarray]] = {}
    raw = {
        "task": task_name,
        "engine": backend.name,
        "config": asdict(config),
        "planner": planner.config_dict(),
        "curves_all": {k: v.tolist() for k, v in curves.items()},
        "final_all": {k: v.tolist() for k, v in finals.items()},
        "closed_loop": closed,
    }
    if on_open_loop is not None and config.mpc_steps:
        on_open_loop(raw)

    if config.mpc_steps:
        budgets = {
            "pi_LM": 0,
            "pi_SBPC": config.mpc_iterations,
            "pi_SBPC+LM": config.mpc_iterations,
        }

        def observe(t: int, states):
            if not config.state_noise:
                return states
            noise_keys = jax.random.split(jax.random.fold_in(runs.noise_key, t + 1), keys.shape[0])
            return jax.vmap(lambda k, x: task.state_noise(k, x, ranges))(noise_keys, states)

        def prior_plan(t: int, seen, shifted):
            del t, shifted
            return warm_start(prior, task, seen, params)

        def better_plan(t: int, seen, shifted):
            proposed = prior_plan(t, seen, shifted)
            return lower_cost_plans(task, backend, seen, shifted, proposed, params)

        starts = {
            "pi_LM": prior_plan,
            "pi_SBPC": None,
            "pi_SBPC+LM": better_plan if config.mpc_hybrid_start == "better" else prior_plan,
        }
        for name, iters in budgets.items():
            # pi_LM acts on the prior's plan alone; pi_SBPC+LM replans from the better of it
            # and its own shifted plan (or from it alone); pi_SBPC from its own shifted plan.
            episode = run_mpc(
                planner,
                task,
                s0,
                runs.mpc_key,
                steps=config.mpc_steps,
                iterations=iters,
                params=params,
                backend=backend,
                observe=observe,
                warm_start=starts[name],
            )
            closed[name] = {
                "final_error": np.asarray(episode.final_error).tolist(),
                "episode_cost": np.asarray(episode.episode_cost).tolist(),
                "evaluations": np.asarray(episode.dynamics_evaluations).tolist(),
            }
            bar.update()
    bar.close()
    return raw


def iterations_to_sbpc_final(curves: dict[str, Any], name: str) -> Any:
    """Per run, the 1-based iteration at which policy ``name``'s search cost first reaches
    that run's pi_SBPC final search cost (T + 1 where it never does).

    Args:
        curves: per policy, the (runs, T) best search cost after each iteration
            (``curves_all``).
        name: the policy read, e.g. ``"pi_SBPC+LM"``.
    """
    import numpy as np

    from learning.heldout import iterations_to_threshold

    return iterations_to_threshold(np.asarray(curves[name]), np.asarray(curves["pi_SBPC"])[:, -1])


def summarise(raw: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per policy: final cost (mean, 95% interval), iterations, closed loop.

    Iterations to pi_SBPC's final cost are read two ways: on the mean curve against the
    mean final cost, and per run against that run's own pi_SBPC final cost (the median
    over runs; None where over half the runs never reach it).
    """
    import numpy as np

    from learning.heldout import iterations_to_threshold

    curves = {k: np.asarray(v) for k, v in raw["curves_all"].items()}
    target = curves["pi_SBPC"].mean(axis=0)[-1:]
    rows = []
    for name in POLICIES:
        final = np.asarray(raw["final_all"][name])
        half = 1.96 * final.std() / np.sqrt(final.size)
        never = curves[name].shape[1] + 1
        mean_curve = int(iterations_to_threshold(curves[name].mean(axis=0)[None], target)[0])
        median = float(np.median(iterations_to_sbpc_final(curves, name)))
        row: dict[str, Any] = {
            "policy": name,
            "final_cost": float(final.mean()),
            "final_cost_ci95": float(half),
            "iterations_to_pi_SBPC_final": None if mean_curve == never else mean_curve,
            "median_run_iterations_to_pi_SBPC_final": None if median > never - 1 else median,
        }
        loop = raw["closed_loop"].get(name)
        if loop:
            row["closed_loop_final_error"] = float(np.mean(loop["final_error"]))
            row["closed_loop_episode_cost"] = float(np.mean(loop["episode_cost"]))
        rows.append(row)
    return rows


def write_outputs(
    out_dir: Path, raw: dict[str, Any], rows: list[dict[str, Any]], meta: dict[str, Any]
) -> list[Path]:
    """Write fig6.png, sim2real.md, sim2real.csv and sim2real.json."""
    import numpy as np

    from sbnc.io.files import write_csv, write_json, write_text
    from sbnc.io.plotting import plot_cost_curves

    out_dir.mkdir(parents=True, exist_ok=True)
    curves = {k: np.asarray(v) for k, v in raw["curves_all"].items()}
    fig = out_dir / "fig6.png"
    cfg = raw["config"]
    plot_cost_curves(
        curves,
        fig,
        band="ci95",
        log_y=True,
        title=f"{raw['task']} under f_real: {cfg['models']} models x {cfg['states']} states "
        "(mean, 95% interval)",
    )
    fields = list(dict.fromkeys(k for r in rows for k in r))
    csv_path = out_dir / "sim2real.csv"
    write_csv(csv_path, rows, fields)
    md = [
        f"Sim-to-real on {raw['task']}: {cfg['models']} f_real models x {cfg['states']} "
        f"held-out states, {cfg['iterations']} iterations of {raw['planner']['planner']} "
        f"(open loop); closed loop "
        f"{cfg['mpc_steps']} control steps x {cfg['mpc_iterations']} iterations per replan"
        + (
            ", π_SBPC+LM from the better of the prior's plan and its own shifted plan."
            if cfg.get("mpc_hybrid_start") == "better"
            # Files written before the setting existed replanned from the prior's plan.
            else ", π_SBPC+LM from the prior's plan at every replan."
        ),
        "",
        "| policy | final cost (95% CI) | iterations to π_SBPC's final cost (mean curve) | "
        "median run's iterations to its π_SBPC final cost | "
        "closed-loop final error | closed-loop episode cost |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        its, median = r["iterations_to_pi_SBPC_final"], r["median_run_iterations_to_pi_SBPC_final"]
        loop = [
            f"{r[k]:.4g}" if k in r else "—"
            for k in ("closed_loop_final_error", "closed_loop_episode_cost")
        ]
        md.append(
            f"| {r['policy']} | {r['final_cost']:.4g} ± {r['final_cost_ci95']:.2g} | "
            f"{'never' if its is None else its} | {'never' if median is None else f'{median:g}'} | "
            f"{loop[0]} | {loop[1]} |"
        )
    if cfg["mpc_steps"] and not raw["closed_loop"]:
        md += ["", "The closed-loop stage has not finished (open-loop results only)."]
    md_path = out_dir / "sim2real.md"
    write_text(md_path, "\n".join(md) + "\n")
    json_path = out_dir / "sim2real.json"
    write_json(
        json_path,
        {
            **meta,
            **raw,
            "table": rows,
            "curves": {k: v.mean(axis=0).tolist() for k, v in curves.items()},
        },
    )
    return [fig, md_path, csv_path, json_path]
