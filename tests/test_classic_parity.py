"""Pendulum, MountainCar (continuous and discrete) and Acrobot against gymnasium, step by step.

Each parity run plays many episodes side by side in lockstep: one vmapped, jitted pgjax step
for all of them per time step (compiled once per environment and options) against one
gymnasium environment per episode. Before every step the reference's state is set to ours,
so both start each step from identical states and only one step's arithmetic is compared.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import gymnasium
import jax
import numpy as np
import pytest

import pgjax
from pgjax.envs.wrappers import TimeLimitState

OBS_ATOL = 1e-5
# Gymnasium computes the Pendulum and MountainCarContinuous rewards in float64 and rounds
# once; we round after each float32 operation, so the two may differ by a float32 ulp or
# two (at most 1.6e-7 relative was seen). 3e-7 is 2.5 ulps; these rewards involve no
# cancellation (a sum of squares, 100 minus a square), so a relative bound holds near 0.
# The other rewards (-1 and 0) must be equal exactly.
REWARD_RTOL = {"Pendulum-v1": 3e-7, "MountainCarContinuous-v0": 3e-7}

Options = tuple[tuple[str, float], ...]


class Case(NamedTuple):
    """How to drive one environment: random actions (continuous ones partly outside the
    action space, to test the clipping) and an energy-pumping policy, which reaches the
    speed bound (Pendulum) and the goals (the cars, Acrobot) that random play rarely does."""

    random_actions: Callable[[np.random.Generator, int], np.ndarray]  # (rng, B) -> [B, ...]
    pump_actions: Callable[[np.ndarray], np.ndarray]  # states [B, d] -> actions [B, ...]
    can_terminate: bool


def _uniform_actions(bound: float) -> Callable[[np.random.Generator, int], np.ndarray]:
    return lambda rng, n: rng.uniform(-bound, bound, (n, 1)).astype(np.float32)


def _discrete_actions(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.integers(3, size=n).astype(np.int32)


def _push(index: int, size: float) -> Callable[[np.ndarray], np.ndarray]:
    """Continuous: push with ``size`` in the direction of the speed ``s[:, index]``."""
    return lambda s: np.where(s[:, index] >= 0, size, -size).astype(np.float32)[:, None]


def _pump(index: int) -> Callable[[np.ndarray], np.ndarray]:
    """Discrete: action 2 (push right) when ``s[:, index] >= 0``, else 0 (push left)."""
    return lambda s: np.where(s[:, index] >= 0, 2, 0).astype(np.int32)


CASES = {
    "Pendulum-v1": Case(_uniform_actions(3.0), _push(1, 3.0), False),
    "MountainCarContinuous-v0": Case(_uniform_actions(3.0), _push(1, 1.5), True),
    "MountainCar-v0": Case(_discrete_actions, _pump(1), True),
    "Acrobot-v1": Case(_discrete_actions, _pump(3), True),
}


class Compiled(NamedTuple):
    step: Callable[..., Any]  # (t, inner [B, d], count [B], action [B, ...]) -> (state, ts)
    reset: Callable[[jax.Array], Any]  # keys [N] -> batched (state, ts)


@functools.cache
def _compiled(name: str, options: Options = ()) -> Compiled:
    """The environment's batched step and reset, jitted once per process and shared."""
    env, params = pgjax.make(name, **dict(options))

    def step(t: jax.Array, inner: jax.Array, count: jax.Array, action: jax.Array) -> Any:
        keys = jax.random.split(jax.random.key(t), inner.shape[0])
        one = jax.vmap(lambda k, s, a: env.step(k, s, a, params))
        return one(keys, TimeLimitState(inner, count), action)

    return Compiled(jax.jit(step), jax.jit(jax.vmap(lambda k: env.reset(k, params))))


class Run(NamedTuple):
    """What a parity run compared: counts, worst differences, and our observations
    ``obs [N, o]`` and ``terminated [N]`` of all ``N`` steps."""

    steps: int
    episodes: int
    terminations: int
    truncations: int
    obs_err: float
    reward_rel_err: float
    obs: np.ndarray
    terminated: np.ndarray


