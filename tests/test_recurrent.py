"""Recurrent policies (``policy="gru"`` / ``"lstm"``): the memory is carried, reset and
replayed exactly, truncated episodes bootstrap from their real last observation with the
memory they had there, and a policy with memory solves what no memoryless policy can."""

from __future__ import annotations

import functools
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pgjax
from pgjax import exact
from pgjax.algos.ppo import (
    _recurrent_values,
    _sequence_batch,
    replay_sequences,
)
from pgjax.nets import make_recurrent_actor_critic
from pgjax.ops import reset_memory
from pgjax.rollout import reset_batch, rollout_stream, training_env

# its module-scoped fixtures are made once: every test here on one xdist worker
pytestmark = pytest.mark.xdist_group("recurrent")

SMALL = {"policy": "gru", "memory_size": 8, "hidden_sizes": (8,)}


@functools.cache
def _trainer(env: str = "CartPole-v1", **settings: object) -> tuple:
    return pgjax.make_trainer(env, "ppo", **{**SMALL, **settings})


def _leaf(memory: object) -> np.ndarray:
    return np.asarray(jax.tree.leaves(memory)[0])


def _memory_rollout(learner, hp, env, params, num_envs: int, num_steps: int,
                    episodes: bool = False) -> tuple:
    """``num_steps`` steps of ``num_envs`` environments with ``learner``'s fresh policy
    and memory, as the trainer rolls out (a stream, or whole episodes with ``episodes``):
    ``(state, batch, carry after)``."""
    from pgjax.rollout import rollout_episodes

    wrapped = training_env(env, episode_mode=episodes)
    state = learner.init(jax.random.key(0), hp)
    carry = reset_batch(jax.random.key(1), wrapped, params, num_envs)
    carry = carry._replace(memory=learner.initial_memory(num_envs))

    def act_fn(k, obs, memory):
        return learner.act(k, state, obs, False, memory)

    rollout = rollout_episodes if episodes else rollout_stream
    rc, batch = jax.jit(lambda c: rollout(jax.random.key(2), wrapped, params, act_fn, c,
                                          num_steps))(carry)
    return state, batch, rc


@pytest.fixture(scope="module")
def short_rollout() -> tuple:
    """32 steps of 4 CartPole environments (max 8 steps per episode, so every one ends
    several times, by truncation and termination) with a GRU policy."""
    trainer, hp = _trainer(num_envs=4, num_steps=32, num_minibatches=2)
    env, params = pgjax.make("CartPole-v1", max_steps=8)
    state, batch, rc = _memory_rollout(trainer.learner, hp, env, params, 4, 32)
    return trainer.learner, state, batch, rc


def test_memory_is_zero_at_every_episode_start(short_rollout: tuple) -> None:
    _, _, batch, rc = short_rollout
    memory = _leaf(batch.memory)  # [T, B, H]
    done = np.asarray(batch.terminated | batch.truncated)
    assert done.sum() >= 8 and np.asarray(batch.truncated).any()
    starts = np.zeros_like(done)
    starts[0] = True  # the rollout began from fresh resets
    starts[1:] = done[:-1]
    assert np.all(memory[starts] == 0.0)
    # and nowhere else: the policy does remember within an episode
    assert np.all(np.abs(memory[~starts]).sum(axis=-1) > 0.0)
    # the carry left for the next rollout is reset where the last step ended an episode
    last = _leaf(rc.memory)
    assert np.all(last[done[-1]] == 0.0)


def test_recurrent_rollout_equals_a_python_loop(short_rollout: tuple) -> None:
    """Step by step in Python from the same observations and actions: the memory each step
    stored and the behaviour log-probabilities agree with the compiled rollout."""
    learner, state, batch, _ = short_rollout
    net = make_recurrent_actor_critic(learner.spec.observation_space,
                                      learner.spec.action_space, "gru", 8, (8,), shared=False)
    memory = net.initial_memory(4)
    done = np.asarray(batch.terminated | batch.truncated)
    for t in range(32):
        np.testing.assert_allclose(_leaf(memory), _leaf(batch.memory)[t], atol=1e-6)
        memory, dist, _ = net.apply(state.params, memory, batch.obs[t])
        np.testing.assert_allclose(np.asarray(dist.log_prob(batch.action[t])),
                                   np.asarray(batch.log_prob[t]), atol=1e-5)
        memory = reset_memory(memory, jnp.asarray(done[t]))


