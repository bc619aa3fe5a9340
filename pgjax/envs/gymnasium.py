"""Gymnasium adapters, both ways.

pgjax to gymnasium (fast: one jitted call per step)::

    env = pgjax.envs.gymnasium.to_gymnasium("CartPole-v1", render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

    envs = pgjax.envs.gymnasium.to_gymnasium_vector("CartPole-v1", num_envs=8)  # one vmapped step

``to_gymnasium`` gives a ``gymnasium.Env`` that holds the pgjax state and a PRNG key
between calls: ``reset(seed=s)`` restarts the key stream at ``jax.random.key(s)``, and every
reset or step splits that key (``key, k = jax.random.split(key)``) and uses ``k``, so a
seed gives a reproducible sequence of episodes and ``reset()`` without a seed continues
the stream. The jitted reset and step are shared by every adapter of the same environment
object (compiled once per environment, action dtype and params structure).
``to_gymnasium_vector`` runs ``num_envs`` of these key streams in one vmapped call, with
environment ``i`` seeded by ``seed + i`` as gymnasium's ``SyncVectorEnv`` does, and reports
automatic resets in gymnasium 1.x's ``SAME_STEP`` or ``NEXT_STEP`` layout, so it gives the
same results as a ``SyncVectorEnv`` of ``to_gymnasium`` environments.

gymnasium to pgjax (slow: a host round-trip per step)::

    env, params = pgjax.envs.gymnasium.from_gymnasium("CartPole-v1")
    result = pgjax.train((env, params), "ppo", total_steps=20_000)

``from_gymnasium`` steps a pool of ordinary gymnasium environments from JAX through
``jax.pure_callback``; see ``HostGymEnv`` for how it stays correct under pgjax's automatic
resets, ``vmap`` and episode rollouts, and for its limits.

gymnasium is imported only when one of these functions (or the classes ``GymEnv`` and
``GymVectorEnv``, built on first use) is called: ``import pgjax`` does not import it.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import functools
import threading
import warnings
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.envs.brax import BraxEnv
from pgjax.envs.core import Environment, check_action, make_timestep
from pgjax.envs.drawing import StateDrawer, can_draw, checked_action
from pgjax.envs.registry import make
from pgjax.envs.spaces import Box, Discrete
from pgjax.envs.wrappers import TimeLimit
from pgjax.settings import check_count
from pgjax.types import Array, PRNGKey, TimeStep

if TYPE_CHECKING:
    import gymnasium

RENDER_SIZE = (480, 320)
"""``(width, height)`` of ``render()``'s frames by default (those of ``pgjax render``)."""

AUTORESET_MODES = ("SameStep", "NextStep")
"""The values of ``gymnasium.vector.AutoresetMode`` that ``to_gymnasium_vector`` supports."""

_DEFAULT_FPS = 20  # pgjax render's 50 ms frames, for environments without a time step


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
        return spaces.Box(low=low, high=high, shape=space.shape, dtype=dtype)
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


def _unwrap_path(env: Environment, params: Any) -> list[bool] | None:
    """How to reach ``env.unwrapped``'s state from ``env``'s: for each wrapper, whether its
    state holds the inner one as ``.inner`` (``TimeLimit``, ``EpisodeStats``) or is the
    inner state itself (``AutoReset``); ``None`` if neither. Judged from the states'
    structures (``jax.eval_shape``, nothing runs), not from the wrappers' classes."""
    key = jax.random.key(0)
    path: list[bool] = []
    layer = env
    state = jax.eval_shape(lambda k: layer.reset(k, params)[0], key)
    while layer is not layer.unwrapped:
        inner_env = getattr(layer, "env", None)
        if not isinstance(inner_env, Environment):
            return None
        want = jax.eval_shape(lambda k, e=inner_env: e.reset(k, params)[0], key)
        want_def = jax.tree.structure(want)
        if jax.tree.structure(state) == want_def:  # type: ignore[operator]
            path.append(False)
        elif hasattr(state, "inner") and (
                jax.tree.structure(state.inner) == want_def):  # type: ignore[operator]
            path.append(True)
        else:
            return None
        state, layer = want, inner_env
    return path


def _unwrap_state(path: list[bool], state: Any) -> Any:
    for take_inner in path:
        if take_inner:
            state = state.inner
    return state


class _Painter:
    """Draws ``env.unwrapped``'s state with pgjax's own drawing code (``pgjax.render``)."""

    def __init__(self, env: Environment, params: Any, size: tuple[int, int]):
        path = _unwrap_path(env, params)
        if path is None:
            raise ValueError(f"{env.name}: render_mode='rgb_array' needs the unwrapped "
                             "environment's state, which its wrappers' states do not show")
        self.path = path
        self.drawer = StateDrawer(env, params, *size)

    def frame(self, state: Any) -> np.ndarray:
        """``[height, width, 3]`` uint8 picture of one (wrapped) state."""
        inner = jax.device_get(_unwrap_state(self.path, state))
        return np.asarray(self.drawer.frames([inner])[0], np.uint8)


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


# --------------------------------------------------------------------------- gymnasium.Env


