"""The one-call API: pgjax.train, pgjax.make_trainer, Result, and one build path."""

from __future__ import annotations

import dataclasses
import json
from functools import cache
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import struct

import pgjax
from pgjax.algos import sgd_epochs
from pgjax.ops import permutations
from pgjax.settings import check_fields, setting


@cache
def _cartpole_ppo() -> pgjax.Result:
    return pgjax.train("CartPole-v1", "ppo")


@pytest.mark.xdist_group("cartpole_ppo_default")  # one _cartpole_ppo run
def test_one_call_trains_cartpole_and_the_policy_runs_in_gymnasium() -> None:
    import gymnasium

    result = _cartpole_ppo()
    assert result.eval_returns.shape == (20,)
    assert float(result.eval_returns.mean()) >= 475, result.eval_returns
    assert result.timing["env_steps_per_s"] > 0 and result.timing["compile_s"] > 0
    policy = result.policy
    kept_up = 0
    for seed in range(10):
        env = gymnasium.make("CartPole-v1")
        obs, _ = env.reset(seed=seed)
        steps, done = 0, False
        while not done:
            action = policy(obs)  # one observation in, one numpy action out
            assert isinstance(action, np.ndarray) and action.shape == ()
            obs, _, terminated, truncated, _ = env.step(int(action))
            steps += 1
            done = terminated or truncated
        kept_up += steps == 500
        env.close()
    assert kept_up >= 9, kept_up
    batch = policy(np.zeros((3, 4), np.float32))  # a batch works too
    assert batch.shape == (3,)


@pytest.mark.xdist_group("cartpole_ppo_default")  # one _cartpole_ppo run
def test_annealed_learning_rate_reaches_zero_at_the_last_update() -> None:
    lr = _cartpole_ppo().metrics["learning_rate"]
    assert lr.shape == (977,)  # ceil(500,000 / (4 x 128)) updates
    assert lr[0] == pytest.approx(2.5e-4) and lr[-1] == 0.0 and lr.min() >= 0.0
    np.testing.assert_allclose(np.diff(lr), -2.5e-4 / 976, rtol=1e-3)


