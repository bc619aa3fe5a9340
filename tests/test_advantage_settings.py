"""PPO's advantage settings against hand loops: segment-wise GAE and V-trace advantages,
advantages recomputed with the current critic at every epoch or in every minibatch
(brax.training's PPO), the normaliser's update order, and the ``brax`` preset."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax.flatten_util import ravel_pytree

import pgjax
from pgjax.algos.common import make_optimizer
from pgjax.algos.ppo import actor_critic_loss, actor_critic_nets, truncated_values
from pgjax.normalize import normalize, update_stats
from pgjax.ops import permutations
from pgjax.rollout import rollout_stream

T, B, W = 40, 4, 4  # rollout, environments, segment
EPOCHS, MINIBATCHES = 2, 2


def _setup(**settings: Any) -> tuple[Any, ...]:
    """A CartPole trainer and one real rollout of it (time limit 25, so the batch has
    truncated steps as well as terminated ones)."""
    trainer, hp = pgjax.make_trainer(
        "CartPole-v1", "ppo", {"max_steps": 25}, num_envs=B, num_steps=T, total_steps=T * B,
        num_epochs=EPOCHS, num_minibatches=MINIBATCHES, anneal_lr=False,
        normalize_observations=True, **settings)
    carry = trainer.init(jax.random.key(0), hp)
    state = carry.learner_state

    def act(k: Any, obs: Any) -> Any:
        return trainer.learner.act(k, state, obs)

    _, batch = rollout_stream(jax.random.key(1), trainer._wrapped, trainer.env_params, act,
                              carry.rollout, T, trainer.learner.env_action)
    assert bool(batch.terminated.any()) and bool(batch.truncated.any())
    return trainer, hp, state, batch


def _loop_advantages(r: list, v: list, boot: list, term: list, trunc: list, gamma: float,
                     lam: float, vtrace: bool) -> tuple[list, list]:
    """One trajectory: ``boot[t]`` is what step ``t`` bootstraps from where it is
    truncated or last (V of the observation it reached); elsewhere ``v[t + 1]``."""
    n = len(r)
    adv, tgt, acc = [0.0] * n, [0.0] * n, 0.0
    for t in reversed(range(n)):
        cut = trunc[t] or t == n - 1
        nxt = 0.0 if term[t] else boot[t] if cut else v[t + 1]
        delta = r[t] + gamma * nxt - v[t]
        acc = delta + (0.0 if term[t] or cut else gamma * lam * acc)
        adv[t], tgt[t] = acc, acc + v[t]
    if vtrace:
        for t in range(n):
            cut = trunc[t] or t == n - 1
            nxt = 0.0 if term[t] else boot[t] if cut else tgt[t + 1]
            adv[t] = r[t] + gamma * nxt - v[t]
    return adv, tgt


def _hand_update(trainer: Any, hp: Any, state: Any, batch: Any, mode: str,
                 vtrace: bool) -> Any:
    """PPO's update written out: the permutation of each epoch, then for every minibatch
    the advantages from the current critic (``mode="minibatch"``: of its own segments) or
    for every epoch those of the whole rollout (``"epoch"``), then Adam on the loss."""
    settings = trainer.settings
    nets = actor_critic_nets(pgjax.get_algo("ppo").config.__class__(**{
        k: settings[k] for k in ("hidden_sizes", "activation", "kernel_init")}),
        trainer.learner.spec)
    obs = normalize(state.obs_stats, batch.obs, settings["obs_clip"])
    final = normalize(state.obs_stats, batch.final_obs, settings["obs_clip"])
    reward = np.asarray(batch.reward * hp.reward_scale)
    term, trunc = np.asarray(batch.terminated), np.asarray(batch.truncated)
    gamma, lam = float(hp.gamma), float(hp.gae_lambda)
    stale = np.asarray(nets.value.apply(state.params["value"], final))  # update's start
    theta, unravel = ravel_pytree(state.params)
    opt = make_optimizer("adam", hp.learning_rate, hp.max_grad_norm)
    opt_state = state.opt_state
    window = W if mode == "minibatch" else T
    # segments, window-major then environment: (w, e) -> steps w*window .. of env e
    segs = [(w, e) for w in range(T // window) for e in range(B)]

    def segment(params: Any, w: int, e: int) -> tuple[list, list, list]:
        steps = list(range(w * window, (w + 1) * window))
        v = np.asarray(nets.value.apply(params["value"], obs[steps[0]:steps[-1] + 1, e]))
        last = float(nets.value.apply(params["value"], final[steps[-1], e]))
        boot = [last if t == steps[-1] else float(stale[t, e]) for t in steps]
        a, g = _loop_advantages([float(reward[t, e]) for t in steps], v.tolist(), boot,
                                [bool(term[t, e]) for t in steps],
                                [bool(trunc[t, e]) for t in steps], gamma, lam, vtrace)
        return a, g, v.tolist()

    def step(theta: Any, opt_state: Any, mb: dict) -> tuple[Any, Any]:
        def loss(th: Any) -> Any:
            return actor_critic_loss(unravel(th), mb, hp, nets.policy_and_value, "clip",
                                     True, bool(settings["clip_value"]))[0]

        updates, opt_state = opt.update(jax.grad(loss)(theta), opt_state, theta)
        return optax.apply_updates(theta, updates), opt_state

    for perm in np.asarray(permutations(jax.random.key(2), EPOCHS, len(segs) if mode ==
                                        "minibatch" else T * B)):
        if mode == "epoch":  # the whole rollout's advantages, rows t-major
            params = unravel(theta)
            adv, tgt, val = np.zeros((T, B)), np.zeros((T, B)), np.zeros((T, B))
            for e in range(B):
                adv[:, e], tgt[:, e], val[:, e] = segment(params, 0, e)
            rows = {"obs": obs.reshape(T * B, -1), "action": batch.action.reshape(-1),
                    "log_prob": batch.log_prob.reshape(-1), "adv": adv.reshape(-1),
                    "target": tgt.reshape(-1), "value": val.reshape(-1)}
        for m in range(MINIBATCHES):
            idx = perm[m * len(perm) // MINIBATCHES:(m + 1) * len(perm) // MINIBATCHES]
            if mode == "epoch":
                mb = {k: jnp.asarray(x)[idx] for k, x in rows.items()}
            else:
                params = unravel(theta)
                parts = [segment(params, *segs[i]) for i in idx]

                def pick(x: Any, idx: Any = idx) -> Any:
                    return jnp.stack([x[w * W:(w + 1) * W, e] for w, e in
                                      (segs[i] for i in idx)])

                mb = {"obs": pick(obs), "action": pick(batch.action),
                      "log_prob": pick(batch.log_prob),
                      "adv": jnp.asarray([p[0] for p in parts]),
                      "target": jnp.asarray([p[1] for p in parts]),
                      "value": jnp.asarray([p[2] for p in parts])}
            theta, opt_state = step(theta, opt_state, mb)
    return unravel(theta)


@pytest.mark.parametrize(("mode", "advantage"), [("minibatch", "vtrace"), ("epoch", "gae")])
def test_recomputed_advantages_equal_a_hand_loop(mode: str, advantage: str) -> None:
    settings = {"advantage_recompute": mode, "advantage": advantage}
    if mode == "minibatch":
        settings["advantage_segment"] = W
    trainer, hp, state, batch = _setup(**settings)
    new, _ = jax.jit(trainer.learner.update)(state, batch, jax.random.key(2), hp)
    expected = _hand_update(trainer, hp, state, batch, mode, advantage == "vtrace")
    for got, want in zip(jax.tree.leaves(new.params), jax.tree.leaves(expected),
                         strict=True):
        np.testing.assert_allclose(got, want, atol=2e-5, rtol=1e-4)
    # and recomputing differs from computing once (the critic moves within the update)
    once, hp1, state1, batch1 = _setup(advantage=advantage)
    base, _ = jax.jit(once.learner.update)(state1, batch1, jax.random.key(2), hp1)
    assert not np.allclose(ravel_pytree(base.params)[0], ravel_pytree(new.params)[0])


def test_obs_stats_first_normalises_the_batch_with_its_own_statistics() -> None:
    trainer, hp, state, batch = _setup(obs_stats_first=True)
    after, hp2, _, _ = _setup()
    new, _ = jax.jit(trainer.learner.update)(state, batch, jax.random.key(2), hp)
    # the same update as the default order given statistics that already hold the batch
    stats = update_stats(state.obs_stats, batch.obs.reshape(T * B, -1))
    ref, _ = jax.jit(after.learner.update)(state._replace(obs_stats=stats), batch,
                                           jax.random.key(2), hp2)
    np.testing.assert_allclose(ravel_pytree(new.params)[0], ravel_pytree(ref.params)[0],
                               atol=1e-5, rtol=1e-4)
    np.testing.assert_allclose(new.obs_stats.mean, stats.mean, atol=1e-6)
    default, _ = jax.jit(after.learner.update)(state, batch, jax.random.key(2), hp2)
    np.testing.assert_allclose(default.obs_stats.mean, stats.mean, atol=1e-6)
    assert not np.allclose(ravel_pytree(new.params)[0], ravel_pytree(default.params)[0])


def test_brax_preset_sets_brax_trainings_semantics_and_yields_to_settings() -> None:
    trainer, _ = pgjax.make_trainer("Pendulum-v1", "ppo", preset="brax", num_envs=4,
                                    total_steps=4 * 80)
    s = trainer.settings
    assert (s["advantage"], s["advantage_recompute"], s["advantage_segment"]) == (
        "vtrace", "minibatch", 5)
    assert s["obs_stats_first"] and s["normalize_observations"] and not s["clip_value"]
    assert list(s["hidden_sizes"]) == [32] * 4 and list(s["value_hidden_sizes"]) == [256] * 5
    assert (s["num_steps"], s["num_minibatches"], s["gamma"]) == (80, 32, 0.97)
    # Pendulum's own default scales rewards by their running std; brax.training does not
    assert pgjax.algos.env_defaults(pgjax.get_algo("ppo"), "Pendulum-v1")["scale_rewards"]
    assert not s["scale_rewards"]
    mine, _ = pgjax.make_trainer("Pendulum-v1", "ppo", preset="brax", num_envs=4,
                                 num_steps=40, advantage_segment=10, num_minibatches=4,
                                 total_steps=160)
    assert (mine.settings["num_steps"], mine.settings["advantage_segment"]) == (40, 10)


def test_brax_tasks_ppo_defaults_are_the_preset_with_a_cpu_sized_batch() -> None:
    """PPO's defaults on brax's tasks: every setting of the brax preset but its stochastic
    evaluation, 512 environments and a pool of fresh resets; a time limit bootstraps.
    Other learners and other environments keep their own. A rollout the caller sizes that
    the defaults' segments do not fit fails before compiling, naming the default."""
    from pgjax.algos import PRESETS, env_defaults

    ppo = pgjax.get_algo("ppo")
    for task in ("brax/hopper", "brax/ant", "brax/inverted_pendulum"):
        assert env_defaults(ppo, task) == {
            **{k: v for k, v in PRESETS["brax"].items() if k != "eval_deterministic"},
            "num_envs": 512, "reset_pool": 1}, task
    assert "bootstrap_truncated" not in env_defaults(ppo, "brax/hopper")
    assert ppo.settings()["bootstrap_truncated"].default
    assert env_defaults(pgjax.get_algo("ppo_kl"), "brax/hopper") == {"reset_pool": 1}
    assert "hidden_sizes" not in env_defaults(ppo, "Pendulum-v1")
    with pytest.raises(ValueError, match=r"advantage_segment=5 does not divide num_steps=32.*"
                       r"advantage_segment=5 is ppo's default on brax/inverted_pendulum"):
        pgjax.make_trainer("brax/inverted_pendulum", "ppo", num_envs=128, num_steps=32,
                           total_steps=128 * 32)
    with pytest.raises(ValueError, match="num_minibatches=32 is the brax preset's"):
        pgjax.make_trainer("Pendulum-v1", "ppo", preset="brax", num_envs=3, total_steps=240)
    # the same where a setting's own check refuses a default (Pendulum's ARS: 8 of 16)
    with pytest.raises(ValueError, match="top_directions=8 is not allowed.*top_directions=8 "
                       "is ars_v2t's default on Pendulum-v1"):
        pgjax.make_trainer("Pendulum-v1", "ars_v2t", num_directions=4)
    trainer, _ = pgjax.make_trainer("brax/inverted_pendulum", "ppo", num_envs=128,
                                    num_steps=32, advantage_segment=4, total_steps=128 * 32)
    s = trainer.settings
    assert (s["num_envs"], s["num_steps"], s["advantage_segment"]) == (128, 32, 4)
    assert s["advantage"] == "vtrace" and list(s["value_hidden_sizes"]) == [256] * 5