@functools.cache
def _gym_env_class() -> type:
    import gymnasium

    class GymEnv(gymnasium.Env):  # type: ignore[type-arg]
        """A pgjax environment as a ``gymnasium.Env`` (built by ``to_gymnasium``)."""

        def __init__(self, env: Environment, params: Any, render_mode: str | None,
                     render_size: tuple[int, int]):
            self.pgjax_env = env
            self.pgjax_params = params
            self._params = jax.device_put(params)  # not converted again on every step
            self.observation_space = to_gymnasium_space(env.observation_space)
            self.action_space = to_gymnasium_space(env.action_space)
            self.render_mode = render_mode
            self.metadata = {"render_modes": ["rgb_array"] if can_draw(env) else [],
                             "render_fps": _render_fps(env, params)}
            self._ref = _Ref(env)
            self._size = render_size
            self._painter: _Painter | None = None
            self._key: PRNGKey | None = None
            self.state: Any = None  # the pgjax state (None before the first reset)

        def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
                  ) -> tuple[Any, dict[str, Any]]:
            if options:
                raise ValueError(f"options={options!r} is not allowed: pgjax environments "
                                 "take no reset options (None or {})")
            if seed is not None:
                key = _seed_key(seed)
                super().reset(seed=int(seed))
                self._key = key
            elif self._key is None:
                super().reset()
                self._key = _seed_key(_fresh_seed(self.np_random))
            self._key, self.state, ts = _reset_one(self._ref, self._key, self._params)
            obs, info = _numpy_tree((ts.obs, ts.info))
            return obs, info

        def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
            if self.state is None:
                raise gymnasium.error.ResetNeeded("call reset() before step()")
            act = checked_action(self.pgjax_env.action_space, action)
            self._key, self.state, ts = _step_one(self._ref, self._key, self.state, act,
                                                  self._params)
            obs, reward, terminated, truncated, info = _numpy_tree(
                (ts.obs, ts.reward, ts.terminated, ts.truncated, ts.info))
            return obs, float(reward), bool(terminated), bool(truncated), info

        def render(self) -> np.ndarray | None:
            if self.render_mode is None:
                gymnasium.logger.warn("render() was called with render_mode=None; pass "
                                      "render_mode='rgb_array' to to_gymnasium")
                return None
            if self.state is None:
                raise gymnasium.error.ResetNeeded("call reset() before render()")
            if self._painter is None:
                self._painter = _Painter(self.pgjax_env, self.pgjax_params, self._size)
            return self._painter.frame(self.state)

        def __repr__(self) -> str:
            return f"<GymEnv {self.pgjax_env!r}>"

    GymEnv.__module__ = __name__
    return GymEnv


def to_gymnasium(env: str | Environment, params: Any = None, *, render_mode: str | None = None,
                 render_size: tuple[int, int] = RENDER_SIZE) -> gymnasium.Env:  # type: ignore[type-arg]
    """A pgjax environment as a ``gymnasium.Env``.

    The spaces are gymnasium's equals of pgjax's (``to_gymnasium_space``: same dtype,
    bounds and shape; ``Discrete`` is ``int32``). ``reset(seed=None, options=None)`` returns
    ``(obs, info)`` and ``step(action)`` ``(obs, reward, terminated, truncated, info)``:
    observations ``[*obs_shape]`` and info leaves as fresh NumPy arrays, the reward a
    Python float, the flags Python bools (``truncated`` from the environment's
    ``TimeLimit``). A seed restarts the environment's key stream at
    ``jax.random.key(seed)``; ``reset()`` continues it (the first unseeded reset draws a
    seed from ``np_random``, as gymnasium environments do). Every reset and step splits
    the key once: ``key, k = jax.random.split(key)``. Reset and step are jitted once per
    environment object and shared by all its adapters (a registered name is made once per
    process); an action outside the space raises ``ValueError``.

    ``render()`` with ``render_mode="rgb_array"`` returns the current state drawn by
    ``pgjax.render``'s code, ``[height, width, 3]`` uint8 (CartPole, Pendulum, Acrobot,
    the mountain cars, the gridworlds and brax environments: ``metadata["render_modes"]``
    is ``["rgb_array"]`` for those, ``[]`` otherwise). ``metadata["render_fps"]`` is
    ``1 / dt`` of the environment's time step.

    Args:
        env: a pgjax ``Environment`` or a registered name (made with ``pgjax.make``).
        params: the environment's params (``None``: the registry's, or
            ``env.default_params``).
        render_mode: ``None`` or ``"rgb_array"``.
        render_size: ``(width, height)`` of rendered frames in pixels.

    Returns:
        A ``gymnasium.Env`` (``pgjax.envs.gymnasium.GymEnv``) with attributes ``pgjax_env``,
        ``pgjax_params`` and ``state`` (the current pgjax state).

    Raises:
        ValueError: for an unknown name, a ``render_mode`` pgjax cannot give for this
            environment, or a bad ``render_size``.
    """
    env_obj, env_params = _resolve(env, params)
    size = _check_render(env_obj, render_mode, render_size)
    return _gym_env_class()(env_obj, env_params, render_mode, size)  # type: ignore[no-any-return]


