"""REINFORCE family: gradient estimator against the exact gradient, learning, the trainer."""

from __future__ import annotations

import dataclasses
from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pgjax
from pgjax import exact
from pgjax.algos import ReinforceConfig, ReinforceHParams, apply_settings, reinforce_policy
from pgjax.estimators import GradientEstimate, estimate_gradient
from pgjax.nets import make_linear_softmax
from pgjax.reproductions import (
    ALIASED_OPTIMAL_LENGTH,
    aliased_hparams,
    aliased_trainer,
    corridor_hparams,
    corridor_trainer,
)
from pgjax.trainer import BatchedTrainer, broadcast_hparams, drive


@cache
def _corridor_gradients() -> dict[str, GradientEstimate]:
    env, params = pgjax.make("ShortCorridor-v0")
    policy = make_linear_softmax((1,), 2)
    theta = policy.init(jax.random.key(0), jnp.ones((1,)))
    out = {}
    # episodes cut at 200 steps: at p(right) = 0.5 the corridor's chance of lasting longer
    # is 1.1e-9 (the spectral radius of its transient chain is 0.901), 4e-5 episodes of the
    # 40,000, so the cut changes nothing (the estimates are bitwise those of 1,000 steps)
    for estimator in ("return", "reward_to_go"):
        out[estimator] = estimate_gradient(
            jax.random.key(1), env, params, policy, theta, 40_000, 200, 1.0, estimator
        )
    return out


def test_monte_carlo_gradients_match_exact_and_reward_to_go_has_lower_variance() -> None:
    # one test, so the 2 x 40,000 episodes are simulated once (not once per test process)
    g = _corridor_gradients()
    for estimator in ("return", "reward_to_go"):
        mean = np.asarray(g[estimator].mean["w"]).ravel()
        se = np.asarray(g[estimator].stderr["w"]).ravel()
        assert np.all(np.abs(mean - np.array([2.0, -2.0])) <= 4 * se), (estimator, mean, se)
        assert np.all(se < 0.5)  # 40,000 episodes make a sharp test
    assert float(g["reward_to_go"].stderr["w"][0, 0]) < float(g["return"].stderr["w"][0, 0])


def test_corridor_reinforce_with_baseline_reaches_v_star() -> None:
    """Figure 13.2 set-up (alpha_theta 2^-9, alpha_w 2^-6), 100 runs in one call."""
    trainer = corridor_trainer(1000, baseline=True)
    runs = 100
    hp = broadcast_hparams(corridor_hparams(2.0**-9, 2.0**-6), runs)
    keys = jax.random.split(jax.random.key(2024), runs)
    out = jax.jit(jax.vmap(trainer, in_axes=(0, 0)))(keys, hp)
    returns = np.asarray(out.metrics["episode_return"])  # [runs, 1000], one episode each
    assert returns.shape == (runs, 1000) and not np.isnan(returns).any()
    late = float(returns[:, 900:].mean())
    assert -13.0 <= late <= -11.6, late
    assert float(returns[:, :20].mean()) < -30.0  # it starts near p(right) = 0.05


def test_aliased_gridworld_learns_stochastic_policy_in_grey_cells() -> None:
    trainer = aliased_trainer(600, 32)
    keys = jax.random.split(jax.random.key(0), 4)
    out, _ = drive(BatchedTrainer(trainer, 4), keys, aliased_hparams())
    env = trainer.env
    model = env.model(trainer.env_params)
    policy = reinforce_policy(env.spec, ReinforceConfig(policy="linear"))
    for i in range(4):
        params = jax.tree.map(lambda x, i=i: x[i], out.state.policy_params)
        probs = np.asarray(policy.apply(params, model.obs).probs)
        np.testing.assert_allclose(probs[1], probs[3])  # aliased: one policy for both
        assert 0.4 <= probs[1, 1] <= 0.6, probs[1]
        assert probs[0, 1] > 0.9 and probs[4, 3] > 0.9 and probs[2, 2] > 0.9
        length = float(exact.expected_length(model, jnp.asarray(probs)))
        assert ALIASED_OPTIMAL_LENGTH <= length < 4.5


def test_reinforce_baseline_solves_cartpole() -> None:
    out = pgjax.train("CartPole-v1", "reinforce_baseline")
    returns = np.asarray(out.eval_returns)
    assert returns.shape == (20,)
    assert returns.mean() >= 475, returns
    assert out.timing["env_steps"] > 0 and np.isfinite(out.metrics["grad_norm"]).all()


@cache
def _small_cartpole() -> tuple[pgjax.Trainer, ReinforceHParams]:
    return pgjax.make_trainer("CartPole-v1", "reinforce_baseline", hidden_sizes=(16,),
                              learning_rate=1e-2, num_envs=4, num_steps=200,
                              total_steps=4 * 200 * 6, eval_episodes=4)


def test_vmap_over_seeds_equals_separate_runs() -> None:
    trainer, hp = _small_cartpole()
    keys = jax.random.split(jax.random.key(7), 4)
    batched = jax.jit(jax.vmap(trainer, in_axes=(0, None)))(keys, hp)
    single = jax.jit(trainer)
    for i in range(4):
        one = single(keys[i], hp)
        for name in ("episode_return", "policy_loss", "baseline_loss", "env_steps"):
            np.testing.assert_allclose(
                np.asarray(batched.metrics[name][i]), np.asarray(one.metrics[name]),
                rtol=2e-4, atol=1e-4, err_msg=name,
            )
        np.testing.assert_allclose(batched.eval_returns[i], one.eval_returns, rtol=1e-5)


