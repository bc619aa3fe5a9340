"""Environment API: contract checks, wrappers, registry and bad input."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

import pgjax
from pgjax.envs import AutoReset, EpisodeStats
from pgjax.envs.core import Environment, make_timestep
from pgjax.envs.spaces import Box, Discrete
from pgjax.testing import EnvCheckError
from pgjax.types import TimeStep


@pytest.mark.parametrize(
    "name", [n for n in sorted(pgjax.registered_envs())
             if not n.startswith(("brax/", "gymnax/"))])
def test_check_env_passes_on_every_registered_env(name: str) -> None:
    # gymnax's environments: tests/test_gymnax.py (check_env on every one that can be made)
    # brax environments take tens of seconds each to compile: tests/test_brax.py checks
    # one per backend
    env, params = pgjax.make(name)
    pgjax.check_env(env, params, num_steps=120)


class _BothFlags(Environment):
    """A broken environment: terminated and truncated together, observation out of space."""

    name = "Broken"

    @property
    def default_params(self) -> None:
        return None

    @property
    def observation_space(self) -> Box:
        return Box(0.0, 1.0, (1,))

    @property
    def action_space(self) -> Discrete:
        return Discrete(2)

    def reset_env(self, key, params):
        return jnp.zeros(()), make_timestep(jnp.zeros((1,)), 0.0, False)

    def step_env(self, key, state, action, params):
        ts = make_timestep(jnp.full((1,), 2.0), 1.0, True, True)
        return state, ts


def test_check_env_reports_violations() -> None:
    with pytest.raises(EnvCheckError) as err:
        pgjax.check_env(_BothFlags(), None, num_steps=5)
    text = str(err.value)
    assert "terminated and truncated are both true" in text
    assert "outside" in text


def test_spaces_sample_contains_dummy() -> None:
    d = Discrete(3)
    samples = jax.vmap(d.sample)(jax.random.split(jax.random.key(0), 300))
    assert set(np.unique(np.asarray(samples))) == {0, 1, 2}
    assert bool(d.contains(jnp.int32(2))) and not bool(d.contains(jnp.int32(3)))
    assert not bool(d.contains(jnp.float32(1.0)))
    b = Box(-1.0, 1.0, (2,))
    x = b.sample(jax.random.key(1))
    assert x.shape == (2,) and bool(b.contains(x))
    assert not bool(b.contains(jnp.array([0.0, 1.5]))) and not bool(b.contains(jnp.zeros(3)))
    assert bool(b.contains(b.dummy()))
    with pytest.raises(ValueError, match="n=0"):
        Discrete(0)


def test_time_limit_truncates_never_terminates() -> None:
    env, params = pgjax.make("ShortCorridor-v0", max_steps=3)
    state, ts = env.reset(jax.random.key(0), params)
    flags = []
    for i in range(3):  # always "left" from the first state: stays put, never terminal
        state, ts = env.step(jax.random.key(i), state, jnp.int32(1), params)
        flags.append((bool(ts.terminated), bool(ts.truncated)))
    assert flags == [(False, False), (False, False), (False, True)]
    assert env.max_episode_steps == 3


def test_time_limit_real_termination_on_last_step_is_not_truncation() -> None:
    env, params = pgjax.make("ShortCorridor-v0", max_steps=3)
    state, _ = env.reset(jax.random.key(0), params)
    for i, a in enumerate([0, 1, 0]):  # right, left (reversed: moves right), right: goal
        state, ts = env.step(jax.random.key(i), state, jnp.int32(a), params)
    assert bool(ts.terminated) and not bool(ts.truncated)


def test_auto_reset_draws_fresh_states_and_keeps_final_obs() -> None:
    env, params = pgjax.make("CartPole-v1")
    auto = AutoReset(env)
    step = jax.jit(lambda k, s, a: auto.step(k, s, a, params))
    state, ts = auto.reset(jax.random.key(0), params)
    firsts, finals = [], []
    key = jax.random.key(1)
    for _ in range(400):
        key, k = jax.random.split(key)
        state, ts = step(k, state, jnp.int32(1))  # always push right: short episodes
        if bool(ts.terminated):
            finals.append(np.asarray(ts.final_obs))
            firsts.append(np.asarray(ts.obs))
            assert abs(finals[-1][2]) > params.theta_threshold or abs(finals[-1][0]) > 2.4
            assert np.all(np.abs(firsts[-1]) < params.reset_bound)
    assert len(firsts) >= 5
    assert len({tuple(f) for f in firsts}) == len(firsts), "resets must be fresh draws"


@pytest.mark.parametrize("name", ["CartPole-v1", "Gridworld-v0"])
def test_rollout_with_predrawn_resets_equals_stepping_the_wrapper(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The rollout draws the resets of all T x B steps before its loop (AutoReset.predraw);
    # with the budget at zero AutoReset draws each reset inside its step instead. Both must
    # give the same batch.
    import pgjax.envs.wrappers as wrappers
    import pgjax.rollout as ro

    env, params = pgjax.make(name, slip_prob=0.3) if name == "Gridworld-v0" else pgjax.make(name)
    wrapped = ro.training_env(env)
    n = env.action_space.n

    def act(k, obs):
        logits = jnp.zeros(obs.shape[:1] + (n,))
        return jax.random.categorical(k, logits).astype(jnp.int32), jnp.zeros(obs.shape[0])

    def run():
        carry = ro.reset_batch(jax.random.key(0), wrapped, params, 3)
        return jax.jit(
            lambda c: ro.rollout_stream(jax.random.key(1), wrapped, params, act, c, 120)
        )(carry)

    fast = run()
    monkeypatch.setattr(wrappers, "PREDRAW_BYTES", 0)
    slow = run()
    assert int(jnp.sum(fast[1].terminated | fast[1].truncated)) >= 3  # resets happened
    for a, b in zip(jax.tree.leaves(fast), jax.tree.leaves(slow), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_episode_stats_reports_only_completed_episodes() -> None:
    env, params = pgjax.make("ShortCorridor-v0")
    stats = EpisodeStats(AutoReset(env))
    state, ts = stats.reset(jax.random.key(0), params)
    assert not bool(ts.info["episode"].done)
    actions = [1, 1, 0, 1, 0, 0, 1]  # l, l, r, l (reversed: to s2), r (goal); then r, l
    dones = []
    for i, a in enumerate(actions):
        state, ts = stats.step(jax.random.key(i), state, jnp.int32(a), params)
        ep = ts.info["episode"]
        if bool(ep.done):
            dones.append((float(ep.episode_return), int(ep.episode_length)))
    # first episode: 5 steps, return -5; the second starts fresh and has not ended yet
    assert dones == [(-5.0, 5)]


def test_registry_errors_and_overrides() -> None:
    with pytest.raises(ValueError, match="unknown environment name 'CartPole-v9'.*CartPole-v1"):
        pgjax.make("CartPole-v9")
    with pytest.raises(ValueError, match=r"unknown setting\(s\) \['bogus'\]"):
        pgjax.make("Gridworld-v0", bogus=1)
    env, params = pgjax.make("Gridworld-v0", slip_prob=0.2, max_steps=7)
    assert params.slip_prob == 0.2 and env.max_episode_steps == 7
    calls = []

    def factory(**kw):
        calls.append(kw)
        return pgjax.make("CartPole-v1")

    pgjax.register("MyCartPole-v0", factory)
    env2, _ = pgjax.make("MyCartPole-v0", x=1)
    assert calls == [{"x": 1}] and env2.max_episode_steps == 500
    assert "MyCartPole-v0" in pgjax.registered_envs()


def test_action_outside_space_is_rejected_eagerly() -> None:
    env, params = pgjax.make("CartPole-v1")
    state, _ = env.reset(jax.random.key(0), params)
    with pytest.raises(ValueError, match=r"action=2 is outside the action space.*\[0, 1\]"):
        env.step(jax.random.key(1), state, jnp.int32(2), params)
    with pytest.raises(ValueError, match="outside the action space"):
        env.step(jax.random.key(1), state, 0.5, params)


def test_gridworld_map_validation_and_observations() -> None:
    with pytest.raises(ValueError, match="unknown cells"):
        pgjax.envs.Gridworld(("S.X",))
    with pytest.raises(ValueError, match="obs_mode='rgb'"):
        pgjax.envs.Gridworld(obs_mode="rgb")
    env = pgjax.envs.Gridworld(("S.G",), obs_mode="coords")
    model = env.model(env.default_params)
    np.testing.assert_allclose(np.asarray(model.obs), [[0, 0], [0, 0.5], [0, 1]])
    # moving east twice from S reaches the goal: -1 then +10
    assert float(model.rewards[1, 1]) == pytest.approx(10.0)
    assert float(model.rewards[0, 1]) == pytest.approx(-1.0)


def test_aliased_gridworld_observations_alias_grey_cells() -> None:
    env, params = pgjax.make("AliasedGridworld-v0")
    obs = np.asarray(env.model(params).obs)
    assert env.max_episode_steps == 100
    np.testing.assert_array_equal(obs[1], obs[3])
    assert len({tuple(o) for o in obs[:5]}) == 4
    np.testing.assert_array_equal(obs[0], [1, 0, 0, 1])  # N and W are walls at c0
    np.testing.assert_array_equal(obs[2], [1, 0, 0, 0])


def test_tabular_sampling_matches_model() -> None:
    """Sampled next states of a slippery gridworld follow the model's probabilities."""
    env, params = pgjax.make("Gridworld-v0", slip_prob=0.4, max_steps=None)
    model = env.model(params)
    n = 20000
    keys = jax.random.split(jax.random.key(3), n)
    state = jnp.int32(0)
    nxt, _ = jax.vmap(lambda k: env.step(k, state, jnp.int32(1), params))(keys)
    freq = np.bincount(np.asarray(nxt), minlength=env.unwrapped.num_states) / n
    p = np.asarray(model.transitions[0, 1])
    se = np.sqrt(p * (1 - p) / n)
    assert np.all(np.abs(freq - p) <= 4 * se + 1e-9)


