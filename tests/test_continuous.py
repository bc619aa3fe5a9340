"""Gaussian and tanh-Gaussian policies: densities, the environment boundary, networks."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pgjax
from pgjax.algos import ActorCriticConfig, ActorCriticHParams, make_actor_critic
from pgjax.distributions import LOG_STD_MAX, LOG_STD_MIN, DiagGaussian, env_action
from pgjax.envs.core import Environment, make_timestep
from pgjax.envs.spaces import Box
from pgjax.rollout import reset_batch, rollout_stream, training_env


class Echo(Environment):
    """Observation = the action the environment received (to see the boundary map)."""

    name = "Echo"

    def __init__(self, low: float = -1.0, high: float = 1.0):
        self.low, self.high = low, high

    @property
    def default_params(self) -> None:
        return None

    @property
    def observation_space(self) -> Box:
        return Box(-np.inf, np.inf, (2,))

    @property
    def action_space(self) -> Box:
        return Box(self.low, self.high, (2,))

    def reset_env(self, key, params):
        obs = jnp.zeros((2,), jnp.float32)
        return obs, make_timestep(obs, 0.0, False)

    def step_env(self, key, state, action, params):
        obs = jnp.asarray(action, jnp.float32)
        return obs, make_timestep(obs, -jnp.sum(obs**2), False)


def _learner(env: Echo, num_envs: int, num_steps: int, **config):
    shape = pgjax.RunShape(num_envs=num_envs, num_steps=num_steps, num_iterations=1)
    return make_actor_critic(env.spec, ActorCriticConfig(**config), shape)


def _collect(env: Echo, learner, state, num_envs: int, num_steps: int):
    """One streaming rollout of ``learner`` at ``state`` (keys 1 and 2), boundary map on."""
    wrapped = training_env(env)
    carry = reset_batch(jax.random.key(1), wrapped, None, num_envs)
    _, batch = rollout_stream(jax.random.key(2), wrapped, None,
                              lambda k, o: learner.act(k, state, o), carry, num_steps,
                              learner.env_action)
    return batch


def test_tanh_gaussian_density_matches_change_of_variables_in_2d() -> None:
    mean = jnp.array([0.4, -1.1])
    log_std = jnp.log(jnp.array([0.7, 1.3]))
    d = DiagGaussian(mean, log_std, squash=True)
    plain = DiagGaussian(mean, log_std)
    rng = np.random.default_rng(0)
    u = rng.normal(size=(50, 2)).astype(np.float64) * 1.5
    h = 1e-5
    for ui in u:
        # |det da/du| by central finite differences of a = tanh(u), column by column
        jac = np.stack([(np.tanh(ui + h * e) - np.tanh(ui - h * e)) / (2 * h)
                        for e in np.eye(2)], axis=1)
        expected = float(plain.log_prob(jnp.asarray(ui, jnp.float32))) - math.log(
            abs(np.linalg.det(jac)))
        got = float(d.log_prob(jnp.asarray(ui, jnp.float32)))
        assert got == pytest.approx(expected, abs=2e-4)
        a = np.tanh(ui)
        assert float(d.log_prob_squashed(jnp.asarray(a, jnp.float32))) == pytest.approx(
            got, abs=5e-3 if np.max(np.abs(a)) > 0.999 else 2e-4)


def test_tanh_gaussian_histogram_matches_density_in_2d() -> None:
    d = DiagGaussian(jnp.array([0.3, -0.5]), jnp.log(jnp.array([0.6, 0.9])), squash=True)
    n = 400_000
    a = np.asarray(jnp.tanh(jax.vmap(d.sample)(jax.random.split(jax.random.key(3), n))))
    half = 0.05
    for centre in ([0.2, -0.4], [0.6, 0.1], [-0.5, -0.8]):
        c = np.asarray(centre)
        inside = np.all(np.abs(a - c) < half, axis=1)
        p_hat = inside.mean()
        se = math.sqrt(p_hat * (1 - p_hat) / n)
        # density at the centre times the box's area; the curvature over a 0.1 box is
        # below 1% here, well inside 4 standard errors of the count
        p = math.exp(float(d.log_prob_squashed(jnp.asarray(c, jnp.float32)))) * (2 * half) ** 2
        assert abs(p_hat - p) < 4 * se + 0.01 * p, (centre, p_hat, p)


def test_log_prob_stays_finite_where_tanh_saturates() -> None:
    d = DiagGaussian(jnp.array([12.0]), jnp.array([0.0]), squash=True)
    u = jnp.array([12.5])
    assert float(jnp.tanh(u)[0]) == 1.0  # the squashed action rounds to the bound
    # log N(12.5; 12, 1) - log(1 - tanh(12.5)^2), the latter ~ 4 * 12.5 - 2 log 4
    expected = -0.5 * 0.25 - 0.5 * math.log(2 * math.pi) - (2 * math.log(2) - 2 * 12.5
                                                             - math.log1p(math.exp(-25)) * 2)
    assert float(d.log_prob(u)) == pytest.approx(expected, rel=1e-5)


def test_extreme_log_std_gives_no_nan_through_a_gradient_step() -> None:
    env = Echo()
    learner = _learner(env, 4, 8, num_minibatches=2)
    h = ActorCriticHParams()
    for extreme in (1e4, -1e4, 50.0, -50.0):
        state = learner.init(jax.random.key(0), h)
        pol = dict(state.params["policy"], log_std=jnp.full((2,), extreme))
        state = state._replace(params=dict(state.params, policy=pol))
        batch = _collect(env, learner, state, 4, 8)
        assert np.all(np.isfinite(np.asarray(batch.log_prob)))
        new, metrics = learner.update(state, batch, jax.random.key(3), h)
        leaves = jax.tree.leaves(new.params) + list(metrics.values())
        assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves), extreme
        std = np.exp(np.clip(extreme, LOG_STD_MIN, LOG_STD_MAX))
        assert np.all(np.abs(np.asarray(batch.action)) < 1e3 * max(std, 1.0))


def test_clipping_at_the_boundary_leaves_the_stored_log_prob_unchanged() -> None:
    env = Echo(-0.5, 0.5)
    learner = _learner(env, 64, 4, init_log_std=1.0)
    state = learner.init(jax.random.key(0), ActorCriticHParams())
    batch = _collect(env, learner, state, 64, 4)
    stored = np.asarray(batch.action)
    received = np.asarray(batch.final_obs)  # Echo reports the action it got
    assert np.mean(np.abs(stored) > 0.5) > 0.3  # std e^1: most samples leave the box
    np.testing.assert_allclose(received, np.clip(stored, -0.5, 0.5), atol=0)
    dist = learner.distribution(state, batch.obs)
    np.testing.assert_allclose(np.asarray(batch.log_prob), np.asarray(dist.log_prob(
        batch.action)), rtol=1e-5, atol=1e-5)
    clipped_logp = np.asarray(dist.log_prob(jnp.clip(batch.action, -0.5, 0.5)))
    assert not np.allclose(np.asarray(batch.log_prob), clipped_logp)


def test_squashed_actions_are_scaled_into_the_bounds() -> None:
    to_env = env_action(Box(-2.0, 2.0, (2,)), squash=True)
    u = jnp.array([[0.0, 30.0], [-30.0, 0.5]])
    np.testing.assert_allclose(np.asarray(to_env(u)), [[0.0, 2.0], [-2.0, 2 * np.tanh(0.5)]],
                               rtol=1e-6)
    env = Echo(-2.0, 2.0)
    learner = _learner(env, 16, 4, squash=True, init_log_std=2.0)
    state = learner.init(jax.random.key(0), ActorCriticHParams())
    batch = _collect(env, learner, state, 16, 4)
    np.testing.assert_allclose(np.asarray(batch.final_obs),
                               2.0 * np.tanh(np.asarray(batch.action)), rtol=1e-5, atol=1e-6)


def test_squash_on_an_unbounded_box_is_refused_before_compiling() -> None:
    with pytest.raises(ValueError, match="squash=True needs a bounded Box"):
        pgjax.make_trainer((Echo(-np.inf, np.inf), None), "ppo", squash=True)
    with pytest.raises(ValueError, match="squash=True is for Box action spaces"):
        pgjax.make_trainer("CartPole-v1", "ppo", squash=True)
    with pytest.raises(ValueError, match="policy_std"):
        pgjax.make_trainer((Echo(), None), "ppo", policy_std="learned")


def test_network_settings_build_brax_networks() -> None:
    env = Echo()
    shape = pgjax.RunShape(num_envs=4, num_steps=8, num_iterations=1)
    cfg = ActorCriticConfig(hidden_sizes=(32,) * 4, value_hidden_sizes=(256,) * 5,
                            activation="swish", kernel_init="lecun_uniform",
                            policy_std="state", squash=True, num_minibatches=1)
    learner = make_actor_critic(env.spec, cfg, shape)
    state = learner.init(jax.random.key(0), ActorCriticHParams())
    pol = state.params["policy"]["net"]["params"]
    val = state.params["value"]["params"]
    assert [pol[f"Dense_{i}"]["kernel"].shape for i in range(5)] == [
        (2, 32), (32, 32), (32, 32), (32, 32), (32, 4)]  # mean and std of 2 actions
    assert [val[f"Dense_{i}"]["kernel"].shape for i in range(6)] == [
        (2, 256)] + [(256, 256)] * 4 + [(256, 1)]
    assert "log_std" not in state.params["policy"]
    # lecun_uniform: U(-sqrt(3 / fan_in), sqrt(3 / fan_in)), no output rescaling
    k = np.asarray(val["Dense_1"]["kernel"])
    assert np.abs(k).max() <= math.sqrt(3 / 256) and k.std() == pytest.approx(
        math.sqrt(1 / 256), rel=0.05)
    dist = learner.distribution(state, jnp.ones((3, 2)))
    assert dist.squash and np.all(np.exp(np.asarray(dist.log_std)) >= 1e-3)


def test_squashed_entropy_estimate_matches_the_numerical_entropy() -> None:
    d = DiagGaussian(jnp.array([0.8]), jnp.array([math.log(1.5)]), squash=True)
    a = jnp.linspace(-0.999999, 0.999999, 400001)[:, None]
    logp = jax.vmap(d.log_prob_squashed)(a)
    exact = float(-jnp.trapezoid(jnp.exp(logp) * logp, a[:, 0]))
    n = 200_000
    noise = jax.random.normal(jax.random.key(0), (n, 1))
    samples = np.asarray(jax.vmap(d.entropy)(noise))
    se = samples.std() / math.sqrt(n)
    assert abs(samples.mean() - exact) < 4 * se + 1e-3, (samples.mean(), exact)
    # the Gaussian's own entropy is larger: saturation is not free
    assert float(d.entropy()) > exact + 0.1
