"""The self-play loop of eq. (12)-(13) with evaluation, TensorBoard logs and resumable runs.

For l = 1 ... N_l:

1. draw N_D initial states from rho and plan each with pi_SBPC+LM^{l-1} (the planner,
   SBNC by default, warm-started from the current prior) under f_sim: the nominal model,
   or with ``randomize`` a model per state drawn from the configured ranges;
2. regress the prior onto the planned sequences (on D^l alone, or on D^1 u ... u D^l
   when ``aggregate`` is set);
3. evaluate on a fixed set of held-out states; write the dataset, the checkpoints and
   the logs.

Evaluation (:mod:`learning.heldout`) is on the same held-out states and planner keys every
iteration, under f_sim (``heldout/*``) and under f_real out of distribution (``ood/*``).

Run folder layout::

    OUT/checkpoints/iter_000.pt ... iter_NNN.pt, latest.pt, best.pt
    OUT/datasets/dataset_001.npz ...      (D^l with the planner config that made it)
    OUT/tb/                               (per-iteration scalars; tb/epochs: loss curves)
    OUT/summary.json                      (config and every iteration's metrics)
    OUT/chunks/                           (the unfinished iteration's planned chunks)

``best.pt`` is the iteration whose prior alone has the lowest held-out cost. Every file
is written atomically, and every random choice is derived from ``(seed, l)``, so a run
that is killed and resumed ends bit-for-bit where an uninterrupted run ends. Within an
iteration, each planned chunk of states is kept in ``chunks/`` until the iteration's
checkpoint is written, so a resumed run re-plans only what the killed one had not
finished (a learning iteration of the ``paper`` preset outlasts one 10-minute GPU job).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
import torch
from tqdm.auto import tqdm

from learning.checkpoint import (
    CheckpointError,
    make_checkpoint,
    prior_from_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from learning.config import SelfPlayConfig
from learning.dataset import (
    ChunkStore,
    Dataset,
    load_dataset,
    plan_states,
    save_dataset,
    validation_mask,
)
from learning.heldout import (
    INIT,
    PARAMS,
    PLAN,
    SPLIT,
    STATES,
    TRAIN,
    HeldOut,
    draw_params,
    input_statistics,
    stream_key,
    stream_seed,
)
from learning.prior import Prior, param_vectors, prior_inputs
from learning.run_files import (
    check_datasets,
    check_resumable,
    dataset_path,
    describe,
    event_writer,
    resume_point,
)
from learning.train import data_parallel_size, fit, make_optimizer
from sbnc.backends import default_backend, get_backend
from sbnc.infra.progress import bar as progress_bar
from sbnc.io.files import write_json
from sbnc.io.outputs import run_folder_lock
from sbnc.tasks import ModelParams, SimState, get_task

BEST_METRIC = "heldout/prior_cost"
"""The metric (lower is better) that picks ``best.pt``."""


class SelfPlay:
    """One self-play run in a folder: set up (or resume), then :meth:`run`.

    Construction validates everything (config, an existing run's checkpoint) and
    writes nothing, so a run that cannot resume leaves its folder as it was.

    Args:
        config: the run configuration.
        out: the run folder.
        resume: continue the run in ``out`` from its newest complete checkpoint
            (``latest.pt``, or an ``iter_NNN.pt`` written after it by a run that was killed
            or ran out of disk); a folder without checkpoints starts fresh. Without it, a
            folder that holds checkpoints is refused.
        progress: show progress bars and a line per iteration.
        device: torch device of the prior; default CUDA if available, else CPU.

    Raises:
        CheckpointError: for an unreadable checkpoint or a run folder in use;
            CheckpointMismatchError if the stored run is for another task or config.
    """

    def __init__(
        self,
        config: SelfPlayConfig,
        out: str | Path,
        resume: bool = False,
        progress: bool = False,
        device: str | torch.device | None = None,
    ) -> None:
        self.config, self.out, self.progress = config, Path(out), progress
        self.device = torch.device(
            device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu")
        )
        self.checkpoints = self.out / "checkpoints"
        self.task = get_task(config.task)
        self.planner = config.make_planner()
        self.backend = None if config.backend is None else get_backend(config.backend)
        self.heldout = HeldOut(config, self.task, self._plan, self.backend)
        self.chunks = ChunkStore(self.out / "chunks")
        self.resumed: dict[str, Any] | None = None
        # Dot files are temporaries a killed write may have left; they are no checkpoints.
        checkpointed = self.checkpoints.is_dir() and any(
            not p.name.startswith(".") for p in self.checkpoints.iterdir()
        )
        # Planned chunks alone (a run killed in its first evaluation) are work to keep too.
        in_use = checkpointed or bool(self.chunks)
        if resume and checkpointed:
            self.resume_path = resume_point(self.checkpoints)
            self.resumed = read_checkpoint(self.resume_path)
            check_resumable(self.resumed, self.resume_path, self.task, config)
            check_datasets(self.out, self.task, config, int(self.resumed["iteration"]))
        elif in_use and not resume:
            raise CheckpointError(
                f"{self.out} already holds a run; pass --resume to continue it or choose "
                "another output folder"
            )

    # -- pieces ---------------------------------------------------------------

    def _plan(
        self,
        prior: Prior,
        s0: SimState,
        key: jax.Array,
        desc: str,
        params: ModelParams | None = None,
    ):
        return plan_states(
            self.planner,
            self.task,
            prior,
            s0,
            key,
            self.config.planner_iterations,
            self.config.batch_size,
            backend=self.backend,
            desc=desc if self.progress else None,
            params=params,
            store=self.chunks,
        )

    def _save(
        self,
        iteration: int,
        prior: Prior,
        optimizer: torch.optim.Optimizer,
        metrics: dict,
        run_state: dict,
        is_best: bool,
    ) -> None:
        checkpoint = make_checkpoint(
            prior, iteration, optimizer, self.config.to_dict(), metrics, run_state
        )
        save_checkpoint(self.checkpoints / f"iter_{iteration:03d}.pt", checkpoint)
        if is_best:
            save_checkpoint(self.checkpoints / "best.pt", checkpoint)
        # latest.pt last: a resume never starts past an iteration whose files are incomplete.
        save_checkpoint(self.checkpoints / "latest.pt", checkpoint)
        write_json(self.out / "summary.json", self._summary(run_state))
        # Every chunk planned so far belongs to this iteration or an earlier one.
        self.chunks.clear()

    def _training_set(self, iteration: int) -> Dataset:
        # Earlier datasets are read back from disk in every run, resumed or not, so the
        # two cannot train on different data.
        first = 1 if self.config.aggregate else iteration
        return Dataset.concatenate(
            [load_dataset(dataset_path(self.out, i))[0] for i in range(first, iteration + 1)]
        )

    # -- the loop -------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        """Run (or finish) the learning iterations.

        Holds the run folder's lock (:func:`sbnc.io.outputs.run_folder_lock`) throughout,
        so a second run on the same folder fails at once; taking it removes the
        temporaries a killed run's writes left.

        Returns:
            ``{"config", "best_iteration", "history"}``: ``history[l]`` holds iteration
            l's metrics (l = 0 is the zero prior).

        Raises:
            sbnc.io.outputs.FolderInUseError: if another process holds the folder's lock.
        """
        with run_folder_lock(self.out):
            return self._run()

    def _run(self) -> dict[str, Any]:
        from torch.utils.tensorboard import SummaryWriter

        cfg, task = self.config, self.task
        if self.resumed is None:
            stats, fixed = input_statistics(cfg, task)
            seed = stream_seed(cfg.seed, 0, INIT)
            prior = Prior.zero(task, cfg.hidden, seed, stats, self.device, cfg.conditioned)
            prior.net.ignore_inputs(fixed)
            optimizer = make_optimizer(prior.net, cfg.learning_rate)
            start = time.perf_counter()
            metrics, thresholds = self.heldout.evaluate(prior, None)
            metrics["time/eval_s"] = time.perf_counter() - start
            run_state = {
                "threshold": torch.from_numpy(thresholds["heldout"]),
                "ood_threshold": torch.from_numpy(thresholds["ood"]),
                "history": [metrics],
                "best_iteration": 0,
                "best_value": metrics[BEST_METRIC],
            }
            done = 0
        else:
            prior = prior_from_checkpoint(self.resumed, self.resume_path, self.device)
            optimizer = make_optimizer(prior.net, cfg.learning_rate)
            optimizer.load_state_dict(self.resumed["optimizer"])
            run_state = self.resumed["run_state"]
            thresholds = {
                "heldout": run_state["threshold"].numpy(),
                "ood": run_state["ood_threshold"].numpy(),
            }
            done = int(self.resumed["iteration"])
            if self.resume_path.name != "latest.pt":
                # The interrupted run wrote this iteration's checkpoint but not the
                # files after it: write those now, as its _save would have.
                if run_state["best_iteration"] == done:
                    save_checkpoint(self.checkpoints / "best.pt", self.resumed)
                save_checkpoint(self.checkpoints / "latest.pt", self.resumed)

        fresh = self.resumed is None
        if not fresh and done >= cfg.learning_iterations:
            # Nothing left to do: no TensorBoard writer (each would open an event file).
            return self._summary(run_state)
        # purge_step hides what a killed run logged past its last checkpoint (all of it
        # for a fresh start).
        writer = event_writer(SummaryWriter, self.out / "tb", 0 if fresh else done + 1)
        epoch_writer = event_writer(
            SummaryWriter, self.out / "tb" / "epochs", 0 if fresh else done * cfg.max_epochs + 1
        )
        try:
            if fresh:
                self._log(writer, 0, run_state["history"][0])
                self._save(0, prior, optimizer, run_state["history"][0], run_state, True)
            bar = progress_bar(
                range(done + 1, cfg.learning_iterations + 1),
                desc="self-play",
                disable=not self.progress,
                initial=done,
                total=cfg.learning_iterations,
            )
            for iteration in bar:
                metrics = self._iteration(iteration, prior, optimizer, thresholds, epoch_writer)
                run_state["history"].append(metrics)
                is_best = metrics[BEST_METRIC] < run_state["best_value"]
                if is_best:
                    run_state["best_iteration"] = iteration
                    run_state["best_value"] = metrics[BEST_METRIC]
                self._log(writer, iteration, metrics)
                self._save(iteration, prior, optimizer, metrics, run_state, is_best)
                if self.progress:
                    tqdm.write(describe(iteration, metrics))
        finally:
            writer.close()
            epoch_writer.close()
        return self._summary(run_state)

    def _summary(self, run_state: dict[str, Any]) -> dict[str, Any]:
        """What ``run`` returns and ``summary.json`` holds."""
        return {
            "config": self.config.to_dict(),
            "best_iteration": run_state["best_iteration"],
            "history": run_state["history"],
        }

    def _iteration(
        self,
        iteration: int,
        prior: Prior,
        optimizer: torch.optim.Optimizer,
        thresholds: dict[str, np.ndarray],
        epoch_writer: Any,
    ) -> dict[str, float]:
        """Learning iteration l: dataset D^l, regression, evaluation. Returns its metrics."""
        cfg, task = self.config, self.task
        start = time.perf_counter()
        s0 = task.sample_initial_states(
            stream_key(cfg.seed, iteration, STATES), cfg.states_per_iteration
        )
        params = None
        if cfg.randomize:
            key = stream_key(cfg.seed, iteration, PARAMS)
            params = draw_params(task, key, cfg.states_per_iteration, cfg.randomization)
        plans = self._plan(
            prior, s0, stream_key(cfg.seed, iteration, PLAN), f"plan D^{iteration}", params
        )
        dataset = Dataset(
            states=np.asarray(task.state_vector(s0)),
            plans=plans.best_x,
            costs=plans.cost,
            cost_history=plans.cost_history,
            val_mask=validation_mask(
                cfg.states_per_iteration, cfg.val_fraction, stream_key(cfg.seed, iteration, SPLIT)
            ),
            params=np.asarray(param_vectors(task, params, cfg.states_per_iteration)),
        )
        meta = {
            "task": task.name,
            "iteration": iteration,
            "prior_iteration": iteration - 1,
            "planner_iterations": cfg.planner_iterations,
            "planner_config": self.planner.config_dict(),
            "backend": (self.backend or default_backend()).name,
            "selfplay_config": cfg.to_dict(),
        }
        save_dataset(dataset_path(self.out, iteration), dataset, meta)
        generate_s = time.perf_counter() - start

        start = time.perf_counter()
        data = self._training_set(iteration)
        train, val = ~data.val_mask, data.val_mask
        inputs = prior_inputs(data.states, data.params if cfg.conditioned else None)
        stride = (iteration - 1) * cfg.max_epochs

        def on_epoch(epoch: int, train_loss: float, val_loss: float) -> None:
            epoch_writer.add_scalar("epoch/train_loss", train_loss, stride + epoch)
            epoch_writer.add_scalar("epoch/val_loss", val_loss, stride + epoch)

        result = fit(
            prior.net,
            optimizer,
            (inputs[train], data.plans[train]),
            (inputs[val], data.plans[val]),
            torch.Generator().manual_seed(stream_seed(cfg.seed, iteration, TRAIN)),
            max_epochs=cfg.max_epochs,
            batch_size=cfg.train_batch_size,
            patience=cfg.patience,
            on_epoch=on_epoch,
            desc=f"train pi_LM^{iteration}" if self.progress else None,
            world_size=data_parallel_size(self.device, cfg.ddp),
        )
        train_s = time.perf_counter() - start

        start = time.perf_counter()
        metrics, _ = self.heldout.evaluate(prior, thresholds)
        metrics.update(
            {
                "loss/train": result.train_loss,
                "loss/val": result.best_val_loss,
                "loss/val_before": result.initial_val_loss,
                "train/epochs": float(result.epochs),
                "train/samples": float(train.sum()),
                "dataset/planned_cost": float(np.mean(plans.cost)),
                "time/generate_s": generate_s,
                "time/train_s": train_s,
                "time/eval_s": time.perf_counter() - start,
                "throughput/planned_states_per_s": cfg.states_per_iteration / generate_s,
            }
        )
        return metrics

    @staticmethod
    def _log(writer: Any, iteration: int, metrics: dict[str, float]) -> None:
        for tag, value in metrics.items():
            writer.add_scalar(tag, value, iteration)
        writer.flush()


def run_selfplay(
    config: SelfPlayConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = False,
    device: str | torch.device | None = None,
) -> dict:
    """Run self-play in ``out`` (see :class:`SelfPlay` for the arguments and errors)."""
    return SelfPlay(config, out, resume, progress, device).run()
