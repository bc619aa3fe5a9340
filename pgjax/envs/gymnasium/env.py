"""pgjax to gymnasium: ``to_gymnasium`` (a ``gymnasium.Env``, one jitted call per step), the
jitted batch helpers and drawing glue that ``to_gymnasium_vector`` shares."""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any

import jax
import numpy as np

from pgjax.envs.core import Environment
from pgjax.envs.drawing import can_draw, checked_action
from pgjax.envs.gymnasium.common import (
    _check_render,
    _fresh_seed,
    _numpy_tree,
    _Painter,
    _painter_of,
    _Ref,
    _render_fps,
    _reset_one,
    _resolve,
    _seed_key,
    _step_one,
)
from pgjax.envs.gymnasium.spaces import to_gymnasium_space
from pgjax.settings import check_count
from pgjax.types import PRNGKey

if TYPE_CHECKING:
    import gymnasium


RENDER_SIZE = (480, 320)
"""``(width, height)`` of ``render()``'s frames by default (those of ``pgjax render``)."""

AUTORESET_MODES = ("SameStep", "NextStep")
"""The values of ``gymnasium.vector.AutoresetMode`` that ``to_gymnasium_vector`` supports."""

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
            painter = _painter_of(self, "to_gymnasium")
            return None if painter is None else painter.frame(self.state)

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
    from pgjax.envs.gymnasium.vector import GymVectorEnv

    return GymVectorEnv(env_obj, env_params, int(num_envs), mode, render_mode, size)
