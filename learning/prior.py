"""The learned prior pi_LM: an MLP from the flat state vector s0 to a plan x (K x m).

A *conditioned* prior also reads the model it plans for: its input is the state vector
followed by the parameter vector p (``task.param_vector``, the randomised fields of
f_sim or f_real), ``z = [s0, p]``; an unconditioned one reads ``z = s0``. The network
predicts the plan's *offset* from the task's nominal plan (``task.nominal_controls()``,
what every planner uses when it is given no warm start), in units of the control ranges:

    x = clip(nominal + scale * net((z - mean) / std), u_min, u_max)

where ``scale`` is half of each control's range (1 for unbounded controls). The last
layer starts at zero, so an untrained prior returns exactly the nominal plan: it is
eq. (11)'s zero mapping expressed in this codebase's "no prior" (zeros clipped to the
bounds for most tasks, the keyframe control for the crane and the cube), and planning
from it is bit-for-bit planning without a prior.

The JAX <-> PyTorch hand-off goes through DLPack: a batch of state vectors becomes a
tensor without a copy when both frameworks share the device, and the plans come back
the same way.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
import torch
from torch import nn

if TYPE_CHECKING:
    from sbnc.tasks import ModelParams, SimState, Task

STD_FLOOR = 1e-6
"""Input components whose spread is below this are not rescaled (std set to 1): the
crane's rho starts at rest, so its velocities are all exactly zero, and most of its
parameter vector is never randomised."""


class PriorNet(nn.Module):
    """The MLP of pi_LM with its normalisation and output mapping as buffers.

    Every constant the forward pass needs (input statistics, nominal plan, control
    scale and bounds) is a buffer, so the state dict alone rebuilds the function.
    ``state_mean`` and ``state_std`` are the statistics of the whole input: the state
    vector, then the parameter vector of a conditioned prior.

    Args:
        state_dim: length of the state vector.
        num_knots: K.
        nu: m.
        hidden: widths of the hidden layers.
        param_dim: length of the parameter vector it reads; 0 for a prior of the state
            alone.
    """

    def __init__(
        self, state_dim: int, num_knots: int, nu: int, hidden: Sequence[int], param_dim: int = 0
    ) -> None:
        super().__init__()
        self.state_dim, self.num_knots, self.nu = state_dim, num_knots, nu
        self.param_dim = param_dim
        self.hidden = tuple(int(h) for h in hidden)
        inputs = state_dim + param_dim
        widths = (inputs, *self.hidden, num_knots * nu)
        # skip_init: the weights are set by ``reset`` from an explicit generator, so
        # building a network never draws from (or depends on) torch's global RNG.
        self.layers = nn.ModuleList(
            nn.utils.skip_init(nn.Linear, a, b) for a, b in itertools.pairwise(widths)
        )
        self.activation = nn.SiLU()
        self.register_buffer("state_mean", torch.zeros(inputs))
        self.register_buffer("state_std", torch.ones(inputs))
        self.register_buffer("nominal", torch.zeros(num_knots, nu))
        self.register_buffer("scale", torch.ones(nu))
        self.register_buffer("u_min", torch.full((nu,), -torch.inf))
        self.register_buffer("u_max", torch.full((nu,), torch.inf))

    @staticmethod
    def state_shapes(
        state_dim: int, num_knots: int, nu: int, hidden: Sequence[int], param_dim: int = 0
    ) -> dict[str, tuple[int, ...]]:
        """The shape of every state dict entry of a network of these sizes.

        What :meth:`state_dict` of ``PriorNet(state_dim, num_knots, nu, hidden, param_dim)``
        holds, computed without building (and allocating) the network, so a checkpoint's
        tensors can be checked against its stated sizes before anything is allocated.
        """
        inputs = state_dim + param_dim
        widths = (inputs, *hidden, num_knots * nu)
        shapes: dict[str, tuple[int, ...]] = {}
        for i, (a, b) in enumerate(itertools.pairwise(widths)):
            shapes[f"layers.{i}.weight"] = (b, a)
            shapes[f"layers.{i}.bias"] = (b,)
        shapes.update(
            state_mean=(inputs,),
            state_std=(inputs,),
            nominal=(num_knots, nu),
            scale=(nu,),
            u_min=(nu,),
            u_max=(nu,),
        )
        return shapes

    def reset(self, generator: torch.Generator) -> None:
        """Initialise the weights: PyTorch's default scheme, the last layer zero (eq. (11)).

        Args:
            generator: the source of the hidden layers' random weights.
        """
        with torch.no_grad():
            for layer in self.layers[:-1]:
                # The same fan-in uniform bounds nn.Linear.reset_parameters uses.
                bound = 1.0 / np.sqrt(layer.in_features)
                layer.weight.uniform_(-bound, bound, generator=generator)
                layer.bias.uniform_(-bound, bound, generator=generator)
            self.layers[-1].weight.zero_()
            self.layers[-1].bias.zero_()

    def ignore_inputs(self, mask: np.ndarray) -> None:
        """Zero the first layer's weights of the inputs where ``mask`` is True.

        For inputs that are constant in training (parameters the randomisation never
        varies): normalised to zero there, they get no gradient, so their weights stay
        zero and the network ignores their values, which it has never seen vary.

        Args:
            mask: (state_dim + param_dim,) booleans.
        """
        with torch.no_grad():
            weight = self.layers[0].weight
            weight[:, torch.as_tensor(np.asarray(mask, bool), device=weight.device)] = 0.0

    def offset(self, inputs: torch.Tensor) -> torch.Tensor:
        """The network's raw output: the plan's offset from nominal over ``scale``.

        Args:
            inputs: (B, state_dim + param_dim) inputs (:func:`prior_inputs`).

        Returns:
            (B, K, m); training regresses this onto ``(x - nominal) / scale``.
        """
        h = (inputs - self.state_mean) / self.state_std
        for layer in self.layers[:-1]:
            h = self.activation(layer(h))
        return self.layers[-1](h).reshape(-1, self.num_knots, self.nu)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        """The plan x = clip(nominal + scale * offset), (B, K, m)."""
        x = self.nominal + self.scale * self.offset(inputs)
        return torch.clamp(x, self.u_min, self.u_max)

    def target_offset(self, plans: torch.Tensor) -> torch.Tensor:
        """The regression target for plans x: ``(x - nominal) / scale``."""
        return (plans - self.nominal) / self.scale


def control_scale(task: Task) -> np.ndarray:
    """Half of each control's range; 1 where a control is unbounded."""
    lo, hi = np.asarray(task.u_min), np.asarray(task.u_max)
    half = 0.5 * (hi - lo)
    return np.where(np.isfinite(half) & (half > 0), half, 1.0).astype(np.float32)