def test_sequence_minibatch_equals_a_hand_loop(short_rollout: tuple) -> None:
    """The update's sequences (windows of 8 steps, each from its stored memory) replay to
    the distributions and values of a loop over each environment's steps."""
    learner, state, batch, _ = short_rollout
    net = make_recurrent_actor_critic(learner.spec.observation_space,
                                      learner.spec.action_space, "gru", 8, (8,), shared=False)
    zeros = jnp.zeros(batch.reward.shape)
    seq = _sequence_batch(batch.obs, batch, zeros, zeros, zeros, window=8)
    obs, first, done = seq["obs"]
    assert obs.shape[:2] == (16, 8)  # 32 / 8 windows x 4 environments
    pick = jnp.array([13, 2, 7])  # a minibatch: any set of sequences, in any order
    dist, values = replay_sequences(net, state.params, jax.tree.map(lambda m: m[pick], first),
                                       obs[pick], done[pick])
    for row, s in enumerate(np.asarray(pick)):
        window, env = divmod(int(s), 4)
        memory = jax.tree.map(lambda m, w=window, e=env: m[w * 8, e][None], batch.memory)
        for i in range(8):
            t = window * 8 + i
            new, d, v = net.apply(state.params, memory, batch.obs[t, env][None])
            np.testing.assert_allclose(np.asarray(d.logits[0]), np.asarray(dist.logits[row, i]),
                                       atol=1e-5)
            np.testing.assert_allclose(float(v[0]), float(values[row, i]), atol=1e-5)
            assert np.array_equal(np.asarray(seq["action"][s, i]), np.asarray(batch.action[t, env]))
            memory = reset_memory(new, (batch.terminated | batch.truncated)[t, env][None])


def test_truncated_step_bootstraps_from_final_obs_with_its_memory() -> None:
    net = make_recurrent_actor_critic(pgjax.make("CartPole-v1")[0].observation_space,
                                      pgjax.make("CartPole-v1")[0].action_space, "lstm", 4,
                                      (4,), shared=False)
    params = net.init(jax.random.key(0), jnp.zeros(4))
    k1, k2, k3 = jax.random.split(jax.random.key(1), 3)
    memory = jax.tree.map(lambda m: jax.random.normal(k1, (3, 2) + m.shape[1:]),
                          net.initial_memory(1))
    obs = jax.random.normal(k2, (3, 2, 4))
    final_obs = jax.random.normal(k3, (3, 2, 4))  # a truncation's real last observation
    values, next_values = _recurrent_values(net, params, memory, obs, final_obs)
    for t in range(3):
        for b in range(2):
            m = jax.tree.map(lambda x, t=t, b=b: x[t, b][None], memory)
            after, _, v = net.apply(params, m, obs[t, b][None])
            _, _, want = net.apply(params, after, final_obs[t, b][None])
            np.testing.assert_allclose(float(values[t, b]), float(v[0]), atol=1e-5)
            np.testing.assert_allclose(float(next_values[t, b]), float(want[0]), atol=1e-5)
            # the memory matters: the same observation from a fresh memory is another value
            _, _, fresh = net.apply(params, net.initial_memory(1), final_obs[t, b][None])
            assert abs(float(fresh[0]) - float(want[0])) > 1e-6


def test_tmaze_recurrent_solves_where_memoryless_cannot() -> None:
    """The T-maze's cue is seen only at the first step: the best any memoryless policy can
    reach is computed exactly (1.95); recurrent PPO reaches the optimum 4."""
    env, params = pgjax.make("TMaze-v0", length=5)
    best = exact.best_memoryless(env.unwrapped.model(params))
    assert best.value == pytest.approx(1.95, abs=1e-3)
    settings = {"env_options": {"length": 5}, "num_envs": 16, "num_steps": 32,
                "total_steps": 60_000, "learning_rate": 3e-3, "eval_episodes": 50}
    recurrent = pgjax.train("TMaze-v0", "ppo", seed=0, policy="gru", memory_size=16,
                            hidden_sizes=(16,), **settings)
    assert np.all(recurrent.eval_returns == 4.0)
    # its own evaluation is Result.evaluate's (both carry the memory)
    assert np.all(recurrent.evaluate(20, seed=3) == 4.0)


