"""The shared SBPC machinery: planner state, the one step template, and the plan loop.

Every planner is a frozen dataclass (its configuration). ``init(task, x0, key, ...)``
returns a :class:`PlannerState`; ``step(state)`` is one SBPC iteration and is the same
template for every planner (Hydrax's ``optimize``, kept functional)::

    proposal = propose(state)                  # where to sample from, with which noise
    candidates, costs = evaluate_candidates(…) # sample -> clip -> roll out, in one call
    x, aux = update(state, proposal, …)        # the planner's own update rule
    return record(state, x, …)                 # best-so-far and budget, counted here only

A planner overrides ``sampling_std`` and ``update`` (SBNC, whose step is a search, also
``propose`` and ``init_aux``). ``plan`` runs the steps for a batch of initial states in
one jitted call; budgets are counted in SBPC iterations and simulation steps, so methods
are compared at equal cost.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, Generic, NamedTuple, TypeVar, final

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from sbnc.backends import default_backend
from sbnc.mpc import MPCResult, run_mpc
from sbnc.progress import bar
from sbnc.rollout import plan_costs
from sbnc.tasks.base import ModelParams, SimState, Task

Array = jax.Array
AuxT = TypeVar("AuxT")
"""A planner's own state between iterations (SBNC: its search tree; others: None)."""


@partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "s0",
        "params",
        "x",
        "key",
        "noise_level",
        "iteration",
        "best_x",
        "best_cost",
        "evaluations",
        "aux",
    ],
    meta_fields=["task", "backend", "budget"],
)
@dataclass
class PlannerState(Generic[AuxT]):
    """Everything a planner needs between iterations (a pytree; task, backend, budget static).

    Attributes:
        s0: the initial state being planned from.
        params: model parameters the rollouts use (f_sim or an f_real draw).
        x: the current iterate, control knots of shape (K, m).
        key: PRNG key for the next iteration.
        noise_level: the (initial) noise level in use; the planner's configured value
            unless ``init``/``plan`` overrode it (a traced value, so a sweep over noise
            levels compiles once).
        iteration: SBPC iterations done; with ``budget`` it is where annealing
            schedules (DIAL, MBD) stand.
        best_x: the lowest-cost sequence evaluated so far.
        best_cost: its cost-to-go J(s0, best_x) (inf before the first iteration).
        evaluations: simulation steps spent (the dynamics-evaluation budget).
        aux: the planner's own typed state (SBNC: :class:`sbnc.planners.sbnc.SearchState`),
            or None.
        task: the task (static).
        backend: the rollout backend (static).
        budget: the SBPC iterations this run is given (static): schedules anneal over it
            and SBNC sizes its tree for it.
    """

    s0: SimState
    params: ModelParams
    x: Array
    key: Array
    noise_level: Array
    iteration: Array
    best_x: Array
    best_cost: Array
    evaluations: Array
    aux: AuxT
    task: Task
    backend: Any
    budget: int


class Proposal(NamedTuple):
    """Where one SBPC step samples: the sequence it perturbs, the noise and the keys.

    Attributes:
        x: the sequence the N perturbations are drawn around (candidate 0).
        std: per-knot noise standard deviation, broadcastable to (K, m).
        noise_key: key of this step's perturbations.
        next_key: the key the state carries to the next step.
        context: anything ``update`` needs from the proposal (SBNC: the selected node).
    """

    x: Array
    std: Array
    noise_key: Array
    next_key: Array
    context: Any = None


class PlanResult(NamedTuple):
    """The outcome of planning a batch of initial states.

    ``cost`` is what to report: the cost of the returned plan, re-simulated alone
    (:func:`sbnc.rollout.plan_costs`). ``search_cost`` and ``cost_history`` are the search's
    own scores, read inside batches of N + 1 sequences; on MJX they can differ from it.

    Attributes:
        best_x: best control knots per state, (B, K, m).
        cost: cost-to-go of ``best_x``, re-simulated as a batch of one, (B,).
        search_cost: the search's own best cost-to-go (the cost ``best_x`` had when it
            was found), (B,).
        cost_history: the search's best cost-to-go after each iteration, (B, T).
        dynamics_evaluations: simulation steps spent per state, (B,).
        iterations: SBPC iterations done per state (T).
        final: the final planner states (batched), e.g. to read the SBNC tree.
    """

    best_x: Array
    cost: Array
    search_cost: Array
    cost_history: Array
    dynamics_evaluations: Array
    iterations: int
    final: PlannerState


# ---------------------------------------------------------------------------
# The pieces of eq. (2)-(3) every planner shares
# ---------------------------------------------------------------------------