def test_advantage_settings_bad_input_fails_before_compiling() -> None:
    base = {"num_envs": 4, "num_steps": 8, "total_steps": 32}
    with pytest.raises(ValueError, match="advantage_segment=3 does not divide num_steps=8"):
        pgjax.make_trainer("CartPole-v1", "ppo", advantage_segment=3, **base)
    with pytest.raises(ValueError, match="num_minibatches=3 does not divide the 8 segments"):
        pgjax.make_trainer("CartPole-v1", "ppo", advantage_segment=4, num_minibatches=3,
                           advantage_recompute="minibatch", **base)
    with pytest.raises(ValueError, match="advantage_recompute='epoch' is not allowed with "
                       "policy='gru'"):
        pgjax.make_trainer("CartPole-v1", "ppo", policy="gru", advantage_recompute="epoch",
                           num_minibatches=1, **base)
    with pytest.raises(ValueError, match="advantage_recompute"):
        pgjax.make_trainer("CartPole-v1", "ppo", advantage_recompute="sometimes", **base)
    with pytest.raises(ValueError, match="preset"):
        pgjax.make_trainer("CartPole-v1", "ppo", preset="brx", **base)
    with pytest.raises(ValueError, match="preset='brax' is not allowed for reinforce.*ppo"):
        pgjax.make_trainer("CartPole-v1", "reinforce", preset="brax", **base)


