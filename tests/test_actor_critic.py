"""Actor-critic family: PPO pieces, probes with known answers, CartPole, natural gradients."""

from __future__ import annotations

import dataclasses
from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import pgjax
from pgjax.algos import (
    ActorCriticConfig,
    ActorCriticHParams,
    clipped_surrogate,
    conjugate_gradient,
    fisher_vector_product,
)
from pgjax.distributions import kl_divergence
from pgjax.nets import make_linear_softmax
from pgjax.normalize import normalize
from pgjax.returns import normalize_advantages, nstep_returns
from pgjax.trainer import sweep_grid
from pgjax.types import RunShape


def test_clipped_objective_hand_values() -> None:
    assert float(clipped_surrogate(jnp.float32(1.5), jnp.float32(1.0), 0.2)) == pytest.approx(1.2)
    assert float(clipped_surrogate(jnp.float32(0.5), jnp.float32(-1.0), 0.2)) == pytest.approx(
        -0.8)
    # inside the clip range the objective is the plain ratio times advantage
    assert float(clipped_surrogate(jnp.float32(1.1), jnp.float32(2.0), 0.2)) == pytest.approx(2.2)
    # the pessimistic side is kept: a low ratio with a positive advantage is not clipped
    assert float(clipped_surrogate(jnp.float32(0.5), jnp.float32(1.0), 0.2)) == pytest.approx(0.5)


def test_advantage_normalisation() -> None:
    a = jax.random.normal(jax.random.key(0), (64,)) * 3.0 + 5.0
    z = normalize_advantages(a)
    assert abs(float(z.mean())) < 1e-5 and float(z.std()) == pytest.approx(1.0, rel=1e-4)
    np.testing.assert_allclose(z, (a - a.mean()) / a.std(), rtol=1e-4, atol=1e-5)


def test_nstep_returns_hand_example() -> None:
    r = jnp.array([1.0, 2.0, 3.0, 4.0])
    term = jnp.array([False, True, False, False])
    trunc = jnp.zeros(4, bool)
    nv = jnp.array([10.0, 20.0, 30.0, 40.0])  # V(final_obs_t)
    g = nstep_returns(r, term, trunc, nv, 0.5, 2)
    # t0: 1 + .5*2 (t1 terminal); t1: 2; t2: 3 + .5*4 + .25*40 (segment end); t3: 4 + .5*40
    np.testing.assert_allclose(g, [2.0, 2.0, 15.0, 24.0])
    np.testing.assert_allclose(nstep_returns(r, term, trunc, nv, 0.5, 1),
                               r + 0.5 * jnp.where(term, 0.0, nv))


# -- probes ---------------------------------------------------------------------------

_ALGOS = {
    "ppo": dict(hidden_sizes=(16,), num_minibatches=2, anneal_lr=False, learning_rate=3e-3,
                entropy_coef=0.0, num_envs=8, num_steps=8, total_steps=8 * 8 * 150,
                eval_episodes=0),
    "a2c": dict(hidden_sizes=(16,), learning_rate=3e-3, entropy_coef=0.0, gae_lambda=0.95,
                num_envs=8, num_steps=8, total_steps=8 * 8 * 300, eval_episodes=0),
    "actor_critic": dict(hidden_sizes=(16,), optimizer="adam", discount_weights=False,
                         learning_rate=3e-3, value_learning_rate=1e-2, num_envs=8,
                         num_steps=1, total_steps=8 * 2000, eval_episodes=0),
}


@cache
def _probe_run(algo: str, probe: int):
    trainer, hparams = pgjax.make_trainer(f"Probe{probe}-v0", algo, **_ALGOS[algo])
    out = jax.jit(trainer)(jax.random.key(probe), hparams)
    model = trainer.env.model(trainer.env_params)
    learner = trainer.learner
    values = np.asarray(learner.value(out.state, model.obs))
    probs = np.asarray(learner.distribution(out.state, model.obs).probs)
    return values, probs, float(hparams.gamma)


# every probe for PPO; A2C and the online actor-critic check the value alone (probes 1 to
# 3, which share PPO's value fitting) in the slow set, and acting on it (4, 5) by default
@pytest.mark.parametrize(("algo", "probe"), [
    (algo, probe) if algo == "ppo" or probe > 3
    else pytest.param(algo, probe, marks=pytest.mark.slow)
    for algo in sorted(_ALGOS) for probe in (1, 2, 3, 4, 5)])