# --- check_env: float tolerance, TimeStep types ----------------------------------------


@struct.dataclass
class MountainCarParams:
    """Gymnasium's MountainCar-v0 constants."""

    force: float = 0.001
    gravity: float = 0.0025
    max_speed: float = 0.07
    min_position: float = -1.2
    max_position: float = 0.6
    goal_position: float = 0.5
    goal_velocity: float = 0.0


def _mountain_car_next(state, action, params, grouped: bool):
    """Gymnasium's MountainCar-v0 step on ``[position, velocity]``.

    ``grouped`` only changes the order of the velocity update, ``v + (push + slope)``
    instead of ``(v + push) + slope``: equal in exact arithmetic, but float32 rounds the two
    differently in the last bit now and then.
    """
    position, velocity = state[0], state[1]
    push = (action.astype(jnp.float32) - 1.0) * params.force
    slope = jnp.cos(3.0 * position) * (-params.gravity)
    velocity = velocity + (push + slope) if grouped else velocity + push + slope
    velocity = jnp.clip(velocity, -params.max_speed, params.max_speed)
    position = jnp.clip(position + velocity, params.min_position, params.max_position)
    velocity = jnp.where((position == params.min_position) & (velocity < 0), 0.0, velocity)
    return jnp.stack([position, velocity]).astype(jnp.float32)


