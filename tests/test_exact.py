"""Exact oracles: closed-form values and gradients of the tabular environments."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pgjax
from pgjax import exact
from pgjax.nets import make_linear_softmax
from pgjax.reproductions import ALIASED_OPTIMAL_LENGTH, best_deterministic_coverage
from pgjax.rollout import run_episodes


def _corridor_value(p: float) -> float:
    env, params = pgjax.make("ShortCorridor-v0")
    model = env.model(params)
    probs = jnp.tile(jnp.array([p, 1.0 - p], jnp.float64), (4, 1))
    return float(exact.objective(model, probs))


@pytest.mark.parametrize("p", [0.05, 0.5, 0.95, 2 - math.sqrt(2)])
def test_corridor_closed_form(p: float) -> None:
    with jax.enable_x64(True):
        assert abs(_corridor_value(p) - (2 * p - 4) / (p * (1 - p))) < 1e-8


def test_corridor_optimum() -> None:
    with jax.enable_x64(True):
        p_star = 2 - math.sqrt(2)
        j_star = _corridor_value(p_star)
        assert abs(j_star + (6 + 4 * math.sqrt(2))) < 1e-8
        for p in np.linspace(0.05, 0.95, 91):
            assert _corridor_value(float(p)) <= j_star + 1e-12


def test_corridor_exact_gradient_at_zero() -> None:
    env, params = pgjax.make("ShortCorridor-v0")
    policy = make_linear_softmax((1,), 2)
    theta = policy.init(jax.random.key(0), jnp.ones((1,)))
    grad = exact.exact_gradient(env, params, policy, theta)
    np.testing.assert_allclose(np.asarray(grad["w"]).ravel(), [2.0, -2.0], atol=1e-5)


def _aliased_policy_probs() -> np.ndarray:
    # E from c0, S from c2, W from c4, E or W with 0.5 in the grey cells (N, E, S, W)
    probs = np.zeros((8, 4))
    probs[0, 1] = 1.0
    probs[1, [1, 3]] = 0.5
    probs[2, 2] = 1.0
    probs[3, [1, 3]] = 0.5
    probs[4, 3] = 1.0
    probs[5:] = 0.25  # terminal states: irrelevant
    return probs


def test_aliased_gridworld_mean_steps_is_3_8() -> None:
    env, params = pgjax.make("AliasedGridworld-v0")
    model = env.model(params)
    length = exact.expected_length(model, jnp.asarray(_aliased_policy_probs(), jnp.float32))
    assert abs(float(length) - ALIASED_OPTIMAL_LENGTH) < 1e-5
    # it never enters a skull, so J = -(mean steps)
    assert abs(float(exact.objective(model, jnp.asarray(_aliased_policy_probs()))) + 3.8) < 1e-5


def test_aliased_deterministic_policies_reach_gold_from_three_cells_at_most() -> None:
    covered, _ = best_deterministic_coverage()
    assert covered == 3


def test_exact_matches_monte_carlo_on_slippery_gridworld() -> None:
    env = pgjax.envs.Gridworld(gamma=1.0)
    params = env.default_params.replace(slip_prob=0.2)
    model = env.model(params)
    probs = jnp.full((env.num_states, 4), 0.25)
    j = float(exact.objective(model, probs))

    def act(key, obs):
        a = jax.random.randint(key, obs.shape[:1], 0, 4)
        return a, jnp.zeros(obs.shape[:1])

    returns, lengths = run_episodes(jax.random.key(0), env, params, act, 4000, 2000)
    assert int(lengths.max()) < 2000
    se = float(returns.std()) / math.sqrt(4000)
    assert abs(float(returns.mean()) - j) < 4 * se


def test_bandit_and_rps_objectives() -> None:
    env, params = pgjax.make("TenArmedTestbed-v0")
    model = env.model(params)
    probs = jnp.zeros((2, 10)).at[0, 3].set(1.0).at[1].set(0.1)
    assert float(exact.objective(model, probs)) == pytest.approx(float(params.q_star[3]), 1e-6)
    rps, rparams = pgjax.make("RockPaperScissors-v0")
    m = rps.model(rparams)
    uniform = jnp.full((2, 3), 1 / 3)
    assert abs(float(exact.objective(m, uniform))) < 1e-6
    paper = jnp.zeros((2, 3)).at[:, 1].set(1.0)  # vs (0.5, 0.25, 0.25): 0.5 - 0.25
    assert float(exact.objective(m, paper)) == pytest.approx(0.25, abs=1e-6)


def _finite_horizon_optimum(model, horizon: int) -> float:
    """Value iteration of the fully observed MDP over ``horizon`` steps."""
    trans = np.asarray(model.transitions, np.float64)
    rewards = np.asarray(model.rewards, np.float64)
    v = np.zeros(trans.shape[0])
    for _ in range(horizon):
        v = np.max(rewards + model.gamma * trans @ v, axis=1)
    return float(np.asarray(model.start, np.float64) @ v)


@pytest.mark.parametrize("slip", [0.0, 0.2])
def test_best_with_memory_is_the_mdp_optimum_when_states_are_observed(slip: float) -> None:
    """One-hot observations (slippery moves too): the belief is the state, so the plan
    with memory is finite-horizon value iteration's optimum."""
    env = pgjax.envs.Gridworld(gamma=0.9)
    model = env.model(env.default_params.replace(slip_prob=slip))
    for horizon in (1, 3, 12):
        assert exact.best_with_memory(model, horizon) == pytest.approx(
            _finite_horizon_optimum(model, horizon), abs=1e-9)


def test_best_with_memory_on_the_aliased_tasks() -> None:
    """By hand: the aliased gridworld's optimum with memory is 2.6 steps (a grey start
    gambles east, 2 or 4 steps; c0 and c4 take 3; c2 one), against 3.8 without memory;
    the T-maze's is the goal, 4, against 1.95 (test_recurrent.py computes both bounds)."""
    env, params = pgjax.make("AliasedGridworld-v0")
    model = env.unwrapped.model(params)
    with_memory = exact.best_with_memory(model, 100)
    assert with_memory == pytest.approx(-2.6, abs=1e-6)
    assert with_memory > exact.best_memoryless(model).value + 1.0
    env, params = pgjax.make("TMaze-v0", length=4)
    assert exact.best_with_memory(env.unwrapped.model(params), 100) == pytest.approx(4.0)
    # too short a horizon to reach the junction: nothing is earned
    assert exact.best_with_memory(env.unwrapped.model(params), 3) == pytest.approx(0.0)
    with pytest.raises(ValueError, match="horizon=0 must be at least 1"):
        exact.best_with_memory(model, 0)
