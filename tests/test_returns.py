"""Returns and advantages on hand-computed examples with terminal and truncated steps."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax.returns import batch_advantages_and_targets, episode_return, gae, reward_to_go
from pgjax.types import Array

R = jnp.array([1.0, 0.5, -0.2, 2.0, 0.0, 1.0])
V = jnp.array([0.5, 0.4, 0.3, 0.8, 0.1, 0.6])
TERM = jnp.array([False, False, True, False, False, False])
TRUNC = jnp.array([False, False, False, False, True, False])
FINAL = jnp.array([0.0, 0.0, 0.0, 0.0, 0.7, 0.0])


def _python_gae(r, v, term, trunc, final, last, gamma, lam):
    adv, acc = [0.0] * len(r), 0.0
    for t in reversed(range(len(r))):
        nxt = 0.0 if term[t] else final[t] if trunc[t] else (v[t + 1] if t + 1 < len(r) else last)
        delta = r[t] + gamma * nxt - v[t]
        acc = delta + (0.0 if (term[t] or trunc[t]) else gamma * lam * acc)
        adv[t] = acc
    return adv


def test_gae_hand_example() -> None:
    adv = gae(R, V, TERM, TRUNC, FINAL, 0.9, 0.99, 0.95)
    expected = [0.827108375, -0.07325, -0.5, 1.8567165, 0.593, 1.291]
    np.testing.assert_allclose(adv, expected, atol=1e-6)
    loop = _python_gae(*(np.asarray(x).tolist() for x in (R, V, TERM, TRUNC, FINAL)),
                       0.9, 0.99, 0.95)
    np.testing.assert_allclose(adv, loop, atol=1e-6)


def test_gae_batched_environments_stay_independent() -> None:
    r2 = jnp.stack([R, R[::-1]], axis=1)
    v2 = jnp.stack([V, V[::-1]], axis=1)
    te2 = jnp.stack([TERM, jnp.zeros(6, bool)], axis=1)
    tr2 = jnp.stack([TRUNC, jnp.zeros(6, bool)], axis=1)
    f2 = jnp.stack([FINAL, jnp.zeros(6)], axis=1)
    batched = jax.vmap(gae, in_axes=(1, 1, 1, 1, 1, 0, None, None), out_axes=1)(
        r2, v2, te2, tr2, f2, jnp.array([0.9, 0.2]), 0.99, 0.95
    )
    np.testing.assert_allclose(batched[:, 0], gae(R, V, TERM, TRUNC, FINAL, 0.9, 0.99, 0.95),
                               atol=1e-6)
    second = gae(R[::-1], V[::-1], jnp.zeros(6, bool), jnp.zeros(6, bool), jnp.zeros(6), 0.2,
                 0.99, 0.95)
    np.testing.assert_allclose(batched[:, 1], second, atol=1e-6)


def test_reward_to_go_terminal_and_truncation() -> None:
    g = reward_to_go(R, TERM, TRUNC, 0.5, FINAL, last_value=0.9)
    # t5: 1 + .5*.9; t4 (truncated): 0 + .5*.7; t3: 2 + .5*g4; t2 (terminal): -0.2
    g4 = 0.35
    expected = [1 + 0.5 * (0.5 + 0.5 * -0.2), 0.5 - 0.1, -0.2, 2 + 0.5 * g4, g4, 1.45]
    np.testing.assert_allclose(g, expected, atol=1e-6)
    # without a value estimate a truncated episode is just cut (no false terminal reward)
    g0 = reward_to_go(R, TERM, TRUNC, 1.0)
    np.testing.assert_allclose(g0[3:5], [2.0, 0.0], atol=1e-6)


def test_episode_return_broadcasts_each_episodes_total() -> None:
    ret = episode_return(R, TERM, TRUNC, 1.0)
    np.testing.assert_allclose(ret, [1.3, 1.3, 1.3, 2.0, 2.0, 1.0], atol=1e-6)


def test_reinforce_weights_bootstrap_only_truncated_episodes() -> None:
    """Two one-episode environments of 3 steps: one terminated, one cut by the time limit."""
    from pgjax.estimators import step_weights
    from pgjax.types import EpisodeInfo, Transition

    t, b = 3, 2
    zeros = jnp.zeros((t, b))
    term = jnp.zeros((t, b), bool).at[2, 0].set(True)
    trunc = jnp.zeros((t, b), bool).at[2, 1].set(True)
    batch = Transition(
        obs=jnp.zeros((t, b, 1)), action=jnp.zeros((t, b), jnp.int32), reward=jnp.ones((t, b)),
        terminated=term, truncated=trunc, final_obs=jnp.zeros((t, b, 1)),
        valid=jnp.ones((t, b), bool), log_prob=zeros,
        episode=EpisodeInfo(jnp.zeros((t, b), bool), zeros, jnp.zeros((t, b), jnp.int32)),
        info={},
    )
    final_value = jnp.full((t, b), 10.0)  # V(final_obs) = 10 everywhere
    w, disc = step_weights(batch, 0.5, "reward_to_go", final_value, discount_weights=True)
    np.testing.assert_allclose(w[:, 0], [1.75, 1.5, 1.0])  # terminated: no bootstrap
    np.testing.assert_allclose(w[:, 1], [1.75 + 1.25, 1.5 + 2.5, 1.0 + 5.0])  # + gamma^k V
    np.testing.assert_allclose(disc[:, 0], [1.0, 0.5, 0.25])
    whole, _ = step_weights(batch, 0.5, "return")
    np.testing.assert_allclose(whole, jnp.full((t, b), 1.75))


def _python_segments(r, v, nv, term, trunc, gamma, lam, window, vtrace=False):
    """Per environment, per segment of ``window`` steps: GAE (or V-trace's advantage
    ``r + gamma v_next - V``) written out with loops; ``nv[t]`` is V(final_obs[t])."""
    t_len, b = len(r), len(r[0])
    adv = [[0.0] * b for _ in range(t_len)]
    tgt = [[0.0] * b for _ in range(t_len)]
    for e in range(b):
        for start in range(0, t_len, window):
            end = start + window
            acc = 0.0
            for t in reversed(range(start, end)):
                boot = nv[t][e] if (trunc[t][e] or t == end - 1) else v[t + 1][e]
                nxt = 0.0 if term[t][e] else boot
                delta = r[t][e] + gamma * nxt - v[t][e]
                done = term[t][e] or trunc[t][e]
                acc = delta + (0.0 if done or t == end - 1 else gamma * lam * acc)
                adv[t][e], tgt[t][e] = acc, acc + v[t][e]
            if vtrace:
                for t in range(start, end):
                    follow = tgt[t + 1][e] if t + 1 < end else nv[t][e]
                    nxt = 0.0 if term[t][e] else nv[t][e] if trunc[t][e] else follow
                    adv[t][e] = r[t][e] + gamma * nxt - v[t][e]
    return adv, tgt


def _segment_problem() -> tuple[Array, ...]:
    k = jax.random.split(jax.random.key(3), 5)
    t, b = 12, 3
    r = jax.random.normal(k[0], (t, b))
    v = jax.random.normal(k[1], (t, b))
    nv = jax.random.normal(k[2], (t, b))
    term = jax.random.uniform(k[3], (t, b)) < 0.15
    trunc = (jax.random.uniform(k[4], (t, b)) < 0.15) & ~term
    return r, v, nv, term, trunc


@pytest.mark.parametrize("method", ["gae", "vtrace"])
@pytest.mark.parametrize("window", [3, 4, 12])
def test_segment_advantages_equal_a_python_loop(method: str, window: int) -> None:
    """Segment-wise GAE (brax.training's unroll windows): each segment bootstraps from
    V(final_obs) at its last step and no trace crosses its end; V-trace's advantage is
    ``r + gamma v_{t+1} - V`` with ``v`` the lambda-returns."""
    r, v, nv, term, trunc = _segment_problem()
    adv, tgt = batch_advantages_and_targets(r, v, nv, term, trunc, 0.97, 0.9, method,
                                            segment=window)
    lists = [np.asarray(x).tolist() for x in (r, v, nv, term, trunc)]
    e_adv, e_tgt = _python_segments(*lists, 0.97, 0.9, window, method == "vtrace")
    np.testing.assert_allclose(adv, e_adv, atol=1e-5)
    np.testing.assert_allclose(tgt, e_tgt, atol=1e-5)


def test_segments_cut_the_trace_and_vtrace_is_not_gae() -> None:
    r, v, nv, term, trunc = _segment_problem()
    whole = batch_advantages_and_targets(r, v, nv, term, trunc, 0.97, 0.9)[0]
    cut = batch_advantages_and_targets(r, v, nv, term, trunc, 0.97, 0.9, segment=4)[0]
    # the last step of every segment bootstraps; steps after it are the same
    assert not np.allclose(whole[:4], cut[:4])
    np.testing.assert_allclose(whole[8:], cut[8:], atol=1e-6)
    vt = batch_advantages_and_targets(r, v, nv, term, trunc, 0.97, 0.9, "vtrace")
    # same targets, other advantages, equal to GAE with lambda 1 on the first step only
    np.testing.assert_allclose(vt[1], whole + v, atol=1e-5)
    assert not np.allclose(vt[0], whole)
    with pytest.raises(ValueError, match="segment=5 does not divide the rollout of 12"):
        batch_advantages_and_targets(r, v, nv, term, trunc, 0.97, 0.9, segment=5)
