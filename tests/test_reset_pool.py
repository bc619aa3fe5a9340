"""The pool of fresh resets (``reset_pool``): drawn ahead in one batch, each state handed
out once where an episode ends, drawn again when used up; the episodes it starts are
distributed as fresh resets."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import pgjax
from pgjax.rollout import draw_pool, reset_batch, rollout_stream, training_env

HALF_WIDTH = 0.05  # CartPole's first state: each entry uniform in [-0.05, 0.05]


def _random_rollout(num_envs: int, num_steps: int, pool_units: int, max_steps: int,
                    seed: int = 0) -> tuple[Any, Any]:
    """Random actions on CartPole (time limit ``max_steps``), with a pool of
    ``pool_units x num_envs`` resets (0: AutoReset's own)."""
    env, params = pgjax.make("CartPole-v1", max_steps=max_steps)
    wrapped = training_env(env)
    key = jax.random.key(seed)
    carry = reset_batch(jax.random.fold_in(key, 1), wrapped, params, num_envs)
    if pool_units:
        carry = carry._replace(pool=draw_pool(jax.random.fold_in(key, 2), wrapped, params,
                                              pool_units * num_envs))

    def act(k: Any, obs: Any) -> Any:
        return jax.random.bernoulli(k, 0.5, (num_envs,)).astype(jnp.int32), jnp.zeros(
            (num_envs,))

    return jax.jit(lambda c: rollout_stream(jax.random.fold_in(key, 3), wrapped, params, act,
                                            c, num_steps))(carry)


def _first_observations(batch: Any, carry: Any) -> np.ndarray:
    """The first observation of every episode started by an automatic reset: the
    observation after each step that ended an episode ``[N, 4]``."""
    obs = np.concatenate([np.asarray(batch.obs[1:]), np.asarray(carry.obs)[None]])
    done = np.asarray(batch.terminated | batch.truncated)
    return obs[done]


@pytest.mark.parametrize(("units", "max_steps"), [(1, 1), (3, 500)])
def test_no_pool_state_is_handed_out_twice(units: int, max_steps: int) -> None:
    """With a time limit of one step every environment ends at every step, so a pool of
    ``num_envs`` states is drawn again at every step; with natural ends (random CartPole
    episodes) the pool lasts several steps. Either way every new episode starts from a
    state of its own."""
    carry, batch = _random_rollout(16, 60, units, max_steps)
    first = _first_observations(batch, carry)
    assert len(first) >= (16 * 60 if max_steps == 1 else 16 * 60 // 40)
    assert len(np.unique(first, axis=0)) == len(first)
    # none repeats a state an environment started from at the reset before the rollout
    env, params = pgjax.make("CartPole-v1")
    start = np.asarray(reset_batch(jax.random.fold_in(jax.random.key(0), 1),
                                   training_env(env), params, 16).obs)
    assert not (first[:, None, :] == start[None]).all(-1).any()
    assert 0 < int(carry.pool.next) <= carry.pool.size


def test_pool_resets_are_distributed_as_fresh_resets() -> None:
    """6,400 pool-started episodes: each entry of the first observation passes a
    Kolmogorov-Smirnov test against CartPole's uniform reset (fixed seed), and its mean
    and variance lie within 4 standard errors of the uniform's."""
    carry, batch = _random_rollout(64, 100, 1, 1, seed=4)
    first = _first_observations(batch, carry)
    n = len(first)
    assert n == 64 * 100
    var = HALF_WIDTH**2 / 3
    se_var = HALF_WIDTH**2 * np.sqrt(4 / 45 / n)  # (mu_4 - sigma^4) / n for a uniform
    for j in range(4):
        x = first[:, j]
        assert stats.kstest(x, "uniform", args=(-HALF_WIDTH, 2 * HALF_WIDTH)).pvalue > 1e-3
        assert abs(x.mean()) < 4 * np.sqrt(var / n)
        assert abs(x.var() - var) < 4 * se_var


def test_pool_episodes_match_autoresets_in_distribution() -> None:
    """Random CartPole episodes started from the pool and from AutoReset's per-step draws
    have the same mean length (within 4 standard errors of the difference)."""
    lengths = []
    for units in (0, 2):
        _, batch = _random_rollout(64, 300, units, 500, seed=7)
        ep = batch.episode
        lengths.append(np.asarray(ep.episode_length)[np.asarray(ep.done)])
    a, b = lengths
    se = np.sqrt(a.var() / len(a) + b.var() / len(b))
    assert min(len(a), len(b)) > 500
    assert abs(a.mean() - b.mean()) < 4 * se


def test_trainer_draws_the_pool_and_refuses_it_for_whole_episodes() -> None:
    trainer, hp = pgjax.make_trainer("CartPole-v1", "ppo", num_envs=8, num_steps=16,
                                     total_steps=8 * 16 * 4, reset_pool=2)
    carry = jax.jit(trainer.init)(jax.random.key(0), hp)
    assert carry.rollout.pool.size == 16 and int(carry.rollout.pool.next) == 0
    run = jax.jit(lambda c: trainer.run(c, hp, 4))
    out, metrics = run(carry)
    again, _ = run(carry)
    assert int(out.rollout.pool.next) > 0 and np.isfinite(metrics["episode_return"]).any()
    for x, y in zip(jax.tree.leaves(out.learner_state), jax.tree.leaves(again.learner_state),
                    strict=True):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="reset_pool=1 applies to learners of continuing"):
        pgjax.make_trainer("CartPole-v1", "reinforce", reset_pool=1, num_envs=4,
                           total_steps=2000)
    with pytest.raises(ValueError, match="reset_pool"):
        pgjax.make_trainer("CartPole-v1", "ppo", reset_pool=-1)


def test_brax_tasks_default_to_a_pool_for_continuing_rollouts_only() -> None:
    from pgjax.algos import env_defaults

    for task in ("brax/hopper", "brax/inverted_pendulum", "brax/ant"):
        for name in ("ppo", "a2c", "trpo"):
            assert env_defaults(pgjax.get_algo(name), task)["reset_pool"] == 1
        assert "reset_pool" not in env_defaults(pgjax.get_algo("reinforce"), task)
    assert env_defaults(pgjax.get_algo("ars_v2t"), "brax/hopper") == {"reward_shift": 1.0}
    assert "reset_pool" not in env_defaults(pgjax.get_algo("ppo"), "CartPole-v1")