@pytest.mark.slow  # the bound is exact (test_tmaze_recurrent_solves_where_memoryless_cannot)
def test_tmaze_memoryless_stays_at_its_bound() -> None:
    """Memoryless PPO on the same budget: its greedy return cannot beat 1.95 in
    expectation; over 200 evaluation episodes (each 4 or -0.1 at the junction, std about
    2.05) the mean stays below 1.95 + 4 standard errors."""
    result = pgjax.train("TMaze-v0", "ppo", seed=0, env_options={"length": 5}, num_envs=16,
                         num_steps=32, total_steps=60_000, learning_rate=3e-3,
                         eval_episodes=200)
    assert result.eval_returns.mean() < 1.95 + 4 * 2.05 / np.sqrt(200)


def test_aliased_gridworld_recurrent_beats_the_memoryless_optimum() -> None:
    env, params = pgjax.make("AliasedGridworld-v0")
    best = exact.best_memoryless(env.unwrapped.model(params))
    result = pgjax.train("AliasedGridworld-v0", "ppo", seed=0, policy="gru", memory_size=16,
                         hidden_sizes=(16,), num_envs=16, num_steps=32, total_steps=100_000,
                         learning_rate=3e-3, eval_episodes=100, gamma=1.0)
    assert result.eval_returns.mean() > best.value


@pytest.mark.slow  # 300k steps; the T-maze and aliased gridworld show memory in the default set
def test_position_only_cartpole_reaches_400() -> None:
    result = pgjax.train("CartPole-v1", "ppo", seed=0, env_options={"observe": "positions"},
                         policy="gru", memory_size=32, hidden_sizes=(32,), num_envs=16,
                         num_steps=64, num_minibatches=4, total_steps=300_000,
                         learning_rate=2e-3)
    assert result.eval_returns.mean() >= 400


