"""The shared SBPC machinery: planner state, the sample-evaluate step, plan and MPC loops.

Every planner is a frozen dataclass (its configuration) with three methods:
``init(task, x0, key, ...) -> PlannerState``, ``step(state) -> PlannerState`` (one SBPC
iteration: N perturbed sequences and the current mean rolled out in one batched call)
and ``plan(task, s0_batch, x0_batch, key, iterations)``, one jitted call over a batch
of initial states. Budgets are counted in SBPC iterations and simulation steps, so
methods are compared at equal cost.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm.auto import tqdm

from sbnc.backends import default_backend
from sbnc.tasks.base import ModelParams, SimState, Task

Array = jax.Array


@partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "s0", "params", "x", "key", "noise_level", "iteration", "best_x", "best_cost",
        "evaluations", "extra",
    ],
    meta_fields=["task", "backend"],
)
@dataclass
class PlannerState:
    """Everything a planner needs between iterations (a pytree; the task is static).

    Attributes:
        s0: the initial state being planned from.
        params: model parameters the rollouts use (f_sim or an f_real draw).
        x: the current iterate, control knots of shape (K, m).
        key: PRNG key for the next iteration.
        noise_level: the (initial) noise level in use; the planner's configured value
            unless ``init``/``plan`` overrode it (a traced value, so a sweep over noise
            levels compiles once).
        iteration: SBPC iterations done.
        best_x: the lowest-cost sequence evaluated so far.
        best_cost: its cost-to-go J(s0, best_x) (inf before the first iteration).
        evaluations: simulation steps spent (the dynamics-evaluation budget).
        extra: planner-specific state (e.g. the SBNC search tree), or None.
        task: the task (static).
        backend: the rollout backend (static).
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
    extra: Any
    task: Task
    backend: Any


class PlanResult(NamedTuple):
    """The outcome of planning a batch of initial states.

    Attributes:
        best_x: best control knots per state, (B, K, m).
        best_cost: their cost-to-go, (B,).
        cost_history: best cost-to-go after each iteration, (B, T).
        dynamics_evaluations: simulation steps spent per state, (B,).
        iterations: SBPC iterations done per state (T).
        final: the final planner states (batched), e.g. to read the SBNC tree.
    """

    best_x: Array
    best_cost: Array
    cost_history: Array
    dynamics_evaluations: Array
    iterations: int
    final: PlannerState


class MPCResult(NamedTuple):
    """A closed-loop episode: replan, apply the first knot, shift, repeat.

    Attributes:
        states: the executed states, flat vectors of shape (S + 1, nq + nv).
        controls: the applied knot at each control step, (S, m).
        stage_costs: dt-weighted running cost of each control step, (S,).
        episode_cost: sum of stage costs plus the terminal cost of the last state.
        plan_costs: the planner's best cost-to-go at each replan, (S,).
        dynamics_evaluations: simulation steps the planner spent in total.
    """

    states: Array
    controls: Array
    stage_costs: Array
    episode_cost: Array
    plan_costs: Array
    dynamics_evaluations: Array


# ---------------------------------------------------------------------------
# The SBPC step of eq. (2)-(3), shared by every planner
# ---------------------------------------------------------------------------


def evaluate_candidates(state: PlannerState, std: Array, key: Array, num_samples: int):
    """Perturb the iterate and roll out the perturbed sequences and the iterate itself.

    Args:
        state: the planner state (its task, backend, s0, params and x are used).
        std: per-knot noise standard deviation, broadcastable to (K, m).
        key: PRNG key for the perturbations.
        num_samples: N.

    Returns:
        ``(candidates, costs)``: the clipped sequences, (N + 1, K, m) with the iterate
        first, and their cost-to-go, (N + 1,), non-finite costs replaced by +inf.
    """
    task = state.task
    eps = jax.random.normal(key, (num_samples, *state.x.shape), state.x.dtype)
    samples = task.clip_controls(state.x + jnp.broadcast_to(std, state.x.shape) * eps)
    candidates = jnp.concatenate([state.x[None], samples], axis=0)
    traj = state.backend.rollout(
        task, state.params, state.s0, task.knots_to_controls(candidates)
    )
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


def sbpc_update(state: PlannerState, std: Array, key: Array, num_samples: int, temperature: float):
    """One step of eq. (2)-(3): x <- x + sum_i w_i y_i, with y_i ~ N(0, diag(std^2)).

    With step size eta = Sigma the score estimate of eq. (3) turns eq. (2) into this
    weighted mean, the MPPI update; samples are clipped before they are weighted.

    Returns:
        ``(x_new, candidates, costs)`` as in :func:`evaluate_candidates`.
    """
    candidates, costs = evaluate_candidates(state, std, key, num_samples)
    weights = mppi_weights(costs[1:], temperature)
    return weighted_mean(weights, candidates[1:], state.x), candidates, costs


def record(state: PlannerState, x_new: Array, candidates: Array, costs: Array, key: Array,
           extra: Any = None) -> PlannerState:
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
        extra=extra,
    )