def test_probe_environments(algo: str, probe: int) -> None:
    values, probs, gamma = _probe_run(algo, probe)
    if probe == 1:
        assert values[0] == pytest.approx(1.0, abs=0.1)
    elif probe == 2:
        np.testing.assert_allclose(values[:2], [-1.0, 1.0], atol=0.15)
    elif probe == 3:
        np.testing.assert_allclose(values[:2], [gamma, 1.0], atol=0.15)
    elif probe == 4:
        assert probs[0, 0] > 0.9
        assert values[0] == pytest.approx(2 * probs[0, 0] - 1, abs=0.2)
    else:
        assert probs[0, 0] > 0.9 and probs[1, 1] > 0.9  # act on the observation's sign
        np.testing.assert_allclose(values[:2], 2 * np.array([probs[0, 0], probs[1, 1]]) - 1,
                                   atol=0.25)


# -- CartPole -------------------------------------------------------------------------


@pytest.mark.slow  # 84 s here; the default set: test_api's one seed solving CartPole with
# these defaults, the schedule tests and the vmapped-seeds-equal-separate-runs tests
def test_ppo_solves_cartpole_for_several_seeds_vmapped() -> None:
    out = pgjax.train("CartPole-v1", "ppo", num_seeds=4)
    hp = out.hparams
    per_seed = np.asarray(out.eval_returns).mean(axis=1)
    assert per_seed.shape == (4,) and np.all(per_seed >= 475), per_seed
    m = out.metrics
    assert np.all(np.isfinite(np.asarray(m["approx_kl"]))) and float(np.asarray(
        m["clip_fraction"]).max()) > 0
    for key in ("policy_loss", "value_loss", "entropy", "explained_variance", "grad_norm"):
        assert key in m
    lr = np.asarray(m["learning_rate"])[0]
    assert lr[0] == pytest.approx(hp.learning_rate) and lr[-1] == 0.0
    assert np.all(np.diff(lr) < 0) and lr.min() >= 0.0


@pytest.mark.parametrize("name, steps", [("a2c", 300_000), ("trpo", 200_000)])
def test_a2c_and_trpo_improve_cartpole(name: str, steps: int) -> None:
    out = pgjax.train("CartPole-v1", name, seed=1, num_seeds=2, total_steps=steps)
    returns = np.asarray(out.metrics["episode_return"])
    first = np.nanmean(returns[:, :5])
    final = float(np.asarray(out.eval_returns).mean())
    assert first < 50 and final > 150, (first, final)  # a random policy averages about 22


def test_observation_normalisation_is_used_when_acting() -> None:
    env, params = pgjax.make("CartPole-v1")
    cfg = ActorCriticConfig(hidden_sizes=(8,), normalize_observations=True, scale_rewards=True)
    trainer, hp = pgjax.make_trainer("CartPole-v1", "ppo", hidden_sizes=(8,),
                                     normalize_observations=True, scale_rewards=True,
                                     num_envs=4, num_steps=16, total_steps=4 * 16 * 3,
                                     eval_episodes=2)
    learner = trainer.learner
    out = jax.jit(trainer)(jax.random.key(0), hp)
    stats = out.state.obs_stats
    assert float(stats.weight) > 100 and float(jnp.abs(stats.mean).max()) > 0
    assert float(out.state.return_stats.weight) > 100
    obs = jax.random.normal(jax.random.key(1), (5, 4))
    raw = pgjax.algos.make_actor_critic(env.spec, dataclasses.replace(
        cfg, normalize_observations=False), trainer.shape)
    expected = raw.distribution(out.state, normalize(stats, obs, cfg.obs_clip)).logits
    np.testing.assert_allclose(learner.distribution(out.state, obs).logits, expected,
                               rtol=1e-6)
    exported = pgjax.export_policy(learner, out.state)
    greedy, _ = learner.act(jax.random.key(2), out.state, obs, True)
    np.testing.assert_array_equal(exported(obs), greedy)
    np.testing.assert_array_equal(exported(obs), jnp.argmax(expected, axis=-1))
    # one observation or a batch; numpy in, numpy out
    one = exported(np.asarray(obs[0]))
    assert isinstance(one, np.ndarray) and one.shape == () and int(one) == int(greedy[0])