# --------------------------------------------------------------------------- VectorEnv


@functools.cache
def _gym_vector_class() -> type:
    import gymnasium
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space

    class GymVectorEnv(VectorEnv):  # type: ignore[type-arg]
        """``num_envs`` copies of a pgjax environment as one ``gymnasium.vector.VectorEnv``
        (built by ``to_gymnasium_vector``)."""

        def __init__(self, env: Environment, params: Any, num_envs: int, mode: AutoresetMode,
                     render_mode: str | None, render_size: tuple[int, int]):
            self.pgjax_env = env
            self.pgjax_params = params
            self._params = jax.device_put(params)
            self.num_envs = num_envs
            self.autoreset_mode = mode
            self.single_observation_space = to_gymnasium_space(env.observation_space)
            self.single_action_space = to_gymnasium_space(env.action_space)
            self.observation_space = batch_space(self.single_observation_space, num_envs)
            self.action_space = batch_space(self.single_action_space, num_envs)
            self.render_mode = render_mode
            self.metadata = {"autoreset_mode": mode,
                             "render_modes": ["rgb_array"] if can_draw(env) else [],
                             "render_fps": _render_fps(env, params)}
            self._ref = _Ref(env)
            self._size = render_size
            self._painter: _Painter | None = None
            self._key_batch: PRNGKey | None = None
            self.state: Any = None  # the batched pgjax state, leaves [num_envs, ...]
            self._obs: Any = None
            self._needs_reset = np.zeros(num_envs, bool)

        def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
            if seed is None:
                return [None] * self.num_envs
            if isinstance(seed, int | np.integer) and not isinstance(seed, bool | np.bool_):
                return [int(seed) + i for i in range(self.num_envs)]
            seeds = list(seed)  # type: ignore[arg-type]
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed: a list of seeds needs num_envs={self.num_envs} "
                                 f"entries, got {len(seeds)}")
            return seeds

        def reset(self, *, seed: int | Sequence[int | None] | None = None,
                  options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
            options = dict(options or {})
            mask = options.pop("reset_mask", None)
            if options:
                raise ValueError(f"options={options!r} is not allowed: pgjax environments "
                                 "take no reset options besides 'reset_mask'")
            if mask is None:
                mask = np.ones(self.num_envs, bool)
            elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_
                      and mask.shape == (self.num_envs,) and mask.any()):
                raise ValueError("options['reset_mask'] must be a NumPy bool array of shape "
                                 f"({self.num_envs},) with at least one True value")
            if self.state is None and not mask.all():
                raise ValueError("the first reset must reset every environment (no reset_mask)")
            seeds = self._seeds(seed)
            super().reset(seed=seed if isinstance(seed, int | np.integer) else None)
            self._key_batch = self._merge_keys(seeds, mask)
            if mask.all():
                self._key_batch, self.state, ts = _reset_all(self._ref, self._key_batch,
                                                             self._params)
                obs, info = ts.obs, ts.info
            else:
                self._key_batch, self.state, obs, info = _reset_some(
                    self._ref, self._key_batch, mask, self.state, self._obs,
                    self._params)
            self._obs = obs
            self._needs_reset = self._needs_reset & ~mask
            obs_np, info_np = _numpy_tree((obs, info))
            infos: dict[str, Any] = {}
            if jax.tree.leaves(info_np):
                for i in np.flatnonzero(mask):
                    infos = self._add_info(infos, _pick(info_np, int(i)), int(i))
            return obs_np, infos

        def _merge_keys(self, seeds: list[int | None], mask: np.ndarray) -> PRNGKey:
            """The key of each environment: restarted where a seed is given (and the mask
            resets it), else its own stream, else (never seeded) drawn from np_random."""
            keys: list[PRNGKey | None] = [None] * self.num_envs
            if self._key_batch is not None:
                keys = list(self._key_batch)
            changed = False
            for i, s in enumerate(seeds):
                if mask[i] and s is not None:
                    keys[i], changed = _seed_key(s), True
                elif keys[i] is None:
                    keys[i], changed = _seed_key(_fresh_seed(self.np_random)), True
            if not changed and self._key_batch is not None:
                return self._key_batch
            return _stack_keys([k for k in keys if k is not None])

        def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray,
                                              dict[str, Any]]:
            if self.state is None:
                raise gymnasium.error.ResetNeeded("call reset() before step()")
            acts = self._actions(actions)
            if self.autoreset_mode == AutoresetMode.SAME_STEP:
                self._key_batch, self.state, out = _step_same(
                    self._ref, self._key_batch, self.state, acts, self._params)
            else:
                self._key_batch, self.state, out = _step_next(
                    self._ref, self._key_batch, self.state, acts, self._needs_reset,
                    self._params)
            self._obs = out.obs
            host = _numpy_tree(out)
            terminated = np.asarray(host.terminated, np.bool_)
            truncated = np.asarray(host.truncated, np.bool_)
            done = terminated | truncated
            infos = self._infos(host, done)
            self._needs_reset = done
            return (host.obs, np.asarray(host.reward, np.float64), terminated, truncated,
                    infos)

        def _actions(self, actions: Any) -> np.ndarray:
            space = self.pgjax_env.action_space
            acts = np.asarray(actions)
            want = (self.num_envs, *space.shape)
            if acts.shape != want:
                raise ValueError(f"actions of shape {acts.shape} are not allowed: "
                                 f"{want} for num_envs={self.num_envs} and {space}")
            check_action(space, acts)
            return acts.astype(space.dtype)

        def _infos(self, host: _Batch, done: np.ndarray) -> dict[str, Any]:
            """gymnasium's info layout: ``_add_info`` for each environment in order, the
            ending step's ``final_obs``/``final_info`` first (SAME_STEP) where one ended,
            then the info of its current step (the reset's where it reset)."""
            infos: dict[str, Any] = {}
            same = self.autoreset_mode == AutoresetMode.SAME_STEP
            reset_here = done if same else self._needs_reset
            has_info = bool(jax.tree.leaves(host.info) or jax.tree.leaves(host.reset_info))
            if has_info:
                which: Sequence[int] = range(self.num_envs)
            else:  # only the final observations to add
                which = [int(i) for i in np.flatnonzero(done)] if same else []
            for i in which:
                if same and done[i]:
                    infos = self._add_info(infos, {"final_obs": _pick(host.final_obs, i),
                                                   "final_info": _pick(host.info, i)}, i)
                current = host.reset_info if reset_here[i] else host.info
                infos = self._add_info(infos, _pick(current, i), i)
            return infos

        def render(self) -> tuple[np.ndarray, ...] | None:
            if self.render_mode is None:
                gymnasium.logger.warn("render() was called with render_mode=None; pass "
                                      "render_mode='rgb_array' to to_gymnasium_vector")
                return None
            if self.state is None:
                raise gymnasium.error.ResetNeeded("call reset() before render()")
            if self._painter is None:
                self._painter = _Painter(self.pgjax_env, self.pgjax_params, self._size)
            painter = self._painter
            return tuple(painter.frame(_pick(self.state, i)) for i in range(self.num_envs))

        def __repr__(self) -> str:
            return f"<GymVectorEnv {self.pgjax_env!r}, num_envs={self.num_envs}>"

    GymVectorEnv.__module__ = __name__
    return GymVectorEnv


