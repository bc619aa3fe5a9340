"""Gymnasium adapters: pgjax environments as gymnasium ``Env`` / ``VectorEnv`` (checked by
gymnasium's own ``check_env`` and against its ``SyncVectorEnv``), and gymnasium environments
as pgjax environments (against gymnasium itself and pgjax's native CartPole and Pendulum,
under ``pgjax.train``, with a bounded pool of host instances), and Stable-Baselines3
training on ``to_gymnasium`` in its own virtual environment.

The brax environments' ``check_env`` compiles each one's reset and step: about 5 to 15 s
each on a 2-core CPU, 112 s for the ten that build (brax 0.14.2's swimmer cannot be made
with jax 0.10, and is skipped with that reason).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import pgjax
import pgjax.testing
from pgjax.envs.drawing import _cartpole, _draw_frames
from pgjax.envs.gymnasium import (
    HostGymEnv,
    from_gymnasium,
    from_gymnasium_space,
    to_gymnasium,
    to_gymnasium_space,
    to_gymnasium_vector,
)
from pgjax.envs.wrappers import AutoReset, EpisodeStats, TimeLimitState
from pgjax.rollout import reset_batch, rollout_episodes, rollout_stream

pytestmark = pytest.mark.filterwarnings("ignore:Brax System:UserWarning")

ROOT = Path(__file__).resolve().parents[1]
SB3_PYTHON = ROOT / "benchmarks" / "peers" / ".venv-sb3" / "bin" / "python"

# What gymnasium's check_env may say about pgjax's spaces without anything being wrong:
# unbounded observations, a constant observation (bandits), torque bounds other than
# [-1, 1], and (an adapter has no registry spec) that it cannot re-make the environment.
EXPECTED_WARNINGS = ("infinity", "maximum and minimum values are equal",
                     "symmetric and normalized", "not having a spec")
DEFAULT_BRAX = "brax/inverted_pendulum"


def _unexpected(caught: list[warnings.WarningMessage]) -> list[str]:
    """gymnasium's own warnings (its logger's "WARN:" lines; the libraries' deprecation
    warnings are not its findings) other than ``EXPECTED_WARNINGS``."""
    said = [str(w.message) for w in caught if "WARN:" in str(w.message)]
    return [m for m in said if not any(text in m for text in EXPECTED_WARNINGS)]


def _made(name: str, **options: Any) -> tuple[pgjax.Environment, Any]:
    return pgjax.make(name, **options)


# --------------------------------------------------------------------------- to_gymnasium


# The adapter is the same code for every brax environment: the default set checks the
# cheapest one; the others (20 to 55 s each here, compiling brax) are in the slow set.
# tests/test_brax.py::test_size_table_matches_brax makes and traces every one of them.
_GYM_BRAX_DEFAULT = ("brax/inverted_pendulum", "brax/swimmer")


# gymnax's environments are checked by tests/test_gymnax.py; two of them here, through
# gymnasium (a vector and a MinAtar frame)
_GYMNAX_HERE = ("gymnax/CartPole-v1", "gymnax/Breakout-MinAtar")


@pytest.mark.parametrize("name", [
    n if not n.startswith("brax/") or n in _GYM_BRAX_DEFAULT
    else pytest.param(n, marks=pytest.mark.slow) for n in sorted(pgjax.registered_envs())
    if not n.startswith("gymnax/") or n in _GYMNAX_HERE])
def test_gymnasium_check_env_passes(name: str, request: pytest.FixtureRequest,
                                    tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its model warnings to ./MUJOCO_LOG.TXT
    if name == "brax/swimmer":
        try:
            pgjax.make(name)
        except ValueError as exc:  # brax 0.14.2's swimmer with jax >= 0.10
            assert "a_min" in str(exc)
            pytest.skip(f"{name} cannot be made here: {exc}")
    env = to_gymnasium(name)
    pg_env = env.unwrapped.pgjax_env
    assert env.observation_space == to_gymnasium_space(pg_env.observation_space)
    assert env.action_space == to_gymnasium_space(pg_env.action_space)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    assert _unexpected(caught) == []
    obs, _ = env.reset(seed=7)
    again, _ = env.reset(seed=7)
    assert obs in env.observation_space and np.array_equal(obs, again)


@pytest.mark.parametrize("name", [n for n in pgjax.registered_envs()
                                  if not n.startswith(("brax/", "gymnax/"))
                                  or n in _GYMNAX_HERE])
def test_spaces_match_exactly(name: str) -> None:
    pg_env, _ = _made(name)
    for pg_space in (pg_env.observation_space, pg_env.action_space):
        gym_space = to_gymnasium_space(pg_space)
        if isinstance(pg_space, pgjax.Discrete):
            assert isinstance(gym_space, spaces.Discrete)
            assert gym_space.n == pg_space.n and gym_space.start == 0
            assert gym_space.dtype == np.int32
        else:
            low, high = pg_space._bounds()
            assert isinstance(gym_space, spaces.Box)
            assert gym_space.shape == pg_space.shape and gym_space.dtype == pg_space.dtype
            np.testing.assert_array_equal(gym_space.low, low)
            np.testing.assert_array_equal(gym_space.high, high)
        back = from_gymnasium_space(gym_space)  # bounds as float32 stored them
        assert type(back) is type(pg_space) and to_gymnasium_space(back) == gym_space
        if isinstance(pg_space, pgjax.Box):
            assert back.shape == pg_space.shape and back.dtype == pg_space.dtype
            for a, b in zip(back._bounds(), pg_space._bounds(), strict=True):
                np.testing.assert_array_equal(a, b)


def test_steps_are_pgjax_steps_on_the_documented_key_stream() -> None:
    """reset(seed) starts at jax.random.key(seed); each reset and step splits once."""
    env, params = _made("CartPole-v1", max_steps=12)
    gym_env = to_gymnasium(env, params)
    reset = jax.jit(env.reset)
    step = jax.jit(env.step)
    key = jax.random.key(5)
    key, k = jax.random.split(key)
    state, ts = reset(k, params)
    obs, info = gym_env.reset(seed=5)
    np.testing.assert_array_equal(obs, np.asarray(ts.obs))
    assert info == {}
    actions = np.random.default_rng(0).integers(0, 2, 40)
    t = 0  # steps into the episode
    for a in actions:
        key, k = jax.random.split(key)
        state, ts = step(k, state, jnp.int32(a), params)
        obs, reward, terminated, truncated, info = gym_env.step(int(a))
        np.testing.assert_allclose(obs, np.asarray(ts.obs), rtol=1e-6, atol=1e-7)
        assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
        assert (reward, terminated, truncated) == (float(ts.reward), bool(ts.terminated),
                                                   bool(ts.truncated))
        assert obs.dtype == np.float32 and obs.flags.writeable
        t += 1
        assert t <= 12 and truncated == (t == 12 and not terminated)
        if terminated or truncated:
            t = 0
            key, k = jax.random.split(key)  # reset() continues the stream
            state, ts = reset(k, params)
            obs, _ = gym_env.reset()
            np.testing.assert_array_equal(obs, np.asarray(ts.obs))


def test_time_limit_is_a_truncation() -> None:
    env = to_gymnasium(*_made("Pendulum-v1", max_steps=7))
    env.reset(seed=0)
    flags = [env.step(np.array([0.5], np.float32))[2:4] for _ in range(7)]
    assert flags == [(False, False)] * 6 + [(False, True)]


def test_seeds_give_reproducible_episode_sequences() -> None:
    env = to_gymnasium("CartPole-v1")

    def sequence(seed: int | None) -> list[np.ndarray]:
        out = [env.reset(seed=seed)[0]]
        for _ in range(3):
            for a in (0, 1, 1, 0, 1):
                out.append(env.step(a)[0])
            out.append(env.reset()[0])  # no seed: the stream goes on
        return out

    first, second = sequence(3), sequence(3)
    assert all(np.array_equal(a, b) for a, b in zip(first, second, strict=True))
    starts = [o for i, o in enumerate(first) if i % 6 == 0]
    assert len({o.tobytes() for o in starts}) == len(starts)  # each reset is a new draw
    others = {env.reset(seed=s)[0].tobytes() for s in (0, 4, 2**32, 2**40, 2**40 + 1)}
    assert len(others) == 5 and first[0].tobytes() not in others  # high bits count too
    fresh = [to_gymnasium("CartPole-v1").reset()[0].tobytes() for _ in range(2)]
    assert fresh[0] != fresh[1]  # unseeded: random, as gymnasium's environments are


class CountingWrapper(pgjax.Wrapper):
    """Counts how often reset and step are traced."""

    def __init__(self, env: pgjax.Environment):
        super().__init__(env)
        self.traces = {"reset": 0, "step": 0}

    def reset_env(self, key: jax.Array, params: Any) -> Any:
        self.traces["reset"] += 1
        return self.env.reset(key, params)

    def step_env(self, key: jax.Array, state: Any, action: jax.Array, params: Any) -> Any:
        self.traces["step"] += 1
        return self.env.step(key, state, action, params)


def test_reset_and_step_are_compiled_once_per_environment() -> None:
    inner, params = _made("CartPole-v1", max_steps=20)
    env = CountingWrapper(inner)
    for gym_env in (to_gymnasium(env, params), to_gymnasium(env, params)):
        for seed in range(3):
            gym_env.reset(seed=seed)
            for a in (0, 1, 1, 0, 1, 1, 1, 0):
                gym_env.step(np.int64(a))  # any integer type, one compiled step
            gym_env.reset()
    assert env.traces == {"reset": 1, "step": 1}
    vec = to_gymnasium_vector(env, params, 3)
    vec.reset(seed=0)
    vec.step(np.array([0, 1, 0]))
    after_first = dict(env.traces)
    for _ in range(30):
        vec.step(np.array([1, 1, 0]))
    vec.reset(seed=1)
    vec.reset(options={"reset_mask": np.array([True, False, True])})
    vec.reset(options={"reset_mask": np.array([False, True, False])})
    assert env.traces["step"] == after_first["step"] == 2  # single and vmapped
    assert env.traces["reset"] == after_first["reset"] + 1  # the masked reset, once


def test_render_uses_pgjax_drawing_code() -> None:
    env = to_gymnasium("CartPole-v1", render_mode="rgb_array")
    assert env.metadata == {"render_modes": ["rgb_array"], "render_fps": 50}
    env.reset(seed=0)
    first = env.render()
    for _ in range(8):
        env.step(1)
    frame = env.render()
    assert frame.shape == (320, 480, 3) and frame.dtype == np.uint8
    assert not np.array_equal(first, frame)  # the pole moved
    base, params = env.unwrapped.pgjax_env.unwrapped, env.unwrapped.pgjax_params
    drawn = _draw_frames(_cartpole(base, params), [env.unwrapped.state.inner], 480, 320)[0]
    np.testing.assert_array_equal(frame, drawn)
    small = to_gymnasium("Pendulum-v1", render_mode="rgb_array", render_size=(64, 48))
    assert small.metadata["render_fps"] == 20  # Pendulum's dt is 0.05 s
    small.reset(seed=0)
    assert small.render().shape == (48, 64, 3)
    vec = to_gymnasium_vector("CartPole-v1", num_envs=2, render_mode="rgb_array",
                              render_size=(64, 48))
    vec.reset(seed=0)
    frames = vec.render()
    assert len(frames) == 2 and frames[0].shape == (48, 64, 3)
    assert not np.array_equal(frames[0], frames[1])  # two different start states
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)  # including gymnasium's render checks
    assert _unexpected(caught) == []


def test_render_brax(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    env = to_gymnasium(DEFAULT_BRAX, render_mode="rgb_array", render_size=(96, 64))
    assert env.metadata["render_modes"] == ["rgb_array"]
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8 and frame.std() > 0


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown environment name"):
        to_gymnasium("CartPol-v1")
    with pytest.raises(ValueError, match="a pgjax Environment or a registered name"):
        to_gymnasium(42)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="cannot draw"):
        to_gymnasium("Bandit-v0", render_mode="rgb_array")
    assert to_gymnasium("Bandit-v0").metadata["render_modes"] == []
    with pytest.raises(ValueError, match="render_mode='human' is not allowed"):
        to_gymnasium("CartPole-v1", render_mode="human")
    with pytest.raises(ValueError, match="render_size"):
        to_gymnasium("CartPole-v1", render_mode="rgb_array", render_size=(0, 10))
    env = to_gymnasium("CartPole-v1")
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="outside the action space"):
        env.step(2)
    with pytest.raises(ValueError, match="no reset options"):
        env.reset(options={"low": 0.1})
    with pytest.raises(ValueError, match="seed=-1 is not allowed"):
        env.reset(seed=-1)
    with pytest.raises(ValueError, match="num_envs=0 is not allowed"):
        to_gymnasium_vector("CartPole-v1", num_envs=0)
    with pytest.raises(ValueError, match="DISABLED is not supported"):
        to_gymnasium_vector("CartPole-v1", num_envs=2, autoreset_mode=AutoresetMode.DISABLED)
    vec = to_gymnasium_vector("CartPole-v1", num_envs=2)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions of shape \(3,\)"):
        vec.step(np.array([0, 1, 1]))
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": np.array([False, False])})


# --------------------------------------------------------------------------- vector


def _assert_same(ours: Any, theirs: Any, where: str = "info") -> None:
    """Equal gymnasium info trees: the same keys, masks, dtypes and (to float32 rounding)
    values; ``final_obs`` object arrays with ``None`` in the same places."""
    if isinstance(theirs, dict):
        assert isinstance(ours, dict) and list(ours) == list(theirs), where
        for k in theirs:
            _assert_same(ours[k], theirs[k], f"{where}[{k!r}]")
        return
    ours, theirs = np.asarray(ours), np.asarray(theirs)
    assert ours.dtype == theirs.dtype and ours.shape == theirs.shape, where
    if theirs.dtype == object:
        for a, b in zip(ours, theirs, strict=True):
            assert (a is None) == (b is None), where
            if b is not None:
                _assert_same(a, b, where)
    elif np.issubdtype(theirs.dtype, np.floating):
        np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-6, err_msg=where)
    else:
        np.testing.assert_array_equal(ours, theirs, err_msg=where)


VECTOR_CASES = [
    ("CartPole-v1", {"max_steps": 15}, AutoresetMode.SAME_STEP),
    ("CartPole-v1", {"max_steps": 15}, AutoresetMode.NEXT_STEP),
    ("Bandit-v0", {}, AutoresetMode.SAME_STEP),  # an info key, an episode every step
    ("Bandit-v0", {}, AutoresetMode.NEXT_STEP),
    ("Pendulum-v1", {"max_steps": 6}, AutoresetMode.SAME_STEP),
]


@pytest.mark.parametrize(("name", "options", "mode"), VECTOR_CASES)
def test_vector_env_matches_sync_vector_env(name: str, options: dict[str, Any],
                                            mode: AutoresetMode) -> None:
    num_envs = 4
    env, params = _made(name, **options)
    ours = to_gymnasium_vector(env, params, num_envs, autoreset_mode=mode)
    theirs = SyncVectorEnv([lambda: to_gymnasium(env, params)] * num_envs,
                           autoreset_mode=mode)
    assert ours.metadata["autoreset_mode"] == theirs.metadata["autoreset_mode"] == mode
    assert ours.single_observation_space == theirs.single_observation_space
    assert ours.single_action_space == theirs.single_action_space
    assert ours.observation_space == theirs.observation_space
    assert ours.action_space == theirs.action_space
    for got, want in zip(ours.reset(seed=11), theirs.reset(seed=11), strict=True):
        _assert_same(got, want, "reset")
    ours.action_space.seed(0)
    ends = finals = 0
    for t in range(40):
        actions = ours.action_space.sample()
        got, want = ours.step(actions), theirs.step(actions)
        for part, a, b in zip(("obs", "reward", "terminated", "truncated", "info"), got, want,
                              strict=True):
            _assert_same(a, b, f"step {t} {part}")
        ends += int(np.sum(want[2] | want[3]))
        finals += "final_obs" in got[4]
        if t == 20:  # a partial reset, then an unseeded full reset, mid-run
            mask = np.array([True, False, False, True])
            for a, b in zip(ours.reset(options={"reset_mask": mask}),
                            theirs.reset(options={"reset_mask": mask.copy()}), strict=True):
                _assert_same(a, b, "masked reset")
    assert ends >= 4  # the comparison saw automatic resets
    assert (finals > 0) == (mode == AutoresetMode.SAME_STEP)


def test_vector_final_obs_layout() -> None:
    env, params = _made("CartPole-v1", max_steps=3)
    vec = to_gymnasium_vector(env, params, 3)
    obs, _ = vec.reset(seed=0)
    for _ in range(2):
        obs, _, _, truncated, info = vec.step(np.array([0, 1, 0]))
        assert not truncated.any() and info == {}
    last = obs
    obs, rewards, terminated, truncated, info = vec.step(np.array([0, 1, 0]))
    assert truncated.all() and not terminated.any() and rewards.dtype == np.float64
    assert set(info) == {"final_obs", "_final_obs", "final_info", "_final_info"}
    assert info["final_obs"].dtype == object and info["final_obs"].shape == (3,)
    assert info["_final_obs"].tolist() == [True] * 3 and info["final_info"] == {}
    assert all(f.shape == (4,) and f.dtype == np.float32 for f in info["final_obs"])
    assert not any(np.array_equal(f, o) for f, o in zip(info["final_obs"], obs, strict=True))
    assert not any(np.array_equal(f, o) for f, o in zip(info["final_obs"], last, strict=True))


# --------------------------------------------------------------------------- from_gymnasium


@pytest.fixture(scope="module")
def cartpole_host() -> tuple[pgjax.Environment, Any]:
    return from_gymnasium("CartPole-v1")


@pytest.fixture(scope="module")
def pendulum_host() -> tuple[pgjax.Environment, Any]:
    return from_gymnasium("Pendulum-v1")


def _host_stats(env: pgjax.Environment) -> Any:
    base = env.unwrapped
    assert isinstance(base, HostGymEnv)
    return base.stats()


def test_from_gymnasium_spaces_and_time_limit(cartpole_host: Any) -> None:
    env, params = cartpole_host
    gym_env = gymnasium.make("CartPole-v1")
    assert params is None and env.max_episode_steps == 500
    assert env.observation_space == from_gymnasium_space(gym_env.observation_space)
    low, high = env.observation_space._bounds()
    np.testing.assert_array_equal(low, gym_env.observation_space.low)
    np.testing.assert_array_equal(high, gym_env.observation_space.high)
    assert env.action_space == pgjax.Discrete(2)
    pendulum, _ = from_gymnasium("Pendulum-v1", max_episode_steps=50)
    assert pendulum.max_episode_steps == 50
    assert pendulum.action_space == pgjax.Box(-2.0, 2.0, (1,))
    made, _ = from_gymnasium(gymnasium.make("CartPole-v1", max_episode_steps=30))
    assert made.max_episode_steps == 30 and made.name == "gymnasium/CartPole-v1"


@pytest.mark.parametrize("name", ["CartPole-v1", "Pendulum-v1"])
def test_from_gymnasium_matches_gymnasium_and_native_pgjax(
        name: str, cartpole_host: Any, pendulum_host: Any) -> None:
    """Whole episodes, vmapped over 8 episodes, for one fixed sequence of actions: the
    wrapped environment gives exactly gymnasium's observations (as float32), rewards and
    flags; pgjax's native environment, started from gymnasium's start state, gives the same
    episode lengths and returns. Observations agree within 1e-5 when the native state is
    set to gymnasium's before every step, and within float32 drift (CartPole 1e-5,
    Pendulum 1e-3 after 200 steps) when it runs on its own."""
    env, params = cartpole_host if name == "CartPole-v1" else pendulum_host
    native, native_params = _made(name)
    num, horizon = 8, env.max_episode_steps
    keys = jax.random.split(jax.random.key(3), num)
    state, ts = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    refs = [gymnasium.make(name) for _ in range(num)]
    starts = [ref.reset(seed=int(s))[0] for ref, s in zip(refs, state.inner.seed, strict=True)]
    np.testing.assert_array_equal(np.asarray(ts.obs), np.stack(starts).astype(np.float32))

    def copied() -> jax.Array:
        return jnp.asarray(np.stack([r.unwrapped.state for r in refs]), jnp.float32)

    free = TimeLimitState(copied(), jnp.zeros(num, jnp.int32))  # native, on its own
    rng = np.random.default_rng(0)
    if name == "CartPole-v1":
        actions = rng.integers(0, 2, (horizon, num)).astype(np.int32)
    else:
        actions = rng.uniform(-2.0, 2.0, (horizon, num, 1)).astype(np.float32)
    host_step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    native_step = jax.jit(jax.vmap(native.step, in_axes=(0, 0, 0, None)))
    alive = np.ones(num, bool)
    returns = {"host": np.zeros(num), "gym": np.zeros(num), "free": np.zeros(num)}
    lengths = {"host": np.zeros(num, int), "free": np.zeros(num, int)}
    free_alive = np.ones(num, bool)
    drift = 0.0
    for t in range(horizon):
        synced = TimeLimitState(copied(), jnp.full(num, t, jnp.int32))
        state, ts = host_step(keys, state, actions[t], params)
        _, sts = native_step(keys, synced, actions[t], native_params)
        free, fts = native_step(keys, free, actions[t], native_params)
        obs, reward = np.asarray(ts.obs), np.asarray(ts.reward)
        term, trunc = np.asarray(ts.terminated), np.asarray(ts.truncated)
        for i in np.flatnonzero(alive):
            g_obs, g_rew, g_term, g_trunc, _ = refs[i].step(
                int(actions[t, i]) if name == "CartPole-v1" else actions[t, i])
            np.testing.assert_array_equal(obs[i], np.asarray(g_obs, np.float32))
            assert reward[i] == np.float32(g_rew) and term[i] == g_term
            assert trunc[i] == (g_trunc and not g_term)
            returns["gym"][i] += g_rew
        np.testing.assert_allclose(np.asarray(sts.obs)[alive], obs[alive], atol=1e-5)
        np.testing.assert_allclose(np.asarray(sts.reward)[alive], reward[alive], rtol=3e-6,
                                   atol=1e-6)
        drift = max(drift, float(np.abs(np.asarray(fts.obs) - obs)[alive & free_alive].max(
            initial=0.0)))
        returns["host"] += np.where(alive, reward, 0.0)
        returns["free"] += np.where(free_alive, np.asarray(fts.reward), 0.0)
        lengths["host"] += alive
        lengths["free"] += free_alive
        alive &= ~(term | trunc)
        free_alive &= ~(np.asarray(fts.terminated) | np.asarray(fts.truncated))
        if not alive.any() and not free_alive.any():
            break
    np.testing.assert_array_equal(lengths["host"], lengths["free"])
    np.testing.assert_allclose(returns["host"], returns["gym"], rtol=1e-6)
    if name == "CartPole-v1":
        assert drift <= 1e-5 and lengths["host"].min() < 500  # episodes that fell
        np.testing.assert_array_equal(returns["host"], returns["free"])
    else:
        assert drift <= 1e-3 and (lengths["host"] == 200).all()
        np.testing.assert_allclose(returns["host"], returns["free"], rtol=1e-5)
    assert _host_stats(env).num_lost == 0


def test_from_gymnasium_keeps_the_pgjax_contract(cartpole_host: Any,
                                                 pendulum_host: Any) -> None:
    for env, params in (cartpole_host, pendulum_host):
        pgjax.testing.check_env(env, params)  # raises EnvCheckError listing problems
        assert _host_stats(env).num_lost == 0


def test_same_state_stepped_twice_is_a_value(cartpole_host: Any) -> None:
    """Stepping one state again gives the same result; with another action, the episode is
    replayed on a fresh instance and matches native CartPole from the same state."""
    env, params = cartpole_host
    native, native_params = _made("CartPole-v1")
    step = jax.jit(env.step)
    state, _ = jax.jit(env.reset)(jax.random.key(9), params)
    for a in (1, 0, 1):
        state, ts = step(jax.random.key(0), state, jnp.int32(a), params)
    before = _host_stats(env)
    _, ts_left = step(jax.random.key(0), state, jnp.int32(0), params)
    _, ts_again = step(jax.random.key(0), state, jnp.int32(0), params)
    _, ts_right = step(jax.random.key(0), state, jnp.int32(1), params)
    after = _host_stats(env)
    np.testing.assert_array_equal(np.asarray(ts_left.obs), np.asarray(ts_again.obs))
    assert after.num_replays == before.num_replays + 1
    x = TimeLimitState(ts.obs, state.step_count)
    for a, got in ((0, ts_left), (1, ts_right)):
        _, want = native.step(jax.random.key(0), x, jnp.int32(a), native_params)
        np.testing.assert_allclose(np.asarray(got.obs), np.asarray(want.obs), atol=1e-6)


def test_host_pool_reuses_ended_episodes_and_stays_bounded() -> None:
    env, params = from_gymnasium("CartPole-v1", max_instances=6)
    wrapped = AutoReset(EpisodeStats(env))

    def act(key: jax.Array, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        return jax.random.bernoulli(key, 0.5, obs.shape[:1]).astype(jnp.int32), \
            jnp.zeros(obs.shape[:1])

    stream = jax.jit(lambda k, c: rollout_stream(k, wrapped, params, act, c, 100))
    carry = reset_batch(jax.random.key(0), wrapped, params, 3)
    episodes = 0
    for i in range(3):
        carry, batch = stream(jax.random.key(i + 1), carry)
        episodes += int(np.sum(batch.episode.done))
    stats = _host_stats(env)
    assert episodes >= 20 and stats.num_episodes >= episodes
    assert stats.num_instances == 3 and stats.num_lost == 0  # ended episodes gave theirs back
    # Episode mode: rollouts cut at 5 steps leave their episodes unfinished, and every
    # iteration starts new ones; the pool reuses the abandoned instances.
    episodic = EpisodeStats(env)
    run = jax.jit(lambda k: rollout_episodes(
        k, episodic, params, act, reset_batch(k, episodic, params, 4), 5)[1])
    for i in range(10):
        batch = run(jax.random.key(100 + i))
        assert bool(batch.valid[0].all())
    stats = _host_stats(env)
    assert stats.num_instances == 6 and stats.num_lost == 0


def test_lost_episodes_are_truncated_with_a_warning() -> None:
    env, params = from_gymnasium("CartPole-v1", max_instances=2)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    keys = jax.random.split(jax.random.key(0), 3)
    state, _ = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    state, ts = step(keys, state, jnp.ones(3, jnp.int32), params)  # 3 episodes, 2 instances
    assert not np.asarray(ts.truncated).any()
    with pytest.warns(RuntimeWarning, match="max_instances=2"):
        _, ts = step(keys, state, jnp.ones(3, jnp.int32), params)
        jax.block_until_ready(ts)
    truncated = np.asarray(ts.truncated)
    assert truncated.sum() == 1 and np.asarray(ts.reward)[truncated].tolist() == [0.0]
    assert _host_stats(env).num_lost == 1


def test_train_on_a_gymnasium_environment(cartpole_host: Any) -> None:
    env, params = cartpole_host
    host = env.unwrapped
    assert isinstance(host, HostGymEnv)
    before = host.stats()
    stream = pgjax.train((env, params), "ppo", total_steps=1024, num_envs=4, num_steps=64,
                         eval_episodes=2, num_seeds=2)  # vmapped over runs as well
    episodic = pgjax.train((env, params), "reinforce", total_steps=600, num_envs=2,
                           eval_episodes=2)
    for result in (stream, episodic):
        for key in ("policy_loss", "entropy"):
            assert np.isfinite(result.metrics[key]).all(), key
        returns = np.asarray(result.eval_returns)
        assert np.isfinite(returns).all() and (returns >= 1).all() and (returns <= 500).all()
    after = host.stats()
    assert after.num_episodes > before.num_episodes + 20 and after.num_lost == 0
    assert after.num_instances <= 1024


def test_to_gymnasium_of_from_gymnasium(cartpole_host: Any) -> None:
    env = to_gymnasium(*cartpole_host)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    assert _unexpected(caught) == []
    obs, _ = env.reset(seed=1)
    assert obs in env.observation_space


class ShiftEnv(gymnasium.Env):  # type: ignore[type-arg]
    """Observations in {-1, 0, 1} (Discrete start -1), actions in {10, 11, 12}: the
    observation is ``action - 11``, the reward the action, three steps an episode."""

    observation_space = spaces.Discrete(3, start=-1)
    action_space = spaces.Discrete(3, start=10)

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        self.t = 0
        return np.int64(self.np_random.integers(-1, 2)), {}

    def step(self, action: Any) -> Any:
        assert int(action) in (10, 11, 12)
        self.t += 1
        return np.int64(int(action) - 11), float(action), self.t == 3, False, {}


def test_from_gymnasium_shifts_discrete_spaces() -> None:
    for source in (ShiftEnv, ShiftEnv()):  # a function, an instance without a spec
        env, params = from_gymnasium(source)
        assert env.observation_space == pgjax.Discrete(3)
        assert env.action_space == pgjax.Discrete(3) and env.max_episode_steps is None
        state, ts = env.reset(jax.random.key(0), params)
        assert ts.obs.dtype == jnp.int32 and 0 <= int(ts.obs) <= 2
        for t, a in enumerate((0, 2, 1)):
            state, ts = env.step(jax.random.key(t), state, jnp.int32(a), params)
            assert int(ts.obs) == a and float(ts.reward) == 10 + a
        assert bool(ts.terminated) and not bool(ts.truncated)
        state, ts = env.step(jax.random.key(5), state, jnp.int32(0), params)
        assert float(ts.reward) == 0.0 and not bool(ts.terminated)  # ended: nothing happens


class DictEnv(gymnasium.Env):  # type: ignore[type-arg]
    observation_space = spaces.Dict({"a": spaces.Discrete(2)})
    action_space = spaces.Discrete(2)


def test_from_gymnasium_bad_input() -> None:
    with pytest.raises(ValueError, match="not supported.*Discrete or Box"):
        from_gymnasium(DictEnv)
    with pytest.raises(ValueError, match="max_instances=0"):
        from_gymnasium("CartPole-v1", max_instances=0)
    with pytest.raises(ValueError, match="allowed only with a gymnasium id"):
        from_gymnasium(gymnasium.make("CartPole-v1"), max_episode_steps=3)
    with pytest.raises(ValueError, match="id_or_env=42"):
        from_gymnasium(42)  # type: ignore[arg-type]
    env, params = from_gymnasium("Pendulum-v1")
    state, _ = env.reset(jax.random.key(0), params)
    with pytest.raises(ValueError, match="Pure callbacks do not support JVP"):
        jax.grad(lambda a: env.step(jax.random.key(0), state, a, params)[1].reward)(
            jnp.zeros((1,)))
    host = env.unwrapped
    assert isinstance(host, HostGymEnv)
    host.close()
    assert host.stats().num_instances == 0


# --------------------------------------------------------------------------- SB3

SB3_SCRIPT = textwrap.dedent("""
    import json
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_checker import check_env
    from stable_baselines3.common.monitor import Monitor
    import pgjax.envs.gymnasium

    torch.set_num_threads(1)
    env = pgjax.envs.gymnasium.to_gymnasium("CartPole-v1")
    check_env(env)
    monitored = Monitor(env)
    model = PPO("MlpPolicy", monitored, n_steps=512, batch_size=128, n_epochs=2, seed=0,
                device="cpu", verbose=0)
    model.learn(total_timesteps=2048)
    print(json.dumps({"timesteps": model.num_timesteps,
                      "returns": monitored.get_episode_rewards(),
                      "lengths": monitored.get_episode_lengths()}))
