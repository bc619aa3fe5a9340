"""``GymVectorEnv``: ``num_envs`` copies of a pgjax environment as one
``gymnasium.vector.VectorEnv`` (``to_gymnasium_vector``). This file imports gymnasium:
it is imported only when a vector environment is made."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import jax
import numpy as np

from pgjax.envs.core import Environment, check_action
from pgjax.envs.drawing import can_draw
from pgjax.types import PRNGKey

if TYPE_CHECKING:
    import gymnasium

import gymnasium
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from pgjax.envs.gymnasium.common import (
    _Batch,
    _fresh_seed,
    _numpy_tree,
    _Painter,
    _painter_of,
    _Ref,
    _render_fps,
    _reset_all,
    _reset_some,
    _seed_key,
    _stack_keys,
    _step_next,
    _step_same,
)
from pgjax.envs.gymnasium.spaces import to_gymnasium_space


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
        painter = _painter_of(self, "to_gymnasium_vector")
        if painter is None:
            return None
        return tuple(painter.frame(_pick(self.state, i)) for i in range(self.num_envs))

    def __repr__(self) -> str:
        return f"<GymVectorEnv {self.pgjax_env!r}, num_envs={self.num_envs}>"


def _pick(tree: Any, i: int) -> Any:
    """Environment ``i``'s slice of a batched tree, each leaf a fresh array."""
    return jax.tree.map(lambda x: np.array(x[i]), tree)
