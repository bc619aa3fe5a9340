"""gymnasium to pgjax: ``from_gymnasium``, a pool of gymnasium environments stepped from JAX
through ``jax.pure_callback`` (``HostGymEnv``)."""

from __future__ import annotations

import collections
import copy
import threading
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.envs.core import Environment, make_timestep
from pgjax.envs.gymnasium.spaces import from_gymnasium_space
from pgjax.envs.spaces import Box, Discrete
from pgjax.envs.wrappers import TimeLimit
from pgjax.settings import check_count
from pgjax.types import Array, PRNGKey, TimeStep

if TYPE_CHECKING:
    import gymnasium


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
