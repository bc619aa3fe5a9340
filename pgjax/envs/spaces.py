"""Action and observation spaces: ``Discrete`` and ``Box``.

Spaces are frozen and hashable; their shapes are static. ``contains`` works on concrete
arrays and inside ``jit`` (it returns a boolean array). Both validate their arguments on
construction and store them normalised (``n`` as an ``int``, bounds as floats or nested
tuples of floats, ``shape`` as a tuple of ints), so equal spaces compare and hash equal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.types import Array, PRNGKey


def _is_integer(x: Any) -> bool:
    """A Python or NumPy integer, not a bool."""
    return isinstance(x, int | np.integer) and not isinstance(x, bool | np.bool_)


@dataclass(frozen=True)
class Discrete:
    """Integers ``0 .. n - 1``, scalar, ``int32``.

    Args:
        n: the number of values, a positive integer (a NumPy integer is converted to
            ``int``; floats, bools and strings are refused).
    """

    n: int

    def __post_init__(self) -> None:
        if not _is_integer(self.n) or self.n < 1:
            raise ValueError(
                f"Discrete: n={self.n!r} ({type(self.n).__name__}) is not allowed; "
                "n must be a positive integer (1, 2, ...)"
            )
        object.__setattr__(self, "n", int(self.n))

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


def _normalise_bound(name: str, value: Any, shape: tuple[int, ...]) -> tuple[Any, np.ndarray]:
    """``(hashable value, float64 array broadcast to shape)`` of ``low`` or ``high``."""
    try:
        arr = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"Box: {name}={value!r} is not allowed; {name} must be a number or an array of "
            "numbers (-inf and inf allowed)"
        ) from None
    if np.isnan(arr).any():
        raise ValueError(
            f"Box: {name}={value!r} contains NaN; bounds must be numbers (-inf and inf allowed)"
        )
    try:
        full = np.broadcast_to(arr, shape)
    except ValueError:
        raise ValueError(
            f"Box: {name}={value!r} has shape {arr.shape}, which does not broadcast to "
            f"shape={shape}; give a scalar or an array that broadcasts to {shape}"
        ) from None
    hashable = float(arr) if arr.ndim == 0 else _to_tuple(arr)
    return hashable, full


def _to_tuple(arr: np.ndarray) -> Any:
    if arr.ndim == 0:
        return float(arr)
    return tuple(_to_tuple(a) for a in arr)


@dataclass(frozen=True)
class Box:
    """A box in R^shape with elementwise bounds (``-inf``/``inf`` allowed).

    Args:
        low: lower bounds, a number or an array broadcastable to ``shape``.
        high: upper bounds, the same; ``low <= high`` elementwise, no NaN.
        shape: a tuple of non-negative ints.
        dtype: a floating dtype (``float32`` by default).
    """

    low: float | tuple[Any, ...]
    high: float | tuple[Any, ...]
    shape: tuple[int, ...] = field(default=())
    dtype: jnp.dtype = field(default=jnp.dtype(jnp.float32))

    def __post_init__(self) -> None:
        shape = self.shape
        if not isinstance(shape, tuple) or not all(_is_integer(d) and d >= 0 for d in shape):
            raise ValueError(
                f"Box: shape={shape!r} is not allowed; shape must be a tuple of non-negative "
                "integers, for example () or (4,)"
            )
        shape = tuple(int(d) for d in shape)
        try:
            dtype = jnp.dtype(self.dtype)
        except TypeError:
            dtype = None
        if dtype is None or not jnp.issubdtype(dtype, jnp.floating):
            raise ValueError(
                f"Box: dtype={self.dtype!r} is not allowed; dtype must be a floating dtype "
                "such as jnp.float32"
            )
        low, low_full = _normalise_bound("low", self.low, shape)
        high, high_full = _normalise_bound("high", self.high, shape)
        bad = low_full > high_full
        if bad.any():
            index = tuple(int(i) for i in np.argwhere(bad)[0])
            where = f" at index {index}" if shape else ""
            raise ValueError(
                f"Box: low={self.low!r} exceeds high={self.high!r}{where} "
                f"({low_full[index]} > {high_full[index]}); low must be <= high elementwise"
            )
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "dtype", dtype)
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        low = np.broadcast_to(np.asarray(self.low, np.float32), self.shape)
        high = np.broadcast_to(np.asarray(self.high, np.float32), self.shape)
        return low, high

    def sample(self, key: PRNGKey) -> Array:
        """Uniform in the box where bounded, standard normal where unbounded; ``shape``."""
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
