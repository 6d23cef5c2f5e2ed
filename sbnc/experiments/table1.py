"""Experiment 1: Table I, Fig. 3 and Fig. 4 — every planner under a theta0 sweep.

Every planner plans from the same initial state for the same number of SBPC
iterations at equal samples and horizon; its initial noise level is set to theta0
(the baselines' sigma, sigma0 or first sigma; SBNC's root theta). All theta0 x seed
runs of one planner are one batched, jitted ``plan`` call.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:
    from sbnc.planners import Planner, Snapshot

TABLE_PLANNERS = ("dial", "mbd", "mppi", "ps", "sbnc", "sbnc-paper")
"""Table I's planners, in its column order."""

NOMINAL_THETA0 = 0.3
PAPER_THETAS = (0.075, 0.15, 0.3, 0.6, 1.2)
PARTIAL = "partial.json"
"""The finished planners of a sweep in progress, written after each one (``--resume``)."""
PARTIAL_STATE = "partial_state.npz"
"""The planner in progress of a sweep: its plan so far (``--resume`` goes on from it)."""
SNAPSHOT_EVERY = 10
"""Iterations between two writes of :data:`PARTIAL_STATE` by ``sbnc table1``."""
RESULT_FILES = (
    "results.json",
    "table1.md",
    "table1.csv",
    "fig3.png",
    "fig4_theta.png",
    "fig4_psi.png",
)
"""What a finished sweep writes in its folder (fig4 only when SBNC runs), results.json first."""
RUN_FIELDS = ("final", "search_final", "history", "configs", "wall_s")
"""The per-planner fields of a sweep's raw numbers (what a resumed sweep keeps)."""
SEARCH_GAP = 0.01
"""A cell is marked where some run's search cost is off its re-simulated cost by more."""


def column(name: str) -> str:
    """The column (and legend) name of planner ``name``: the planner's own display name."""
    from sbnc.planners import planner_class

    return planner_class(name).display_name


@dataclass(frozen=True)
class Table1Config:
    """What one Table I run does (the presets fill it; flags override).

    Attributes:
        task: task name.
        thetas: the theta0 sweep.
        seeds: runs per (planner, theta0), seeds 0 ... seeds-1.
        iterations: SBPC iterations per run (the paper: 100).
        samples: N per iteration (None: the task's tuned value).
        planners: planner names, in table order.
        backend: rollout backend name.
    """

    task: str = "cube"
    thetas: tuple[float, ...] = PAPER_THETAS
    seeds: int = 5
    iterations: int = 100
    samples: int | None = None
    planners: tuple[str, ...] = TABLE_PLANNERS
    backend: str = "auto"

    def make_planner(self, name: str, **overrides: Any) -> Planner:
        """Planner ``name`` as the sweep runs it: tuned for the task, N = ``samples`` if set.

        Args:
            name: a planner name.
            **overrides: constructor fields replacing the tuned ones (and ``samples``).
        """
        from sbnc.planners import make_planner

        fields = {} if self.samples is None else {"num_samples": self.samples}
        return make_planner(name, self.task, **{**fields, **overrides})


class InProgress(NamedTuple):
    """A planner of a sweep cut midway: what :data:`PARTIAL_STATE` holds.

    Attributes:
        planner: the planner's name.
        engine: the backend it ran on (a snapshot from another engine is not continued).
        wall_s: seconds it had planned for.
        snapshot: its batched plan so far.
    """

    planner: str
    engine: str
    wall_s: float
    snapshot: Snapshot


PRESETS: dict[str, Table1Config] = {
    # 2 CPU cores, under 10 minutes (about 2 measured): the crane, 3 seeds, 64 samples.
    "quick": Table1Config(task="crane", seeds=3, samples=64),
    # The paper's sweep, for the GPU.
    "paper": Table1Config(seeds=5),
}


