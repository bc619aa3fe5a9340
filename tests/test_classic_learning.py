"""Learning on Pendulum-v1 with Gaussian policies: PPO solves it, A2C, TRPO and REINFORCE
with a baseline improve it well above a random policy (about -1,240 here); the online
actor-critic trains on it without a non-finite value."""

from __future__ import annotations

import numpy as np
import pytest

import pgjax


def _initial_return(result: pgjax.Result, iterations: int) -> float:
    """Mean training return of the first iterations (the near-random initial policy)."""
    first = np.asarray(result.metrics["episode_return"])[:, :iterations]
    return float(np.nanmean(first))


def test_ppo_solves_pendulum_for_three_seeds_under_vmap() -> None:
    # Pendulum's PPO defaults (ENV_DEFAULTS): 16 x 128 steps, 10 epochs, lr 1e-3, 150k steps
    result = pgjax.train("Pendulum-v1", "ppo", num_seeds=3, eval_episodes=20)
    per_seed = np.asarray(result.eval_returns).mean(axis=1)
    # a seed that never swings up sits below -700 (random: about -1,240); solved is about
    # -150 to -170. Measured -164, -160, -155 with JAX's rolled threefry and -377, -154,
    # -166 with the straight-line one (the same seeds; XLA rounds the vmapped program
    # otherwise): every seed far above no swing-up, and the median solved
    assert np.all(per_seed >= -500), per_seed
    assert np.median(per_seed) >= -250, per_seed


@pytest.mark.slow  # 1.5M steps, 47 s here; the default set: A2C on CartPole
# (test_actor_critic.py), Gaussian policies learning Pendulum with PPO, REINFORCE and TRPO
def test_a2c_improves_pendulum_well_above_random() -> None:
    result = pgjax.train("Pendulum-v1", "a2c", num_seeds=2, total_steps=1_500_000,
                         eval_episodes=20)
    per_seed = np.asarray(result.eval_returns).mean(axis=1)
    start = _initial_return(result, 50)
    assert start < -1000  # the starting policy is near-random
    assert np.all(per_seed >= start + 300), (start, per_seed)


def test_reinforce_with_baseline_improves_pendulum_well_above_random() -> None:
    result = pgjax.train("Pendulum-v1", "reinforce_baseline", num_seeds=2,
                         total_steps=800_000, eval_episodes=20)
    per_seed = np.asarray(result.eval_returns).mean(axis=1)
    start = _initial_return(result, 5)
    assert start < -1000
    # measured about -920 after 1M steps; 20 episodes' mean has a standard error near 40
    assert np.all(per_seed >= start + 200), (start, per_seed)


@pytest.mark.slow  # 55 s here; the default set: TRPO on CartPole (test_actor_critic.py) and
# Gaussian policies learning Pendulum with PPO and REINFORCE
def test_trpo_improves_pendulum() -> None:
    result = pgjax.train("Pendulum-v1", "trpo", num_seeds=2, total_steps=300_000,
                         eval_episodes=20)
    per_seed = np.asarray(result.eval_returns).mean(axis=1)
    start = _initial_return(result, 3)
    assert start < -1000
    # measured: -216 and -464 (from about -1,230)
    assert np.all(per_seed >= start + 400), (start, per_seed)


def test_online_actor_critic_runs_on_pendulum() -> None:
    online = pgjax.train("Pendulum-v1", "actor_critic", total_steps=20_000, eval_episodes=4)
    finite = [np.all(np.isfinite(np.asarray(v)[-10:])) for k, v in online.metrics.items()
              if k not in ("episode_return", "episode_length")]
    assert all(finite) and np.all(np.isfinite(online.eval_returns))