class MountainCar(Environment):
    """A correct MountainCar-v0 whose final_obs and obs are two computations of one value.

    XLA merges literally identical expressions (common-subexpression elimination), so the
    second computation is the same equation associated differently; that reproduces, on
    every backend and deterministically, the last-bit differences XLA can produce when it
    evaluates or fuses one expression twice. Such an environment keeps the contract.
    """

    name = "MountainCar-v0"

    @property
    def default_params(self) -> MountainCarParams:
        return MountainCarParams()

    @property
    def observation_space(self) -> Box:
        return Box((-1.2, -0.07), (0.6, 0.07), (2,))

    @property
    def action_space(self) -> Discrete:
        return Discrete(3)

    def reset_env(self, key, params):
        position = jax.random.uniform(key, (), jnp.float32, -0.6, -0.4)
        state = jnp.stack([position, jnp.zeros((), jnp.float32)])
        return state, make_timestep(state, 0.0, False)

    def step_env(self, key, state, action, params):
        obs = _mountain_car_next(state, action, params, grouped=False)
        final_obs = _mountain_car_next(state, action, params, grouped=True)
        terminated = (obs[0] >= params.goal_position) & (obs[1] >= params.goal_velocity)
        return obs, make_timestep(obs, -1.0, terminated)._replace(final_obs=final_obs)