def _pick(tree: Any, i: int) -> Any:
    """Environment ``i``'s slice of a batched tree, each leaf a fresh array."""
    return jax.tree.map(lambda x: np.array(x[i]), tree)


def to_gymnasium_vector(env: str | Environment, params: Any = None, num_envs: int = 1, *,
                        autoreset_mode: Any = "SameStep", render_mode: str | None = None,
                        render_size: tuple[int, int] = RENDER_SIZE
                        ) -> gymnasium.vector.VectorEnv:  # type: ignore[type-arg]
    """``num_envs`` copies of a pgjax environment as a ``gymnasium.vector.VectorEnv``,
    stepped by one jitted, vmapped call.

    The same results as ``gymnasium.vector.SyncVectorEnv([lambda: to_gymnasium(env,
    params)] * num_envs, autoreset_mode=autoreset_mode)`` (up to the last bit that XLA may
    round differently in a vmapped computation), faster: ``single_observation_space`` and
    ``single_action_space`` are ``to_gymnasium_space``'s, ``observation_space`` and
    ``action_space`` gymnasium's ``batch_space`` of them; ``reset(seed=s)`` seeds
    environment ``i`` with ``s + i`` (a list gives one seed, or ``None``, each), and
    ``options={"reset_mask": mask}`` resets only some. ``step(actions[num_envs, ...])``
    returns ``obs[num_envs, *obs_shape]``, ``rewards`` float64, ``terminations`` and
    ``truncations`` bool, all ``[num_envs]``, and the infos in gymnasium's layout (every key
    with its ``_key`` mask).

    Automatic resets (``metadata["autoreset_mode"]``):

    - ``AutoresetMode.SAME_STEP`` (default): on the step an episode ends, ``obs`` is the
      first observation of the next episode; ``info["final_obs"]`` is an object array
      ``[num_envs]`` holding the observation the episode really ended in (``None``
      elsewhere), with ``info["_final_obs"]`` the bool mask, and ``info["final_info"]`` /
      ``info["_final_info"]`` the ending step's info.
    - ``AutoresetMode.NEXT_STEP``: the step after an episode ended resets that environment
      instead (its action ignored, reward 0, both flags false).

    Args:
        env: a pgjax ``Environment`` or a registered name.
        params: its params (``None``: the registry's or ``env.default_params``).
        num_envs: the number of copies, a positive integer.
        autoreset_mode: an ``AutoresetMode`` (or its value, ``"SameStep"`` or
            ``"NextStep"``).
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` gives a tuple of
            ``[height, width, 3]`` uint8 frames, one per environment).
        render_size: ``(width, height)`` of rendered frames.

    Returns:
        A ``gymnasium.vector.VectorEnv`` (``pgjax.envs.gymnasium.GymVectorEnv``).

    Raises:
        ValueError: for a bad ``num_envs``, an unsupported ``autoreset_mode``
            (``DISABLED``), or as ``to_gymnasium``.
    """
    from gymnasium.vector import AutoresetMode

    check_count("num_envs", num_envs)
    try:
        mode = autoreset_mode if isinstance(autoreset_mode, AutoresetMode) \
            else AutoresetMode(autoreset_mode)
    except ValueError:
        mode = None
    if mode not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
        raise ValueError(
            f"autoreset_mode={autoreset_mode!r} is not allowed: AutoresetMode.SAME_STEP "
            "('SameStep') or AutoresetMode.NEXT_STEP ('NextStep'); DISABLED is not supported"
        )
    env_obj, env_params = _resolve(env, params)
    size = _check_render(env_obj, render_mode, render_size)
    cls = _gym_vector_class()
    return cls(env_obj, env_params, int(num_envs), mode, render_mode, size)  # type: ignore[no-any-return]