""")


def test_stable_baselines3_trains_on_to_gymnasium() -> None:
    if not SB3_PYTHON.exists():
        pytest.skip(f"no Stable-Baselines3 venv at {SB3_PYTHON} (benchmarks/peers/setup.sh "
                    "makes it; CI has no peer venvs)")
    probe = subprocess.run([str(SB3_PYTHON), "-c", "import pgjax, stable_baselines3"],
                           capture_output=True, text=True, timeout=600)
    if probe.returncode != 0:
        pytest.skip(f"{SB3_PYTHON} lacks pgjax or stable_baselines3 (rerun "
                    f"benchmarks/peers/setup.sh): {probe.stderr.strip()[-200:]}")
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "OMP_NUM_THREADS": "1"}
    done = subprocess.run([str(SB3_PYTHON), "-c", SB3_SCRIPT], capture_output=True, text=True,
                          timeout=1800, env=env, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    import json

    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["timesteps"] == 2048
    lengths, returns = out["lengths"], out["returns"]
    assert len(lengths) >= 10 and sum(lengths) <= 2048
    assert returns == [float(n) for n in lengths]  # CartPole: +1 per step
    assert all(1 <= n <= 500 for n in lengths)


def test_gymnasium_is_imported_only_on_use() -> None:
    code = ("import sys\nimport pgjax, pgjax.envs.gymnasium\n"
            "assert 'gymnasium' not in sys.modules, 'imported early'\n"
            "pgjax.envs.gymnasium.to_gymnasium('Bandit-v0')\n"
            "assert 'gymnasium' in sys.modules\n"
            "assert pgjax.envs.gymnasium.GymEnv.__name__ == 'GymEnv'\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=1200)
    assert done.returncode == 0, done.stderr[-2000:]


class _CountState(NamedTuple):
    base: Any
    count: Any


class _Counting(pgjax.Wrapper):
    """A wrapper whose state holds the inner one as ``.base``; ``declared`` says so."""

    def __init__(self, env: Any, declared: bool):
        super().__init__(env)
        self.declared = declared

    def inner_state(self, state: _CountState) -> Any:
        return state.base if self.declared else state

    def reset_env(self, key: Any, params: Any) -> Any:
        state, ts = self.env.reset(key, params)
        return _CountState(state, jnp.zeros((), jnp.int32)), ts

    def step_env(self, key: Any, state: _CountState, action: Any, params: Any,
                 predrawn: Any = None) -> Any:
        inner, ts = self.env.step(key, state.base, action, params, predrawn)
        return _CountState(inner, state.count + 1), ts


def test_rendering_reaches_the_drawn_state_through_what_wrappers_declare() -> None:
    env, params = pgjax.make("CartPole-v1")
    wrapped = _Counting(EpisodeStats(env), declared=True)
    assert wrapped.unwrapped_state(wrapped.reset(jax.random.key(0), params)[0]) is not None
    gym_env = to_gymnasium(wrapped, params, render_mode="rgb_array", render_size=(64, 48))
    gym_env.reset(seed=0)
    frame = gym_env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and frame.std() > 0
    silent = to_gymnasium(_Counting(env, declared=False), params, render_mode="rgb_array")
    silent.reset(seed=0)
    with pytest.raises(ValueError, match="inner_state"):
        silent.render()