def test_check_env_accepts_last_bit_differences_between_final_obs_and_obs() -> None:
    env = pgjax.TimeLimit(MountainCar(), 200)
    params = env.default_params
    # the two computations really differ in the last bit on ordinary steps ...
    step = jax.jit(lambda k, s, a: env.step(k, s, a, params))
    state, _ = env.reset(jax.random.key(0), params)
    num_differ = 0
    for i in range(100):
        state, ts = step(jax.random.key(i), state, jnp.int32(i % 3))
        fin, obs = np.asarray(ts.final_obs), np.asarray(ts.obs)
        assert not bool(ts.terminated | ts.truncated)
        num_differ += int(not np.array_equal(fin, obs))
        np.testing.assert_allclose(fin, obs, rtol=1e-6, atol=1e-9)
    assert num_differ > 0
    # ... and check_env accepts them (it compared with exact equality before)
    pgjax.check_env(env, params)


def test_check_env_still_rejects_real_final_obs_differences() -> None:
    class Drifting(MountainCar):
        def step_env(self, key, state, action, params):
            state, ts = super().step_env(key, state, action, params)
            return state, ts._replace(final_obs=ts.obs * 0.999)

    with pytest.raises(EnvCheckError, match="final_obs differs from obs without an episode end"):
        pgjax.check_env(Drifting(), MountainCarParams(), num_steps=20)


class _Misbehaving(Environment):
    """A correct environment that can be broken one way at a time."""

    name = "Misbehaving"

    def __init__(self, flags=jnp.bool_, reward=jnp.float32, info="dict", step_info=None):
        self.flags, self.reward, self.info, self.step_info = flags, reward, info, step_info

    @property
    def default_params(self) -> None:
        return None

    @property
    def observation_space(self) -> Box:
        return Box(0.0, 1.0, (1,))

    @property
    def action_space(self) -> Discrete:
        return Discrete(2)

    def _timestep(self, obs, reward, terminated, info):
        return TimeStep(
            obs=obs,
            reward=jnp.asarray(reward, self.reward),
            terminated=jnp.asarray(terminated, self.flags),
            truncated=jnp.asarray(False, self.flags),
            final_obs=obs,
            info=info,
        )

    def reset_env(self, key, params):
        info = {} if self.info == "dict" else self.info
        return jnp.int32(0), self._timestep(jnp.zeros((1,)), 0.0, False, info)

    def step_env(self, key, state, action, params):
        info = {} if self.info == "dict" else self.info
        if self.step_info is not None:
            info = self.step_info
        count = state + 1
        return count, self._timestep(jnp.full((1,), 0.5), 1.0, count >= 3, info)


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        (_Misbehaving(flags=jnp.int32), [
            "step: TimeStep.terminated is int32[]; it must be a bool scalar (bool[])",
            "reset: TimeStep.truncated is int32[]; it must be a bool scalar (bool[])",
        ]),
        (_Misbehaving(info=None), [
            "reset: TimeStep.info is None, a NoneType; it must be a dict",
            "step: TimeStep.info is None, a NoneType; it must be a dict",
        ]),
        (_Misbehaving(reward=jnp.int32), [
            "step: TimeStep.reward is int32[]; it must be a float32 scalar (float32[])",
        ]),
        (_Misbehaving(step_info={"hit": jnp.asarray(True)}), [
            "reset and step return different TimeStep structure",
            "a jitted step fed its own output needs the same structure, shapes and dtypes",
        ]),
    ],
    ids=["int32-flags", "info-None", "int32-reward", "info-structure"],
)
def test_check_env_rejects_wrong_timestep_types(env: Environment, expected: list[str]) -> None:
    pgjax.check_env(_Misbehaving(), None, num_steps=10)  # the unbroken version passes
    with pytest.raises(EnvCheckError) as err:
        pgjax.check_env(env, None, num_steps=10)
    for text in expected:
        assert text in str(err.value)


def test_check_env_lists_every_type_violation() -> None:
    env = _Misbehaving(flags=jnp.int32, reward=jnp.int32, info=None)
    with pytest.raises(EnvCheckError) as err:
        pgjax.check_env(env, None, num_steps=10)
    text = str(err.value)
    for field in ("terminated", "truncated", "reward", "info"):
        assert f"reset: TimeStep.{field} is" in text and f"step: TimeStep.{field} is" in text


def test_check_env_rejects_a_state_that_changes_dtype() -> None:
    class Promoting(_Misbehaving):
        def step_env(self, key, state, action, params):
            state, ts = super().step_env(key, state, action, params)
            return state.astype(jnp.float32), ts

    with pytest.raises(EnvCheckError, match=r"different state: reset int32\[\], step float32"):
        pgjax.check_env(Promoting(), None, num_steps=10)