# --------------------------------------------------------------------------- from gymnasium


LOST = -2  # the handle the host step returns for an episode whose instance was reused


class HostGymState(NamedTuple):
    """The JAX side of one host episode (every leaf a scalar but ``obs``).

    Attributes:
        seed: ``uint32``, the gymnasium reset seed of the episode (drawn from the reset key).
        handle: ``int32``, the pool slot that plays the episode; -1 before its first step.
        token: ``int32``, the lease of that slot (a slot reused for another episode gets a
            new one, so a stale state is recognised).
        step: ``int32``, steps taken in the episode.
        ended: ``bool``, the episode terminated or was truncated; further steps do nothing.
        obs: the current observation.
    """

    seed: Array
    handle: Array
    token: Array
    step: Array
    ended: Array
    obs: Any


class _Slot:
    """One gymnasium instance of the pool and the episode it plays."""

    __slots__ = ("index", "env", "token", "seed", "actions", "last", "in_use")

    def __init__(self, index: int, env: Any):
        self.index, self.env = index, env
        self.token, self.seed, self.in_use = 0, 0, False
        self.actions: list[np.ndarray] = []
        self.last: tuple[Any, ...] | None = None


class HostPoolStats(NamedTuple):
    """Counters of a ``HostGymEnv``'s pool (``HostGymEnv.stats()``).

    Attributes:
        num_instances: gymnasium instances created for episodes (at most ``max_instances``;
            one more, the scratch instance, computes reset observations).
        num_in_use: instances holding an episode that has not ended.
        num_episodes: episodes started on the host.
        num_replays: episodes rebuilt by replaying their actions (a state stepped twice).
        num_lost: steps of episodes whose instance had been reused; each was reported as a
            truncation.
    """

    num_instances: int
    num_in_use: int
    num_episodes: int
    num_replays: int
    num_lost: int


