"""gymnax's environments behind pgjax's API; gymnax is imported lazily, here only.

Names ``gymnax/<name>`` build gymnax's own environments (classic control, bsuite, MinAtar,
misc), each in pgjax's ``TimeLimit``::

    env, params = pgjax.make("gymnax/Breakout-MinAtar")
    env, params = pgjax.make("gymnax/CartPole-v1", max_steps=200, gravity=9.0)

gymnax's own time limit is replaced by pgjax's: pgjax steps gymnax's ``step_env``, whose
``done`` is the natural end of an episode (``terminated``; gymnax 1.0 keeps its time limit
apart, in ``is_truncated``), and wraps the environment in ``TimeLimit`` at gymnax's
``params.max_steps_in_episode`` (``truncated``, with the real last observation). Resets
are gymnax's ``reset_env`` drawn afresh (pgjax's ``AutoReset``), never gymnax's automatic
reset. Observations are float32 (a ``Box``; integer frames are converted) or an ``int32``
index (a ``Discrete`` space); a ``Box`` observation space is unbounded, because gymnax's
declared bounds are not always kept by its own steps (MemoryChain-bsuite's -1, MetaMaze's
time counter). The state's dtypes after a step are those of the reset, so a ``lax.scan``
carry keeps one type. The optional extra ``pip install "pgjax-rl[gymnax]"`` installs
gymnax.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.envs.core import Environment, EnvSpec, make_timestep
from pgjax.envs.registry import (
    _check_max_steps,
    _check_option,
    _param_values,
    _replace_params,
    check_known_options,
    close_match,
    register,
)
from pgjax.envs.spaces import Box, Discrete
from pgjax.envs.wrappers import TimeLimit
from pgjax.types import Array, DependencyError, PRNGKey, TimeStep

PREFIX = "gymnax/"

# gymnax 1.0.1's registered_envs, so that registering needs no import of gymnax.
GYMNAX_ENVS = (
    "CartPole-v1", "Pendulum-v1", "Acrobot-v1", "MountainCar-v0", "MountainCarContinuous-v0",
    "Asterix-MinAtar", "Breakout-MinAtar", "Freeway-MinAtar", "Seaquest-MinAtar",
    "SpaceInvaders-MinAtar", "Catch-bsuite", "DeepSea-bsuite", "MemoryChain-bsuite",
    "UmbrellaChain-bsuite", "DiscountingChain-bsuite", "MNISTBandit-bsuite",
    "SimpleBandit-bsuite", "FourRooms-misc", "MetaMaze-misc", "PointRobot-misc",
    "BernoulliBandit-misc", "GaussianBandit-misc", "Reacher-misc", "Swimmer-misc",
    "Pong-misc", "FrozenLake-misc",
)


# The spaces of each with its default params (``pgjax envs`` lists them without importing
# gymnax; tests/test_gymnax.py checks them against the environments): the observation
# shape (``None``: a Discrete index of that many values is given as ``n`` instead) and the
# action space, Discrete ``n`` or a Box ``(size, low, high)``. MNISTBandit is left out:
# it cannot be made without a download.
_D, _B = "discrete", "box"
LISTED_SPACES: dict[str, tuple[tuple[int, ...] | int, tuple[Any, ...]]] = {
    "CartPole-v1": ((4,), (_D, 2)), "Pendulum-v1": ((3,), (_B, 1, -2.0, 2.0)),
    "Acrobot-v1": ((6,), (_D, 3)), "MountainCar-v0": ((2,), (_D, 3)),
    "MountainCarContinuous-v0": ((2,), (_B, 1, -1.0, 1.0)),
    "Asterix-MinAtar": ((10, 10, 4), (_D, 5)), "Breakout-MinAtar": ((10, 10, 4), (_D, 3)),
    "Freeway-MinAtar": ((10, 10, 7), (_D, 3)), "Seaquest-MinAtar": ((10, 10, 10), (_D, 6)),
    "SpaceInvaders-MinAtar": ((10, 10, 6), (_D, 4)), "Catch-bsuite": ((10, 5), (_D, 3)),
    "DeepSea-bsuite": ((8, 8), (_D, 2)), "MemoryChain-bsuite": ((3,), (_D, 2)),
    "UmbrellaChain-bsuite": ((3,), (_D, 2)), "DiscountingChain-bsuite": ((2,), (_D, 5)),
    "SimpleBandit-bsuite": ((1, 1), (_D, 11)), "FourRooms-misc": ((4,), (_D, 4)),
    "MetaMaze-misc": ((15,), (_D, 4)), "PointRobot-misc": ((6,), (_B, 2, -0.1, 0.1)),
    "BernoulliBandit-misc": ((4,), (_D, 2)), "GaussianBandit-misc": ((4,), (_D, 2)),
    "Reacher-misc": ((8,), (_B, 2, -1.0, 1.0)), "Swimmer-misc": ((16,), (_B, 2, -1.0, 1.0)),
    "Pong-misc": ((30, 40, 3), (_D, 3)), "FrozenLake-misc": (16, (_D, 4)),
}


def listed_spec(name: str) -> EnvSpec | None:
    """The spaces of registered name ``name`` (``"gymnax/Breakout-MinAtar"``) with the
    default params, from ``LISTED_SPACES`` without importing gymnax; ``None`` for a name
    that is not listed there."""
    entry = LISTED_SPACES.get(name[len(PREFIX):]) if name.startswith(PREFIX) else None
    if entry is None:
        return None
    obs, act = entry
    observation: Discrete | Box = (Discrete(obs) if isinstance(obs, int)
                                   else Box(-np.inf, np.inf, obs))
    action: Discrete | Box = (Discrete(act[1]) if act[0] == _D
                              else Box(act[2], act[3], (act[1],)))
    return EnvSpec(observation, action)


class GymnaxInstallError(DependencyError):
    """gymnax is not installed."""


def _import_gymnax() -> Any:
    try:
        import gymnax
    except ImportError as exc:
        raise GymnaxInstallError(
            f"gymnax is not installed; gymnax/ environments need it: pip install "
            f'"pgjax-rl[gymnax]" ({exc})') from exc
    return gymnax


def _bound(x: Any, shape: tuple[int, ...]) -> tuple[Any, ...] | float:
    """A gymnax bound as pgjax's: float32's extremes are infinities."""
    a = np.broadcast_to(np.asarray(x, np.float64), shape)
    a = np.where(a >= 3.4e38, np.inf, np.where(a <= -3.4e38, -np.inf, a))
    return float(a) if a.ndim == 0 else tuple(a.tolist())


def _space(space: Any, where: str, bounded: bool) -> Discrete | Box:
    """gymnax's space as pgjax's (``bounded``: keep a ``Box``'s bounds, else unbounded)."""
    kind = type(space).__name__
    if kind == "Discrete":
        return Discrete(int(space.n))
    if kind == "Box":
        shape = tuple(int(d) for d in space.shape)
        if not bounded:
            return Box(-np.inf, np.inf, shape)
        return Box(_bound(space.low, shape), _bound(space.high, shape), shape)
    raise ValueError(f"{where}: gymnax's space {space!r} is neither Discrete nor Box")


class GymnaxEnv(Environment):
    """A gymnax environment as a pgjax ``Environment`` (see the module docstring).

    Args:
        env: a gymnax environment (``gymnax.make(name)[0]``), not wrapped.
        params: its default ``EnvParams`` (the ``default_params``).
        name: the name shown in messages.
    """

    def __init__(self, env: Any, params: Any, name: str):
        self.env = env
        self._params = params
        self.name = name
        self._obs_space = _space(env.observation_space(params), name, bounded=False)
        self._act_space = _space(env.action_space(params), name, bounded=True)
        key = jax.random.key(0)
        try:
            state, _ = jax.eval_shape(self.reset_env, key, params)
            jax.eval_shape(self.step_env, key, state, self._act_space.dummy(), params)
        except Exception as exc:
            raise ValueError(f"{name}: gymnax's step cannot be traced with the installed "
                             f"gymnax and jax ({type(exc).__name__}: {exc})") from exc

    @property
    def default_params(self) -> Any:
        return self._params

    @property
    def observation_space(self) -> Discrete | Box:
        return self._obs_space

    @property
    def action_space(self) -> Discrete | Box:
        return self._act_space

    def _obs(self, obs: Any) -> Array:
        if isinstance(self._obs_space, Discrete):
            return jnp.asarray(obs, jnp.int32).reshape(())
        return jnp.asarray(obs, jnp.float32).reshape(self._obs_space.shape)

    def _action(self, action: Array) -> Array:
        if isinstance(self._act_space, Discrete):
            return jnp.asarray(action, jnp.int32)
        return jnp.asarray(action, jnp.float32)

    def reset_env(self, key: PRNGKey, params: Any) -> tuple[Any, TimeStep]:
        obs, state = self.env.reset_env(key, params)
        state = jax.tree.map(lambda x: jnp.asarray(x, jnp.asarray(x).dtype), state)
        return state, make_timestep(self._obs(obs), 0.0, False)

    def step_env(self, key: PRNGKey, state: Any, action: Array, params: Any
                 ) -> tuple[Any, TimeStep]:
        obs, new, reward, done, _ = self.env.step_env(key, state, self._action(action), params)
        leaves, tree = jax.tree.flatten(state)
        new = jax.tree.unflatten(tree, [jnp.asarray(n, jnp.asarray(o).dtype) for n, o in
                                        zip(jax.tree.leaves(new), leaves, strict=True)])
        return new, make_timestep(self._obs(obs), jnp.asarray(reward, jnp.float32),
                                  jnp.asarray(done, bool))

    def __repr__(self) -> str:
        return f"GymnaxEnv({self.name!r})"


def make_gymnax(env_name: str, max_steps: int | None | str = "gymnax", **options: Any
                ) -> tuple[Environment, Any]:
    """Build gymnax's environment ``env_name`` (``pgjax.make("gymnax/...")``).

    Args:
        env_name: one of ``GYMNAX_ENVS``.
        max_steps: the time limit (``TimeLimit``); by default gymnax's
            ``max_steps_in_episode``; ``None``: none.
        **options: overrides of fields of gymnax's ``EnvParams`` (each checked against the
            type of its default).

    Returns:
        ``(env, params)``: gymnax's default params with the overrides.

    Raises:
        ValueError: an unknown name or option, or an environment gymnax cannot make here
            (the reason named).
        GymnaxInstallError: gymnax is missing.
    """
    where = f"{PREFIX}{env_name}"
    if env_name not in GYMNAX_ENVS:
        match = close_match(env_name, list(GYMNAX_ENVS))
        hint = f" Did you mean {match!r}?" if match else ""
        raise ValueError(f"unknown gymnax environment {env_name!r}; gymnax ships: "
                         f"{', '.join(GYMNAX_ENVS)}.{hint}")
    gymnax = _import_gymnax()
    try:
        raw, params = gymnax.make(env_name)
    except Exception as exc:  # MNISTBandit downloads MNIST when it is made
        raise ValueError(f"{where} cannot be made here: gymnax's make failed "
                         f"({type(exc).__name__}: {str(exc)[:200]})") from exc
    values = _param_values(params)
    check_known_options(where, options, values)
    checked = {k: _check_option(where, k, v, values[k]) for k, v in options.items()}
    params = _replace_params(params, checked)
    if max_steps == "gymnax":
        own = getattr(params, "max_steps_in_episode", None)
        limit = None if own is None else int(own)
    else:
        limit = _check_max_steps(max_steps, where)
    env: Environment = GymnaxEnv(raw, params, where)
    if limit is not None:
        env = TimeLimit(env, limit)
    return env, params


def _factory(env_name: str) -> Any:
    def factory(**options: Any) -> tuple[Environment, Any]:
        return make_gymnax(env_name, **options)

    return factory


def register_gymnax_envs() -> None:
    """Register ``gymnax/<name>`` for every environment of ``GYMNAX_ENVS`` (without
    importing gymnax)."""
    for env_name in GYMNAX_ENVS:
        register(f"{PREFIX}{env_name}", _factory(env_name),
                 f"gymnax's {env_name} (pip install \"pgjax-rl[gymnax]\"); gymnax's time "
                 "limit as pgjax's TimeLimit; options: its EnvParams fields, max_steps")


__all__ = ["GYMNAX_ENVS", "LISTED_SPACES", "GymnaxEnv", "GymnaxInstallError", "listed_spec",
           "make_gymnax", "register_gymnax_envs"]