def evaluate_candidates(
    state: PlannerState, x: Array, std: Array, key: Array, num_samples: int
) -> tuple[Array, Array]:
    """Perturb ``x`` and roll out the perturbed sequences and ``x`` itself.

    Args:
        state: the planner state (its task, backend, s0 and params are used).
        x: the sequence to perturb, (K, m).
        std: noise standard deviation, broadcastable to (N, K, m): per knot, or per
            sample and knot (SBNC's batched expansion gives each child its own).
        key: PRNG key for the perturbations.
        num_samples: N.

    Returns:
        ``(candidates, costs)``: the clipped sequences, (N + 1, K, m) with ``x`` first,
        and their cost-to-go, (N + 1,), non-finite costs replaced by +inf.
    """
    task = state.task
    eps = jax.random.normal(key, (num_samples, *x.shape), x.dtype)
    samples = task.clip_controls(x + std * eps)
    candidates = jnp.concatenate([x[None], samples], axis=0)
    traj = state.backend.rollout(task, state.params, state.s0, task.knots_to_controls(candidates))
    costs = jax.vmap(task.trajectory_cost)(traj)
    return candidates, jnp.where(jnp.isfinite(costs), costs, jnp.inf)


def masked_softmax(logits: Array) -> Array:
    """Softmax in which non-finite logits get exactly zero weight.

    If no logit is finite the weights are all zero, so a weighted mean falls back to
    whatever the caller adds for that case (see :func:`weighted_mean`).
    """
    finite = jnp.isfinite(logits)
    shifted = jnp.where(finite, logits - jnp.max(jnp.where(finite, logits, -jnp.inf)), -jnp.inf)
    unnorm = jnp.where(finite, jnp.exp(shifted), 0.0)
    return unnorm / jnp.maximum(jnp.sum(unnorm), jnp.finfo(unnorm.dtype).tiny)


def weighted_mean(weights: Array, sequences: Array, fallback: Array) -> Array:
    """sum_i w_i x_i, or ``fallback`` when every weight is zero (all costs non-finite)."""
    mean = jnp.tensordot(weights, sequences, axes=1)
    return jnp.where(jnp.sum(weights) > 0, mean, fallback)


def mppi_weights(costs: Array, temperature: float) -> Array:
    """w_i = softmax(-(J_i - min J) / lambda); +inf costs get zero weight.

    The paper's eq. (3) writes e^{J}; cost is minimised, so the exponent is -J / lambda.
    """
    return masked_softmax(-costs / temperature)


def standardized_weights(costs: Array, temperature: float) -> Array:
    """MBD's weights: softmax of the rewards r = -J standardised over the finite ones.

    l_n = (r_n - mean r) / (std r * tau), so the weights do not depend on the cost's scale;
    non-finite costs get zero weight.
    """
    rewards = -costs
    finite = jnp.isfinite(rewards)
    count = jnp.maximum(jnp.sum(finite), 1)
    mean = jnp.sum(jnp.where(finite, rewards, 0.0)) / count
    var = jnp.sum(jnp.where(finite, (rewards - mean) ** 2, 0.0)) / count
    logits = (rewards - mean) / (jnp.maximum(jnp.sqrt(var), 1e-4) * temperature)
    return masked_softmax(logits)


def mppi_mean(proposal: Proposal, candidates: Array, costs: Array, temperature: float) -> Array:
    """Eq. (2)-(3): x <- x + sum_i w_i y_i, the MPPI weighted mean of the perturbations.

    With step size eta = Sigma the score estimate of eq. (3) turns eq. (2) into this
    weighted mean; samples are clipped before they are weighted, and an all-non-finite
    draw keeps the proposal's sequence.
    """
    weights = mppi_weights(costs[1:], temperature)
    return weighted_mean(weights, candidates[1:], proposal.x)


def record(
    state: PlannerState, x_new: Array, candidates: Array, costs: Array, key: Array, aux: Any
) -> PlannerState:
    """Advance the state after one SBPC iteration: new iterate, best-so-far and budget."""
    i = jnp.argmin(costs)
    better = costs[i] < state.best_cost
    return dataclasses.replace(
        state,
        x=x_new,
        key=key,
        iteration=state.iteration + 1,
        best_x=jnp.where(better, candidates[i], state.best_x),
        best_cost=jnp.where(better, costs[i], state.best_cost),
        evaluations=state.evaluations + candidates.shape[0] * state.task.horizon_steps,
        aux=aux,
    )


