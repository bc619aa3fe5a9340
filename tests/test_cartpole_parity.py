"""CartPole-v1 against gymnasium's reference implementation, step by step."""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

import pgjax
from pgjax.envs.wrappers import TimeLimitState


def _setup():
    env, params = pgjax.make("CartPole-v1")
    step = jax.jit(lambda k, s, a: env.step(k, s, a, params))
    return env, params, step


def test_cartpole_matches_gymnasium_over_10000_random_steps() -> None:
    _, _, step = _setup()
    ref = gymnasium.make("CartPole-v1")
    rng = np.random.default_rng(0)
    total, episodes, worst = 0, 0, 0.0
    while total < 10_000:
        ref.reset(seed=episodes)
        count = 0
        done = False
        while not done:
            s = np.asarray(ref.unwrapped.state, np.float32)  # identical start of this step
            ours = TimeLimitState(jnp.asarray(s), jnp.int32(count))
            a = int(rng.integers(2))
            obs, reward, term, trunc, _ = ref.step(a)
            ours, ts = step(jax.random.key(total), ours, jnp.int32(a))
            worst = max(worst, float(np.max(np.abs(np.asarray(ts.obs) - obs))))
            assert np.allclose(np.asarray(ts.obs), obs, rtol=0, atol=1e-5), (total, obs, ts.obs)
            assert float(ts.reward) == reward == 1.0
            assert bool(ts.terminated) == term and bool(ts.truncated) == trunc
            count += 1
            total += 1
            done = term or trunc
        episodes += 1
    assert episodes >= 100 and worst < 1e-5


def test_cartpole_step_500_is_truncated_like_gymnasium() -> None:
    _, _, step = _setup()
    ref = gymnasium.make("CartPole-v1")
    ref.reset(seed=0)
    upright = np.array([0.01, 0.0, 0.01, 0.0])
    ours = TimeLimitState(jnp.asarray(upright, jnp.float32), jnp.int32(0))
    flags = []
    for t in range(500):
        ref.unwrapped.state = upright.copy()  # keep the pole up so only the limit can end it
        ours = ours._replace(inner=jnp.asarray(upright, jnp.float32))
        a = t % 2
        _, _, term, trunc, _ = ref.step(a)
        ours, ts = step(jax.random.key(t), ours, jnp.int32(a))
        flags.append((bool(ts.terminated), bool(ts.truncated), term, trunc))
    assert all(f == (False, False, False, False) for f in flags[:-1])
    assert flags[-1] == (False, True, False, True)


def test_cartpole_reset_distribution() -> None:
    env, params = pgjax.make("CartPole-v1")
    keys = jax.random.split(jax.random.key(0), 4000)
    _, ts = jax.vmap(lambda k: env.reset(k, params))(keys)
    obs = np.asarray(ts.obs)
    assert obs.min() >= -0.05 and obs.max() < 0.05
    # uniform on (-0.05, 0.05): mean 0, std 0.05 / sqrt(3); 4 standard errors
    assert np.all(np.abs(obs.mean(0)) < 4 * (0.05 / np.sqrt(3)) / np.sqrt(4000))
    assert np.allclose(obs.std(0), 0.05 / np.sqrt(3), rtol=0.05)