@pytest.mark.parametrize("total_steps", [2_048, 6_144])
def test_the_schedule_comes_from_the_run_shape(total_steps: int) -> None:
    # a learner can no longer be built for one budget and run for another: the trainer
    # builds it with its own shape, so the rate ends at zero, never below
    trainer, hp = pgjax.make_trainer("CartPole-v1", "ppo", hidden_sizes=(4,), num_envs=4,
                                     num_steps=32, total_steps=total_steps, eval_episodes=0)
    assert trainer.shape == pgjax.RunShape(4, 32, total_steps // 128)
    lr = np.asarray(jax.jit(trainer)(jax.random.key(0), hp).metrics["learning_rate"])
    assert lr.shape == (total_steps // 128,) and lr[-1] == 0.0 and lr.min() >= 0.0


_CORRIDOR = dict(policy="linear", num_envs=4, num_steps=50, total_steps=4 * 50 * 5,
                 eval_episodes=3)


def test_num_seeds_equals_separate_seeds_and_config_reproduces_the_run() -> None:
    many = pgjax.train("ShortCorridor-v0", "reinforce_baseline", seed=3, num_seeds=4,
                       **_CORRIDOR)
    assert many.metrics["episode_return"].shape == (4, 5)
    for i in (0, 3):  # the first and the last run (each separate run traces anew)
        one = pgjax.train("ShortCorridor-v0", "reinforce_baseline", seed=3 + i, **_CORRIDOR)
        assert one.metrics["episode_return"].shape == (5,)
        for name in ("episode_return", "policy_loss", "baseline_loss", "env_steps"):
            np.testing.assert_allclose(many.metrics[name][i], one.metrics[name], rtol=2e-5,
                                       atol=1e-6, err_msg=name)
        np.testing.assert_allclose(many.eval_returns[i], one.eval_returns, rtol=1e-6)
        leaves = zip(jax.tree.leaves(jax.tree.map(lambda x, i=i: x[i], many.state)),
                     jax.tree.leaves(one.state), strict=True)
        for a, b in leaves:
            np.testing.assert_allclose(a, b, rtol=2e-5, atol=1e-6)
    # the config is JSON and feeds back to pgjax.train for an identical run
    config = json.loads(json.dumps(many.config))
    assert config["seed"] == 3 and config["num_seeds"] == 4 and config["policy"] == "linear"
    again = pgjax.train(**config)
    for name, values in many.metrics.items():
        np.testing.assert_array_equal(again.metrics[name], values, err_msg=name)


# -- a learner written with public names only, registered from outside ------------------


class _State(NamedTuple):
    params: Any
    opt_state: Any


SEEN_SHAPES: list[pgjax.RunShape] = []


def make_plain_reinforce(spec: pgjax.EnvSpec, config: None, shape: pgjax.RunShape
                         ) -> pgjax.Learner:
    """REINFORCE with reward-to-go, a linear softmax policy and Adam, in 30 lines."""
    SEEN_SHAPES.append(shape)
    policy = pgjax.make_policy(spec.observation_space, spec.action_space, "linear")

    def init(key: jax.Array, hparams: PlainHParams) -> _State:
        params = policy.init(key, spec.observation_space.dummy())
        return _State(params, optax.adam(hparams.learning_rate).init(params))

    def act(key: jax.Array, state: _State, obs: jax.Array, deterministic: bool = False):
        dist = policy.apply(state.params, obs)
        action = dist.mode() if deterministic else dist.sample(key)
        return action, dist.log_prob(action)

    def update(state: _State, batch: pgjax.Transition, key: jax.Array, hparams: Any):
        g = jax.vmap(lambda r, te, tr: pgjax.returns.reward_to_go(r, te, tr, 1.0),
                     in_axes=1, out_axes=1)(batch.reward, batch.terminated, batch.truncated)

        def loss(p: Any) -> jax.Array:
            logp = policy.apply(p, batch.obs).log_prob(batch.action)
            return -jnp.sum(jnp.where(batch.valid, g * logp, 0.0)) / batch.reward.shape[1]

        value, grads = jax.value_and_grad(loss)(state.params)
        updates, opt = optax.adam(hparams.learning_rate).update(grads, state.opt_state)
        return _State(optax.apply_updates(state.params, updates), opt), {"loss": value}

    return pgjax.Learner(init, act, update, rollout_mode="episodes",
                         distribution=lambda s, o: policy.apply(s.params, o), spec=spec)


@dataclasses.dataclass(frozen=True)
class _NoSettings:
    pass


@struct.dataclass
class PlainHParams:
    learning_rate: float | jax.Array = setting(0.05, "Adam step size", low=0.0, low_open=True)

    def __post_init__(self) -> None:
        check_fields(self)


def test_a_learner_registered_from_user_code_trains_and_gets_the_run_shape() -> None:
    pgjax.register_algo("plain_reinforce", pgjax.AlgoSpec(
        make_plain_reinforce, _NoSettings(), PlainHParams(),
        pgjax.TrainConfig(num_envs=8, num_steps=60, total_steps=8 * 60 * 40),
        "test REINFORCE", rollout_mode="episodes"))
    SEEN_SHAPES.clear()
    result = pgjax.train("Probe5-v0", "plain_reinforce", num_envs=16, num_steps=1,
                         total_steps=16 * 150, learning_rate=0.1)
    assert SEEN_SHAPES == [pgjax.RunShape(16, 1, 150)]  # noqa: SIM300
    returns = result.metrics["episode_return"]  # +1 when the action matches the sign
    assert abs(float(returns[:5].mean())) < 0.4 and float(returns[-10:].mean()) > 0.8, returns
    assert result.config["algo"] == "plain_reinforce" and result.config["num_envs"] == 16
    assert result.policy(np.array([1.0], np.float32)) != result.policy(np.array([-1.0]))


# -- one validation, the same message on every path ------------------------------------


def _message(fn: Any) -> str:
    with pytest.raises(ValueError) as err:
        fn()
    return str(err.value)


@pytest.mark.parametrize("name, value, expected", [
    ("learning_rate", -1.0, "learning_rate=-1.0 is not allowed: the allowed range is (0, inf)"),
    ("num_minibatches", 3, "num_minibatches=3 does not divide the batch of num_envs x "
                           "num_steps = 4 x 128 = 512"),
    ("learning_rte", 1e-3, "unknown setting(s) 'learning_rte' (did you mean "
                           "'learning_rate'?) for ppo"),
])
def test_a_bad_setting_gets_the_same_message_on_every_path(name: str, value: Any,
                                                           expected: str) -> None:
    traced = []

    def jit_path() -> None:
        if name == "learning_rate":
            trainer, hp = pgjax.make_trainer("CartPole-v1", "ppo")
            counted = jax.jit(lambda k, h: traced.append(1) or trainer(k, h))
            counted(jax.random.key(0), hp.replace(**{name: value}))
        else:
            trainer, hp = pgjax.make_trainer("CartPole-v1", "ppo", **{name: value})
            jax.jit(trainer)(jax.random.key(0), hp)

    messages = [
        _message(lambda: pgjax.train("CartPole-v1", "ppo", **{name: value})),
        _message(lambda: pgjax.make_trainer("CartPole-v1", "ppo", **{name: value})),
        _message(jit_path),
    ]
    assert all(m.startswith(expected) for m in messages), messages
    assert len(set(messages)) == 1 and traced == []


def test_bad_run_arguments() -> None:
    with pytest.raises(ValueError, match="num_seeds=0 is not allowed"):
        pgjax.train("CartPole-v1", "ppo", num_seeds=0)
    with pytest.raises(ValueError, match="unknown environment name 'CartPol-v1'.*Did you "
                                         "mean 'CartPole-v1'"):
        pgjax.train("CartPol-v1", "ppo")
    with pytest.raises(ValueError, match="unknown algorithm name 'PPO'.*Did you mean 'ppo'"):
        pgjax.make_trainer("CartPole-v1", "PPO")
    with pytest.raises(ValueError, match=r"num_envs=2.7 is not allowed: an integer .*no "
                                         "fractions"):
        pgjax.make_trainer("CartPole-v1", "ppo", num_envs=2.7)
    with pytest.raises(ValueError, match="normalize_observations='no' is not allowed: true or "
                                         "false"):
        pgjax.make_trainer("CartPole-v1", "ppo", normalize_observations="no")
    with pytest.raises(ValueError, match="hidden_sizes=64.5 is not allowed"):
        pgjax.make_trainer("CartPole-v1", "ppo", hidden_sizes=64.5)
    trainer, _ = pgjax.make_trainer("CartPole-v1", "ppo", hidden_sizes=64, num_envs=4.0)
    assert trainer.settings["hidden_sizes"] == [64] and trainer.settings["num_envs"] == 4


def test_the_learner_must_fit_the_environment() -> None:
    cartpole, _ = pgjax.make("CartPole-v1")
    wrong = pgjax.EnvSpec(cartpole.observation_space, pgjax.Discrete(4))

    def four_actions(spec: Any, config: Any, shape: Any) -> pgjax.Learner:
        return make_plain_reinforce(wrong, config, shape)

    def three_features(spec: Any, config: Any, shape: Any) -> pgjax.Learner:
        spec3 = pgjax.EnvSpec(pgjax.Box(-1.0, 1.0, (3,)), spec.action_space)
        return make_plain_reinforce(spec3, config, shape)._replace(spec=None)

    for make, message in [(four_actions, r"built for the action space Discrete\(n=4\) but "
                                         r"CartPole-v1 has Discrete\(n=2\)"),
                          (three_features, r"cannot act on CartPole-v1's observations "
                                           r"\(shape \(4,\)")]:
        algo = pgjax.AlgoSpec(make, _NoSettings(), PlainHParams(), rollout_mode="episodes")
        with pytest.raises(ValueError, match=message):
            pgjax.make_trainer("CartPole-v1", algo)


def test_a_run_too_large_for_memory_is_refused_before_compiling() -> None:
    with pytest.raises(ValueError, match=r"num_envs=10000000 x num_steps=128 needs about "
                                         r"[0-9.]+ GiB \([0-9,]+ bytes\), more than this "
                                         r"machine's [0-9.]+ GiB"):
        pgjax.make_trainer("CartPole-v1", "ppo", num_envs=10_000_000, num_minibatches=1)


def test_env_options_and_per_environment_defaults() -> None:
    trainer, hp = pgjax.make_trainer("Gridworld-v0", "reinforce",
                                     env_options={"slip_prob": 0.1, "max_steps": 30})
    assert trainer.env.max_episode_steps == 30 and float(trainer.env_params.slip_prob) == 0.1
    assert trainer.num_steps == 30 and trainer.settings["policy"] == "linear"
    # CartPole's loop settings are not applied to a bandit
    bandit, _ = pgjax.make_trainer("Bandit-v0", "reinforce")
    assert bandit.num_steps == 1 and bandit.settings["total_steps"] == 16_000
    aliased, _ = pgjax.make_trainer("AliasedGridworld-v0", "ppo")
    assert aliased.config.eval_deterministic is False  # its best policy is stochastic


# -- the pieces, each alone -------------------------------------------------------------


def test_sgd_epochs_equals_a_hand_written_loop_over_the_same_shuffles() -> None:
    n, epochs, minibatches = 12, 3, 4
    x = jax.random.normal(jax.random.key(0), (n, 2))
    y = x @ jnp.array([1.5, -2.0]) + 0.3
    data = {"x": x, "y": y}
    tx = optax.sgd(0.1)

    def loss(w: jax.Array, mb: dict[str, jax.Array]) -> tuple[jax.Array, dict]:
        err = mb["x"] @ w[:2] + w[2] - mb["y"]
        return jnp.mean(err**2), {"err": jnp.mean(jnp.abs(err))}

    w0 = jnp.zeros(3)
    key = jax.random.key(7)
    w, _, metrics = sgd_epochs(loss, w0, tx.init(w0), tx, data, key, epochs, minibatches)
    # by hand: the same permutations, minibatch after minibatch, plain gradient steps
    perms = np.asarray(permutations(key, epochs, n))
    hand = np.zeros(3)
    losses = []
    for perm in perms:
        for chunk in perm.reshape(minibatches, -1):
            xb, yb = np.asarray(x)[chunk], np.asarray(y)[chunk]
            err = xb @ hand[:2] + hand[2] - yb
            losses.append(np.mean(err**2))
            grad = np.concatenate([2 * xb.T @ err / len(chunk), [2 * err.mean()]])
            hand = hand - 0.1 * grad
    np.testing.assert_allclose(w, hand, rtol=1e-5, atol=1e-6)
    assert float(metrics["loss"]) == pytest.approx(np.mean(losses), rel=1e-5)
    assert float(metrics["epochs_run"]) == epochs
    with pytest.raises(ValueError, match="num_minibatches=5 does not divide the 12 samples"):
        sgd_epochs(loss, w0, tx.init(w0), tx, data, key, epochs, 5)


class _Hidden(pgjax.Wrapper):
    """A wrapper whose step_env takes no predrawn argument: drawing ahead stops here."""

    def step_env(self, key, state, action, params):  # type: ignore[override]
        return self.env.step(key, state, action, params)


@pytest.mark.parametrize("stack", ["auto_outside", "auto_inside"])
def test_resets_drawn_ahead_wherever_autoreset_sits(stack: str) -> None:
    env, params = pgjax.make("CartPole-v1", max_steps=20)
    if stack == "auto_outside":
        wrapped = pgjax.AutoReset(pgjax.EpisodeStats(env))
    else:
        wrapped = pgjax.EpisodeStats(pgjax.AutoReset(env))
    keys = jax.random.split(jax.random.key(0), (5, 3))
    step_keys, predrawn = wrapped.predraw(keys, params)
    assert predrawn is not None  # the AutoReset found it, inside or outside
    hidden_keys, none = _Hidden(wrapped).predraw(keys, params)
    assert none is None and hidden_keys is keys

    def act(k: jax.Array, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        return jax.random.bernoulli(k, 0.5, obs.shape[:1]).astype(jnp.int32), jnp.zeros(3)

    carry = pgjax.rollout.reset_batch(jax.random.key(1), wrapped, params, 3)
    _, fast = pgjax.rollout.rollout_stream(jax.random.key(2), wrapped, params, act, carry, 60)
    _, slow = pgjax.rollout.rollout_stream(jax.random.key(2), _Hidden(wrapped), params, act,
                                           carry, 60)
    assert int(fast.episode.done.sum()) >= 3  # several resets happened
    for a, b in zip(jax.tree.leaves(fast), jax.tree.leaves(slow), strict=True):
        np.testing.assert_array_equal(a, b)