def test_driving_in_chunks_equals_one_call() -> None:
    trainer, hp = _small_cartpole()
    whole = jax.jit(trainer)(jax.random.key(3), hp)
    chunked, _ = drive(trainer, jax.random.key(3), hp, callback=lambda p: None, num_chunks=3)
    np.testing.assert_allclose(chunked.metrics["episode_return"], whole.metrics["episode_return"],
                               rtol=1e-5)
    np.testing.assert_allclose(chunked.eval_returns, whole.eval_returns, rtol=1e-5)


def test_batched_trainer_with_one_run_equals_vmapping_one_run() -> None:
    # one run goes unbatched (faster) but must give what vmap over one key gives
    trainer, hp = _small_cartpole()
    keys = jax.random.split(jax.random.key(5), 1)
    out, _ = drive(BatchedTrainer(trainer, 1), keys, hp, callback=lambda p: None,
                   num_chunks=2)
    ref = jax.jit(jax.vmap(trainer, in_axes=(0, None)))(keys, hp)
    assert out.eval_returns.shape == ref.eval_returns.shape == (1, 4)
    for name in ("episode_return", "policy_loss", "env_steps"):
        assert out.metrics[name].shape == ref.metrics[name].shape
        np.testing.assert_allclose(out.metrics[name], ref.metrics[name], rtol=2e-4, atol=1e-4)
    np.testing.assert_allclose(out.eval_returns, ref.eval_returns, rtol=1e-5)
    stacked = jax.tree.map(lambda x: jnp.asarray(x)[None], hp)  # one config on axis 0
    out2, _ = drive(BatchedTrainer(trainer, 1, hparams_axis=0), keys, stacked)
    np.testing.assert_allclose(out2.eval_returns, out.eval_returns)


def test_second_call_of_jitted_train_does_not_retrace() -> None:
    trainer, hp = _small_cartpole()
    traces = []

    def counted(key, h):
        traces.append(1)
        return trainer(key, h)

    train = jax.jit(counted)
    jax.block_until_ready(train(jax.random.key(0), hp))
    jax.block_until_ready(train(jax.random.key(1), hp.replace(learning_rate=3e-3)))
    assert len(traces) == 1


def test_progress_is_reported_before_compiling_and_between_chunks() -> None:
    trainer, hp = _small_cartpole()
    seen = []
    keys = jax.random.split(jax.random.key(0), 2)
    drive(BatchedTrainer(trainer, 2), keys, hp, callback=seen.append, num_chunks=3)
    assert [p.phase for p in seen] == ["compile", "train", "train", "train"]
    train = seen[1:]
    assert [p.iteration for p in train] == [2, 4, 6]
    assert all(p.num_iterations == 6 and p.steps_per_s > 0 for p in train)
    assert train[-1].eta_s == 0.0 and train[0].env_steps > 0 and train[0].compile_s > 0


# -- bad input: clear errors before anything is traced or compiled ----------------------


def test_bad_hyperparameters_cannot_be_built() -> None:
    with pytest.raises(ValueError, match=r"learning_rate=-0.1 is not allowed: the allowed "
                                         r"range is \(0, inf\)"):
        ReinforceHParams(learning_rate=-0.1)
    with pytest.raises(ValueError, match=r"gamma=1.5"):
        ReinforceHParams().replace(gamma=1.5)
    with pytest.raises(ValueError, match=r"learning_rate=\[0.1, -1.0\] is not allowed"):
        ReinforceHParams(learning_rate=jnp.array([0.1, -1.0]))  # sweep values too


def test_zero_envs_and_bad_loop_settings_fail() -> None:
    with pytest.raises(ValueError, match=r"num_envs=0 is not allowed: the allowed range is "
                                         r"\[1, inf\)"):
        pgjax.make_trainer("CartPole-v1", "reinforce", num_envs=0)
    with pytest.raises(ValueError, match="num_steps=0"):
        pgjax.make_trainer("CartPole-v1", "reinforce", num_steps=0)
    # a budget smaller than one rollout rounds up to one whole rollout
    trainer, _ = pgjax.make_trainer("CartPole-v1", "reinforce", num_envs=4, total_steps=100)
    assert trainer.num_iterations == 1 and trainer.steps_per_iteration == 4 * 500


def test_unknown_names_and_settings_fail() -> None:
    with pytest.raises(ValueError, match="unknown algorithm name 'reinforce_basline'.*Did you"):
        pgjax.get_algo("reinforce_basline")
    with pytest.raises(ValueError, match="estimator='bogus' is not allowed: one of 'return'"):
        ReinforceConfig(estimator="bogus")
    with pytest.raises(ValueError, match="optimizer='adamm' is not allowed: one of 'adam'"):
        ReinforceConfig(optimizer="adamm")
    algo = pgjax.get_algo("reinforce")
    with pytest.raises(ValueError, match=r"unknown setting\(s\) 'lr' for reinforce"):
        apply_settings(algo, {"lr": 1.0}, "reinforce")
    cfg, hp, loop = apply_settings(algo, {"learning_rate": 0.5, "num_envs": 3,
                                          "hidden_sizes": [4]})
    assert hp.learning_rate == 0.5 and loop.num_envs == 3 and cfg.hidden_sizes == (4,)
    assert dataclasses.replace(cfg) == cfg
