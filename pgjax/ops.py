"""Small array helpers shared across modules."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from pgjax.types import Array, PRNGKey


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


class _Blocks(NamedTuple):
    """The loop state of ``scan_blocks``: blocks run, the scan's carry, the folded outputs."""

    block: Array
    carry: Any
    outputs: Any


def scan_blocks(step: Callable[[Any, Any], tuple[Any, Any]], carry: Any, xs: Any,
                num_steps: int, go_on: Callable[[Array, Any], Array],
                keep_outputs: bool = False,
                fold: Callable[[Any, Any, Array], Any] | None = None,
                initial: Any = None) -> tuple[Any, Array, Any]:
    """``lax.scan(step, carry, xs)`` over ``num_steps`` steps (``xs`` leaves ``[T, ...]``),
    run in blocks of ``block_length(num_steps)`` steps inside a ``while_loop`` that runs
    block ``i`` only while ``go_on(i, carry)``: the one early-stopping loop (whole-episode
    rollouts stop once every episode has ended; per-step REINFORCE once the steps left are
    padding).

    Each block's outputs are either written into a ``[num_steps, ...]`` buffer
    (``keep_outputs``; steps never run leave zeros) or folded, ``fold(acc, outputs, i)``
    from ``initial``, or dropped.

    Returns:
        ``(carry, blocks_run, outputs)`` (the buffer, the fold, or ``None``).
    """
    block = block_length(num_steps)
    num_blocks = num_steps // block
    block_xs = jax.tree.map(lambda x: x.reshape((num_blocks, block) + x.shape[1:]), xs)
    outputs = initial
    if keep_outputs:
        example = jax.eval_shape(step, carry, jax.tree.map(lambda x: x[0], xs))[1]
        outputs = jax.tree.map(lambda x: jnp.zeros((num_steps,) + x.shape, x.dtype), example)

    def cond(state: _Blocks) -> Array:
        return (state.block < num_blocks) & go_on(state.block, state.carry)

    def loop(state: _Blocks) -> _Blocks:
        i = state.block
        c, chunk = jax.lax.scan(step, state.carry, jax.tree.map(lambda x: x[i], block_xs))
        out = state.outputs
        if keep_outputs:
            out = jax.tree.map(
                lambda b, x: jax.lax.dynamic_update_slice_in_dim(b, x, i * block, axis=0),
                out, chunk)
        elif fold is not None:
            out = fold(out, chunk, i)
        return _Blocks(i + 1, c, out)

    final = jax.lax.while_loop(cond, loop, _Blocks(jnp.zeros((), jnp.int32), carry, outputs))
    return final.carry, final.block, final.outputs


def global_norm(tree: Any) -> Array:
    """The L2 norm of all leaves of a pytree taken together."""
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree.leaves(tree)))


PACKED_SHUFFLE_MAX = 4096  # largest n shuffled by one packed sort (>= 20 random bits)


def permutations(key: PRNGKey, num: int, n: int) -> Array:
    """``num`` independent random permutations of ``range(n)``, int32 ``[num, n]``.

    For ``n <= PACKED_SHUFFLE_MAX`` each row is one sort of ``uint32`` words holding random
    bits above the index (``b = ceil(log2 n)`` low bits): XLA's CPU sort of a single
    ``uint32`` array is several times faster than the key-value sort of an argsort or of
    ``jax.random.permutation``, which dominated PPO's minibatch shuffling. Indices whose
    ``32 - b`` random bits coincide keep their index order; that happens to a given pair
    with probability ``2^(b - 32)`` (about 6e-5 per pair at ``n = 512``). Larger ``n``
    uses ``jax.random.permutation`` per row.
    """
    if n > PACKED_SHUFFLE_MAX:
        return jax.vmap(lambda k: jax.random.permutation(k, n))(jax.random.split(key, num))
    bits = max(1, (n - 1).bit_length())
    index_mask = jnp.uint32((1 << bits) - 1)
    words = jax.random.bits(key, (num, n), jnp.uint32) & ~index_mask
    words = words | jnp.arange(n, dtype=jnp.uint32)
    return (jnp.sort(words, axis=-1) & index_mask).astype(jnp.int32)


def all_finite(tree: Any, nan_only: bool = False) -> Array:
    """Whether every float leaf of ``tree`` is finite (``nan_only``: holds no NaN), a
    ``[]`` boolean (true for a tree without float leaves)."""
    check = (lambda x: ~jnp.isnan(x)) if nan_only else jnp.isfinite
    leaves = [jnp.all(check(x)) for x in jax.tree.leaves(tree)
              if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)


def select_rows(rows: Array, on_true: Any, on_false: Any) -> Any:
    """Leaves ``[B, ...]``: those of ``on_true`` in the rows where ``rows[B]`` is true,
    else those of ``on_false`` (the two trees have one structure)."""
    return jax.tree.map(
        lambda a, b: jnp.where(rows.reshape(rows.shape + (1,) * (a.ndim - 1)), a, b),
        on_true, on_false)


def reset_memory(memory: Any, done: Array) -> Any:
    """A policy's memory (leaves ``[B, ...]``) with the rows where ``done[B]`` is true set
    to zeros, the memory at an episode's start."""
    return select_rows(done, jax.tree.map(jnp.zeros_like, memory), memory)