def test_reward_scaling_divides_by_the_running_std_of_the_discounted_return() -> None:
    env, params = pgjax.make("CartPole-v1")
    num_envs, num_steps, gamma = 3, 40, 0.9
    wrapped = pgjax.rollout.training_env(env)
    carry = pgjax.rollout.reset_batch(jax.random.key(0), wrapped, params, num_envs)
    _, batch = pgjax.rollout.rollout_stream(
        jax.random.key(1), wrapped, params,
        lambda k, o: (jax.random.bernoulli(k, 0.5, o.shape[:1]).astype(jnp.int32),
                      jnp.full(o.shape[:1], -jnp.log(2.0))),
        carry, num_steps)
    batch = batch._replace(reward=jax.random.normal(jax.random.key(2), batch.reward.shape))
    done = np.asarray(batch.terminated | batch.truncated)
    assert done.any()  # episodes end inside the batch: the running return restarts
    cfg = ActorCriticConfig(hidden_sizes=(8,), scale_rewards=True, num_epochs=1,
                            num_minibatches=1, anneal_lr=False)
    shape = RunShape(num_envs, num_steps, 10)
    learner = pgjax.algos.make_actor_critic(env.spec, cfg, shape)
    hp = ActorCriticHParams(gamma=gamma, learning_rate=1e-2)
    state = learner.init(jax.random.key(3), hp)
    update = jax.jit(learner.update)
    new, _ = update(state, batch, jax.random.key(4), hp)
    # the discounted return of each env by hand, restarting after every end
    acc, returns = np.zeros(num_envs), []
    for t in range(num_steps):
        acc = acc * gamma + np.asarray(batch.reward[t])
        returns.append(acc.copy())
        acc = np.where(done[t], 0.0, acc)
    returns = np.concatenate(returns)
    np.testing.assert_allclose(new.discounted_return, acc, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(new.return_stats.mean, returns.mean(), rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose(new.return_stats.var, returns.var(), rtol=1e-3)
    # scaled rewards are scale-free: ten times the rewards gives the same update, which
    # an unscaled learner does not
    flat = ravel_pytree(new.params)[0]
    big = batch._replace(reward=batch.reward * 10.0)
    flat_big = ravel_pytree(update(state, big, jax.random.key(4), hp)[0].params)[0]
    np.testing.assert_allclose(flat_big, flat, rtol=1e-3, atol=1e-5)
    plain = pgjax.algos.make_actor_critic(env.spec, dataclasses.replace(cfg, scale_rewards=False),
                                          shape)
    p_state = plain.init(jax.random.key(3), hp)
    a = ravel_pytree(jax.jit(plain.update)(p_state, batch, jax.random.key(4), hp)[0].params)[0]
    b = ravel_pytree(jax.jit(plain.update)(p_state, big, jax.random.key(4), hp)[0].params)[0]
    assert float(jnp.max(jnp.abs(a - b))) > 1e-3


def test_shared_network_learns_probe_5() -> None:
    trainer, hp = pgjax.make_trainer("Probe5-v0", "ppo", **_ALGOS["ppo"], shared_network=True)
    env, params, learner = trainer.env, trainer.env_params, trainer.learner
    out = jax.jit(trainer)(jax.random.key(0), hp)
    assert set(out.state.params) == {"shared"}
    obs = env.model(params).obs
    probs = np.asarray(learner.distribution(out.state, obs).probs)
    values = np.asarray(learner.value(out.state, obs))
    assert probs[0, 0] > 0.9 and probs[1, 1] > 0.9
    np.testing.assert_allclose(values[:2], 2 * np.array([probs[0, 0], probs[1, 1]]) - 1,
                               atol=0.25)


# -- natural gradient -----------------------------------------------------------------


def test_fisher_vector_product_matches_explicit_fisher_and_cg_solves_it() -> None:
    policy = make_linear_softmax((3,), 4)
    obs = jax.random.normal(jax.random.key(0), (50, 3))
    params = {"w": 0.5 * jax.random.normal(jax.random.key(1), (3, 4))}
    theta0, unravel = ravel_pytree(params)
    old = policy.apply(params, obs)

    def mean_kl(theta):
        return jnp.mean(kl_divergence(old, policy.apply(unravel(theta), obs)))

    def logp_all(theta):  # [N, A] log pi(a | s)
        return policy.apply(unravel(theta), obs).log_probs

    jac = jax.jacobian(logp_all)(theta0)  # [N, A, D]
    probs = old.probs
    fisher = jnp.einsum("na,nad,nae->de", probs, jac, jac) / obs.shape[0]
    v = jax.random.normal(jax.random.key(2), theta0.shape)
    np.testing.assert_allclose(fisher_vector_product(mean_kl, theta0, v), fisher @ v,
                               rtol=1e-4, atol=1e-6)
    damping = 0.1
    g = jax.random.normal(jax.random.key(3), theta0.shape)
    x = conjugate_gradient(lambda u: fisher_vector_product(mean_kl, theta0, u, damping), g,
                           num_iterations=50, tol=1e-14)
    residual = (fisher + damping * jnp.eye(theta0.size)) @ x - g
    assert float(jnp.linalg.norm(residual)) < 1e-5


# -- sweeps and bad input -------------------------------------------------------------


@cache
def _small_ppo():
    return pgjax.make_trainer("CartPole-v1", "ppo", hidden_sizes=(8,), num_minibatches=2,
                              num_envs=4, num_steps=32, total_steps=4 * 32 * 4,
                              eval_episodes=2)


def test_sweep_of_three_learning_rates_by_two_seeds_equals_six_runs() -> None:
    trainer, base = _small_ppo()
    stacked, combos = sweep_grid(base, {"learning_rate": [1e-4, 1e-3, 1e-2]}, num_seeds=2)
    assert [c["learning_rate"] for c in combos] == [1e-4, 1e-3, 1e-2]
    keys = jax.random.split(jax.random.key(0), 6)
    swept = jax.jit(jax.vmap(trainer, in_axes=(0, 0)))(keys, stacked)
    single = jax.jit(trainer)
    for i in range(6):
        one = single(keys[i], base.replace(learning_rate=combos[i // 2]["learning_rate"]))
        for name in ("policy_loss", "value_loss", "approx_kl", "learning_rate"):
            np.testing.assert_allclose(swept.metrics[name][i], one.metrics[name], rtol=2e-3,
                                       atol=1e-5, err_msg=name)
    lrs = np.asarray(swept.metrics["learning_rate"])[:, 0]
    np.testing.assert_allclose(lrs, [1e-4, 1e-4, 1e-3, 1e-3, 1e-2, 1e-2], rtol=1e-6)


def test_actor_critic_bad_input() -> None:
    with pytest.raises(ValueError, match="num_minibatches=3 does not divide the batch of "
                                         "num_envs x num_steps = 4 x 128 = 512"):
        pgjax.make_trainer("CartPole-v1", "ppo", num_minibatches=3)
    with pytest.raises(ValueError, match=r"gae_lambda=1.5 is not allowed: the allowed range "
                                         r"is \[0, 1\]"):
        ActorCriticHParams(gae_lambda=1.5)
    with pytest.raises(ValueError, match="gae_lambda=-0.1"):
        ActorCriticHParams().replace(gae_lambda=-0.1)
    with pytest.raises(ValueError, match=r"clip_eps=0.0 is not allowed: the allowed range is "
                                         r"\(0, inf\)"):
        ActorCriticHParams(clip_eps=0.0)
    with pytest.raises(ValueError, match="value_clip_eps=-1.0"):
        ActorCriticHParams(value_clip_eps=-1.0)
    with pytest.raises(ValueError, match="cannot sweep 'num_envs'"):
        sweep_grid(ActorCriticHParams(), {"num_envs": [4, 8]})
    with pytest.raises(ValueError, match="objective='ppo2' is not allowed: one of 'clip'"):
        ActorCriticConfig(objective="ppo2")
    with pytest.raises(ValueError, match="num_steps=4 is not allowed: the online actor-critic"):
        pgjax.make_trainer("CartPole-v1", "actor_critic", num_envs=1, num_steps=4)


def test_target_kl_stops_the_epochs_early() -> None:
    runs = {}
    for target in (None, 1e-9):
        trainer, hp = pgjax.make_trainer(
            "CartPole-v1", "ppo", hidden_sizes=(8,), num_minibatches=2, num_epochs=4,
            target_kl=target, learning_rate=1e-2, anneal_lr=False, num_envs=4, num_steps=32,
            total_steps=4 * 32 * 3, eval_episodes=0)
        out = jax.jit(trainer)(jax.random.key(0), hp)
        runs[target] = np.asarray(out.metrics["epochs_run"])
    np.testing.assert_array_equal(runs[None], [4, 4, 4])
    np.testing.assert_array_equal(runs[1e-9], [1, 1, 1])  # the first epoch always runs
