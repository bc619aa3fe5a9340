"""Action and observation spaces: ``Discrete`` and ``Box``.

Spaces are frozen and hashable; their shapes are static. ``contains`` works on concrete
arrays and inside ``jit`` (it returns a boolean array).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.types import Array, PRNGKey


@dataclass(frozen=True)
class Discrete:
    """Integers ``0 .. n - 1``, scalar, ``int32``."""

    n: int

    def __post_init__(self) -> None:
        if int(self.n) < 1:
            raise ValueError(f"Discrete: n={self.n!r} must be a positive integer")

    @property
    def shape(self) -> tuple[int, ...]:
        return ()

    @property
    def dtype(self) -> jnp.dtype:
        return jnp.dtype(jnp.int32)

    def sample(self, key: PRNGKey) -> Array:
        """Uniform sample, shape ``()``."""
        return jax.random.randint(key, (), 0, self.n, dtype=jnp.int32)

    def contains(self, x: Array) -> Array:
        """Whether ``x`` is an integer in range (a boolean array, shape ``()``)."""
        x = jnp.asarray(x)
        if x.shape != () or not jnp.issubdtype(x.dtype, jnp.integer):
            return jnp.asarray(False)
        return (x >= 0) & (x < self.n)

    def dummy(self) -> Array:
        """A valid placeholder value, ``0``."""
        return jnp.zeros((), jnp.int32)


@dataclass(frozen=True)
class Box:
    """A box in R^shape with elementwise bounds (``-inf``/``inf`` allowed)."""

    low: float | tuple[float, ...]
    high: float | tuple[float, ...]
    shape: tuple[int, ...] = field(default=())
    dtype: jnp.dtype = field(default=jnp.dtype(jnp.float32))

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        low = np.broadcast_to(np.asarray(self.low, np.float32), self.shape)
        high = np.broadcast_to(np.asarray(self.high, np.float32), self.shape)
        return low, high

    def sample(self, key: PRNGKey) -> Array:
        """Uniform in the box where bounded, standard normal where unbounded."""
        low, high = self._bounds()
        finite = np.isfinite(low) & np.isfinite(high)
        k_u, k_n = jax.random.split(key)
        lo = jnp.where(finite, low, 0.0)
        hi = jnp.where(finite, high, 1.0)
        u = jax.random.uniform(k_u, self.shape, self.dtype, lo, hi)
        n = jnp.clip(jax.random.normal(k_n, self.shape, self.dtype), low, high)
        return jnp.where(finite, u, n)

    def contains(self, x: Array) -> Array:
        """Whether ``x`` has the right shape and lies in the box (boolean, shape ``()``)."""
        x = jnp.asarray(x)
        if x.shape != self.shape:
            return jnp.asarray(False)
        low, high = self._bounds()
        return jnp.all((x >= low) & (x <= high))

    def dummy(self) -> Array:
        """Zeros of the right shape and dtype (clipped into the box)."""
        low, high = self._bounds()
        return jnp.clip(jnp.zeros(self.shape, self.dtype), low, high)


Space = Discrete | Box