@pytest.mark.parametrize("rate", [0.05, 0.6])
def test_truncated_values_gathers_the_time_limits_or_computes_all(rate: float) -> None:
    """Few truncations (at most one per environment on average): the critic sees only
    those; many: all of them; either way V(final_obs) wherever a step is truncated."""
    k1, k2 = jax.random.split(jax.random.key(5))
    final = jax.random.normal(k1, (10, 6, 3))
    trunc = jax.random.uniform(k2, (10, 6)) < rate
    assert (int(trunc.sum()) > 6) == (rate > 0.5)

    def value_fn(o: Any) -> Any:
        return jnp.sum(o**2, axis=-1) + 1.0

    got = jax.jit(lambda f, t: truncated_values(value_fn, f, t))(final, trunc)
    np.testing.assert_allclose(got, jnp.where(trunc, value_fn(final), 0.0), rtol=1e-6)


def test_sgd_epochs_refreshes_the_data_at_every_epoch_with_its_index() -> None:
    """``refresh_fn`` sees each epoch's index before its shuffle: a loss that reports the
    refreshed column averages the indices 0..E-1, and every minibatch sees its epoch's."""
    from pgjax.algos.common import sgd_epochs

    data = {"x": jnp.zeros((8,)), "epoch": jnp.zeros((8,))}

    def refresh(params: Any, d: dict, epoch: Any) -> dict:
        return dict(d, epoch=jnp.full((8,), epoch, jnp.float32))

    def loss(params: Any, mb: dict) -> Any:
        spread = jnp.max(mb["epoch"]) - jnp.min(mb["epoch"])
        return jnp.sum(params * 0.0), {"epoch": jnp.mean(mb["epoch"]), "spread": spread}

    opt = optax.sgd(0.1)
    params = jnp.ones(())
    _, _, m = sgd_epochs(loss, params, opt.init(params), opt, data, jax.random.key(0), 3, 2,
                         refresh_fn=refresh)
    assert float(m["epoch"]) == 1.0 and float(m["spread"]) == 0.0


