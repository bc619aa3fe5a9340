"""What ``GymEnv`` and ``GymVectorEnv`` share: the key streams, the jitted reset and step
functions (compiled once per environment), drawing and resolving environments."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.envs.brax import BraxEnv
from pgjax.envs.core import Environment
from pgjax.envs.drawing import StateDrawer, can_draw
from pgjax.envs.registry import make
from pgjax.types import Array, PRNGKey, TimeStep

if TYPE_CHECKING:
    pass



_DEFAULT_FPS = 20  # pgjax render's 50 ms frames, for environments without a time step



def _seed_key(seed: Any) -> PRNGKey:
    """``jax.random.key(seed)`` for any non-negative integer seed (JAX's own keeps only 32
    bits without 64-bit mode; higher bits are folded in).

    Raises:
        ValueError: for a negative seed or one that is not an integer.
    """
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed={seed!r} is not allowed: a non-negative integer or None")
    seed = int(seed)
    key = jax.random.key(seed & 0xFFFFFFFF)
    high = seed >> 32
    while high:
        key = jax.random.fold_in(key, high & 0xFFFFFFFF)
        high >>= 32
    return key


def _stack_keys(keys: Sequence[PRNGKey]) -> PRNGKey:
    return jax.random.wrap_key_data(jnp.stack([jax.random.key_data(k) for k in keys]))


def _fresh_seed(rng: np.random.Generator) -> int:
    """A seed for an environment reset without one before it was ever seeded."""
    return int(rng.integers(0, 2**63 - 1))


# --------------------------------------------------------------------------- jitted functions


class _Ref:
    """An environment as a static ``jit`` argument, hashed and compared by identity (so an
    environment class that defines ``__eq__`` without ``__hash__`` works too)."""

    __slots__ = ("env",)

    def __init__(self, env: Environment):
        self.env = env

    def __hash__(self) -> int:
        return id(self.env)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Ref) and other.env is self.env


class _Batch(NamedTuple):
    """What a vector step returns, leaves ``[B, ...]``."""

    obs: Any
    reward: Array
    terminated: Array
    truncated: Array
    final_obs: Any
    info: Any
    reset_info: Any


def _where(mask: Array, on_true: Any, on_false: Any) -> Any:
    """Per-environment selection of batched pytrees (``mask`` ``[B]``)."""
    pick = jax.vmap(lambda m, a, b: jax.tree.map(lambda x, y: jnp.where(m, x, y), a, b))
    return pick(mask, on_true, on_false)


_split = jax.vmap(lambda k: tuple(jax.random.split(k)))


@functools.partial(jax.jit, static_argnums=0)
def _reset_one(ref: _Ref, key: PRNGKey, params: Any) -> tuple[PRNGKey, Any, TimeStep]:
    key, k_reset = jax.random.split(key)
    state, ts = ref.env.reset(k_reset, params)
    return key, state, ts


@functools.partial(jax.jit, static_argnums=0)
def _step_one(ref: _Ref, key: PRNGKey, state: Any, action: Array, params: Any
              ) -> tuple[PRNGKey, Any, TimeStep]:
    key, k_step = jax.random.split(key)
    state, ts = ref.env.step(k_step, state, action, params)
    return key, state, ts


@functools.partial(jax.jit, static_argnums=0)
def _reset_all(ref: _Ref, keys: PRNGKey, params: Any) -> tuple[PRNGKey, Any, TimeStep]:
    keys, k_reset = _split(keys)
    state, ts = jax.vmap(ref.env.reset, in_axes=(0, None))(k_reset, params)
    return keys, state, ts


@functools.partial(jax.jit, static_argnums=0)
def _reset_some(ref: _Ref, keys: PRNGKey, mask: Array, state: Any, obs: Any, params: Any
                ) -> tuple[PRNGKey, Any, Any, Any]:
    new_keys, k_reset = _split(keys)
    fresh, ts = jax.vmap(ref.env.reset, in_axes=(0, None))(k_reset, params)
    return (_where(mask, new_keys, keys), _where(mask, fresh, state),
            _where(mask, ts.obs, obs), ts.info)


@functools.partial(jax.jit, static_argnums=0)
def _step_same(ref: _Ref, keys: PRNGKey, state: Any, actions: Array, params: Any
               ) -> tuple[PRNGKey, Any, _Batch]:
    """SAME_STEP: step, and where an episode ended continue from a reset drawn from the
    next key of that environment's stream (what ``reset()`` of ``to_gymnasium`` draws)."""
    keys, k_step = _split(keys)
    state, ts = jax.vmap(ref.env.step, in_axes=(0, 0, 0, None))(k_step, state, actions, params)
    done = ts.terminated | ts.truncated
    after, k_reset = _split(keys)
    fresh, rts = jax.vmap(ref.env.reset, in_axes=(0, None))(k_reset, params)
    out = _Batch(_where(done, rts.obs, ts.obs), ts.reward, ts.terminated, ts.truncated,
                 ts.obs, ts.info, rts.info)
    return _where(done, after, keys), _where(done, fresh, state), out