class _HostPool:
    """Host-side gymnasium instances, leased to episodes (see ``HostGymEnv``)."""

    def __init__(self, factory: Callable[[], Any], prototype: Any, max_instances: int,
                 obs_space: Discrete | Box, act_space: Discrete | Box, obs_offset: int,
                 act_offset: int, act_dtype: np.dtype):
        self.factory, self.scratch, self.max_instances = factory, prototype, max_instances
        self.obs_space, self.act_space = obs_space, act_space
        self.obs_offset, self.act_offset, self.act_dtype = obs_offset, act_offset, act_dtype
        self.slots: list[_Slot] = []
        self.in_use: collections.OrderedDict[int, _Slot] = collections.OrderedDict()
        self.free: collections.deque[_Slot] = collections.deque()
        self.lock = threading.Lock()
        self.next_token = int(np.random.default_rng().integers(1, 2**30))
        self.num_episodes = self.num_replays = self.num_lost = 0
        self.warned_reset = False

    # -- conversions

    def obs(self, raw: Any) -> np.ndarray:
        dtype = np.dtype(self.obs_space.dtype)
        return (np.asarray(raw) - self.obs_offset).astype(dtype).reshape(self.obs_space.shape)

    def action(self, a: np.ndarray) -> Any:
        if isinstance(self.act_space, Discrete):
            return int(a) + self.act_offset
        return np.asarray(a, self.act_dtype).reshape(self.act_space.shape)

    # -- leases

    def _token(self) -> int:
        self.next_token = self.next_token % (2**31 - 2) + 1
        return self.next_token

    def _acquire(self) -> _Slot:
        """A slot for a new episode: the longest-free one, a new instance, or (the pool
        full) the in-use one stepped least recently."""
        if self.free:
            slot = self.free.popleft()
        elif len(self.slots) < self.max_instances:
            slot = _Slot(len(self.slots), self.factory())
            self.slots.append(slot)
        else:
            _, slot = self.in_use.popitem(last=False)
        slot.in_use = True
        self.in_use[slot.index] = slot
        return slot

    def _begin(self, seed: int, first_obs: np.ndarray | None) -> _Slot:
        slot = self._acquire()
        slot.token, slot.seed, slot.actions, slot.last = self._token(), seed, [], None
        raw, _ = slot.env.reset(seed=seed)
        self.num_episodes += 1
        if first_obs is not None and not self.warned_reset \
                and not np.array_equal(self.obs(raw), first_obs):
            self.warned_reset = True
            warnings.warn("from_gymnasium: the environment's reset is not reproducible from "
                          "its seed (a second reset with the same seed gave another "
                          "observation); episodes do not start where the agent was told",
                          RuntimeWarning, stacklevel=2)
        return slot

    def _release(self, slot: _Slot) -> None:
        if slot.in_use:
            slot.in_use = False
            del self.in_use[slot.index]
            self.free.append(slot)

    def _advance(self, slot: _Slot, action: np.ndarray) -> tuple[Any, ...]:
        raw, reward, terminated, truncated, _ = slot.env.step(self.action(action))
        slot.actions.append(np.array(action))
        result = (slot.index, slot.token, self.obs(raw), float(reward), bool(terminated),
                  bool(truncated))
        slot.last = result
        if terminated or truncated:
            self._release(slot)
        else:
            self.in_use.move_to_end(slot.index)
        return result

    def _one_step(self, seed: int, handle: int, token: int, t: int, obs: np.ndarray,
                  action: np.ndarray) -> tuple[Any, ...] | None:
        """One element of a batched step; ``None`` for a lost episode."""
        if handle < 0:
            return self._advance(self._begin(seed, obs), action)
        slot = self.slots[handle] if handle < len(self.slots) else None
        if slot is None or slot.token != token or t > len(slot.actions):
            self.num_lost += 1
            return None
        if slot.in_use and t == len(slot.actions):
            return self._advance(slot, action)
        if t == len(slot.actions) - 1 and np.array_equal(slot.actions[t], action) \
                and slot.last is not None:
            return slot.last  # the same step computed again: its result, unchanged
        # A state stepped again from an earlier point (or after its instance ended): a new
        # instance replays the episode's actions up to it.
        history = list(slot.actions[:t])
        fork = self._begin(slot.seed, None)
        self.num_replays += 1
        for past in history:
            self._advance(fork, past)
        if not fork.in_use:  # the replay ended the episode: gymnasium is not deterministic
            self.num_lost += 1
            return None
        return self._advance(fork, action)

    # -- callbacks (arguments with any leading batch shape)

    def reset_batch(self, seed: np.ndarray) -> np.ndarray:
        flat = np.asarray(seed).reshape(-1)
        out = np.zeros((flat.size, *self.obs_space.shape), np.dtype(self.obs_space.dtype))
        with self.lock:
            for i, s in enumerate(flat):
                raw, _ = self.scratch.reset(seed=int(s))
                out[i] = self.obs(raw)
        return out.reshape(np.shape(seed) + self.obs_space.shape)

    def step_batch(self, seed: np.ndarray, handle: np.ndarray, token: np.ndarray,
                   step: np.ndarray, ended: np.ndarray, obs: np.ndarray, action: np.ndarray
                   ) -> tuple[np.ndarray, ...]:
        batch = np.shape(seed)
        n = int(np.prod(batch, dtype=np.int64))
        obs_shape, act_shape = self.obs_space.shape, self.act_space.shape
        seed, handle, token, step, ended = (np.asarray(x).reshape(n)
                                            for x in (seed, handle, token, step, ended))
        obs = np.asarray(obs).reshape((n, *obs_shape))
        action = np.asarray(action).reshape((n, *act_shape))
        out_handle = np.full(n, -1, np.int32)
        out_token = np.zeros(n, np.int32)
        out_obs = np.zeros((n, *obs_shape), np.dtype(self.obs_space.dtype))
        out_reward = np.zeros(n, np.float32)
        out_term = np.zeros(n, np.bool_)
        out_trunc = np.zeros(n, np.bool_)
        with self.lock:
            lost_before = self.num_lost
            for i in range(n):
                if ended[i]:
                    continue
                result = self._one_step(int(seed[i]), int(handle[i]), int(token[i]),
                                        int(step[i]), obs[i], action[i])
                if result is None:
                    out_handle[i] = LOST
                    continue
                (out_handle[i], out_token[i], out_obs[i], out_reward[i], out_term[i],
                 out_trunc[i]) = result
            lost = self.num_lost - lost_before
        if lost:
            warnings.warn(
                f"from_gymnasium: {lost} step(s) of episodes whose gymnasium instance had been "
                f"reused (more than max_instances={self.max_instances} episodes in flight, "
                "or a state from another process) were reported as truncations",
                RuntimeWarning, stacklevel=2)
        return (out_handle.reshape(batch), out_token.reshape(batch),
                out_obs.reshape(batch + obs_shape), out_reward.reshape(batch),
                out_term.reshape(batch), out_trunc.reshape(batch))

    def close(self) -> None:
        with self.lock:
            for slot in self.slots:
                slot.env.close()
            self.scratch.close()
            self.slots, self.free = [], collections.deque()
            self.in_use = collections.OrderedDict()