@pytest.mark.parametrize(("settings", "match"), [
    ({"sequence_length": 48, "num_steps": 128}, "sequence_length=48 does not divide"),
    ({"num_minibatches": 3, "num_envs": 4}, "num_minibatches=3 does not divide the 4 sequences"),
    ({"policy": "rnn"}, "policy"),
])
def test_bad_recurrent_settings_fail_before_compiling(settings: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        pgjax.make_trainer("CartPole-v1", "ppo", **{**SMALL, **settings})


@pytest.mark.parametrize("algo", ["actor_critic", "trpo", "ars_v2t"])
def test_recurrent_policy_is_refused_by_methods_without_memory(algo: str) -> None:
    with pytest.raises(ValueError, match=f"policy='gru' is not allowed for {algo}: "
                       "recurrent policies"):
        pgjax.make_trainer("CartPole-v1", algo, policy="gru")


@pytest.mark.parametrize("setting", [{"per_step_updates": True}, {"min_prob": 0.1},
                                     {"policy_init": (0.0,) * 8}])
def test_recurrent_reinforce_refuses_what_needs_a_memoryless_policy(setting: dict) -> None:
    name = next(iter(setting))
    with pytest.raises(ValueError, match=f"{name}=.* is not allowed with policy='gru': a "
                       "recurrent policy is updated once per batch of whole episodes"):
        pgjax.make_trainer("CartPole-v1", "reinforce", policy="gru", **setting)


def test_recurrent_reinforce_replays_each_episode_from_its_start() -> None:
    """The update's log-probabilities (whole episodes replayed from the initial memory)
    are the behaviour's, step for step, on every live step of episodes of different
    lengths; the memory after an episode's end does not reach the next column."""
    from pgjax.algos.reinforce import _scores

    trainer, hp = pgjax.make_trainer("TMaze-v0", "reinforce_baseline", **SMALL, num_envs=6,
                                     env_options={"length": 3})
    learner = trainer.learner
    env, params = pgjax.make("TMaze-v0", length=3)
    state, batch, _ = _memory_rollout(learner, hp, env, params, 6, 20, episodes=True)
    valid = np.asarray(batch.valid)
    assert len(set(valid.sum(0).tolist())) > 1  # episodes of different lengths
    parts = learner.update.args[0]  # the learner's pieces (functools.partial)
    log_prob, _ = _scores(parts, state.policy_params, batch.obs, batch.action,
                          batch.terminated | batch.truncated)
    np.testing.assert_allclose(np.asarray(log_prob)[valid], np.asarray(batch.log_prob)[valid],
                               atol=1e-6)
    # a memoryless replay of the same steps is another policy
    fresh = jax.vmap(lambda o, a: parts.memory.apply(state.policy_params,
                                                     learner.initial_memory(6), o)[1]
                     .log_prob(a))(batch.obs, batch.action)
    assert not np.allclose(np.asarray(fresh)[valid], np.asarray(batch.log_prob)[valid])


def test_tmaze_recurrent_reinforce_solves_where_memoryless_cannot() -> None:
    """REINFORCE with a learned baseline and a GRU: the optimum 4 on the T-maze of length 3
    (a memoryless policy's best is 1.95, ``exact.best_memoryless``); seeds 0, 1 and 2 all
    reach it in this budget here (200k steps left seed 2 at 1.92)."""
    result = pgjax.train("TMaze-v0", "reinforce_baseline", seed=0, policy="gru",
                         memory_size=16, hidden_sizes=(16,), env_options={"length": 3},
                         num_envs=16, total_steps=300_000, learning_rate=1e-2,
                         eval_episodes=50)
    assert np.all(result.eval_returns == 4.0)


def test_lstm_with_own_value_cell_trains_and_config_round_trips(tmp_path) -> None:
    import gymnasium

    from pgjax.policies import evaluate_in_gymnasium

    result = pgjax.train("CartPole-v1", "ppo", seed=0, policy="lstm", memory_size=8,
                         hidden_sizes=(8,), head_sizes=(8,), shared_network=True,
                         sequence_length=16, num_envs=4, num_steps=32, total_steps=2048,
                         eval_episodes=2, out=str(tmp_path / "run"))
    assert set(result.state.params) == {"shared"}
    assert result.config["policy"] == "lstm" and result.config["sequence_length"] == 16
    config = {k: v for k, v in result.config.items() if k not in ("out", "resume")}
    again = pgjax.train(**config)
    assert np.array_equal(np.asarray(again.eval_returns), np.asarray(result.eval_returns))
    # the saved LSTM in gymnasium's own CartPole: the episodes of the in-memory policy
    saved = evaluate_in_gymnasium(pgjax.load_policy(tmp_path / "run"), "CartPole-v1",
                                  num_episodes=2, seed=7)
    env = gymnasium.make("CartPole-v1")
    for episode, want in enumerate(saved):
        obs, _ = env.reset(seed=7 + episode)
        total, done, memory = 0.0, False, None
        while not done:
            action, memory = result.policy(obs, memory=memory)
            obs, reward, terminated, truncated, _ = env.step(int(action))
            total += float(reward)
            done = terminated or truncated
        assert total == want


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    """A short GRU run on position-only CartPole, saved in a run folder (its returns vary
    from episode to episode, so equal returns mean equal episodes)."""
    out = tmp_path_factory.mktemp("recurrent") / "run"
    result = pgjax.train("CartPole-v1", "ppo", seed=0, env_options={"observe": "positions"},
                         **SMALL, num_envs=8, num_steps=32, total_steps=8192,
                         learning_rate=2e-3, eval_episodes=4, out=str(out))
    return result, out


@pytest.mark.parametrize("greedy", [True, False])
def test_saved_recurrent_policy_reproduces_result_evaluate(saved_run: tuple,
                                                           greedy: bool) -> None:
    from pgjax.policies import evaluate_policy

    result, out = saved_run
    policy = pgjax.load_policy(out, greedy=greedy)
    assert policy.has_memory
    env, params = pgjax.make("CartPole-v1", observe="positions")
    got = evaluate_policy(policy, env, params, num_episodes=12, seed=5)
    want = result.evaluate(12, greedy=greedy, seed=5)
    assert len(set(want.tolist())) > 3  # episodes that differ
    np.testing.assert_array_equal(got, want)


def test_recurrent_policy_steps_with_its_memory(saved_run: tuple) -> None:
    """``Result.policy`` and the loaded policy agree step by step on one episode, carrying
    the memory; a policy fed a fresh memory at every step acts otherwise somewhere."""
    result, out = saved_run
    loaded = pgjax.load_policy(out)
    exported = result.policy
    env, params = pgjax.make("CartPole-v1", observe="positions")
    state, ts = jax.jit(env.reset)(jax.random.key(0), params)
    step = jax.jit(env.step)
    m1 = m2 = None
    forgetful = []
    carried = []
    for t in range(40):
        obs = np.asarray(ts.obs)
        a1, m1 = exported(obs, memory=m1)
        a2, m2 = loaded(obs, memory=m2)
        assert int(a1) == int(a2)
        np.testing.assert_allclose(jax.tree.leaves(m1)[0], jax.tree.leaves(m2)[0], atol=1e-5)
        carried.append(int(a1))
        forgetful.append(int(exported(obs)[0]))
        state, ts = step(jax.random.key(t), state, a1, params)
        if bool(ts.terminated | ts.truncated):
            break
    assert carried != forgetful


def test_pgjax_eval_of_a_recurrent_run(saved_run: tuple, capsys: pytest.CaptureFixture
                                       ) -> None:
    import json

    from pgjax.cli import main

    result, out = saved_run
    assert main(["eval", str(out), "--episodes", "12", "--seed", "5"]) == 0
    record = json.loads((out / "eval.json").read_text())
    np.testing.assert_allclose(record["returns"], result.evaluate(12, seed=5))
    assert "return" in capsys.readouterr().out


@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(),
                    reason="signal handlers are installed from the main thread only")
