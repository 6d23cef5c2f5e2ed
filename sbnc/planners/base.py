"""The planner interface: configuration, the one step template, and the plan loop.

Every planner is a frozen dataclass (its configuration). ``init(task, x0, key, ...)``
returns a :class:`~sbnc.planners.state.PlannerState`; ``step(state)`` is one SBPC
iteration and is the same template for every planner (Hydrax's ``optimize``, kept
functional)::

    proposal = propose(state)                  # where to sample from, with which noise
    candidates, costs = evaluate_candidates(…) # sample -> clip -> roll out, in one call
    x, aux = update(state, proposal, …)        # the planner's own update rule
    return record(state, x, …)                 # best-so-far and budget, counted here only

A planner overrides ``sampling_std`` and ``update`` (SBNC, whose step is a search, also
``propose`` and ``init_aux``). ``plan`` runs the steps for a batch of initial states in
jitted calls; budgets are counted in SBPC iterations and simulation steps, so methods
are compared at equal cost. The shared pieces of the step live in
:mod:`sbnc.planners.sbpc`, the state types in :mod:`sbnc.planners.state`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, ClassVar, final

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from sbnc.backends import default_backend
from sbnc.backends.base import Backend
from sbnc.backends.rollout import open_loop_cost
from sbnc.infra.progress import advance_plan_bar, plan_bar
from sbnc.infra.trees import batched
from sbnc.infra.validation import (
    check_int,
    check_plan_inputs,
    check_positive,
    check_run_inputs,
    state_batch_size,
)
from sbnc.mpc import MPCResult, run_mpc
from sbnc.planners.sbpc import evaluate_candidates, record
from sbnc.planners.state import PlannerState, PlanResult, Proposal, Snapshot
from sbnc.tasks.base import ModelParams, SimState, Task

Array = jax.Array


@dataclass(frozen=True)
class Planner:
    """Base planner: configuration fields, the step template, ``plan`` and ``mpc``.

    Subclasses set ``name`` and ``display_name`` and override :meth:`sampling_std` and
    :meth:`update`.

    Class attributes:
        name: the registry name (:func:`sbnc.planners.make_planner`), which
            :meth:`config_dict` records.
        display_name: the name a table or plot shows (e.g. Table I's column).

    Attributes:
        num_samples: N, perturbed sequences per iteration.
        noise_level: the planner's (initial) noise level; Table I sweeps it as theta0.
    """

    num_samples: int = 128
    noise_level: float = 0.3

    name: ClassVar[str] = "planner"
    display_name: ClassVar[str] = "Planner"

    def __post_init__(self) -> None:
        check_int("num_samples", self.num_samples, 1)
        check_positive("noise_level", self.noise_level)

    def init(
        self,
        task: Task,
        x0: Array | None,
        key: Array,
        s0: SimState | None = None,
        params: ModelParams | None = None,
        backend: Backend | None = None,
        noise_level: Array | float | None = None,
        iterations: int = 100,
    ) -> PlannerState:
        """Start planning.

        Args:
            task: the task to plan for.
            x0: the initial iterate (warm start), (K, m); None for the task's nominal plan.
            key: PRNG key of the run.
            s0: the initial state; default the task's nominal initial state.
            params: model parameters for the rollouts; default the nominal (f_sim) ones.
            backend: rollout backend; default auto (MJX with a GPU, else the C engine).
            noise_level: overrides the configured ``noise_level`` (may be traced).
            iterations: the run's budget in SBPC iterations (``PlannerState.budget``).
        """
        check_int("iterations", iterations, 1)
        check_run_inputs(task, s0, None if x0 is None else jnp.asarray(x0))
        x0 = task.nominal_controls() if x0 is None else task.clip_controls(jnp.asarray(x0))
        state = PlannerState(
            s0=task.initial_state() if s0 is None else s0,
            params=task.nominal_params() if params is None else params,
            x=x0,
            key=key,
            noise_level=jnp.asarray(
                self.noise_level if noise_level is None else noise_level, jnp.float32
            ),
            iteration=jnp.zeros((), jnp.int32),
            best_x=x0,
            best_cost=jnp.full((), jnp.inf, x0.dtype),
            evaluations=jnp.zeros((), jnp.int32),
            aux=None,
            task=task,
            backend=default_backend() if backend is None else backend,
            budget=iterations,
        )
        return dataclasses.replace(state, aux=self.init_aux(state))

    def state_shapes(self, task: Task, batch: int, iterations: int, backend: Backend) -> Any:
        """The shapes of ``plan``'s batched state for ``batch`` default inputs.

        What a :class:`Snapshot` of such a plan must hold (``jax.eval_shape``: nothing runs).
        """
        inputs = (
            batched(task.initial_state(), batch),
            batched(task.nominal_controls(), batch),
            jax.random.split(jax.random.PRNGKey(0), batch),
            batched(task.nominal_params(), batch),
            jnp.full((batch,), self.noise_level, jnp.float32),
        )
        return jax.eval_shape(partial(_init_batch, self, task, backend, iterations), *inputs)

    def config_dict(self) -> dict[str, Any]:
        """The configuration as plain Python values (for result files).

        ``"planner"`` is :attr:`name`; a function field appears as its name, a rule (a
        dataclass, e.g. SBNC's selection) as its fields and its ``"type"``.
        """
        fields = dataclasses.fields(self)
        return {"planner": self.name, **{f.name: _plain(getattr(self, f.name)) for f in fields}}

    # Hooks -------------------------------------------------------------------

    def init_aux(self, state: PlannerState) -> Any:
        """The planner's own state for ``PlannerState.aux``; none by default."""
        del state
        return None

    def sampling_std(self, state: PlannerState) -> Array:
        """The noise standard deviation of this iteration, broadcastable to (K, m)."""
        raise NotImplementedError

    def propose(self, state: PlannerState) -> Proposal:
        """Sample around the iterate with :meth:`sampling_std`, keys split MPPI's way."""
        key, sub = jax.random.split(state.key)
        return Proposal(state.x, self.sampling_std(state), sub, key)

    def update(
        self, state: PlannerState, proposal: Proposal, candidates: Array, costs: Array
    ) -> tuple[Array, Any]:
        """The new iterate (and ``aux``) from the evaluated candidates (iterate first)."""
        raise NotImplementedError

    # The template --------------------------------------------------------------

    @final
    def step(self, state: PlannerState) -> PlannerState:
        """One SBPC iteration: propose, evaluate N + 1 sequences, update, record."""
        proposal = self.propose(state)
        candidates, costs = evaluate_candidates(
            state, proposal.x, proposal.std, proposal.noise_key, self.num_samples
        )
        x, aux = self.update(state, proposal, candidates, costs)
        return record(state, x, candidates, costs, proposal.next_key, aux)

    # Loops ---------------------------------------------------------------------

    def plan(
        self,
        task: Task,
        s0_batch: SimState | None = None,
        x0_batch: Array | None = None,
        key: Array | None = None,
        iterations: int = 100,
        params_batch: ModelParams | None = None,
        backend: Backend | None = None,
        noise_level_batch: Array | None = None,
        keys: Array | None = None,
        devices: Sequence[jax.Device] | None = None,
        progress: bool | str = False,
        snapshot_every: int | None = None,
        on_snapshot: Callable[[Snapshot], None] | None = None,
        resume: Snapshot | None = None,
    ) -> PlanResult:
        """Plan a batch of initial states with jitted calls, sharded over devices.

        With several devices the batch is split along its axis over a one-axis mesh
        (``"batch"``) and the same jitted program runs on every shard. Each state keeps
        its own key, so a state's plan does not depend on the device count.

        With ``snapshot_every`` the iterations run in jitted chunks of that many, and
        ``on_snapshot`` gets the plan so far after each chunk but the last (e.g. to write
        it to disk); ``resume`` continues such a snapshot. A chunked or resumed plan gives
        the result of the same plan run in one piece.

        Args:
            task: the task.
            s0_batch: initial states with a leading batch axis B; default one nominal state.
            x0_batch: warm starts, (B, K, m); default the nominal plan for every state.
            key: PRNG key, split into one key per state; ``key`` or ``keys`` is required.
            iterations: SBPC iterations per state (T >= 1).
            params_batch: model parameters per state (leading axis B); default nominal.
            backend: rollout backend; default auto (MJX with a GPU, else the C engine).
            noise_level_batch: a noise level per state, (B,), replacing the configured
                one (Table I sweeps theta0 this way in one compiled call).
            keys: one PRNG key per state, (B, 2), used instead of splitting ``key``
                (e.g. the same seed's key for every theta0 of a sweep).
            devices: the devices to shard the batch over; default every local device.
                At most B are used; with one device nothing is sharded.
            progress: show a progress bar over iterations (a string is its label).
            snapshot_every: iterations per chunk (None: one chunk, unless resuming).
            on_snapshot: called with a :class:`Snapshot` after each chunk but the last.
            resume: a snapshot of this same plan (same inputs and device count) to go on
                from; checked against the plan before anything runs.

        Returns:
            A :class:`PlanResult` with batch axis B. With several devices its arrays
            (``final`` included) are sharded along that axis when B is a multiple of the
            device count, and replicated over the devices otherwise.

        Raises:
            ValueError: bad inputs, or a ``resume`` snapshot that is not of this plan.
        """
        check_int("iterations", iterations, 1)
        if snapshot_every is not None:
            check_int("snapshot_every", snapshot_every, 1)
        elif on_snapshot is not None:
            raise ValueError("on_snapshot is called only with snapshot_every set")
        if s0_batch is None:
            s0_batch = jax.tree.map(lambda a: a[None], task.initial_state())
        batch = state_batch_size(task, s0_batch)
        if x0_batch is None:
            x0_batch = batched(task.nominal_controls(), batch)
        if params_batch is None:
            params_batch = batched(task.nominal_params(), batch)
        if noise_level_batch is None:
            noise_level_batch = jnp.full((batch,), self.noise_level, jnp.float32)
        check_plan_inputs(task, s0_batch, x0_batch, key, keys, noise_level_batch)
        if keys is None:
            if key is None:
                raise ValueError("plan needs a PRNG key: pass key= or keys=")
            keys = jax.random.split(key, batch)
        backend = default_backend() if backend is None else backend
        inputs = (s0_batch, x0_batch, keys, params_batch, noise_level_batch)
        used = list(jax.local_devices() if devices is None else devices)[:batch]
        if not used:
            raise ValueError("devices must hold at least one device")
        label = progress if isinstance(progress, str) else f"{self.name} on {task.name}"
        with plan_bar(iterations, label, enabled=bool(progress)) as opened:
            bar_id = None if opened is None else jnp.asarray(opened, jnp.int32)

            def run(inputs: tuple, place: Callable[[Any], Any]) -> PlanResult:
                return self._plan_chunks(
                    task,
                    backend,
                    iterations,
                    bar_id,
                    inputs,
                    place,
                    snapshot_every,
                    on_snapshot,
                    resume,
                )

            if len(used) == 1:
                if devices is not None:
                    inputs = jax.device_put(inputs, used[0])
                return run(inputs, lambda a: jax.device_put(a, used[0]))
            mesh = Mesh(np.asarray(used), ("batch",))
            split = NamedSharding(mesh, PartitionSpec("batch"))
            padded = -(-batch // len(used)) * len(used)
            if padded != batch:
                # Repeats of the last state fill every shard to the same size; they are
                # planned like the others (from their own copy of its key) and dropped below.
                inputs = _take(inputs, np.minimum(np.arange(padded), batch - 1))
            result = run(jax.device_put(inputs, split), lambda a: jax.device_put(a, split))
        arrays = result._replace(iterations=None)
        if padded == batch:
            # Outputs that are equal for every state (iteration counts, budgets) come out
            # replicated; splitting them too gives every array the same layout.
            arrays = jax.device_put(arrays, split)
        else:
            # JAX cannot split an axis unevenly over a mesh, so the trimmed arrays are
            # replicated over its devices instead.
            arrays = jax.device_put(
                _take(arrays, np.arange(batch)), NamedSharding(mesh, PartitionSpec())
            )
        return arrays._replace(iterations=iterations)

    def _plan_chunks(
        self,
        task: Task,
        backend: Backend,
        iterations: int,
        bar_id: Array | None,
        inputs: tuple,
        place: Callable[[Any], Any],
        snapshot_every: int | None,
        on_snapshot: Callable[[Snapshot], None] | None,
        resume: Snapshot | None,
    ) -> PlanResult:
        """``plan``'s loop in chunks of ``snapshot_every`` iterations, from ``resume`` if given.

        Initialisation, the iterations and the returned plans' costs are separate jitted
        calls: the costs depend only on the task, backend and shapes, so plans of one batch
        by several planners (a Table I sweep, an evaluation's policies) compile them once.
        """
        every = snapshot_every or iterations
        s0, _, _, params, _ = inputs
        if resume is None:
            state = _init_batch(self, task, backend, iterations, *inputs)
            done, history = 0, np.zeros((state_batch_size(task, s0), 0), np.float32)
        else:
            template = jax.eval_shape(
                partial(_init_batch, self, task, backend, iterations), *inputs
            )
            state = place(restore_snapshot(template, resume, iterations))
            done, history = resume.done, np.asarray(resume.history)
        while done < iterations:
            n = min(every, iterations - done)
            state, part = _steps(self, n, bar_id, state, jnp.asarray(done, jnp.int32))
            done += n
            history = np.concatenate([history, np.asarray(part).T], axis=1)
            if on_snapshot is not None and done < iterations:
                leaves = tuple(np.asarray(a) for a in jax.tree.leaves(state))
                on_snapshot(Snapshot(done, leaves, history))
        return PlanResult(
            best_x=state.best_x,
            cost=open_loop_cost(task, s0, state.best_x, backend, params),
            search_cost=state.best_cost,
            cost_history=place(history),
            dynamics_evaluations=state.evaluations,
            iterations=iterations,
            final=state,
        )

    def mpc(
        self,
        task: Task,
        key: Array,
        s0: SimState | None = None,
        steps: int = 20,
        iterations: int = 10,
        x0: Array | None = None,
        params: ModelParams | None = None,
        real_params: ModelParams | None = None,
        backend: Backend | None = None,
        progress: bool = False,
    ) -> MPCResult:
        """Closed-loop MPC from one state: plan, apply the first knot, shift, replan.

        A one-state call of :func:`sbnc.mpc.run_mpc`, the one closed loop, which also
        takes state-estimate and warm-start hooks and batches of states.

        Args:
            task: the task.
            key: PRNG key of the episode.
            s0: the initial state; default nominal.
            steps: control steps S (each lasts ``task.steps_per_knot`` simulation steps).
            iterations: SBPC iterations per replan.
            x0: the first warm start; default the nominal plan.
            params: the planner's model (f_sim or identified f_real); default nominal.
            real_params: the executed model; default ``params``.
            backend: rollout backend; default auto (MJX with a GPU, else the C engine).
            progress: show a progress bar over control steps.

        Returns:
            The episode, without a batch axis.
        """
        check_int("steps", steps, 1)
        check_int("iterations", iterations, 1)
        check_run_inputs(task, s0, None if x0 is None else jnp.asarray(x0))
        s0 = task.initial_state() if s0 is None else s0
        # None (a default) is an empty pytree, so it stays None.
        batched = jax.tree.map(lambda a: jnp.asarray(a)[None], (s0, x0, params, real_params))
        result = run_mpc(
            self,
            task,
            batched[0],
            key,
            steps=steps,
            iterations=iterations,
            x0=batched[1],
            params=batched[2],
            real_params=batched[3],
            backend=backend,
            progress=progress,
        )
        return jax.tree.map(lambda a: a[0], result)


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = dataclasses.fields(value)
        return {
            "type": type(value).__name__,
            **{f.name: _plain(getattr(value, f.name)) for f in fields},
        }
    if isinstance(value, tuple):
        return tuple(_plain(v) for v in value)
    if callable(value):
        return value.__name__
    return value


@jax.jit
def _take(tree: Any, idx: Array) -> Any:
    """Rows ``idx`` of every array of a pytree, in one dispatch."""
    return jax.tree.map(lambda a: a[idx], tree)


def restore_snapshot(template: PlannerState, snapshot: Snapshot, iterations: int) -> PlannerState:
    """The batched planner state a snapshot holds, checked against the plan's own.

    Args:
        template: the plan's initial state, or its shapes (``jax.eval_shape``).
        snapshot: what ``on_snapshot`` was given.
        iterations: the plan's SBPC iterations.

    Raises:
        ValueError: one line saying how the snapshot differs from this plan.
    """
    expected, treedef = jax.tree.flatten(template)
    batch = expected[0].shape[0]
    done = snapshot.done
    if (
        isinstance(done, bool)
        or not isinstance(done, int | np.integer)
        or not 0 < done < iterations
    ):
        raise ValueError(f"the snapshot has done {done!r} iterations, not 1 to {iterations - 1}")
    history = np.asarray(snapshot.history)
    if history.shape != (batch, done) or not np.issubdtype(history.dtype, np.floating):
        raise ValueError(
            f"the snapshot's history is {history.dtype} {history.shape}, "
            f"not float ({batch}, {done})"
        )
    if len(snapshot.leaves) != len(expected):
        raise ValueError(
            f"the snapshot holds {len(snapshot.leaves)} arrays where this plan has {len(expected)}"
        )
    leaves = []
    for i, (got, want) in enumerate(zip(snapshot.leaves, expected, strict=True)):
        got = np.asarray(got)
        if got.shape != want.shape or got.dtype != want.dtype:
            raise ValueError(
                f"the snapshot's array {i} is {got.dtype} {got.shape}, where this plan has "
                f"{want.dtype} {want.shape}"
            )
        leaves.append(got)
    return jax.tree.unflatten(treedef, leaves)


@partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _init_batch(planner, task, backend, iterations, s0, x0, keys, params, levels) -> PlannerState:
    return jax.vmap(
        lambda s0, x0, key, params, level: planner.init(
            task,
            x0,
            key,
            s0=s0,
            params=params,
            backend=backend,
            noise_level=level,
            iterations=iterations,
        )
    )(s0, x0, keys, params, levels)


@partial(jax.jit, static_argnums=(0, 1))
def _steps(planner, n, bar_id, state, start) -> tuple[PlannerState, Array]:
    """``n`` SBPC iterations from iteration ``start``; the best cost after each, (n, B).

    ``bar_id`` is None for no progress bar, else the open bar's id (traced, so a new bar
    reuses the program).
    """
    step = jax.vmap(planner.step)

    def body(state, i):
        state = step(state)
        # Only a plan with a bar carries the callback: on a GPU even a skipped callback's
        # conditional syncs with the host every iteration.
        if bar_id is not None:
            jax.debug.callback(advance_plan_bar, bar_id, i)
        return state, state.best_cost

    return jax.lax.scan(body, state, start + jnp.arange(n))