def run_sweep(
    config: Table1Config,
    progress: bool = False,
    overrides: dict[str, dict[str, Any]] | None = None,
    done: dict[str, Any] | None = None,
    on_planner: Callable[[dict[str, Any]], None] | None = None,
    snapshot_every: int | None = None,
    on_snapshot: Callable[[InProgress], None] | None = None,
    started: InProgress | None = None,
) -> dict[str, Any]:
    """Plan every (planner, theta0, seed) and return the raw numbers.

    Args:
        config: what to run.
        progress: show a progress bar over planners.
        overrides: planner name -> constructor fields replacing the tuned ones
            (e.g. ``{"sbnc": {"search": Search(UCB(1.0))}}`` for an ablation).
        done: the raw numbers of an earlier, interrupted run of the same config: its
            planners are kept and not planned again.
        on_planner: called with the raw numbers so far after each planner, e.g. to write
            them so that a killed sweep resumes after its last finished planner.
        snapshot_every: plan in chunks of this many iterations, and call ``on_snapshot``
            with the planner in progress after each chunk but its last.
        on_snapshot: e.g. writes it, so that a killed sweep resumes inside that planner.
        started: a planner cut midway (:func:`read_partial_state`): it goes on from its
            snapshot, if it ran on this engine.

    Returns:
        A dict with ``final`` (planner -> [theta][seed] cost of the returned plan,
        re-simulated), ``search_final`` (the same runs' search's own final cost),
        ``history`` (planner -> [theta][seed][iteration], the search's best cost),
        ``configs``, ``engine`` (the backend that ran) and, for SBNC, the search trace of
        the nominal-theta0 (or first) run with seed 0 under ``trace``.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np

    from sbnc.backends import get_backend
    from sbnc.experiments.resume import finished_planners
    from sbnc.infra.progress import bar as progress_bar
    from sbnc.infra.trees import batched
    from sbnc.tasks import get_task

    task = get_task(config.task)
    backend = get_backend(config.backend)
    thetas, seeds = list(config.thetas), config.seeds
    batch = len(thetas) * seeds
    # Run b = (theta index, seed): all runs start from the same nominal state.
    s0 = batched(task.initial_state(), batch)
    levels = jnp.repeat(jnp.asarray(thetas, jnp.float32), seeds)
    trace_theta = thetas.index(NOMINAL_THETA0) if NOMINAL_THETA0 in thetas else 0
    out: dict[str, Any] = {
        "engine": backend.name,
        "final": {},
        "search_final": {},
        "history": {},
        "configs": {},
        "wall_s": {},
    }
    # Only planners whose re-simulated and search costs were both kept, on this engine,
    # are reused.
    previous = done or {}
    reusable = set(finished_planners(previous))
    if previous.get("engine") != backend.name:
        reusable = set()
    bar = progress_bar(config.planners, desc=f"table1 {config.task}", disable=not progress)
    for name in bar:
        bar.set_postfix_str(name)
        if name in reusable:
            for field in RUN_FIELDS:
                out[field][name] = previous[field][name]
            for field in ("dynamics_evaluations", "trace", "trace_theta0"):
                if field in previous and field not in out:
                    out[field] = previous[field]
            continue
        planner = config.make_planner(name, **(overrides or {}).get(name, {}))
        keys = jax.vmap(lambda s: jax.random.fold_in(jax.random.PRNGKey(s), 0))(
            jnp.tile(jnp.arange(seeds), len(thetas))
        )
        resumed = started is not None and (started.planner, started.engine) == (name, backend.name)
        # The clock of a resumed planner goes on from the seconds its snapshot had.
        start = time.perf_counter() - (started.wall_s if resumed else 0.0)

        def snapshot(snap: Snapshot, name: str = name, start: float = start) -> None:
            on_snapshot(InProgress(name, backend.name, time.perf_counter() - start, snap))

        result = planner.plan(
            task,
            s0,
            key=None,
            iterations=config.iterations,
            backend=backend,
            noise_level_batch=levels,
            keys=keys,
            snapshot_every=snapshot_every,
            on_snapshot=None if on_snapshot is None else snapshot,
            resume=started.snapshot if resumed else None,
        )
        history = np.asarray(result.cost_history).reshape(len(thetas), seeds, -1)
        out["wall_s"][name] = time.perf_counter() - start
        out["final"][name] = np.asarray(result.cost).reshape(len(thetas), seeds).tolist()
        out["search_final"][name] = history[:, :, -1].tolist()
        out["history"][name] = history.tolist()
        out["configs"][name] = planner.config_dict()
        out["dynamics_evaluations"] = int(result.dynamics_evaluations[0])
        if name.startswith("sbnc") and "trace" not in out:
            from sbnc.planners.trace import search_trace

            index = trace_theta * seeds
            out["trace"] = search_trace(jax.tree.map(lambda a, i=index: a[i], result.final))
            out["trace_theta0"] = thetas[trace_theta]
        if on_planner is not None:
            on_planner(out)
    return out


def summarise(raw: dict[str, Any], thetas: list[float]) -> list[dict[str, Any]]:
    """Table rows: mean and std over seeds per theta0, then ``Average`` and ``Median`` rows.

    A cell's value is the mean re-simulated cost of the returned plans; ``_search`` is
    the mean of the search's own final costs and ``_gap`` the largest relative
    difference between the two over the cell's runs. The Average row holds the mean over
    theta0 of the per-theta0 means, and as its ``_std`` the standard deviation of those
    means across theta0 — the spread the paper compares (robustness to the initial noise
    level); its ``_gap`` is the largest of the column's. The Median row holds the median
    over every run of the column (its ``_search`` the search's), which one run whose plan
    diverges when re-simulated cannot move the way it moves a mean; it has no ``_std``.
    """
    import numpy as np

    # A non-finite run stays a non-finite cell: the table shows it and the CLI reports
    # it, so numpy's inf - inf warning would only repeat that.
    with np.errstate(invalid="ignore"):
        rows: list[dict[str, Any]] = []
        for i, theta in enumerate(thetas):
            row: dict[str, Any] = {"theta0": theta}
            for name, finals in raw["final"].items():
                col = column(name)
                cost = np.asarray(finals[i], dtype=float)
                search = np.asarray(raw["search_final"][name][i], dtype=float)
                row[col] = float(np.mean(cost))
                row[f"{col}_std"] = float(np.std(cost))
                row[f"{col}_search"] = float(np.mean(search))
                gap = np.abs(cost - search) / np.maximum(np.abs(search), 1e-12)
                # inf - inf (a run that diverged in both) is no disagreement.
                row[f"{col}_gap"] = float(np.max(np.where(cost == search, 0.0, gap)))
            rows.append(row)
        average: dict[str, Any] = {"theta0": "Average"}
        median: dict[str, Any] = {"theta0": "Median"}
        for name, finals in raw["final"].items():
            col = column(name)
            means = [r[col] for r in rows]
            average[col] = float(np.mean(means))
            average[f"{col}_std"] = float(np.std(means))
            average[f"{col}_search"] = float(np.mean([r[f"{col}_search"] for r in rows]))
            median[col] = float(np.median(np.asarray(finals, dtype=float)))
            search = np.asarray(raw["search_final"][name], dtype=float)
            median[f"{col}_search"] = float(np.median(search))
            average[f"{col}_gap"] = median[f"{col}_gap"] = max(r[f"{col}_gap"] for r in rows)
    return [*rows, average, median]


def write_outputs(
    out_dir: Path,
    config: Table1Config,
    raw: dict[str, Any],
    rows: list[dict[str, Any]],
    meta: dict[str, Any],
) -> list[Path]:
    """Write results.json, then table1.md/.csv, fig3.png, fig4_theta.png and fig4_psi.png.

    results.json holds every number the others show, so it is written first: a run that
    fails later (a full disk) keeps its results, and the rest can be drawn from them.
    """
    import numpy as np

    from sbnc.io.files import write_csv, write_json, write_text
    from sbnc.io.plotting import plot_cost_curves

    out_dir.mkdir(parents=True, exist_ok=True)
    cols = [column(n) for n in raw["final"]]
    results = out_dir / "results.json"
    write_json(results, {**meta, "config": {**config.__dict__}, "table": rows, **raw})
    written = [results]

    csv_path = out_dir / "table1.csv"
    extra = [f"{c}_{k}" for k in ("std", "search", "gap") for c in cols]
    write_csv(csv_path, rows, ["theta0", *cols, *extra])
    written.append(csv_path)

    md = [
        f"Cost-to-go of the returned plan, re-simulated alone, after {config.iterations} "
        f"calls with varying theta0 ({config.task}, {raw['engine']} engine, mean ± std over "
        f"{config.seeds} seeds; Average: mean ± std of the per-theta0 means; Median: over "
        f"every run). † marks a cell where some run's search cost differs from its "
        f"re-simulated cost by more than "
        f"{SEARCH_GAP:.0%}.",
        "",
        "| θ0 | " + " | ".join(cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for row in rows:
        label = row["theta0"] if isinstance(row["theta0"], str) else f"{row['theta0']:g}"
        best = min(row[c] for c in cols)
        cells = []
        for c in cols:
            cell = f"{row[c]:.4g} ± {row[c + '_std']:.2g}" if c + "_std" in row else f"{row[c]:.4g}"
            cell = f"**{cell}**" if row[c] == best else cell
            cells.append(f"{cell} †" if row[c + "_gap"] > SEARCH_GAP else cell)
        md.append(f"| {label} | " + " | ".join(cells) + " |")
    md_path = out_dir / "table1.md"
    write_text(md_path, "\n".join(md) + "\n")
    written.append(md_path)

    thetas = list(config.thetas)
    nominal = thetas.index(NOMINAL_THETA0) if NOMINAL_THETA0 in thetas else 0
    fig3 = out_dir / "fig3.png"
    plot_cost_curves(
        {column(n): np.asarray(h)[nominal] for n, h in raw["history"].items()},
        fig3,
        finals={column(n): np.asarray(f)[nominal] for n, f in raw["final"].items()},
        title=f"{config.task}, θ0 = {thetas[nominal]:g} (mean ± std over seeds)",
        log_y=True,
    )
    written.append(fig3)

    if "trace" in raw:
        from sbnc.planners.trace import plot_search_trace

        for param in ("theta", "psi"):
            path = out_dir / f"fig4_{param}.png"
            plot_search_trace(raw["trace"], path, params=(param,))
            written.append(path)
    return written


def _config_json(config: Table1Config) -> dict[str, Any]:
    return json.loads(json.dumps(dataclasses.asdict(config)))


def write_partial(path: Path, config: Table1Config, raw: dict[str, Any]) -> None:
    """Write the raw numbers of the planners finished so far, for :func:`read_partial`."""
    from sbnc.io.files import write_json

    write_json(path, {"config": _config_json(config), **raw})


def read_partial(path: Path, config: Table1Config) -> dict[str, Any] | None:
    """The finished planners in ``path``, checked against ``config``; None if absent.

    Pass the result as :func:`run_sweep`'s ``done`` to resume an interrupted sweep.

    Raises:
        sbnc.experiments.resume.ResumeError: one line naming the file and its fault, for
            a file that cannot be trusted (see :func:`sbnc.experiments.resume.check_partial`).
    """
    from sbnc.experiments.resume import check_partial

    return check_partial(
        path,
        _config_json(config),
        config.planners,
        len(config.thetas),
        config.seeds,
        config.iterations,
    )


def write_partial_state(path: Path, config: Table1Config, progress: InProgress) -> None:
    """Write a planner in progress, for :func:`read_partial_state`."""
    from sbnc.io.files import write_npz

    snap = progress.snapshot
    write_npz(
        path,
        config=json.dumps(_config_json(config)),
        planner=progress.planner,
        engine=progress.engine,
        wall_s=progress.wall_s,
        done=snap.done,
        history=snap.history,
        **{f"leaf_{i}": leaf for i, leaf in enumerate(snap.leaves)},
    )


def read_partial_state(
    path: Path, config: Table1Config, done: dict[str, Any] | None
) -> InProgress | None:
    """The planner in progress in ``path``, checked against ``config``; None if absent.

    Args:
        path: the :data:`PARTIAL_STATE` file.
        config: the resuming sweep.
        done: what :func:`read_partial` kept; a planner it holds is finished, so a
            snapshot of it (left by a kill between the two writes) is not continued.

    Raises:
        sbnc.experiments.resume.ResumeError: one line naming the file and its fault.
    """
    import zipfile

    import numpy as np

    from sbnc.backends import CBackend
    from sbnc.experiments.resume import ResumeError, finished_planners, resume_file
    from sbnc.planners import Snapshot
    from sbnc.planners.base import restore_snapshot
    from sbnc.tasks import get_task

    if resume_file(path) is None:
        return None
    shown = str(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        fields = {k: arrays[k].item() for k in ("config", "planner", "engine", "wall_s", "done")}
        leaves = tuple(arrays[f"leaf_{i}"] for i in range(len(arrays) - 6))
        history = arrays["history"]
        stored = json.loads(fields["config"])
    except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise ResumeError(
            f"{shown}: not a readable snapshot ({err}); remove it or run without --resume"
        ) from None
    if stored != _config_json(config):
        raise ResumeError(
            f"{shown}: was written for another sweep; give the same flags, or remove it"
        )
    name = fields["planner"]
    if name not in config.planners:
        raise ResumeError(f"{shown}: holds planner {name!r}, which this sweep does not run")
    if done is not None and name in finished_planners(done):
        return None
    if not isinstance(fields["wall_s"], float) or not isinstance(fields["engine"], str):
        raise ResumeError(f"{shown}: names no engine or wall time")
    snap = Snapshot(fields["done"], leaves, history)
    task = get_task(config.task)
    planner = config.make_planner(name)
    batch = len(config.thetas) * config.seeds
    shapes = planner.state_shapes(task, batch, config.iterations, CBackend())
    try:
        restore_snapshot(shapes, snap, config.iterations)
    except ValueError as err:
        raise ResumeError(f"{shown}: planner {name!r}: {err}") from None
    return InProgress(name, fields["engine"], fields["wall_s"], snap)