# --- spaces validate their arguments --------------------------------------------------


@pytest.mark.parametrize("n", [2.5, True, "3", 0, -2, 3.0, None])
def test_discrete_requires_a_positive_integer(n: object) -> None:
    with pytest.raises(ValueError, match=rf"Discrete: n={n!r} .*positive integer"):
        Discrete(n)  # type: ignore[arg-type]


def test_discrete_accepts_numpy_integers_and_stays_hashable() -> None:
    d = Discrete(np.int64(3))  # type: ignore[arg-type]
    assert type(d.n) is int and d == Discrete(3) and hash(d) == hash(Discrete(3))
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.n = 4  # type: ignore[misc]


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        ((1.0, 0.0), r"low=1.0 exceeds high=0.0 .*low must be <= high elementwise"),
        (((0.0, 2.0), 1.0, (2,)), r"low=\(0.0, 2.0\) exceeds high=1.0 at index \(1,\)"),
        ((0.0, 1.0, [2]), r"shape=\[2\] .*tuple of non-negative integers"),
        ((0.0, 1.0, 2), r"shape=2 .*tuple of non-negative integers"),
        ((0.0, 1.0, (-1,)), r"shape=\(-1,\) .*tuple of non-negative integers"),
        ((0.0, 1.0, (2.0,)), r"shape=\(2.0,\) .*tuple of non-negative integers"),
        ((np.nan, 1.0), r"low=nan contains NaN"),
        ((0.0, (1.0, np.nan), (2,)), r"high=\(1.0, nan\) contains NaN"),
        (((0.0, 0.0, 0.0), 1.0, (4,)), r"low=\(0.0, 0.0, 0.0\) has shape \(3,\), which does "
                                       r"not broadcast to shape=\(4,\)"),
        ((0.0, "high", (1,)), r"high='high' is not allowed; high must be a number"),
        ((0.0, 1.0, (1,), jnp.int32), r"dtype=.* must be a floating dtype"),
    ],
    ids=["low>high", "low>high-at", "shape-list", "shape-int", "shape-negative", "shape-float",
         "low-nan", "high-nan", "no-broadcast", "high-str", "int-dtype"],
)
def test_box_validates_its_arguments(args: tuple, pattern: str) -> None:
    with pytest.raises(ValueError, match=r"Box: " + pattern):
        Box(*args)


def test_box_normalises_and_stays_hashable() -> None:
    b = Box(np.zeros(2), np.ones(2), (np.int64(2),))
    assert b.shape == (2,) and type(b.shape[0]) is int
    assert b == Box((0, 0), (1, 1), (2,)) and hash(b) == hash(Box((0, 0), (1, 1), (2,)))
    assert bool(b.contains(jnp.array([0.5, 1.0])))
    assert Box(-np.inf, np.inf, (3,)).sample(jax.random.key(0)).shape == (3,)
    with pytest.raises(dataclasses.FrozenInstanceError):
        b.low = 3.0  # type: ignore[misc]


# --- registry: option checks, env_factory, name hints ---------------------------------


class _CounterParams(NamedTuple):
    horizon: int = 5
    flip: bool = False
    scale: float = 1.0


class _Counter(Environment):
    """Counts steps; its params are a NamedTuple with an int, a bool and a float field."""

    name = "Counter-v0"

    def __init__(self, width: int = 1):
        self.width = width

    @property
    def default_params(self) -> _CounterParams:
        return _CounterParams()

    @property
    def observation_space(self) -> Box:
        return Box(0.0, np.inf, (self.width,))

    @property
    def action_space(self) -> Discrete:
        return Discrete(2)

    def reset_env(self, key, params):
        return jnp.int32(0), make_timestep(jnp.zeros((self.width,)), 0.0, False)

    def step_env(self, key, state, action, params):
        count = state + 1
        obs = jnp.full((self.width,), count * params.scale, jnp.float32)
        return count, make_timestep(obs, 1.0, jnp.logical_xor(count >= params.horizon, params.flip))