def state_statistics(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-component mean and standard deviation of state vectors (N, state_dim).

    Components that do not vary (std below :data:`STD_FLOOR`) keep std 1, so they are
    only centred, not blown up.
    """
    states = np.asarray(states, np.float64)
    mean, std = states.mean(axis=0), states.std(axis=0)
    std = np.where(std < STD_FLOOR, 1.0, std)
    return mean.astype(np.float32), std.astype(np.float32)


def prior_inputs(states: np.ndarray, params: np.ndarray | None = None) -> np.ndarray:
    """The network's inputs: state vectors (N, state_dim), then parameter vectors (N, P).

    Args:
        states: flat state vectors.
        params: flat parameter vectors (``task.param_vector``) for a conditioned prior;
            None for a prior of the state alone.
    """
    states = np.asarray(states, np.float32)
    if params is None:
        return states
    return np.concatenate([states, np.asarray(params, np.float32)], axis=1)


def check_fits(
    task: Task,
    prior_task: str,
    state_dim: int,
    num_knots: int,
    nu: int,
    source: str = "prior",
    error: type[ValueError] = ValueError,
    param_dim: int = 0,
) -> None:
    """Raise ``error`` unless a prior trained for ``prior_task`` with these sizes fits ``task``.

    The one compatibility check of priors, used both for a built :class:`Prior` and for a
    checkpoint before its weights are loaded.

    Args:
        task: the task the prior is to be used with.
        prior_task: the name of the task the prior was trained for.
        state_dim: the length of the state vector it reads.
        num_knots: K of the plans it returns.
        nu: m of the plans it returns.
        source: names the prior in the message (e.g. ``"checkpoint runs/x/best.pt"``).
        error: the ValueError subclass to raise.
        param_dim: the length of the parameter vector it reads (0: none).

    Raises:
        ValueError: (``error``) naming the task, or every size, that differs.
    """
    if prior_task != task.name:
        raise error(f"{source} is for task {prior_task!r}, not {task.name!r}")
    problems = [
        f"{field} {have} (prior) vs {want} (task)"
        for field, have, want in (
            ("state_dim", state_dim, task.state_dim),
            ("num_knots", num_knots, task.num_knots),
            ("nu", nu, task.nu),
            ("param_dim", param_dim, task.param_dim if param_dim else 0),
        )
        if have != want
    ]
    if problems:
        raise error(f"{source} does not fit task {task.name!r}: {'; '.join(problems)}")


def _shares_memory_space(array: jax.Array, device: torch.device) -> bool:
    """Whether DLPack can hand ``array`` to ``device`` (both host, or both accelerators)."""
    return (array.device.platform == "cpu") == (device.type == "cpu")


def to_torch(array: jax.Array, device: torch.device) -> torch.Tensor:
    """A JAX array as a tensor on ``device``: zero-copy (DLPack) when the device matches."""
    if not _shares_memory_space(array, device):
        # A copy the tensor owns: np.asarray would be a read-only view of JAX's host
        # buffer, which torch warns about and a write would corrupt.
        return torch.as_tensor(np.array(array), device=device)
    tensor = torch.from_dlpack(array)
    return tensor if tensor.device == device else tensor.to(device)


def to_jax(tensor: torch.Tensor, like: jax.Array) -> jax.Array:
    """A tensor as a JAX array on ``like``'s device: zero-copy (DLPack) when it matches.

    The result is placed explicitly because an array left committed to another device
    would make the jitted planner that consumes it run there.
    """
    tensor = tensor.detach().contiguous()
    if _shares_memory_space(like, tensor.device):
        array = jax.dlpack.from_dlpack(tensor)
    else:
        array = jnp.asarray(tensor.cpu().numpy())
    return jax.device_put(array, like.device)


class Prior:
    """pi_LM as a warm-start source: state vectors (B, state_dim) -> plans (B, K, m).

    Call it outside ``jit`` on a concrete JAX array; the output is a JAX array on the
    input's device, ready to be any planner's ``x0_batch``::

        x0 = prior(task.state_vector(s0_batch))
        result = planner.plan(task, s0_batch, x0, key, iterations)

    A conditioned prior (``param_dim > 0``) also takes the parameter vectors of the
    models to plan for; :func:`warm_start` passes them.

    Attributes:
        task_name: the task it was trained for.
        net: the PyTorch module (weights, statistics and output mapping).
        device: the torch device it runs on.
    """

    def __init__(self, task_name: str, net: PriorNet, device: torch.device | str = "cpu") -> None:
        self.task_name = task_name
        self.device = torch.device(device)
        self.net = net.to(self.device)

    @classmethod
    def zero(
        cls,
        task: Task,
        hidden: Sequence[int],
        seed: int = 0,
        state_stats: tuple[np.ndarray, np.ndarray] | None = None,
        device: torch.device | str = "cpu",
        conditioned: bool = False,
    ) -> Prior:
        """An untrained prior for ``task``: pi_LM^0, which returns the nominal plan.

        Args:
            task: the task.
            hidden: hidden layer widths.
            seed: seeds the hidden layers' initial weights.
            state_stats: (mean, std) of the inputs (:func:`prior_inputs`); default no
                normalisation.
            device: torch device.
            conditioned: read the model's parameter vector too.
        """
        param_dim = task.param_dim if conditioned else 0
        net = PriorNet(task.state_dim, task.num_knots, task.nu, hidden, param_dim)
        net.reset(torch.Generator().manual_seed(seed))
        buffers = {
            "nominal": np.asarray(task.nominal_controls(), np.float32),
            "scale": control_scale(task),
            "u_min": np.asarray(task.u_min, np.float32),
            "u_max": np.asarray(task.u_max, np.float32),
        }
        if state_stats is not None:
            buffers["state_mean"], buffers["state_std"] = state_stats
        with torch.no_grad():
            for name, value in buffers.items():
                getattr(net, name).copy_(torch.tensor(np.asarray(value, np.float32)))
        return cls(task.name, net, device)

    @property
    def state_dim(self) -> int:
        """Length of the state vector it reads."""
        return self.net.state_dim

    @property
    def num_knots(self) -> int:
        """K of the plans it returns."""
        return self.net.num_knots

    @property
    def nu(self) -> int:
        """m of the plans it returns."""
        return self.net.nu

    @property
    def param_dim(self) -> int:
        """Length of the parameter vector it reads; 0 if it reads the state alone."""
        return self.net.param_dim

    def check_task(self, task: Task) -> None:
        """Raise ValueError unless this prior fits ``task`` (see :func:`check_fits`)."""
        check_fits(
            task,
            self.task_name,
            self.state_dim,
            self.num_knots,
            self.nu,
            param_dim=self.param_dim,
        )

    def __call__(self, states: jax.Array, params: jax.Array | None = None) -> jax.Array:
        """Plans for a batch of state vectors (and, if conditioned, parameter vectors).

        Args:
            states: (B, state_dim) flat state vectors (``task.state_vector``).
            params: (B, param_dim) parameter vectors (``task.param_vector``), required by
                a conditioned prior and refused by one of the state alone.

        Returns:
            (B, K, m) float32 control knots, within the control bounds.
        """
        states = jnp.asarray(states, jnp.float32)
        if states.ndim != 2 or states.shape[1] != self.state_dim:
            raise ValueError(
                f"prior expects state vectors of shape (B, {self.state_dim}), got {states.shape}"
            )
        if self.param_dim:
            if params is None:
                raise ValueError(
                    "this prior is conditioned on the model: pass its parameter vectors"
                )
            params = jnp.asarray(params, jnp.float32)
            if params.shape != (states.shape[0], self.param_dim):
                raise ValueError(
                    f"prior expects parameter vectors of shape ({states.shape[0]}, "
                    f"{self.param_dim}), got {params.shape}"
                )
            states = jnp.concatenate([states, params], axis=1)
        elif params is not None:
            raise ValueError("this prior reads the state alone; it takes no parameter vectors")
        with torch.inference_mode():
            plans = self.net(to_torch(states, self.device))
        return to_jax(plans, states)


def param_vectors(task: Task, params: ModelParams | None, batch: int) -> jax.Array:
    """(B, param_dim) parameter vectors of a batch of models; None is f_sim for each."""
    if params is None:
        return jnp.broadcast_to(task.param_vector(task.nominal_params()), (batch, task.param_dim))
    return jax.vmap(task.param_vector)(params)


def warm_start(
    prior: Prior | None, task: Task, s0_batch: SimState, params: ModelParams | None = None
) -> jax.Array:
    """The warm starts x0 (B, K, m) for a batch of initial states.

    Args:
        prior: the learned prior, or None for no prior (the nominal plan for every state,
            what planners use when given no ``x0_batch``).
        task: the task (checked against the prior).
        s0_batch: initial states with a leading batch axis.
        params: the model each state is planned under (leading axis B), which a
            conditioned prior reads; None for the nominal model f_sim. A prior of the
            state alone ignores it.

    Raises:
        ValueError: if the prior was trained for another task or other dimensions.
    """
    batch = s0_batch.qpos.shape[0]
    if prior is None:
        return jnp.broadcast_to(task.nominal_controls(), (batch, task.num_knots, task.nu))
    prior.check_task(task)
    vectors = param_vectors(task, params, batch) if prior.param_dim else None
    return prior(task.state_vector(s0_batch), vectors)
