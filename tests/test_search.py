"""Gradient-free search: the Searcher shape in the trainer, random search, OpenAI-ES, FDSA
and SPSA against hand examples and the exact gradient, sweeps and bad input."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pgjax
from pgjax.nets import Network
from pgjax.rollout import RolloutCarry, rollout_episodes, rollout_returns, training_env
from pgjax.search import (
    ars_step,
    centered_ranks,
    es_gradient,
    fdsa_candidates,
    fdsa_gradient,
    search_algo,
    spsa_gradient,
)
from pgjax.search.learner import (
    ObsFilter,
    candidate_returns,
    init_filter,
    merge_filter,
    worst_for_nan,
)

# its module-scoped fixtures are made once: every test here on one xdist worker
pytestmark = pytest.mark.xdist_group("search")

# -- random search ------------------------------------------------------------------------


def test_ars_update_on_a_hand_example() -> None:
    # 4 antithetic pairs, b = 2: max(r+, r-) = [3, 5, 4, 2] keeps directions 1 and 2.
    noise = jnp.asarray([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [2.0, -1.0]])
    f_plus = jnp.asarray([1.0, 5.0, 2.0, 0.0])
    f_minus = jnp.asarray([3.0, 1.0, 4.0, 2.0])
    mean = jnp.asarray([0.5, -0.5])
    out = ars_step(mean, noise, f_plus, f_minus, jnp.asarray(0.1), top=2, scale_by_std=True)
    assert out.top.tolist() == [1, 2]
    # the returns used are 5, 1 (direction 1) and 2, 4 (direction 2): mean 3, std sqrt(2.5)
    sigma = np.sqrt(((5 - 3) ** 2 + (1 - 3) ** 2 + (2 - 3) ** 2 + (4 - 3) ** 2) / 4)
    assert float(out.sigma) == pytest.approx(sigma, rel=1e-6)
    # (5 - 1) [0, 1] + (2 - 4) [1, 1] = [-2, 2], times alpha / (b sigma_R)
    expected = np.asarray([0.5, -0.5]) + 0.1 / (2 * sigma) * np.asarray([-2.0, 2.0])
    np.testing.assert_allclose(out.mean, expected, rtol=1e-6)
    # BRS: every direction, step alpha / N, no sigma_R
    brs = ars_step(mean, noise, f_plus, f_minus, jnp.asarray(0.1), top=4, scale_by_std=False)
    direction = (-2.0 * noise[0] + 4.0 * noise[1] - 2.0 * noise[2] - 2.0 * noise[3])
    np.testing.assert_allclose(brs.mean, mean + 0.1 / 4 * direction, rtol=1e-6)


def test_ars_leaves_the_policy_when_every_return_is_equal() -> None:
    noise = jnp.ones((3, 2))
    out = ars_step(jnp.zeros(2), noise, jnp.full(3, 500.0), jnp.full(3, 500.0),
                   jnp.asarray(0.1), top=3, scale_by_std=True)
    assert np.all(np.asarray(out.mean) == 0.0)


def _policy_act(obs: jax.Array) -> jax.Array:
    return (obs[:, 2] + 0.3 * obs[:, 3] > 0).astype(jnp.int32)


def test_rollout_statistics_equal_numpy_over_the_states_seen() -> None:
    env, params = pgjax.make("CartPole-v1")
    num_envs, num_steps = 6, 64
    key = jax.random.key(3)
    k_reset, k_run = jax.random.split(key)

    def act(k: jax.Array, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        return _policy_act(obs), jnp.zeros(obs.shape[0])

    def reset(e: Any) -> RolloutCarry:
        s, ts = jax.vmap(e.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs),
                                                      params)
        return RolloutCarry(s, ts.obs)

    res = rollout_returns(k_run, env, params, act, reset(env), num_steps)
    wrapped = training_env(env, episode_mode=True)
    _, batch = rollout_episodes(k_run, wrapped, params, act, reset(wrapped), num_steps)
    seen = np.asarray(batch.obs)[np.asarray(batch.valid)]
    assert int(res.obs_count) == len(seen)
    np.testing.assert_allclose(res.returns, np.sum(np.where(batch.valid, batch.reward, 0), 0))
    np.testing.assert_allclose(res.obs_mean, seen.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(res.obs_var, seen.var(0), rtol=1e-4, atol=1e-6)
    # V2's running statistics, merged once per iteration, are those of every state seen
    rng = np.random.default_rng(0)
    parts = [rng.normal(2.0, 3.0, size=(n, 4)) for n in (5, 40, 1, 17)]
    f: ObsFilter = init_filter((4,))
    for part in parts:
        f = merge_filter(f, jnp.asarray(float(len(part))), jnp.asarray(part.mean(0)),
                         jnp.asarray(part.var(0)))
    every = np.concatenate(parts)
    assert float(f.num_seen) == len(every)
    np.testing.assert_allclose(f.mean, every.mean(0), rtol=1e-5)
    np.testing.assert_allclose(f.var, every.var(0), rtol=1e-5)


@pytest.fixture(scope="module")
def v2t_cartpole() -> pgjax.Result:
    return pgjax.train("CartPole-v1", "ars_v2t", seed=0, num_generations=20,
                       center_episodes=2)


def test_ars_v2t_solves_cartpole_with_a_linear_policy(v2t_cartpole: pgjax.Result) -> None:
    r = v2t_cartpole
    assert r.trainer.loop.population.num_candidates == 16
    assert np.all(r.eval_returns == 500.0)  # greedy
    state = r.state.obs_filter
    assert float(state.num_seen) == r.metrics["env_steps"][-1]  # every state seen, once
    # live steps never exceed the simulated ones, which the early stop keeps below B x T
    assert np.all(np.diff(r.metrics["env_steps"], prepend=0) <= r.metrics["simulated_steps"])
    assert r.metrics["simulated_steps"][0] < 16 * 500


def test_ars_v2t_improves_pendulum_far_above_a_random_policy() -> None:
    # the per-environment defaults (an MLP, common random numbers, 250 generations)
    # Runs differ a lot (some swing up to about -180 within the budget, others hold near
    # -850, the best a linear policy reaches here), so the test takes three seeds' median.
    r = pgjax.train("Pendulum-v1", "ars_v2t", seed=0, num_seeds=3, eval_episodes=10)
    assert r.config["policy"] == "mlp" and r.config["num_generations"] == 250
    per_seed = r.eval_returns.mean(axis=1)
    assert float(np.median(per_seed)) > -950.0, per_seed  # a random policy: about -1,200


# -- OpenAI-ES ----------------------------------------------------------------------------


def test_centered_ranks_and_the_es_gradient_on_a_hand_example() -> None:
    fitness = jnp.asarray([3.0, 1.0, 2.0, 10.0])
    np.testing.assert_allclose(centered_ranks(fitness), [1 / 6, -1 / 2, -1 / 6, 1 / 2],
                               atol=1e-7)
    noise = jnp.asarray([[1.0, 0.0], [0.0, 1.0]])
    # u+ = [1/6, -1/2], u- = [-1/6, 1/2]: g = ([1/3] e1 + [-1] e2) / 4
    np.testing.assert_allclose(es_gradient(noise, fitness), [1 / 12, -1 / 4], atol=1e-7)


def test_antithetic_candidates_are_mirror_images() -> None:
    trainer, hparams = pgjax.make_trainer("CartPole-v1", "openai_es", policy="mlp",
                                          population_size=8)
    state = jax.jit(trainer.learner.init)(jax.random.key(0), hparams)
    cands = np.asarray(state.candidates)
    mean = np.asarray(state.search.mean)
    offsets = cands - mean
    np.testing.assert_allclose(offsets[:4], -offsets[4:], atol=1e-6)
    np.testing.assert_allclose(offsets[:4], 0.1 * np.asarray(state.search.noise), atol=1e-6)
    assert cands.shape == (8, mean.shape[0]) and np.all(np.abs(offsets[:4]) > 0)


# -- finite differences against the exact gradient ---------------------------------------


@pytest.fixture(scope="module")
def corridor() -> dict[str, Any]:
    trainer, _ = pgjax.make_trainer("ShortCorridor-v0", "spsa", sample_actions=True,
                                    max_steps=1000)
    env, params = trainer.env, trainer.env_params
    from pgjax.search.learner import flat_params, search_policy

    policy = search_policy(env.spec, pgjax.get_algo("spsa").config)
    flat = flat_params(policy, jnp.zeros((1, 1)))
    objective = pgjax.exact.make_objective(env, params, policy)
    exact = np.asarray(jax.grad(lambda x: objective(flat.unravel(x)))(jnp.zeros(2)))
    assert trainer.loop.population.num_candidates == 8
    return {"env": env, "params": params, "policy": policy, "flat": flat,
            "J": lambda x: objective(flat.unravel(x)), "exact": exact}


def test_the_exact_gradient_of_the_corridor_at_zero(corridor: dict[str, Any]) -> None:
    np.testing.assert_allclose(corridor["exact"], [2.0, -2.0], atol=1e-4)


def test_fdsa_and_spsa_on_the_exact_objective(corridor: dict[str, Any]) -> None:
    J, exact = jax.vmap(corridor["J"]), corridor["exact"]
    theta = jnp.zeros(2)
    for central, c in ((True, 0.01), (False, 1e-3)):
        cands = fdsa_candidates(theta, jnp.asarray(c), central)
        g = fdsa_gradient(J(cands), jnp.asarray(c), central)
        # no noise: only the O(c^2) (central) or O(c) (forward) truncation error
        np.testing.assert_allclose(g, exact, atol=1e-3 if central else 2e-2)
    q, c = 4000, 0.05
    delta = jax.random.rademacher(jax.random.key(0), (q, 2), jnp.float32)
    est = np.asarray(spsa_gradient(delta, J(theta + c * delta), J(theta - c * delta),
                                   jnp.asarray(c)))
    se = est.std(0, ddof=1) / np.sqrt(q)  # about |dJ/d theta_other| / sqrt(q) = 2 / sqrt(q)
    assert np.all(np.abs(est.mean(0) - exact) < 4 * se)
    assert np.all(se > 0.01)  # SPSA's cross terms make each estimate noisy


def test_fdsa_and_spsa_on_monte_carlo_returns(corridor: dict[str, Any]) -> None:
    exact, theta = corridor["exact"], jnp.zeros(2)
    reps, episodes, c = 24, 500, 0.2
    env, params, policy = corridor["env"], corridor["params"], corridor["policy"]
    # sampled actions, common random numbers across the candidates of one estimate
    mc = jax.jit(lambda cands, k: candidate_returns(k, env, params, policy, cands, episodes,
                                                    1000).mean(axis=1))
    cands = fdsa_candidates(theta, jnp.asarray(c), True)
    fd = np.stack([np.asarray(fdsa_gradient(mc(cands, jax.random.key(i)), jnp.asarray(c),
                                            True)) for i in range(reps)])
    se = fd.std(0, ddof=1) / np.sqrt(reps)
    assert np.all(np.abs(fd.mean(0) - exact) < 4 * se), (fd.mean(0), se)
    # informative: one estimate's std is about 1.2 here, so the 4-SE band (about +-1)
    # excludes 0 and the wrong sign
    assert np.all(se < 0.35) and np.all(np.abs(fd.mean(0)) > 4 * se), se
    reps = 96  # SPSA's estimate also carries the other coordinate's slope
    delta = jax.random.rademacher(jax.random.key(99), (reps, 2), jnp.float32)
    sp = []
    for i in range(reps):
        d = delta[i]
        f = mc(jnp.stack([theta + c * d, theta - c * d]), jax.random.key(1000 + i))
        sp.append(np.asarray(spsa_gradient(d[None], f[:1], f[1:], jnp.asarray(c)))[0])
    sp_arr = np.stack(sp)
    se = sp_arr.std(0, ddof=1) / np.sqrt(reps)
    assert np.all(np.abs(sp_arr.mean(0) - exact) < 4 * se), (sp_arr.mean(0), se)
    assert np.all(se < 0.35) and np.all(np.abs(sp_arr.mean(0)) > 4 * se), se


# -- the trainer: sweeps, chunks, common random numbers ----------------------------------


def test_a_sweep_of_noise_scales_and_seeds_equals_the_separate_runs() -> None:
    scales = [0.01, 0.03, 0.1]
    swept = pgjax.train("CartPole-v1", "ars_v1", seed=5, num_seeds=2,
                        sweep={"noise_std": scales}, num_generations=4, eval_episodes=2)
    assert swept.metrics["fitness_mean"].shape == (6, 4)
    for i, scale in enumerate(scales):
        for s in range(2):
            one = pgjax.train("CartPole-v1", "ars_v1", seed=5 + s, noise_std=scale,
                              num_generations=4, eval_episodes=2)
            run = 2 * i + s
            for name in ("fitness_mean", "fitness_max", "env_steps", "step_norm"):
                np.testing.assert_allclose(swept.metrics[name][run], one.metrics[name],
                                           rtol=1e-5, atol=1e-6, err_msg=name)
            np.testing.assert_allclose(swept.state.search.mean[run], one.state.search.mean,
                                       rtol=1e-5, atol=1e-6)


def test_common_random_numbers_give_equal_candidates_equal_returns() -> None:
    # identical candidates on the stochastic corridor with sampled actions
    trainer, hp = pgjax.make_trainer("ShortCorridor-v0", "spsa", sample_actions=True,
                                     max_steps=200, common_random_numbers=True,
                                     episodes_per_candidate=4, num_generations=1)
    pop = trainer.loop.population
    assert pop is not None and pop.common_random_numbers
    carry = trainer.init(jax.random.key(0), hp)
    same = carry.learner_state._replace(
        candidates=jnp.zeros_like(carry.learner_state.candidates))
    captured = {}

    def update(state: Any, batch: Any, key: Any, hparams: Any) -> Any:
        captured["returns"] = batch.returns
        return state, {}

    for crn in (True, False):
        t2, _ = pgjax.make_trainer("ShortCorridor-v0", "spsa", sample_actions=True,
                                   max_steps=200, common_random_numbers=crn,
                                   episodes_per_candidate=4, num_generations=1)
        t2.learner = t2.learner._replace(update=update)
        t2.iterate(carry._replace(learner_state=same), hp)
        returns = np.asarray(captured["returns"]).reshape(-1, 4)  # [candidates, episodes]
        if crn:
            np.testing.assert_array_equal(returns, np.broadcast_to(returns[0], returns.shape))
        else:
            assert not np.array_equal(returns[0], returns[1])


def test_chunked_progress_equals_one_call(v2t_cartpole: pgjax.Result) -> None:
    seen: list[int] = []
    r = pgjax.train("CartPole-v1", "ars_v2t", seed=0, num_generations=20, center_episodes=2,
                    callback=lambda p: seen.append(p.iteration), num_chunks=4)
    assert seen == [0, 5, 10, 15, 20]
    np.testing.assert_allclose(r.metrics["center_return"], v2t_cartpole.metrics["center_return"])
    np.testing.assert_array_equal(r.state.search.mean, v2t_cartpole.state.search.mean)


def test_a_nan_fitness_counts_as_the_worst() -> None:
    fitness = jnp.asarray([3.0, jnp.nan, -2.0, 5.0])
    np.testing.assert_array_equal(worst_for_nan(fitness), [3.0, -2.0, -2.0, 5.0])
    np.testing.assert_array_equal(worst_for_nan(jnp.full(2, jnp.nan)), [0.0, 0.0])
    assert float(centered_ranks(worst_for_nan(fitness))[1]) < 0  # ranked low, not best


def test_search_algo_copies_keep_their_name_and_environment_defaults() -> None:
    spec = search_algo("ars_v2t", top_directions=2)
    trainer, _ = pgjax.make_trainer("Pendulum-v1", spec)
    assert trainer.settings["episodes_per_candidate"] == 8  # Pendulum's ars_v2t defaults
    assert trainer.settings["top_directions"] == 8  # the environment's default wins
    r = pgjax.train("CartPole-v1", spec, num_generations=1, eval_episodes=1)
    assert r.config["algo"] == "ars_v2t" and r.config["top_directions"] == 2
    with pytest.raises(ValueError, match="did you mean 'top_directions'"):
        search_algo("ars_v2t", top_direction=3)
    with pytest.raises(ValueError, match="step_size is not static settings|step_size is not"):
        search_algo("ars_v2t", step_size=0.1)


def test_a_custom_network_and_the_exported_policy() -> None:
    # any Network works: here a bias-only policy (two logits, state ignored)
    def init(key: jax.Array, obs: jax.Array) -> dict[str, jax.Array]:
        return {"b": jnp.zeros(2)}

    def apply(p: dict[str, jax.Array], obs: jax.Array) -> pgjax.Categorical:
        return pgjax.Categorical(jnp.broadcast_to(p["b"], obs.shape[:-1] + (2,)))

    spec = search_algo("ars_v1", network=Network(init, apply))
    r = pgjax.train("CartPole-v1", spec, num_generations=3, eval_episodes=2)
    assert r.state.candidates.shape == (16, 2)
    action = r.policy(np.zeros(4, np.float32))
    assert action.shape == () and int(action) in (0, 1)


# -- bad input, before anything is compiled -----------------------------------------------


def _no_params_network() -> Network:
    return Network(lambda key, obs: {},
                   lambda p, obs: pgjax.Categorical(jnp.zeros(obs.shape[:-1] + (2,))))


@pytest.mark.parametrize(("algo", "settings", "message"), [
    ("ars_v1t", {"top_directions": 10}, "top_directions=10 is not allowed: b cannot exceed "
                                         "num_directions N=8"),
    ("openai_es", {"population_size": 63}, "population_size=63 is not allowed: an "
                                           "antithetic method"),
    ("ars_v2t", {"noise_std": 0.0}, "noise_std=0.0 is not allowed"),
    ("openai_es", {"noise_std": -1.0}, "noise_std=-1.0 is not allowed"),
    ("spsa", {"perturbation": 0.0}, "perturbation=0.0 is not allowed"),
    ("ars_v1", {"num_generations": 0}, "num_generations=0 is not allowed"),
])
def test_bad_search_settings_fail_before_compiling(algo: str, settings: dict[str, Any],
                                                    message: str,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    def no_jit(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("compiled before validating")

    monkeypatch.setattr(jax, "jit", no_jit)
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        pgjax.train("CartPole-v1", algo, **settings)


def test_a_policy_without_parameters_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(jax, "jit", lambda *a, **k: (_ for _ in ()).throw(AssertionError()))
    with pytest.raises(ValueError, match="the policy has no parameters"):
        pgjax.train("CartPole-v1", search_algo("ars_v1", network=_no_params_network()))


def test_search_on_an_environment_without_a_time_limit_needs_max_steps() -> None:
    with pytest.raises(ValueError, match="max_steps=None is not allowed on ShortCorridor"):
        pgjax.make_trainer("ShortCorridor-v0", "ars_v1")
