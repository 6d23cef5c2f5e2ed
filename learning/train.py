"""Supervised regression of pi_LM onto planned sequences (eq. (13)), deterministic.

The loss is the mean squared error between the network's offset and the target
offset ``(x - nominal) / scale`` (see :mod:`learning.prior`), i.e. the squared L2
distance of eq. (13) measured in units of each control's half-range and averaged over
samples, knots and controls. Training uses Adam on shuffled minibatches and stops early when the
validation loss has not improved for ``patience`` epochs; the weights of the best
validation epoch are kept. Every random choice (minibatch order) comes from the
``torch.Generator`` it is given, so equal seeds give bit-identical weights under the same
torch thread count. The thread count is the caller's to set (``torch.set_num_threads``):
it fixes the CPU kernels' summation order, so pin it (the command line uses one thread,
which is also the fastest for these small matrices on a busy CPU) for weights that do not
depend on the machine's core count.

With ``world_size > 1`` the same loop runs data-parallel (PyTorch DDP) in spawned worker
processes, one per GPU (NCCL) or, for tests, per CPU process (gloo). Every rank draws the
same minibatch order and takes its share of each minibatch; its loss is scaled so that
DDP's gradient average is the whole minibatch's mean-loss gradient even when the shares
differ in size. The weights therefore follow single-process training up to float
reassociation (sums split across ranks), and the result comes back into ``net``,
``optimizer`` and ``generator`` as if trained in-process.
"""

from __future__ import annotations

import copy
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from learning.checkpoint import to_cpu
from learning.prior import PriorNet
from sbnc.infra.progress import bar as progress_bar


class FitResult(NamedTuple):
    """Losses of one regression (all in the units of the module docstring).

    Attributes:
        initial_val_loss: validation loss before the first update.
        best_val_loss: the lowest validation loss (its weights are kept).
        train_loss: training loss of the kept weights: the mean over the minibatches of
            the kept epoch, or over the training set before training if none improved.
        best_epoch: the kept epoch (1-based; 0 if no epoch improved).
        epochs: epochs run.
    """

    initial_val_loss: float
    best_val_loss: float
    train_loss: float
    best_epoch: int
    epochs: int


def make_optimizer(net: PriorNet, learning_rate: float) -> torch.optim.Adam:
    """Adam over the network's weights (the buffers are constants)."""
    return torch.optim.Adam(net.parameters(), lr=learning_rate)


def regression_loss(net: PriorNet, states: torch.Tensor, plans: torch.Tensor) -> torch.Tensor:
    """Mean squared error of the predicted offsets against the plans' offsets."""
    return torch.mean(torch.square(net.offset(states) - net.target_offset(plans)))


def data_parallel_size(device: torch.device, enabled: bool = True) -> int:
    """How many DDP processes to train with: every visible GPU, else 1 (plain training).

    Args:
        device: the prior's torch device; DDP is used only when it is a GPU.
        enabled: whether data-parallel training is allowed at all.
    """
    if enabled and device.type == "cuda" and torch.cuda.device_count() > 1:
        return torch.cuda.device_count()
    return 1


def fit(
    net: PriorNet,
    optimizer: torch.optim.Optimizer,
    train: tuple[np.ndarray, np.ndarray],
    val: tuple[np.ndarray, np.ndarray],
    generator: torch.Generator,
    max_epochs: int = 200,
    batch_size: int = 64,
    patience: int = 20,
    on_epoch: Callable[[int, float, float], None] | None = None,
    desc: str | None = None,
    world_size: int = 1,
    backend: str | None = None,
) -> FitResult:
    """Regress ``net`` onto (state, plan) pairs with early stopping.

    Args:
        net: the network, trained in place (left at its best validation epoch).
        optimizer: its optimiser over ``net.parameters()`` in one parameter group (its
            state carries over between calls).
        train: (states (N, state_dim), plans (N, K, m)) to fit.
        val: held-out pairs for early stopping.
        generator: source of the minibatch order (advanced as by plain training).
        max_epochs: upper bound on passes over the training set.
        batch_size: minibatch size.
        patience: epochs without a validation improvement before stopping.
        on_epoch: called as ``on_epoch(epoch, train_loss, val_loss)`` after each epoch
            (under DDP, for every epoch once the workers are done).
        desc: progress-bar label; None hides the bar.
        world_size: processes of data-parallel training; 1 trains in this process. More
            spawns worker processes, so a script that calls this must guard its entry
            point with ``if __name__ == "__main__":``.
        backend: the DDP process-group backend: ``"nccl"`` (rank r on GPU r; the default
            when ``net`` is on a GPU) or ``"gloo"`` (every rank on the CPU).

    Returns:
        The losses of the run.
    """
    if not (isinstance(world_size, int) and world_size >= 1):
        raise ValueError(f"world_size must be an integer >= 1, got {world_size!r}")
    options = _Options(max_epochs, batch_size, patience, desc)
    if world_size > 1:
        return _fit_spawned(
            net, optimizer, train, val, generator, options, on_epoch, world_size, backend
        )
    return _train(net, optimizer, train, val, generator, options, on_epoch, None)