class HostGymEnv(Environment):
    """A gymnasium environment, not written in JAX, as a pgjax ``Environment`` (built by
    ``from_gymnasium``): every reset and step is a host round-trip through
    ``jax.pure_callback``, so it is slow (a Python call per environment step, with the
    whole vmapped batch in one callback) and not differentiable.

    How it stays sound under pgjax's rollouts:

    - ``reset`` allocates nothing: it draws a gymnasium seed from the key and computes the
      first observation on a scratch instance (``reset(seed=seed)``), a pure function of
      the key. pgjax's ``AutoReset`` computes a reset on every step (and draws them ahead
      in one batch) and selects it only where an episode ended; those unused resets cost a
      scratch reset each and nothing else.
    - An episode gets an instance from a host pool on its first step (reset there with
      the same seed). The state carries the instance's handle, a lease token and the step
      count. When gymnasium reports ``terminated`` or ``truncated`` the instance goes back
      to the pool; a state stepped after its episode ended does nothing (reward 0, no
      host call).
    - The pool holds at most ``max_instances`` instances. Episodes that are abandoned
      without ending (a rollout cut at ``num_steps`` in episode mode, a new ``reset_batch``
      every iteration) keep theirs until the pool is full; then the one stepped least
      recently is reused. So memory is bounded; if an episode whose instance was reused is
      stepped again, that step is reported as a truncation (reward 0, observation
      unchanged) with a ``RuntimeWarning``: keep ``max_instances`` above the episodes in
      flight at once (``num_envs`` x runs, plus evaluation episodes).
    - States are values, as pgjax expects: stepping one state twice (a vmapped and a
      single check, a while loop under ``vmap`` that runs finished lanes) gives the same
      result; stepping it with another action replays the episode's actions on a fresh
      instance. Both rely on gymnasium's contract that an episode is determined by its
      reset seed and actions.

    Limits: gymnasium's ``info`` dicts are dropped; an episode's host state cannot be
    saved, so a checkpoint resumed in another process has environment states whose
    episodes are cut (truncated) on their next step rather than continued; the step is
    not differentiable (``jax.grad`` raises); ``params`` are unused (``None``). Instances
    are given back when gymnasium itself ends the episode: set the time limit with
    gymnasium's ``max_episode_steps`` (``from_gymnasium`` mirrors it in pgjax's
    ``TimeLimit``) rather than a shorter pgjax ``TimeLimit`` on top, whose cut episodes
    keep their instances until the pool is full. ``close()`` closes every instance.
    """

    def __init__(self, pool: _HostPool, name: str):
        self._pool = pool
        self.name = name

    @property
    def default_params(self) -> None:
        return None

    @property
    def observation_space(self) -> Discrete | Box:
        return self._pool.obs_space

    @property
    def action_space(self) -> Discrete | Box:
        return self._pool.act_space

    def stats(self) -> HostPoolStats:
        """The pool's counters (``HostPoolStats``)."""
        pool = self._pool
        with pool.lock:
            return HostPoolStats(len(pool.slots), len(pool.in_use), pool.num_episodes,
                                 pool.num_replays, pool.num_lost)

    def close(self) -> None:
        """Close every gymnasium instance of the pool (the environment is unusable after)."""
        self._pool.close()

    def _obs_struct(self) -> jax.ShapeDtypeStruct:
        space = self._pool.obs_space
        return jax.ShapeDtypeStruct(space.shape, space.dtype)

    def reset_env(self, key: PRNGKey, params: Any) -> tuple[HostGymState, TimeStep]:
        seed = jax.random.bits(key, (), jnp.uint32)
        obs = jax.pure_callback(self._pool.reset_batch, self._obs_struct(), seed,
                                vmap_method="broadcast_all")
        state = HostGymState(seed, jnp.asarray(-1, jnp.int32), jnp.zeros((), jnp.int32),
                             jnp.zeros((), jnp.int32), jnp.asarray(False), obs)
        return state, make_timestep(obs, 0.0, False)

    def step_env(self, key: PRNGKey, state: HostGymState, action: Array, params: Any
                 ) -> tuple[HostGymState, TimeStep]:
        space = self._pool.act_space
        action = jnp.asarray(action, space.dtype).reshape(space.shape)
        scalar = jax.ShapeDtypeStruct((), jnp.int32)
        shapes = (scalar, scalar, self._obs_struct(), jax.ShapeDtypeStruct((), jnp.float32),
                  jax.ShapeDtypeStruct((), jnp.bool_), jax.ShapeDtypeStruct((), jnp.bool_))
        handle, token, obs, reward, terminated, truncated = jax.pure_callback(
            self._pool.step_batch, shapes, state.seed, state.handle, state.token, state.step,
            state.ended, state.obs, action, vmap_method="broadcast_all")
        idle = state.ended
        lost = handle == LOST
        cut = idle | lost
        obs = jnp.where(cut, state.obs, obs)
        reward = jnp.where(cut, 0.0, reward)
        terminated = ~cut & terminated
        truncated = ~idle & (lost | (truncated & ~terminated))
        new = HostGymState(state.seed, jnp.where(idle, state.handle, handle),
                           jnp.where(idle, state.token, token),
                           state.step + (~idle).astype(jnp.int32),
                           idle | terminated | truncated, obs)
        return new, make_timestep(obs, reward, terminated, truncated)

    def __repr__(self) -> str:
        return f"HostGymEnv({self.name!r})"