def _run_parity(
    name: str,
    options: Options = (),
    ref_attrs: dict[str, float] | None = None,
    min_steps: int = 10_000,
    min_episodes: int = 100,
    num_slots: int = 40,
    max_time_steps: int = 5000,
    require_termination: bool = True,
) -> Run:
    """Step ours and gymnasium's side by side until at least ``min_steps`` steps,
    ``min_episodes`` finished episodes, one truncation and (where the task can end) one
    termination (if ``require_termination``) were compared; assert that every step matches.

    Half the slots act at random, half pump energy (with a random action one time in five).
    Episodes start from gymnasium's seeded reset (our state is its state in float32).
    ``options`` go to ``pgjax.make``; ``ref_attrs`` are set on the unwrapped reference.
    """
    case, fn = CASES[name], _compiled(name, options)
    refs = [gymnasium.make(name) for _ in range(num_slots)]
    bases = [ref.unwrapped for ref in refs]
    for base in bases:
        for attr, value in (ref_attrs or {}).items():
            setattr(base, attr, value)
    rng = np.random.default_rng(0)
    pumping = np.arange(num_slots) % 2 == 1
    seeds = iter(range(10**6))

    def start(i: int) -> np.ndarray:
        """A new episode in slot ``i``: gymnasium's reset; returns our float32 state."""
        refs[i].reset(seed=next(seeds))
        return np.asarray(bases[i].state, np.float32)

    inner = np.stack([start(i) for i in range(num_slots)])
    count = np.zeros(num_slots, np.int32)
    rtol = REWARD_RTOL.get(name, 0.0)
    episodes, terminations, truncations = 0, 0, 0
    obs_err, reward_err = 0.0, 0.0
    seen_obs, seen_term = [], []
    for t in range(max_time_steps):
        if (len(seen_obs) * num_slots >= min_steps and episodes >= min_episodes
                and truncations > 0
                and (terminations > 0 or not (case.can_terminate and require_termination))):
            break
        actions = case.random_actions(rng, num_slots)
        use_pump = pumping & (rng.random(num_slots) >= 0.2)
        use_pump = use_pump.reshape((-1,) + (1,) * (actions.ndim - 1))
        actions = np.where(use_pump, case.pump_actions(inner), actions)
        for i in range(num_slots):
            bases[i].state = inner[i].astype(np.float64)  # identical start of this step
        ours, ts = fn.step(t, inner, count, actions)
        got = [ref.step(a if a.ndim else int(a)) for ref, a in zip(refs, actions, strict=True)]
        obs, ref_obs = np.asarray(ts.obs), np.stack([g[0] for g in got])
        reward, ref_reward = np.asarray(ts.reward), np.array([g[1] for g in got], np.float32)
        term, trunc = np.asarray(ts.terminated), np.asarray(ts.truncated)
        ref_term, ref_trunc = np.array([g[2] for g in got]), np.array([g[3] for g in got])
        where = f"{name} {dict(options)} time step {t}"
        np.testing.assert_allclose(obs, ref_obs, rtol=0, atol=OBS_ATOL, err_msg=where)
        np.testing.assert_allclose(reward, ref_reward, rtol=rtol, atol=0, err_msg=where)
        assert np.array_equal(term, ref_term), where
        # gymnasium's TimeLimit sets both flags when the last allowed step terminates; pgjax
        # reports that step as terminated only (the flags are never both true)
        assert np.array_equal(trunc, ref_trunc & ~ref_term), where
        obs_err = max(obs_err, float(np.abs(obs - ref_obs).max()))
        rel = np.abs(reward - ref_reward) / np.maximum(np.abs(ref_reward), 1e-30)
        reward_err = max(reward_err, float(rel.max()))
        seen_obs.append(obs)
        seen_term.append(term)
        inner, count = np.array(ours.inner), np.array(ours.step_count)
        terminations += int(term.sum())
        truncations += int(trunc.sum())
        for i in np.flatnonzero(term | trunc):
            episodes += 1
            inner[i], count[i] = start(i), 0
    else:
        raise AssertionError(f"{name}: no truncation or termination in {max_time_steps} steps")
    return Run(len(seen_obs) * num_slots, episodes, terminations, truncations, obs_err,
               reward_err, np.concatenate(seen_obs), np.concatenate(seen_term))


@pytest.mark.parametrize("name", sorted(CASES))
def test_matches_gymnasium_step_by_step(name: str) -> None:
    run = _run_parity(name)
    summary = run._replace(obs=run.obs.shape, terminated=run.terminated.shape)
    assert run.steps >= 10_000 and run.episodes >= 100, summary
    assert run.truncations > 0 and (run.terminations > 0) == CASES[name].can_terminate, summary
    assert run.obs_err <= OBS_ATOL, summary
    if name == "Pendulum-v1":  # the speed clip was hit, both ways
        assert run.obs[:, 2].min() == -8.0 and run.obs[:, 2].max() == 8.0
    if name.startswith("MountainCar"):  # the left wall was hit
        assert run.obs[:, 0].min() == np.float32(-1.2)


def _hits_speed_bounds(bounds: dict[int, float]) -> Callable[[Run], bool]:
    """Both clips of each ``obs[:, index]`` at ``+-bound`` were hit."""
    return lambda run: all(
        run.obs[:, i].min() == -np.float32(b) and run.obs[:, i].max() == np.float32(b)
        for i, b in bounds.items()
    )


def _goal_needs_speed(goal: float, speed: float) -> Callable[[Run], bool]:
    """The car was at the goal, too slow, without terminating, and terminated elsewhere."""
    def check(run: Run) -> bool:
        slow = (run.obs[:, 0] >= goal) & (run.obs[:, 1] < speed)
        return bool(np.any(slow & ~run.terminated) and np.any(run.terminated))
    return check