# ---------------------------------------------------------------------------
# The planner interface
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Planner:
    """Base planner: configuration fields plus ``init``, ``step``, ``plan`` and ``mpc``.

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
        x0: Array | None = None,
        key: Array | None = None,
        s0: SimState | None = None,
        params: ModelParams | None = None,
        backend: Any = None,
        noise_level: Array | float | None = None,
    ) -> PlannerState:
        """Start planning.

        Args:
            task: the task to plan for.
            x0: the initial iterate (warm start), (K, m); default the task's nominal plan.
            key: PRNG key; default ``PRNGKey(0)``.
            s0: the initial state; default the task's nominal initial state.
            params: model parameters for the rollouts; default the nominal (f_sim) ones.
            backend: rollout backend; default auto (MJX with a GPU, else the C engine).
            noise_level: overrides the configured ``noise_level`` (may be traced).
        """
        x0 = task.nominal_controls() if x0 is None else task.clip_controls(jnp.asarray(x0))
        state = PlannerState(
            s0=task.initial_state() if s0 is None else s0,
            params=task.nominal_params() if params is None else params,
            x=x0,
            key=jax.random.PRNGKey(0) if key is None else key,
            noise_level=jnp.asarray(
                self.noise_level if noise_level is None else noise_level, jnp.float32
            ),
            iteration=jnp.zeros((), jnp.int32),
            best_x=x0,
            best_cost=jnp.full((), jnp.inf, x0.dtype),
            evaluations=jnp.zeros((), jnp.int32),
            extra=None,
            task=task,
            backend=default_backend() if backend is None else backend,
        )
        return dataclasses.replace(state, extra=self.init_extra(state))

    def with_budget(self, iterations: int) -> Planner:
        """This planner configured for a run of ``iterations`` SBPC steps.

        Planners whose state is sized by the budget (the SBNC tree) override this;
        :meth:`plan` and the command line call it before planning.
        """
        del iterations
        return self

    def config_dict(self) -> dict[str, Any]:
        """The configuration as plain Python values (for result files)."""
        return {"planner": self.name, **dataclasses.asdict(self)}

    def init_extra(self, state: PlannerState) -> Any:
        """Planner-specific state for ``PlannerState.extra``; none by default."""
        del state
        return None

    def step(self, state: PlannerState) -> PlannerState:
        """One SBPC iteration."""
        raise NotImplementedError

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
    ) -> PlanResult:
        """Plan a batch of initial states in one jitted call, sharded over devices.

        With several devices the batch is split along its axis over a one-axis mesh
        (``"batch"``) and the same jitted program runs on every shard. Each state keeps
        its own key, so a state's plan does not depend on the device count.

        Args:
            task: the task.
            s0_batch: initial states with a leading batch axis B; default one nominal state.
            x0_batch: warm starts, (B, K, m); default the nominal plan for every state.
            key: PRNG key, split into one key per state; default ``PRNGKey(0)``.
            iterations: SBPC iterations per state (T >= 1).
            params_batch: model parameters per state (leading axis B); default nominal.
            backend: rollout backend; default auto (MJX with a GPU, else the C engine).
            noise_level_batch: a noise level per state, (B,), replacing the configured
                one (Table I sweeps theta0 this way in one compiled call).
            keys: one PRNG key per state, (B, 2), used instead of splitting ``key``
                (e.g. the same seed's key for every theta0 of a sweep).
            devices: the devices to shard the batch over; default every local device.
                At most B are used; with one device nothing is sharded.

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
            keys = jax.random.split(jax.random.PRNGKey(0) if key is None else key, batch)
        backend = default_backend() if backend is None else backend
        inputs = (s0_batch, x0_batch, keys, params_batch, noise_level_batch)
        used = list(jax.local_devices() if devices is None else devices)[:batch]
        if not used:
            raise ValueError("devices must hold at least one device")
        if len(used) == 1:
            if devices is not None:
                inputs = jax.device_put(inputs, used[0])
            return _plan_batch(self.with_budget(iterations), task, backend, iterations, *inputs)
        mesh = Mesh(np.asarray(used), ("batch",))
        split = NamedSharding(mesh, PartitionSpec("batch"))
        padded = -(-batch // len(used)) * len(used)
        if padded != batch:
            # Repeats of the last state fill every shard to the same size; they are planned
            # like the others (from their own copy of its key) and dropped below.
            inputs = _take(inputs, np.minimum(np.arange(padded), batch - 1))
        result = _plan_batch(self.with_budget(iterations), task, backend, iterations,
                             *jax.device_put(inputs, split))
        arrays = result._replace(iterations=None)
        if padded == batch:
            # Outputs that are equal for every state (iteration counts, budgets) come out
            # replicated; splitting them too gives every array the same layout.
            arrays = jax.device_put(arrays, split)
        else:
            # JAX cannot split an axis unevenly over a mesh, so the trimmed arrays are
            # replicated over its devices instead.
            arrays = jax.device_put(_take(arrays, np.arange(batch)),
                                    NamedSharding(mesh, PartitionSpec()))
        return arrays._replace(iterations=iterations)

    def mpc(
        self,
        task: Task,
        s0: SimState | None = None,
        key: Array | None = None,
        steps: int = 20,
        iterations: int = 10,
        x0: Array | None = None,
        params: ModelParams | None = None,
        real_params: ModelParams | None = None,
        backend: Any = None,
        progress: bool = False,
    ) -> MPCResult:
        """Closed-loop MPC: plan, apply the first knot on the real model, shift, replan.

        Args:
            task: the task.
            s0: the initial state; default nominal.
            key: PRNG key; default ``PRNGKey(0)``.
            steps: control steps S (each lasts ``task.steps_per_knot`` simulation steps).
            iterations: SBPC iterations per replan.
            x0: the first warm start; default the nominal plan.
            params: the planner's model (f_sim or identified f_real); default nominal.
            real_params: the executed model; default ``params``.
            backend: rollout backend; default auto (MJX with a GPU, else the C engine).
            progress: show a progress bar over control steps.
        """
        if not (isinstance(steps, int) and steps >= 1 and isinstance(iterations, int)
                and iterations >= 1):
            raise ValueError("steps and iterations must be integers >= 1")
        s0 = task.initial_state() if s0 is None else s0
        x0 = task.nominal_controls() if x0 is None else x0
        params = task.nominal_params() if params is None else params
        real_params = params if real_params is None else real_params
        backend = default_backend() if backend is None else backend
        keys = jax.random.split(jax.random.PRNGKey(0) if key is None else key, steps)
        carry = (s0, x0, jnp.zeros((), jnp.int32))
        planner = self.with_budget(iterations)
        outs = []
        # A Python loop over one jitted control step: each replan is a full jitted
        # plan, so the loop costs nothing measurable and gives a progress bar.
        for i in tqdm(range(steps), desc=f"mpc {self.name}", disable=not progress, leave=False):
            carry, out = _mpc_step(planner, task, backend, iterations, params, real_params,
                                   carry, keys[i])
            outs.append(out)
        s_last, _, spent = carry
        states, controls, stages, plan_costs, sens = jax.tree.map(lambda *a: jnp.stack(a), *outs)
        stage_total = jnp.sum(stages)
        return MPCResult(
            states=jnp.concatenate([task.state_vector(s0)[None], states], axis=0),
            controls=controls,
            stage_costs=stages,
            episode_cost=stage_total + task.terminal_cost(s_last.qpos, s_last.qvel, sens[-1]),
            plan_costs=plan_costs,
            dynamics_evaluations=spent,
        )


@jax.jit
def _take(tree: Any, idx: Array) -> Any:
    """Rows ``idx`` of every array of a pytree, in one dispatch."""
    return jax.tree.map(lambda a: a[idx], tree)


@partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _plan_batch(planner, task, backend, iterations, s0, x0, keys, params, levels) -> PlanResult:
    def single(s0, x0, key, params, level):
        state = planner.init(task, x0, key, s0=s0, params=params, backend=backend,
                             noise_level=level)

        def body(state, _):
            state = planner.step(state)
            return state, state.best_cost

        state, history = jax.lax.scan(body, state, None, length=iterations)
        return state, history

    final, history = jax.vmap(single)(s0, x0, keys, params, levels)
    return PlanResult(
        best_x=final.best_x,
        best_cost=final.best_cost,
        cost_history=history,
        dynamics_evaluations=final.evaluations,
        iterations=iterations,
        final=final,
    )


def mpc_control_step(planner, task, backend, iterations, params, real_params, carry, key,
                     observed=None):
    """One MPC control step: replan from the (observed) state, apply the first knot.

    Args:
        planner, task, backend: as in :meth:`Planner.mpc`.
        iterations: SBPC iterations of this replan.
        params: the planner's model parameters.
        real_params: the executed model's parameters.
        carry: ``(state, warm_start, evaluations_so_far)``.
        key: PRNG key of this replan.
        observed: the state estimate the planner plans from (default the true state;
            e.g. a noisy estimate); the real model always steps the true state.

    Returns:
        The next carry and ``(state_vector, applied_knot, stage_cost, plan_cost,
        last_sensordata)`` of this step.
    """
    s, x, spent = carry
    state = planner.init(task, x, key, s0=s if observed is None else observed, params=params,
                         backend=backend)
    state = jax.lax.fori_loop(0, iterations, lambda _, st: planner.step(st), state)
    u = state.best_x[0]
    traj = backend.rollout(
        task, real_params, s, jnp.broadcast_to(u, (1, task.steps_per_knot, task.nu))
    )
    traj = jax.tree.map(lambda a: a[0], traj)
    stage = task.dt * jnp.sum(
        jax.vmap(task.running_cost)(traj.qpos, traj.qvel, traj.sensordata, traj.ctrl)
    )
    s_next = SimState(traj.qpos[-1], traj.qvel[-1])
    # Warm-start the next replan with the plan shifted by one knot.
    x_next = jnp.concatenate([state.best_x[1:], state.best_x[-1:]], axis=0)
    out = (task.state_vector(s_next), u, stage, state.best_cost, traj.sensordata[-1])
    return (s_next, x_next, spent + state.evaluations), out


_mpc_step = jax.jit(mpc_control_step, static_argnums=(0, 1, 2, 3))