def test_noise_per_epoch_draws_the_entropy_noise_again_at_every_epoch() -> None:
    """A squashed policy on Pendulum: drawing the entropy estimate's noise per epoch
    changes the update's entropy estimate and its parameters (ignoring the setting would
    give the same bits)."""
    def update(epochs: int, per_epoch: bool) -> Any:
        trainer, hp = pgjax.make_trainer(
            "Pendulum-v1", "ppo", num_envs=4, num_steps=8, total_steps=32, squash=True,
            num_epochs=epochs, num_minibatches=2, noise_per_epoch=per_epoch,
            entropy_coef=0.01)  # (Pendulum's default is 0)
        carry = trainer.init(jax.random.key(0), hp)
        state = carry.learner_state
        _, batch = rollout_stream(
            jax.random.key(1), trainer._wrapped, trainer.env_params,
            lambda k, o: trainer.learner.act(k, state, o), carry.rollout, 8,
            trainer.learner.env_action)
        new, metrics = jax.jit(trainer.learner.update)(state, batch, jax.random.key(2), hp)
        return ravel_pytree(new.params)[0], metrics["entropy"]

    fixed, per = update(2, False), update(2, True)
    assert not np.array_equal(fixed[0], per[0])
    assert float(fixed[1]) != float(per[1]) and np.isfinite(float(per[1]))