@functools.partial(jax.jit, static_argnums=0)
def _step_next(ref: _Ref, keys: PRNGKey, state: Any, actions: Array, needs_reset: Array,
               params: Any) -> tuple[PRNGKey, Any, _Batch]:
    """NEXT_STEP: environments whose episode ended on the previous step reset (reward 0,
    no flags) instead of stepping; each draws one key either way."""
    keys, k = _split(keys)
    stepped, ts = jax.vmap(ref.env.step, in_axes=(0, 0, 0, None))(k, state, actions, params)
    fresh, rts = jax.vmap(ref.env.reset, in_axes=(0, None))(k, params)
    obs = _where(needs_reset, rts.obs, ts.obs)
    out = _Batch(obs, jnp.where(needs_reset, 0.0, ts.reward), ts.terminated & ~needs_reset,
                 ts.truncated & ~needs_reset, obs, ts.info, rts.info)
    return keys, _where(needs_reset, fresh, stepped), out


# --------------------------------------------------------------------------- drawing


def _render_fps(env: Environment, params: Any) -> int:
    """Frames per second of real time: ``1 / dt`` of the environment's time step (a
    ``dt`` or ``tau`` params field, or brax's ``dt``), else 20."""
    base = env.unwrapped
    dt = None
    fields = ({f.name: getattr(params, f.name) for f in dataclasses.fields(params)}
              if dataclasses.is_dataclass(params) and not isinstance(params, type) else {})
    for name in ("dt", "tau"):
        if name in fields:
            dt = fields[name]
            break
    if dt is None and isinstance(base, BraxEnv):
        dt = getattr(base.env, "dt", None)
    try:
        value = float(np.asarray(dt))
    except (TypeError, ValueError):
        return _DEFAULT_FPS
    return max(1, round(1.0 / value)) if value > 0 else _DEFAULT_FPS


class _Painter:
    """Draws ``env.unwrapped``'s state with pgjax's own drawing code (``pgjax.render``),
    reached through the wrappers' ``unwrapped_state``."""

    def __init__(self, env: Environment, params: Any, size: tuple[int, int]):
        key = jax.random.key(0)
        want = jax.eval_shape(lambda k: env.unwrapped.reset(k, params)[0], key)
        try:
            mine = jax.eval_shape(lambda k: env.unwrapped_state(env.reset(k, params)[0]), key)
        except (AttributeError, TypeError, ValueError):
            mine = None  # a wrapper reached into a state that is not its own
        if jax.tree.structure(mine) != jax.tree.structure(want):  # type: ignore[operator]
            raise ValueError(f"{env.name}: render_mode='rgb_array' needs the unwrapped "
                             "environment's state, which a wrapper's unwrapped_state does "
                             "not give (a wrapper whose state holds the inner one says where "
                             "with inner_state)")
        self.env = env
        self.drawer = StateDrawer(env, params, *size)

    def frame(self, state: Any) -> np.ndarray:
        """``[height, width, 3]`` uint8 picture of one (wrapped) state."""
        inner = jax.device_get(self.env.unwrapped_state(state))
        return np.asarray(self.drawer.frames([inner])[0], np.uint8)


def _painter_of(adapter: Any, entry: str) -> _Painter | None:
    """The painter of a ``GymEnv`` or ``GymVectorEnv`` that is asked to ``render()``, made
    on first use; ``None`` (with gymnasium's warning) without ``render_mode``, gymnasium's
    ``ResetNeeded`` before ``reset()``. ``entry`` names the function that takes
    ``render_mode``."""
    import gymnasium

    if adapter.render_mode is None:
        gymnasium.logger.warn("render() was called with render_mode=None; pass "
                              f"render_mode='rgb_array' to {entry}")
        return None
    if adapter.state is None:
        raise gymnasium.error.ResetNeeded("call reset() before render()")
    if adapter._painter is None:
        adapter._painter = _Painter(adapter.pgjax_env, adapter.pgjax_params, adapter._size)
    return adapter._painter  # type: ignore[no-any-return]


def _check_render(env: Environment, render_mode: str | None, size: Any) -> tuple[int, int]:
    modes = ["rgb_array"] if can_draw(env) else []
    if render_mode is not None and render_mode not in modes:
        can = "render_mode='rgb_array' or None" if modes else \
            "only render_mode=None: pgjax cannot draw this environment"
        raise ValueError(f"{env.name}: render_mode={render_mode!r} is not allowed; {can}")
    try:
        width, height = (int(v) for v in size)
    except (TypeError, ValueError):
        width = height = 0
    if width < 1 or height < 1:
        raise ValueError(f"render_size={size!r} is not allowed: (width, height), two "
                         "positive integers")
    return width, height


# --------------------------------------------------------------------------- resolving


_MADE: dict[str, tuple[Environment, Any]] = {}


def _resolve(env: str | Environment, params: Any) -> tuple[Environment, Any]:
    """``(env, params)``; a registered name is made once per process (so adapters of one
    name share compiled functions)."""
    if isinstance(env, str):
        if env not in _MADE:
            _MADE[env] = make(env)
        built, made = _MADE[env]
        return built, made if params is None else params
    if not isinstance(env, Environment):
        raise ValueError(f"env={env!r} is not allowed: a pgjax Environment or a registered "
                         "name (pgjax.registered_envs())")
    return env, env.default_params if params is None else params


def _numpy_tree(tree: Any) -> Any:
    """Fresh, writable NumPy copies of every leaf."""
    return jax.tree.map(np.array, tree)
