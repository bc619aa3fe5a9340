"""gymnax's environments behind pgjax's API (``gymnax/<name>``): the environment contract
on every one that can be made here, gymnax's own steps reproduced with its time limit as
pgjax's ``TimeLimit``, and gymnax's CartPole stepping like pgjax's."""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pgjax
from pgjax.envs.gymnax import GYMNAX_ENVS
from pgjax.testing import check_env

gymnax = pytest.importorskip("gymnax")

# check_env compiles each of these for tens of seconds (the larger MinAtar games) or 5 to 10
# s (misc's mazes, robots and Pong, bsuite's umbrella chain); every family keeps some in
# the default set
SLOW = {"Asterix-MinAtar", "Freeway-MinAtar", "Seaquest-MinAtar", "SpaceInvaders-MinAtar",
        "Swimmer-misc", "PointRobot-misc", "Reacher-misc", "MetaMaze-misc", "FourRooms-misc",
        "Pong-misc", "UmbrellaChain-bsuite"}


def _case(name: str) -> object:
    return pytest.param(name, marks=pytest.mark.slow) if name in SLOW else name


@pytest.mark.parametrize("name", [_case(n) for n in GYMNAX_ENVS])
def test_check_env_on_every_gymnax_environment(name: str) -> None:
    try:
        env, params = pgjax.make(f"gymnax/{name}")
    except ValueError as exc:  # MNISTBandit-bsuite downloads MNIST when made
        assert f"gymnax/{name} cannot be made here" in str(exc)
        pytest.skip(str(exc))
    check_env(env, params, num_steps=100, num_envs=2)


@pytest.mark.parametrize("name", ["CartPole-v1", "Pendulum-v1", "Breakout-MinAtar",
                                  "FrozenLake-misc", "DiscountingChain-bsuite"])
def test_steps_are_gymnax_steps_with_its_time_limit_as_truncation(name: str) -> None:
    """Random actions from the same keys, to the end of the first episode: the
    observations, rewards and ends are gymnax's own ``step`` (its ``terminated`` and
    ``truncated``, the observation before its automatic reset)."""
    env, params = pgjax.make(f"gymnax/{name}")
    raw, raw_params = gymnax.make(name)
    steps = 250

    def run(key: jax.Array) -> tuple:
        k_reset, k_run = jax.random.split(key)
        state, _ = env.reset(k_reset, params)
        _, raw_state = raw.reset_env(k_reset, raw_params)

        def body(carry: tuple, k: jax.Array) -> tuple:
            state, raw_state = carry
            k_act, k_step = jax.random.split(k)
            action = env.action_space.sample(k_act)
            # gymnax's step splits its key into (step, reset): its step_env gets the first
            k_env, _ = jax.random.split(k_step)
            state, ts = env.step(k_env, state, action, params)
            _, raw_state, reward, term, trunc, info = raw.step(k_step, raw_state, action,
                                                               raw_params)
            ours = (jnp.asarray(ts.final_obs, jnp.float32).ravel(), ts.reward, ts.terminated,
                    ts.truncated)
            theirs = (jnp.asarray(info["final_observation"], jnp.float32).ravel(),
                      jnp.asarray(reward, jnp.float32), jnp.asarray(term, bool),
                      jnp.asarray(trunc, bool))
            return (state, raw_state), (ours, theirs)

        return jax.lax.scan(body, (state, raw_state), jax.random.split(k_run, steps))[1]

    ours, theirs = jax.jit(run)(jax.random.key(3))
    ended = np.asarray(theirs[2] | theirs[3])
    last = int(np.argmax(ended)) if ended.any() else steps - 1
    upto = slice(0, last + 1)
    for a, b in zip(ours, theirs, strict=True):
        np.testing.assert_allclose(np.asarray(a)[upto], np.asarray(b)[upto], rtol=1e-6,
                                   atol=1e-6)
    if name in ("Pendulum-v1", "DiscountingChain-bsuite"):  # never terminate: a time limit
        assert bool(np.asarray(ours[3])[last]) and last + 1 == int(
            raw_params.max_steps_in_episode)


def test_gymnax_cartpole_steps_like_pgjax_cartpole() -> None:
    """From the same states and actions: the same next states, ends and rewards."""
    from gymnax.environments.classic_control.cartpole import EnvState

    ours, params = pgjax.make("CartPole-v1")
    theirs, gparams = pgjax.make("gymnax/CartPole-v1")
    inner = theirs.unwrapped
    keys = jax.random.split(jax.random.key(0), 64)
    states = jax.vmap(lambda k: ours.unwrapped.reset_env(k, params)[0])(keys)
    actions = jnp.arange(64) % 2

    def ours_step(s: jax.Array, a: jax.Array) -> tuple:
        new, ts = ours.unwrapped.step_env(jax.random.key(0), s, a, params)
        return new, ts.reward, ts.terminated

    def theirs_step(s: jax.Array, a: jax.Array) -> tuple:
        g = EnvState(x=s[0], x_dot=s[1], theta=s[2], theta_dot=s[3], time=jnp.int32(0))
        new, ts = inner.step_env(jax.random.key(0), g, a, gparams)
        return jnp.stack([new.x, new.x_dot, new.theta, new.theta_dot]), ts.reward, ts.terminated

    alive = np.ones(64, bool)
    for _ in range(20):
        a, ra, ta = jax.vmap(ours_step)(states, actions)
        b, rb, tb = jax.vmap(theirs_step)(states, actions)
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
        assert np.array_equal(np.asarray(ta), np.asarray(tb))
        # rewards agree while the episode runs (terminal step included); past its end
        # gymnax pays 0 and gymnasium 1, a step neither pgjax nor gymnasium takes
        assert np.array_equal(np.asarray(ra)[alive], np.asarray(rb)[alive])
        alive &= ~np.asarray(ta)
        states = a
    assert alive.sum() < 64  # terminal steps were compared