def _brax_params(p: Any) -> Any:
    """pgjax's actor-critic parameters as brax.training's ``PPONetworkParams`` (flax's
    ``Dense_i`` are brax's ``hidden_i``)."""
    from brax.training.agents.ppo.losses import PPONetworkParams

    def layers(net: Any) -> Any:
        return {"params": {k.replace("Dense_", "hidden_"): v for k, v in net["params"].items()}}

    return PPONetworkParams(policy=layers(p["policy"]["net"]), value=layers(p["value"]))


def test_brax_preset_loss_and_gradient_equal_brax_trainings() -> None:
    """One minibatch of 16 segments of 5 steps (with terminations) through pgjax's loss
    under the ``brax`` preset and through brax.training's own ``compute_ppo_loss``, with
    the same parameters (flax's ``Dense_i`` are brax's ``hidden_i``), observation
    statistics and entropy noise: the same loss and gradients, to float32 rounding."""
    losses = pytest.importorskip("brax.training.agents.ppo.losses")
    from brax.training import types
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks as brax_networks

    from pgjax.algos.ppo import fresh_advantages

    d, size, w, s = 1, 3, 5, 16
    trainer, hp = pgjax.make_trainer("Pendulum-v1", "ppo", preset="brax", num_envs=4,
                                     total_steps=320)
    cfg = pgjax.get_algo("ppo").config.__class__(**{k: trainer.settings[k] for k in (
        "hidden_sizes", "value_hidden_sizes", "activation", "kernel_init", "policy_std",
        "squash", "min_std", "advantage")})
    nets = actor_critic_nets(cfg, trainer.learner.spec)
    params = trainer.learner.init(jax.random.key(0), hp).params

    network = brax_networks.make_ppo_networks(
        size, d, preprocess_observations_fn=running_statistics.normalize)
    stats = running_statistics.init_state(specs.Array((size,), jnp.dtype("float32")))
    k = jax.random.split(jax.random.key(1), 7)
    obs, nxt = (jax.random.normal(x, (s, w, size)) for x in k[:2])
    raw = jax.random.normal(k[2], (s, w, d))
    behaviour = jax.random.normal(k[3], (s, w)) * 0.1 - 1.0
    reward = jax.random.normal(k[4], (s, w))
    done = jax.random.uniform(k[5], (s, w)) < 0.1
    assert bool(done.any())
    data = types.Transition(
        observation=obs, action=jnp.tanh(raw), reward=reward,
        discount=1.0 - done.astype(jnp.float32), next_observation=nxt,
        extras={"state_extras": {"truncation": jnp.zeros((s, w))},
                "policy_extras": {"raw_action": raw, "log_prob": behaviour,
                                  "distribution_params": jnp.zeros((s, w, 2 * d))}})

    def brax_loss(p: Any) -> Any:
        return losses.compute_ppo_loss(
            p, stats, data, k[6], network, entropy_cost=hp.entropy_coef,
            discounting=hp.gamma, reward_scaling=hp.reward_scale, gae_lambda=hp.gae_lambda,
            clipping_epsilon=hp.clip_eps, normalize_advantage=True)[0]

    # brax samples the entropy's noise time-major from the loss key
    mb = {"obs": obs, "action": raw, "log_prob": behaviour,
          "noise": jnp.swapaxes(jax.random.normal(k[6], (w, s, d)), 0, 1)}

    def pgjax_loss(p: Any) -> Any:
        def tm(x: Any) -> Any:
            return jnp.swapaxes(x, 0, 1)

        def fresh(values: Any) -> Any:
            a, g, _ = fresh_advantages(cfg, nets, p, hp, tm(obs), nxt[:, -1],
                                       tm(reward * hp.reward_scale), tm(done),
                                       tm(jnp.zeros_like(done)), tm(jnp.zeros((s, w))),
                                       values=tm(values))
            return tm(a), tm(g)

        return actor_critic_loss(p, mb, hp, nets.policy_and_value, "clip", True, False,
                                 0.0, fresh)[0]

    want, want_grad = jax.value_and_grad(brax_loss)(_brax_params(params))
    got, got_grad = jax.value_and_grad(pgjax_loss)(params)
    np.testing.assert_allclose(got, want, rtol=1e-5)
    for a, b in zip(jax.tree.leaves(_brax_params(got_grad)), jax.tree.leaves(want_grad),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6 * float(jnp.max(jnp.abs(b))))