# Settings changed on both sides (gymnasium reads them from attributes), to reach branches
# that play at the default settings rarely does: the speed clipping and a goal velocity.
# Acrobot's default speed bounds are also where its step is ill-conditioned (see
# pgjax.envs.classic), so its clipping is tested where float32 still matches float64.
OPTION_CASES = {
    "Acrobot-v1 speed bounds": (
        {"max_vel_1": 2.0, "max_vel_2": 4.0}, {"MAX_VEL_1": 2.0, "MAX_VEL_2": 4.0},
        _hits_speed_bounds({4: 2.0, 5: 4.0})),
    "MountainCar-v0 speed bound": (
        {"max_speed": 0.04}, {"max_speed": 0.04}, _hits_speed_bounds({1: 0.04})),
    "MountainCarContinuous-v0 speed bound": (
        {"max_speed": 0.04}, {"max_speed": 0.04}, _hits_speed_bounds({1: 0.04})),
    "MountainCar-v0 goal velocity": (
        {"goal_velocity": 0.03}, {"goal_velocity": 0.03}, _goal_needs_speed(0.5, 0.03)),
    "MountainCarContinuous-v0 goal velocity": (
        {"goal_velocity": 0.03}, {"goal_velocity": 0.03}, _goal_needs_speed(0.45, 0.03)),
    "Pendulum-v1 gravity": ({"gravity": 9.81}, {"g": 9.81}, lambda run: True),
}


@pytest.mark.parametrize("case", sorted(OPTION_CASES))
def test_changed_settings_match_gymnasium(case: str) -> None:
    options, ref_attrs, covered = OPTION_CASES[case]
    run = _run_parity(case.split()[0], tuple(sorted(options.items())), ref_attrs,
                      min_steps=2000, min_episodes=4, num_slots=8, require_termination=False)
    assert run.obs_err <= OBS_ATOL
    assert covered(run), case


class ResetSpec(NamedTuple):
    """The reset distribution: each state component uniform on ``[low, high]``."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    obs_fn: Callable[[np.ndarray], np.ndarray]  # states [N, d] -> observations [N, o]


def _angles_obs(s: np.ndarray, num_angles: int) -> np.ndarray:
    trig = [f(s[:, j]) for j in range(num_angles) for f in (np.cos, np.sin)]
    return np.stack([*trig, *s[:, num_angles:].T], axis=1)


RESETS = {
    "Pendulum-v1": ResetSpec((-np.pi, -1.0), (np.pi, 1.0), lambda s: _angles_obs(s, 1)),
    "MountainCarContinuous-v0": ResetSpec((-0.6, 0.0), (-0.4, 0.0), lambda s: s),
    "MountainCar-v0": ResetSpec((-0.6, 0.0), (-0.4, 0.0), lambda s: s),
    "Acrobot-v1": ResetSpec((-0.1,) * 4, (0.1,) * 4, lambda s: _angles_obs(s, 2)),
}


@pytest.mark.parametrize("name", sorted(RESETS))
def test_reset_distribution(name: str) -> None:
    spec, n = RESETS[name], 4000
    low, high = np.array(spec.low, np.float32), np.array(spec.high, np.float32)
    state, ts = _compiled(name).reset(jax.random.split(jax.random.key(1), n))
    s, obs = np.asarray(state.inner), np.asarray(ts.obs)
    assert s.dtype == np.float32 and np.all(np.asarray(state.step_count) == 0)
    assert np.all(s >= low) and np.all(s <= high)
    np.testing.assert_allclose(obs, spec.obs_fn(s.astype(np.float64)), rtol=0, atol=1e-6)
    assert not np.any(ts.terminated) and not np.any(ts.truncated) and not np.any(ts.reward)
    random = high > low
    assert np.all(s[:, ~random] == low[~random])
    # uniform on [low, high]: std sigma = (high - low) / sqrt(12); the sample mean has
    # standard error sigma / sqrt(n) and the sample std sigma * sqrt(0.2 / n) (kurtosis
    # 1.8); allow 4 standard errors each (fixed seed, so the test is deterministic)
    width = (high - low)[random]
    sigma = width / np.sqrt(12)
    mean, std = s[:, random].mean(0), s[:, random].std(0)
    assert np.all(np.abs(mean - (low + high)[random] / 2) < 4 * sigma / np.sqrt(n))
    assert np.all(np.abs(std / sigma - 1) < 4 * np.sqrt(0.2 / n))
    # the whole box is used: P(no draw in the first or last 1%) = 0.99 ** 4000 ~ 4e-18
    assert np.all(s[:, random].min(0) < low[random] + 0.01 * width)
    assert np.all(s[:, random].max(0) > high[random] - 0.01 * width)
    # gymnasium draws from the same box: its seeded resets lie in it and reach its ends
    ref = gymnasium.make(name)
    ref_states = []
    for seed in range(300):
        ref.reset(seed=seed)
        ref_states.append(np.asarray(ref.unwrapped.state, np.float64))
    r = np.array(ref_states)
    assert np.all(r >= low - 1e-7) and np.all(r <= high + 1e-7)  # float32 rounding of -0.4
    assert np.all(r[:, random].min(0) < low[random] + 0.05 * width)
    assert np.all(r[:, random].max(0) > high[random] - 0.05 * width)