def test_options_limits_and_bad_names() -> None:
    env, params = pgjax.make("gymnax/CartPole-v1", max_steps=50, gravity=9.0)
    assert env.max_episode_steps == 50 and float(params.gravity) == 9.0
    with pytest.raises(ValueError, match="unknown setting.*'gravty'.*Did you mean 'gravity'"):
        pgjax.make("gymnax/CartPole-v1", gravty=9.0)
    with pytest.raises(ValueError, match="Breakout-MinAtar"):
        pgjax.make("gymnax/Breakout-Minatar")


def test_import_pgjax_and_pgjax_envs_do_not_import_gymnax() -> None:
    code = ("import sys, pgjax; from pgjax.cli import main; pgjax.registered_envs(); "
            "assert main(['envs']) == 0; "
            "assert 'gymnax' not in sys.modules, 'gymnax imported'")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True).stdout
    line = next(x for x in out.splitlines() if x.startswith("gymnax/Breakout-MinAtar "))
    assert "obs (10, 10, 4)  act Discrete(3)" in line
    assert "(spaces known once made)" in next(
        x for x in out.splitlines() if x.startswith("gymnax/MNISTBandit-bsuite "))


def test_ppo_learns_gymnax_catch() -> None:
    """bsuite's Catch through pgjax's loop: PPO catches most balls in a short run (a random
    policy's mean return is about -0.6)."""
    result = pgjax.train("gymnax/Catch-bsuite", "ppo", seed=0, num_envs=16, num_steps=32,
                         total_steps=60_000, learning_rate=1e-3, eval_episodes=50)
    assert result.eval_returns.mean() > 0.5


@pytest.mark.parametrize("name", sorted(set(GYMNAX_ENVS) - {"MNISTBandit-bsuite"}))
def test_listed_spaces_are_the_environments(name: str) -> None:
    """``pgjax envs`` lists gymnax's spaces from a table (no import of gymnax): the table
    is what making each environment gives."""
    from pgjax.envs.gymnax import listed_spec

    env, _ = pgjax.make(f"gymnax/{name}")
    listed = listed_spec(f"gymnax/{name}")
    assert listed is not None
    for mine, theirs in zip(listed, env.spec, strict=True):
        assert type(mine) is type(theirs) and mine.shape == theirs.shape
        if hasattr(mine, "n"):
            assert mine.n == theirs.n
        else:  # bounds as listed, to float32's rounding of gymnax's
            for bound in ("low", "high"):
                np.testing.assert_allclose(
                    np.broadcast_to(np.asarray(getattr(mine, bound), np.float64), mine.shape),
                    np.broadcast_to(np.asarray(getattr(theirs, bound), np.float64),
                                    theirs.shape), rtol=1e-6)


def test_minatar_states_are_drawn_from_their_frames() -> None:
    """A MinAtar state's picture is its frame: a cell where a channel is set shows that
    channel's colour (the latest set channel on top), an empty cell the background; games
    without frames cannot be drawn."""
    from matplotlib import colormaps

    from pgjax.envs.drawing import StateDrawer, can_draw

    env, params = pgjax.make("gymnax/Breakout-MinAtar")
    assert can_draw(env)
    assert not can_draw(pgjax.make("gymnax/Catch-bsuite")[0])  # a [10, 5] grid, no channels
    state, ts = env.unwrapped.reset_env(jax.random.key(0), params)
    frame = np.asarray(ts.obs)  # [10, 10, 4]
    picture = StateDrawer(env, params, 100, 100).frames([state])[0]
    assert picture.shape == (100, 100, 3)
    palette = np.asarray(colormaps["tab10"](np.arange(10)))[:, :3] * 255
    shown = 0
    for i in range(10):
        for j in range(10):
            pixel = picture[i * 10 + 5, j * 10 + 5].astype(float)
            on = np.flatnonzero(frame[i, j])
            want = palette[on[-1]] if on.size else np.full(3, 0x11)
            np.testing.assert_allclose(pixel, want, atol=3)
            shown += bool(on.size)
    assert shown >= 30  # the bricks, the paddle and the ball