@pytest.mark.parametrize(
    ("options", "pattern"),
    [
        ({"horizon": 2.5}, r"Counter-v0: option horizon=2.5 \(float\) .*an integer .*"
                           r"fractions are refused.*default horizon=5"),
        ({"horizon": True}, r"option horizon=True \(bool\) .*an integer"),
        ({"flip": 1}, r"option flip=1 \(int\) .*a bool \(True or False\)"),
        ({"scale": "2"}, r"option scale='2' \(str\) .*a float"),
        ({"scale": np.ones(2)}, r"option scale=array\(\[1., 1.\]\) \(ndarray of floats with "
                                r"shape \(2,\)\) .*a float"),
        ({"max_steps": 0}, r"Counter-v0: max_steps=0 .*positive integer .*or None"),
        ({"max_steps": 2.5}, r"max_steps=2.5 .*positive integer"),
        ({"max_steps": "10"}, r"max_steps='10' .*positive integer"),
        ({"bogus": 1}, r"unknown setting\(s\) \['bogus'\]; allowed: flip, horizon, max_steps, "
                       r"scale, width"),
    ],
    ids=["int-fraction", "int-bool", "bool-int", "float-str", "float-shape", "max_steps-0",
         "max_steps-float", "max_steps-str", "unknown"],
)
def test_env_factory_checks_options(options: dict, pattern: str) -> None:
    factory = pgjax.envs.env_factory(_Counter, max_steps=20)
    with pytest.raises(ValueError, match=pattern):
        factory(**options)


def test_env_factory_builds_and_normalises() -> None:
    factory = pgjax.envs.env_factory(_Counter, max_steps=20, scale=3)
    env, params = factory(width=2, horizon=np.int64(4), flip=np.bool_(False))
    assert env.max_episode_steps == 20 and env.unwrapped.width == 2
    assert params.horizon == 4 and params.scale == 3.0 and type(params.scale) is float
    pgjax.check_env(env, params, num_steps=10)
    env, params = factory(max_steps=None, scale=jnp.float32(0.5))
    assert env.max_episode_steps is None and float(params.scale) == 0.5
    with pytest.raises(ValueError, match=r"env_factory\(Counter-v0\): max_steps=0"):
        pgjax.envs.env_factory(_Counter, max_steps=0)


def test_make_checks_option_types() -> None:
    with pytest.raises(ValueError, match=r"CartPole-v1: option gravity='high' \(str\) is not "
                                         r"allowed; expected a float.*default gravity=9.8"):
        pgjax.make("CartPole-v1", gravity="high")
    with pytest.raises(ValueError, match=r"q_star=4.0 .*an array of floats with shape \(3,\)"):
        pgjax.make("Bandit-v0", num_arms=3, q_star=4.0)
    with pytest.raises(ValueError, match="max_steps=-1"):
        pgjax.make("CartPole-v1", max_steps=-1)
    _, params = pgjax.make("CartPole-v1", gravity=10, tau=np.float32(0.01))
    assert params.gravity == 10.0 and isinstance(params.gravity, float)
    _, params = pgjax.make("Bandit-v0", num_arms=3, q_star=[1, 2, 3])
    assert params.q_star.dtype == jnp.float32 and params.q_star.shape == (3,)


@pytest.mark.parametrize(
    ("name", "hint"),
    [("Nope-v0", None), ("CartPol-v1", "CartPole-v1"), ("cartpole-v1", "CartPole-v1"),
     ("gridworld-V0", "Gridworld-v0"), ("LunarLander-v3", None)],
)
def test_unknown_environment_names_get_only_close_hints(name: str, hint: str | None) -> None:
    with pytest.raises(ValueError, match=f"unknown environment name {name!r}") as err:
        pgjax.make(name)
    text = str(err.value)
    if hint is None:
        assert "Did you mean" not in text
    else:
        assert text.endswith(f"Did you mean {hint!r}?")
    assert "``" not in text


def test_readme_custom_environment_snippet_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    from pgjax.envs import registry

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("## Write your own environment\n", 1)[1].split("\n## ", 1)[0]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    code = "\n".join(line for line in code.splitlines() if "pgjax.train(" not in line)
    # register into a copy of the registry, so the example does not leak into other tests
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    monkeypatch.setattr(registry, "_DESCRIPTIONS", dict(registry._DESCRIPTIONS))
    namespace: dict = {"__name__": "readme_example"}
    exec(compile(code, "README.md", "exec", dont_inherit=True), namespace)
    env, params = namespace["env"], namespace["params"]
    assert env.max_episode_steps == 200 and params.step_size == 0.2
    assert "MyEnv-v0" in pgjax.registered_envs()