def _time_limit(env: Any) -> int | None:
    """The step limit of gymnasium's ``TimeLimit`` among ``env``'s wrappers, if any."""
    from gymnasium.wrappers import TimeLimit as GymTimeLimit

    layer = env
    while layer is not None:
        if isinstance(layer, GymTimeLimit):
            return int(layer._max_episode_steps)
        layer = getattr(layer, "env", None)
    return None


def from_gymnasium(id_or_env: str | gymnasium.Env | Callable[..., gymnasium.Env],  # type: ignore[type-arg]
                   *, max_instances: int = 1024, **make_kwargs: Any
                   ) -> tuple[Environment, None]:
    """A gymnasium environment (not written in JAX) as a pgjax environment, stepped on the
    host through ``jax.pure_callback``: ``pgjax.train``, ``pgjax.rollout``, evaluation and
    ``pgjax.testing.check_env`` work on it, slowly (one Python gymnasium step per
    environment step; a vmapped batch is one callback). See ``HostGymEnv`` for the design
    and its limits (no exact checkpoint resume, not differentiable, info dropped).

    Each episode starts with ``reset(seed=s)``, ``s`` a ``uint32`` drawn from the reset
    key, so runs are reproducible from their keys. Spaces are converted by
    ``from_gymnasium_space`` (``Discrete`` and ``Box`` only). Where the environment has
    gymnasium's ``TimeLimit`` (``gymnasium.make`` adds the registered one), the pgjax
    environment is wrapped in pgjax's ``TimeLimit`` with the same limit, so
    ``max_episode_steps`` is known and the time limit is a truncation.

    Args:
        id_or_env: a registered gymnasium id (``"CartPole-v1"``), a function returning a
            new ``gymnasium.Env`` (called with ``make_kwargs``), or a ``gymnasium.Env``
            (more instances come from ``gymnasium.make(env.spec)``, or copies of it where
            it has no spec; the instance itself computes reset observations).
        max_instances: the most gymnasium instances the pool holds (see ``HostGymEnv``).
        **make_kwargs: keyword arguments of ``gymnasium.make`` (or of the function), for
            example ``max_episode_steps=200``.

    Returns:
        ``(env, None)``: a ``HostGymEnv``, in a ``TimeLimit`` where gymnasium's has one,
        and its params (none).

    Raises:
        ValueError: for an unsupported space, a bad ``max_instances``, keyword arguments
            with an environment instance, or an argument of another type.
    """
    import gymnasium

    check_count("max_instances", max_instances)
    factory: Callable[[], Any]
    if isinstance(id_or_env, str):
        name = id_or_env

        def factory() -> Any:
            return gymnasium.make(name, **make_kwargs)
    elif isinstance(id_or_env, gymnasium.Env):
        if make_kwargs:
            raise ValueError(f"keyword arguments {sorted(make_kwargs)} are allowed only with "
                             "a gymnasium id or an environment function, not an instance")
        template = id_or_env
        spec = template.spec

        def factory() -> Any:
            return gymnasium.make(spec) if spec is not None else copy.deepcopy(template)
        name = spec.id if spec is not None else type(template.unwrapped).__name__
    elif callable(id_or_env):
        make_fn = id_or_env

        def factory() -> Any:
            return make_fn(**make_kwargs)
        name = getattr(make_fn, "__name__", "env")
    else:
        raise ValueError(f"id_or_env={id_or_env!r} is not allowed: a gymnasium id, a "
                         "gymnasium.Env or a function returning one")
    prototype = id_or_env if isinstance(id_or_env, gymnasium.Env) else factory()
    obs_space = from_gymnasium_space(prototype.observation_space)
    act_space = from_gymnasium_space(prototype.action_space)
    gym_obs, gym_act = prototype.observation_space, prototype.action_space
    if isinstance(gym_act, gymnasium.spaces.Box) and not np.issubdtype(gym_act.dtype,
                                                                       np.floating):
        raise ValueError(f"the action space {gym_act!r} is not supported: a Discrete or a "
                         "floating Box")
    pool = _HostPool(
        factory, prototype, int(max_instances), obs_space, act_space,
        int(gym_obs.start) if isinstance(gym_obs, gymnasium.spaces.Discrete) else 0,
        int(gym_act.start) if isinstance(gym_act, gymnasium.spaces.Discrete) else 0,
        np.dtype(gym_act.dtype),
    )
    env: Environment = HostGymEnv(pool, f"gymnasium/{name}")
    limit = _time_limit(prototype)
    if limit is not None:
        env = TimeLimit(env, limit)
    return env, None


def __getattr__(name: str) -> Any:
    """``GymEnv`` and ``GymVectorEnv``, built (importing gymnasium) on first use."""
    if name == "GymEnv":
        return _gym_env_class()
    if name == "GymVectorEnv":
        return _gym_vector_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "AUTORESET_MODES",
    "RENDER_SIZE",
    "HostGymEnv",
    "HostGymState",
    "HostPoolStats",
    "from_gymnasium",
    "from_gymnasium_space",
    "to_gymnasium",
    "to_gymnasium_space",
    "to_gymnasium_vector",
]