# ---------------------------------------------------------------------------
# The planner interface
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Planner:
    """Base planner: configuration fields, the step template, ``plan`` and ``mpc``.

    Subclasses set ``name`` and override :meth:`sampling_std` and :meth:`update`.

    Attributes:
        num_samples: N, perturbed sequences per iteration.
        noise_level: the planner's (initial) noise level; Table I sweeps it as theta0.
    """

    num_samples: int = 128
    noise_level: float = 0.3

    name = "planner"

    def __post_init__(self) -> None:
        if not self.num_samples >= 1:
            raise ValueError(f"num_samples must be >= 1, got {self.num_samples}")
        if not (self.noise_level > 0 and self.noise_level < float("inf")):
            raise ValueError(f"noise_level must be positive and finite, got {self.noise_level}")

    def init(
        self,
        task: Task,
        x0: Array | None,
        key: Array,
        s0: SimState | None = None,
        params: ModelParams | None = None,
        backend: Any = None,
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
        if not (isinstance(iterations, int) and iterations >= 1):
            raise ValueError(f"iterations must be an integer >= 1, got {iterations!r}")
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

    def config_dict(self) -> dict[str, Any]:
        """The configuration as plain Python values (for result files)."""
        return {"planner": self.name, **dataclasses.asdict(self)}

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
        backend: Any = None,
        noise_level_batch: Array | None = None,
        keys: Array | None = None,
        devices: Sequence[jax.Device] | None = None,
        progress: bool | str = False,
    ) -> PlanResult:
        """Plan a batch of initial states in one jitted call, sharded over devices.

        With several devices the batch is split along its axis over a one-axis mesh
        (``"batch"``) and the same jitted program runs on every shard. Each state keeps
        its own key, so a state's plan does not depend on the device count.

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

        Returns:
            A :class:`PlanResult` with batch axis B. With several devices its arrays
            (``final`` included) are sharded along that axis when B is a multiple of the
            device count, and replicated over the devices otherwise.
        """
        if not (isinstance(iterations, int) and iterations >= 1):
            raise ValueError(f"iterations must be an integer >= 1, got {iterations!r}")
        if s0_batch is None:
            s0_batch = jax.tree.map(lambda a: a[None], task.initial_state())
        batch = s0_batch.qpos.shape[0]
        if x0_batch is None:
            x0_batch = jnp.broadcast_to(task.nominal_controls(), (batch, task.num_knots, task.nu))
        if params_batch is None:
            params_batch = jax.tree.map(
                lambda a: jnp.broadcast_to(a, (batch, *a.shape)), task.nominal_params()
            )
        if noise_level_batch is None:
            noise_level_batch = jnp.full((batch,), self.noise_level, jnp.float32)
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
        with _progress_bar(iterations, label, enabled=bool(progress)) as bar_id:
            if len(used) == 1:
                if devices is not None:
                    inputs = jax.device_put(inputs, used[0])
                return _plan_batch(self, task, backend, iterations, bar_id, *inputs)
            mesh = Mesh(np.asarray(used), ("batch",))
            split = NamedSharding(mesh, PartitionSpec("batch"))
            padded = -(-batch // len(used)) * len(used)
            if padded != batch:
                # Repeats of the last state fill every shard to the same size; they are
                # planned like the others (from their own copy of its key) and dropped below.
                inputs = _take(inputs, np.minimum(np.arange(padded), batch - 1))
            result = _plan_batch(
                self, task, backend, iterations, bar_id, *jax.device_put(inputs, split)
            )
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
        backend: Any = None,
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


_BARS: dict[int, Any] = {}
"""Open progress bars of running ``plan`` calls, by id (a traced argument, so a new bar
needs no recompilation)."""
_BAR_IDS = itertools.count(1)


class _progress_bar:  # noqa: N801 - used as a context manager, like contextlib's
    """A progress bar that the jitted plan loop advances through a host callback."""

    def __init__(self, total: int, label: str, enabled: bool) -> None:
        self.id = next(_BAR_IDS) if enabled else 0
        if enabled:
            _BARS[self.id] = bar(total=total, desc=label, leave=False)

    def __enter__(self) -> Array:
        return jnp.asarray(self.id, jnp.int32)

    def __exit__(self, *exc: Any) -> None:
        bar = _BARS.pop(self.id, None)
        if bar is not None:
            bar.close()


def _advance(bar_id: Array, iteration: Array) -> None:
    bar = _BARS.get(int(bar_id))
    # Sharded runs call back once per device: set the count instead of adding to it.
    if bar is not None and int(iteration) + 1 > bar.n:
        bar.update(int(iteration) + 1 - bar.n)


@jax.jit
def _take(tree: Any, idx: Array) -> Any:
    """Rows ``idx`` of every array of a pytree, in one dispatch."""
    return jax.tree.map(lambda a: a[idx], tree)


@partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _plan_batch(
    planner, task, backend, iterations, bar_id, s0, x0, keys, params, levels
) -> PlanResult:
    state = jax.vmap(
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
    step = jax.vmap(planner.step)

    def body(state, i):
        state = step(state)
        # A no-op on the host unless a bar is open (bar id 0 means none).
        jax.lax.cond(bar_id > 0, lambda: jax.debug.callback(_advance, bar_id, i), lambda: None)
        return state, state.best_cost

    final, history = jax.lax.scan(body, state, jnp.arange(iterations))
    return PlanResult(
        best_x=final.best_x,
        cost=plan_costs(task, backend, s0, final.best_x, params),
        search_cost=final.best_cost,
        cost_history=history.T,
        dynamics_evaluations=final.evaluations,
        iterations=iterations,
        final=final,
    )
