"""Supervised regression of pi_LM onto planned sequences (eq. (13)), deterministic.

The loss is the mean squared error between the network's offset and the target
offset ``(x - nominal) / scale`` (see :mod:`learning.prior`), i.e. the squared L2
distance of eq. (13) measured in units of each control's half-range and averaged over
samples, knots and controls. Training uses Adam on shuffled minibatches and stops early when the
validation loss has not improved for ``patience`` epochs; the weights of the best
validation epoch are kept. Every random choice (minibatch order) comes from the
``torch.Generator`` it is given and CPU kernels run on one thread, so equal seeds give
bit-identical weights.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import torch
from tqdm.auto import tqdm

from learning.prior import PriorNet, single_cpu_thread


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
) -> FitResult:
    """Regress ``net`` onto (state, plan) pairs with early stopping.

    Args:
        net: the network, trained in place (left at its best validation epoch).
        optimizer: its optimiser (its state carries over between calls).
        train: (states (N, state_dim), plans (N, K, m)) to fit.
        val: held-out pairs for early stopping.
        generator: source of the minibatch order.
        max_epochs: upper bound on passes over the training set.
        batch_size: minibatch size.
        patience: epochs without a validation improvement before stopping.
        on_epoch: called as ``on_epoch(epoch, train_loss, val_loss)`` after each epoch.
        desc: progress-bar label; None hides the bar.

    Returns:
        The losses of the run.
    """
    device = next(net.parameters()).device
    with single_cpu_thread(device):
        x_train, y_train = (torch.as_tensor(a, dtype=torch.float32, device=device) for a in train)
        x_val, y_val = (torch.as_tensor(a, dtype=torch.float32, device=device) for a in val)

        def full_loss(x: torch.Tensor, y: torch.Tensor) -> float:
            with torch.no_grad():
                return float(regression_loss(net, x, y))

        best_val = initial_val = full_loss(x_val, y_val)
        best_train = full_loss(x_train, y_train)
        best_state = copy.deepcopy(net.state_dict())
        best_epoch, stale, epoch = 0, 0, 0
        bar = tqdm(range(1, max_epochs + 1), desc=desc, disable=desc is None, leave=False)
        for epoch in bar:
            net.train()
            order = torch.randperm(x_train.shape[0], generator=generator).to(device)
            total, count = 0.0, 0
            for batch in order.split(batch_size):
                optimizer.zero_grad(set_to_none=True)
                loss = regression_loss(net, x_train[batch], y_train[batch])
                loss.backward()
                optimizer.step()
                total += loss.item() * batch.numel()
                count += batch.numel()
            net.eval()
            train_loss, current = total / count, full_loss(x_val, y_val)
            if on_epoch is not None:
                on_epoch(epoch, train_loss, current)
            bar.set_postfix(train=f"{train_loss:.4g}", val=f"{current:.4g}", refresh=False)
            if current < best_val:
                best_val, best_train, best_epoch, stale = current, train_loss, epoch, 0
                best_state = copy.deepcopy(net.state_dict())
            else:
                stale += 1
                if stale >= patience:
                    break
        net.load_state_dict(best_state)
        return FitResult(initial_val, best_val, best_train, best_epoch, epoch)
