"""Spaces both ways: ``to_gymnasium_space`` and ``from_gymnasium_space``."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.envs.spaces import Box, Discrete

if TYPE_CHECKING:
    pass


# --------------------------------------------------------------------------- spaces


def to_gymnasium_space(space: Discrete | Box) -> Any:
    """A pgjax space as the equal gymnasium space.

    ``Discrete(n)`` becomes ``gymnasium.spaces.Discrete(n, dtype=np.int32)`` (pgjax's
    actions are ``int32``); ``Box(low, high, shape, dtype)`` becomes
    ``gymnasium.spaces.Box`` with the same bounds (broadcast to ``shape``, infinities
    kept), shape and dtype.

    Raises:
        ValueError: for anything that is not a pgjax ``Discrete`` or ``Box``.
    """
    from gymnasium import spaces

    if isinstance(space, Discrete):
        return spaces.Discrete(space.n, dtype=np.int32)
    if isinstance(space, Box):
        dtype = np.dtype(space.dtype)
        low = np.broadcast_to(np.asarray(space.low, np.float64), space.shape).astype(dtype)
        high = np.broadcast_to(np.asarray(space.high, np.float64), space.shape).astype(dtype)
        return spaces.Box(low=low, high=high, shape=space.shape, dtype=dtype.type)
    raise ValueError(f"space={space!r} is not allowed: a pgjax Discrete or Box")


def from_gymnasium_space(space: Any) -> Discrete | Box:
    """A gymnasium ``Discrete`` or ``Box`` space as a pgjax space.

    ``Discrete(n, start=s)`` becomes ``Discrete(n)`` (values shifted by ``-s``; pgjax
    values are ``0 .. n - 1``, ``int32``). A floating ``Box`` keeps its bounds (as
    gymnasium stores them, so ``to_gymnasium_space`` of the result equals the space; a
    bound equal everywhere becomes a number), shape and dtype (``float64`` becomes
    ``float32`` unless JAX runs with 64-bit floats); an integer ``Box`` (images) becomes
    a ``float32`` box with the same bounds.

    Raises:
        ValueError: for any other space (``Dict``, ``Tuple``, ``MultiDiscrete``, ...).
    """
    from gymnasium import spaces

    if isinstance(space, spaces.Discrete):
        return Discrete(int(space.n))
    if isinstance(space, spaces.Box):
        dtype = np.dtype(space.dtype)
        if not np.issubdtype(dtype, np.floating):
            dtype = np.dtype(np.float32)
        dtype = np.dtype(jax.dtypes.canonicalize_dtype(dtype))
        shape = tuple(int(d) for d in space.shape)
        return Box(_as_bound(space.low), _as_bound(space.high), shape, jnp.dtype(dtype))
    raise ValueError(
        f"the gymnasium space {space!r} is not supported: pgjax environments have Discrete "
        "or Box observation and action spaces (flatten others with gymnasium's wrappers, "
        "for example gymnasium.wrappers.FlattenObservation)"
    )


def _as_bound(value: Any) -> float | tuple[Any, ...]:
    """A gymnasium bound array as a pgjax one: a float where every entry is the same,
    else nested tuples of floats."""
    arr = np.asarray(value, np.float64)
    if arr.size and np.all(arr == arr.flat[0]):
        return float(arr.flat[0])

    def nested(x: Any) -> Any:
        return tuple(nested(v) for v in x) if isinstance(x, list) else float(x)

    return nested(arr.tolist())  # type: ignore[no-any-return]


# --------------------------------------------------------------------------- keys