class _Options(NamedTuple):
    """The loop settings of :func:`fit`, handed as one value to every rank."""

    max_epochs: int
    batch_size: int
    patience: int
    desc: str | None


class _Replica(NamedTuple):
    """One rank of data-parallel training: its place and its DDP-wrapped loss."""

    rank: int
    world_size: int
    loss: DistributedDataParallel


class _SquaredError(nn.Module):
    """Summed squared offset error of a minibatch share.

    DDP synchronises gradients only through the forward of the module it wraps, so the
    loss is that module's forward rather than a function of ``net``.
    """

    def __init__(self, net: PriorNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, states: torch.Tensor, plans: torch.Tensor) -> torch.Tensor:
        return torch.sum(torch.square(self.net.offset(states) - self.net.target_offset(plans)))


def _train(
    net: PriorNet,
    optimizer: torch.optim.Optimizer,
    train: tuple[np.ndarray, np.ndarray],
    val: tuple[np.ndarray, np.ndarray],
    generator: torch.Generator,
    options: _Options,
    on_epoch: Callable[[int, float, float], None] | None,
    replica: _Replica | None,
) -> FitResult:
    """The epochs of :func:`fit`, in-process (``replica`` None) or as one DDP rank."""
    device = next(net.parameters()).device
    x_train, y_train = (torch.as_tensor(a, dtype=torch.float32, device=device) for a in train)
    x_val, y_val = (torch.as_tensor(a, dtype=torch.float32, device=device) for a in val)
    per_sample = net.num_knots * net.nu

    def full_loss(x: torch.Tensor, y: torch.Tensor) -> float:
        with torch.no_grad():
            return float(regression_loss(net, x, y))

    # Early stopping must branch alike on every rank, so every rank acts on rank 0's
    # losses and on the training-loss sums of all ranks.
    def from_rank0(value: float) -> float:
        if replica is None:
            return value
        tensor = torch.tensor([value], dtype=torch.float64, device=device)
        dist.broadcast(tensor, 0)
        return float(tensor)

    def summed(value: float) -> float:
        if replica is None:
            return value
        tensor = torch.tensor([value], dtype=torch.float64, device=device)
        dist.all_reduce(tensor)
        return float(tensor)

    best_val = initial_val = from_rank0(full_loss(x_val, y_val))
    best_train = from_rank0(full_loss(x_train, y_train))
    best_state = copy.deepcopy(net.state_dict())
    best_epoch, stale, epoch = 0, 0, 0
    bar = progress_bar(
        range(1, options.max_epochs + 1),
        desc=options.desc,
        disable=options.desc is None,
        leave=False,
    )
    for epoch in bar:
        net.train()
        order = torch.randperm(x_train.shape[0], generator=generator).to(device)
        total, count = 0.0, 0
        for batch in order.split(options.batch_size):
            optimizer.zero_grad(set_to_none=True)
            if replica is None:
                loss = regression_loss(net, x_train[batch], y_train[batch])
                loss.backward()
                total += loss.item() * batch.numel()
            else:
                rows = batch.tensor_split(replica.world_size)[replica.rank]
                error = replica.loss(x_train[rows], y_train[rows])
                # DDP averages gradients over ranks, so world_size / (minibatch elements)
                # makes the average the gradient of the whole minibatch's mean loss.
                (error * (replica.world_size / (batch.numel() * per_sample))).backward()
                total += error.item() / per_sample
            optimizer.step()
            count += batch.numel()
        net.eval()
        train_loss = summed(total) / count
        current = from_rank0(full_loss(x_val, y_val))
        if on_epoch is not None:
            on_epoch(epoch, train_loss, current)
        bar.set_postfix(train=f"{train_loss:.4g}", val=f"{current:.4g}", refresh=False)
        if current < best_val:
            best_val, best_train, best_epoch, stale = current, train_loss, epoch, 0
            best_state = copy.deepcopy(net.state_dict())
        else:
            stale += 1
            if stale >= options.patience:
                break
    net.load_state_dict(best_state)
    return FitResult(initial_val, best_val, best_train, best_epoch, epoch)