def test_brax_preset_whole_update_equals_brax_trainings_training_step() -> None:
    """One whole update (2 epochs of 2 minibatches, Adam) of a real Pendulum rollout of 8
    environments x 10 steps, with terminations set at random: pgjax under the ``brax``
    preset against brax.training's training step rebuilt from its pieces (its
    ``running_statistics.update`` on the batch first, its segment layout of ``[unrolls x
    envs, unroll_length]``, the same permutation of segments per epoch, its own
    ``compute_ppo_loss``, ``optax.adam``). The entropy term is off (its noise is drawn
    differently on the two sides; the loss test above checks it with the same noise):
    the same observation statistics and parameters, to float32 rounding."""
    losses = pytest.importorskip("brax.training.agents.ppo.losses")
    from brax.training import types
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks as brax_networks

    t, b, w, epochs, mbs = 10, 8, 5, 2, 2
    trainer, hp = pgjax.make_trainer(
        "Pendulum-v1", "ppo", preset="brax", num_envs=b, num_steps=t, total_steps=t * b,
        advantage_segment=w, num_epochs=epochs, num_minibatches=mbs, entropy_coef=0.0)
    carry = trainer.init(jax.random.key(0), hp)
    state = carry.learner_state
    _, batch = rollout_stream(jax.random.key(1), trainer._wrapped, trainer.env_params,
                              lambda k, o: trainer.learner.act(k, state, o), carry.rollout,
                              t, trainer.learner.env_action)
    term = jax.random.uniform(jax.random.key(3), (t, b)) < 0.1
    batch = batch._replace(terminated=term)
    assert int(term.sum()) > 0 and not bool(batch.truncated.any())
    key = jax.random.key(2)
    new, _ = jax.jit(trainer.learner.update)(state, batch, key, hp)

    def seq(x: Any) -> Any:  # [T, B, ...] -> [T / W x B, W, ...]: unroll-major, then env
        x = x.reshape((t // w, w, b) + x.shape[2:])
        return jnp.swapaxes(x, 1, 2).reshape((t // w * b, w) + x.shape[3:])

    size, d = batch.obs.shape[-1], batch.action.shape[-1]
    data = types.Transition(
        observation=seq(batch.obs), action=seq(jnp.tanh(batch.action)),
        reward=seq(batch.reward), discount=seq(1.0 - term.astype(jnp.float32)),
        next_observation=seq(batch.final_obs),
        extras={"state_extras": {"truncation": seq(batch.truncated.astype(jnp.float32))},
                "policy_extras": {"raw_action": seq(batch.action),
                                  "log_prob": seq(batch.log_prob),
                                  "distribution_params": jnp.zeros((t // w * b, w, 2 * d))}})
    stats = running_statistics.update(
        running_statistics.init_state(specs.Array((size,), jnp.dtype("float32"))),
        data.observation)
    np.testing.assert_allclose(new.obs_stats.mean, stats.mean, atol=1e-5)
    np.testing.assert_allclose(jnp.sqrt(new.obs_stats.var + 1e-8), stats.std, rtol=1e-5)
    network = brax_networks.make_ppo_networks(
        size, d, preprocess_observations_fn=running_statistics.normalize)

    def loss(p: Any, mb: Any) -> Any:
        return losses.compute_ppo_loss(
            p, stats, mb, jax.random.key(9), network, entropy_cost=0.0,
            discounting=hp.gamma, reward_scaling=hp.reward_scale,
            gae_lambda=hp.gae_lambda, clipping_epsilon=hp.clip_eps,
            normalize_advantage=True)[0]

    opt = optax.adam(hp.learning_rate)
    params = _brax_params(state.params)
    opt_state = opt.init(params)
    # the update's shuffles: its key less the squashed policy's noise key, split first
    perms = permutations(jax.random.split(key)[0], epochs, t // w * b)
    step = jax.jit(lambda p, s, mb: opt.update(jax.grad(loss)(p, mb), s))
    for e in range(epochs):
        shuffled = jax.tree.map(
            lambda x, order=perms[e]: x[order].reshape((mbs, -1) + x.shape[1:]), data)
        for m in range(mbs):
            updates, opt_state = step(params, opt_state,
                                      jax.tree.map(lambda x, i=m: x[i], shuffled))
            params = optax.apply_updates(params, updates)
    start = ravel_pytree(_brax_params(state.params))[0]
    got = ravel_pytree(_brax_params(new.params))[0]
    want = ravel_pytree(params)[0]
    moved = float(jnp.max(jnp.abs(want - start)))
    assert moved > 3 * hp.learning_rate  # (each of Adam's 4 steps moves a weight by ~lr)
    # one step of a weight the other way would be 2 lr off; rounding is about 1e-6
    np.testing.assert_allclose(got, want, rtol=0, atol=0.03 * hp.learning_rate)
