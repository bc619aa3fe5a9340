"""Small array helpers shared across modules."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from pgjax.types import Array


def masked_mean(x: Array, mask: Array) -> Array:
    """Mean of ``x`` where ``mask`` (0 where the mask is empty)."""
    total = jnp.sum(jnp.where(mask, x, 0.0))
    return total / jnp.maximum(jnp.sum(mask).astype(total.dtype), 1.0)


def block_length(num_steps: int, largest: int = 32) -> int:
    """The largest divisor of ``num_steps`` that is at most ``largest``.

    Loops that may stop early run in blocks of this many steps (a ``scan`` inside a
    ``while_loop``): XLA's per-iteration cost of a while loop is paid once per block.
    """
    return max(d for d in range(1, min(largest, num_steps) + 1) if num_steps % d == 0)


def global_norm(tree: Any) -> Array:
    """The L2 norm of all leaves of a pytree taken together."""
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree.leaves(tree)))
