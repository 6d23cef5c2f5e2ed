"""Array trees (pytrees) shared by every layer."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp


def batched(tree: Any, batch: int) -> Any:
    """Every array of a pytree repeated along a new leading axis of size ``batch``.

    The repeat is a broadcast (no copy until an operation writes to it).
    """
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (batch, *jnp.shape(a))), tree)