def test_recurrent_run_stopped_and_resumed_equals_the_whole_run(tmp_path) -> None:
    """The memory is part of the checkpointed carry: a GRU run stopped after chunk 2 of 4
    and resumed is the uninterrupted run, bitwise."""
    from test_runs import _interrupt_after, _same_tree

    from pgjax.runs import TrainingInterrupted

    settings = dict(SMALL, num_envs=4, num_steps=32, total_steps=4 * 4 * 32,
                    num_minibatches=2, num_epochs=2, eval_episodes=3, num_chunks=4)
    whole = pgjax.train("CartPole-v1", "ppo", out=tmp_path / "whole", **settings)
    with pytest.raises(TrainingInterrupted):
        pgjax.train("CartPole-v1", "ppo", out=tmp_path / "cut", callback=_interrupt_after(2),
                    **settings)
    resumed = pgjax.train(resume=tmp_path / "cut")
    assert _same_tree(whole.state, resumed.state)
    assert (tmp_path / "cut" / "metrics.jsonl").read_bytes() == (
        tmp_path / "whole" / "metrics.jsonl").read_bytes()
    assert np.array_equal(whole.eval_returns, resumed.eval_returns)


@pytest.mark.parametrize(("name", "keep"), [("CartPole-v1", [0, 2]), ("Pendulum-v1", [0, 1])])
def test_positions_only_hides_the_velocities(name: str, keep: list) -> None:
    """``observe="positions"`` steps the same states and shows their position entries only
    (CartPole's ``[x, theta]``, Pendulum's ``[cos theta, sin theta]``); another value is
    refused, naming it."""
    full, params = pgjax.make(name)
    part, _ = pgjax.make(name, observe="positions")
    assert part.observation_space.shape == (2,)
    k = jax.random.key(0)
    s_full, ts_full = full.reset(k, params)
    s_part, ts_part = part.reset(k, params)
    for t in range(20):
        np.testing.assert_array_equal(np.asarray(ts_part.obs), np.asarray(ts_full.obs)[keep])
        action = full.action_space.sample(jax.random.fold_in(k, t))
        s_full, ts_full = full.step(jax.random.key(t), s_full, action, params)
        s_part, ts_part = part.step(jax.random.key(t), s_part, action, params)
    with pytest.raises(ValueError, match="observe='velocities' is not allowed; allowed: "
                       "'full', 'positions'"):
        pgjax.make(name, observe="velocities")


def test_render_carries_the_memory(saved_run: tuple, tmp_path) -> None:
    """``render_episode`` of a recurrent run carries the memory through the episode: the
    run and its saved policy draw the same episode, a policy that forgets at every step
    another."""
    result, out = saved_run
    options = {"observe": "positions"}
    common = dict(max_steps=60, width=64, height=48, env_options=options)
    shown = pgjax.render_episode("CartPole-v1", policy=result, path=tmp_path / "a.gif",
                                 **common)
    loaded = pgjax.render_episode("CartPole-v1", policy=pgjax.load_policy(out),
                                  path=tmp_path / "b.gif", **common)
    forgetful = pgjax.render_episode("CartPole-v1", policy=lambda obs: result.policy(obs)[0],
                                     path=tmp_path / "c.gif", **common)
    assert shown.num_frames > 5 and shown.episode_return == loaded.episode_return
    assert shown.path.read_bytes() == loaded.path.read_bytes()
    assert forgetful.path.read_bytes() != shown.path.read_bytes()