def _fit_spawned(
    net: PriorNet,
    optimizer: torch.optim.Optimizer,
    train: tuple[np.ndarray, np.ndarray],
    val: tuple[np.ndarray, np.ndarray],
    generator: torch.Generator,
    options: _Options,
    on_epoch: Callable[[int, float, float], None] | None,
    world_size: int,
    backend: str | None,
) -> FitResult:
    """:func:`fit` over ``world_size`` spawned DDP workers; rank 0's outcome is loaded back."""
    device = next(net.parameters()).device
    backend = backend or ("nccl" if device.type == "cuda" else "gloo")
    if backend == "nccl" and torch.cuda.device_count() < world_size:
        raise ValueError(
            f"NCCL training over {world_size} processes needs as many GPUs, "
            f"found {torch.cuda.device_count()}"
        )
    job = {
        # Copies on the CPU: the workers place them on their own devices.
        "net": copy.deepcopy(net).cpu(),
        "optimizer_class": type(optimizer),
        "optimizer_defaults": optimizer.defaults,
        "optimizer_state": to_cpu(optimizer.state_dict()),
        "generator_state": generator.get_state(),
        "train": tuple(np.asarray(a) for a in train),
        "val": tuple(np.asarray(a) for a in val),
        "options": tuple(options),
    }
    with tempfile.TemporaryDirectory(prefix="sbnc-ddp-") as folder:
        # Through a file rather than spawn's arguments: those would share the tensors'
        # memory between the workers, and every rank would then step the same weights.
        torch.save(job, Path(folder) / "job.pt")
        mp.spawn(_worker, args=(world_size, backend, folder), nprocs=world_size, join=True)
        outcome = torch.load(Path(folder) / "outcome.pt", weights_only=False)
    net.load_state_dict(outcome["net"])
    optimizer.load_state_dict(outcome["optimizer"])
    generator.set_state(outcome["generator"])
    if on_epoch is not None:
        for losses in outcome["epochs"]:
            on_epoch(*losses)
    return outcome["result"]


def _worker(rank: int, world_size: int, backend: str, folder: str) -> None:
    """One DDP rank: train the job's network on its share, rank 0 saves the outcome.

    The worker is a process of its own, spawned for this one job: it inherits the parent's
    environment (NCCL settings such as ``NCCL_NVLS_ENABLE`` are the caller's to set there)
    and sets up its own device and threads.
    """
    if backend == "nccl":
        device = torch.device("cuda", rank)
        torch.cuda.set_device(device)
    else:
        device = torch.device("cpu")
        # CPU ranks share the host's cores: one thread each keeps them from oversubscribing
        # it (this process's own setting, not the caller's).
        torch.set_num_threads(1)
    # A file rendezvous in the job's private folder needs no free port.
    dist.init_process_group(
        backend,
        init_method=f"file://{Path(folder) / 'rendezvous'}",
        rank=rank,
        world_size=world_size,
    )
    try:
        job = torch.load(Path(folder) / "job.pt", weights_only=False)
        net = job["net"].to(device)
        optimizer = job["optimizer_class"](net.parameters(), **job["optimizer_defaults"])
        optimizer.load_state_dict(job["optimizer_state"])
        generator = torch.Generator()
        generator.set_state(job["generator_state"])
        loss = DistributedDataParallel(
            _SquaredError(net), device_ids=[rank] if device.type == "cuda" else None
        )
        epochs: list[tuple[int, float, float]] = []
        options = _Options(*job["options"])
        if rank != 0:
            options = options._replace(desc=None)
        result = _train(
            net,
            optimizer,
            job["train"],
            job["val"],
            generator,
            options,
            lambda *losses: epochs.append(losses),
            _Replica(rank, world_size, loss),
        )
        if rank == 0:
            torch.save(
                {
                    "net": to_cpu(net.state_dict()),
                    "optimizer": to_cpu(optimizer.state_dict()),
                    "generator": generator.get_state(),
                    "epochs": epochs,
                    "result": result,
                },
                Path(folder) / "outcome.pt",
            )
    finally:
        dist.destroy_process_group()
