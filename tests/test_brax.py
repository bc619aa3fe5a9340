"""The brax adapter: contract checks per backend, time limits, resets, falls, compile-once,
bad input, the size table and the lazy import.

Compiling brax is the cost here (seconds per program on a CPU): the cheapest environments
are used, and the inverted pendulum's programs are built once per module and shared.
"""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pgjax
from pgjax.envs import AutoReset
from pgjax.envs.brax import BRAX_ENVS, BraxEnv, constructor_options, table_spec

pytestmark = pytest.mark.filterwarnings("ignore:Brax System:UserWarning")

LIMIT = 10  # the pendulum's time limit here: with action 0 it falls after ~20 steps
NUM_STEPS = 50


@pytest.mark.parametrize(
    ("name", "backend"),
    # the default backend on the cheapest environment; the other backends (45 to 60 s
    # each here), more bodies (80 to 95 s each) and MuJoCo's MJX on the CPU in the slow set
    [("inverted_pendulum", "generalized"),
     pytest.param("inverted_pendulum", "spring", marks=pytest.mark.slow),
     pytest.param("inverted_pendulum", "positional", marks=pytest.mark.slow),
     pytest.param("reacher", "spring", marks=pytest.mark.slow),
     pytest.param("inverted_double_pendulum", "positional", marks=pytest.mark.slow),
     pytest.param("inverted_pendulum", "mjx", marks=pytest.mark.slow)],
)
def test_check_env_passes_per_backend(name: str, backend: str) -> None:
    env, params = pgjax.make(f"brax/{name}", backend=backend)
    assert env.max_episode_steps == 1000
    pgjax.check_env(env, params, num_steps=30, num_envs=2)


class Pendulum(NamedTuple):
    env: Any
    reset: Any  # jitted env.reset(key)
    step: Any  # jitted env.step(key, state, action), no automatic reset
    run: Any  # jitted scan of NUM_STEPS AutoReset steps: run(key, actions[T, 1])
    traces: dict[str, int]


@pytest.fixture(scope="module")
def pendulum() -> Pendulum:
    env, params = pgjax.make("brax/inverted_pendulum", max_steps=LIMIT)
    auto = AutoReset(env)
    traces = {"run": 0}

    def run(key: jax.Array, actions: jax.Array) -> Any:
        traces["run"] += 1
        state, _ = env.reset(key, params)

        def body(state: Any, xs: tuple[jax.Array, jax.Array]) -> tuple[Any, Any]:
            k, a = xs
            new_state, ts = auto.step(k, state, a, params)
            return new_state, (state, ts)  # the state each step started from

        keys = jax.random.split(key, actions.shape[0])
        _, (states, tss) = jax.lax.scan(body, state, (keys, actions))
        return keys, states, tss

    return Pendulum(
        env,
        jax.jit(lambda k: env.reset(k, params)),
        jax.jit(lambda k, s, a: env.step(k, s, a, params)),
        jax.jit(run),
        traces,
    )


def _at(tree: Any, i: int) -> Any:
    return jax.tree.map(lambda x: x[i], tree)


def test_timeout_is_truncated_with_the_real_last_obs_then_a_fresh_reset(
        pendulum: Pendulum) -> None:
    keys, states, ts = pendulum.run(jax.random.key(0), jnp.zeros((NUM_STEPS, 1)))
    terminated, truncated = np.asarray(ts.terminated), np.asarray(ts.truncated)
    assert not terminated[:LIMIT].any()  # balanced long enough: the time limit comes first
    assert truncated.tolist()[:LIMIT] == [False] * (LIMIT - 1) + [True]
    t = LIMIT - 1
    # the same transition without the automatic reset reaches final_obs ...
    k_step, k_reset = AutoReset.split_key(keys[t])
    _, plain = pendulum.step(k_step, _at(states, t), jnp.zeros(1))
    assert bool(plain.truncated) and not bool(plain.terminated)
    np.testing.assert_allclose(ts.final_obs[t], plain.obs, rtol=1e-5, atol=1e-6)
    # ... and the next observation is a fresh reset drawn from the step's reset key
    _, first = pendulum.reset(k_reset)
    np.testing.assert_array_equal(ts.obs[t], first.obs)
    assert not np.allclose(ts.obs[t], ts.final_obs[t])
    assert int(_at(states, t + 1).step_count) == 0


def test_a_fall_is_terminated_not_truncated(pendulum: Pendulum) -> None:
    _, _, ts = pendulum.run(jax.random.key(1), jnp.ones((NUM_STEPS, 1)))
    terminated, truncated = np.asarray(ts.terminated), np.asarray(ts.truncated)
    assert terminated.sum() > 5 and not truncated.any()  # full push: falls in ~2 steps
    t = int(np.argmax(terminated))
    assert abs(float(ts.final_obs[t, 1])) > 0.2  # brax's fall: pole angle beyond 0.2 rad
    assert np.abs(np.asarray(ts.obs[t])).max() <= 0.01  # a fresh start, near upright
    assert ts.reward.dtype == jnp.float32 and ts.obs.dtype == jnp.float32


def test_scan_compiles_once_and_the_step_takes_its_own_output(pendulum: Pendulum) -> None:
    for seed in (2, 3):
        pendulum.run(jax.random.key(seed), jnp.full((NUM_STEPS, 1), 0.5, jnp.float32))
    assert pendulum.traces["run"] == 1 and pendulum.run._cache_size() == 1
    state, _ = pendulum.reset(jax.random.key(4))
    for i in range(2 * LIMIT):  # brax's step output (weak types, other dtypes) is cast back
        state, _ = pendulum.step(jax.random.key(i), state, jnp.full((1,), 0.1, jnp.float32))
    assert pendulum.step._cache_size() == 1


def test_resets_draw_different_start_states(pendulum: Pendulum) -> None:
    starts = np.stack([np.asarray(pendulum.reset(jax.random.key(i))[1].obs)
                       for i in range(100)])
    assert len(np.unique(starts, axis=0)) == 100
    assert np.abs(starts).max() <= 0.01  # brax's reset noise


def test_bad_input_fails_before_compiling(pendulum: Pendulum) -> None:
    with pytest.raises(ValueError, match="Did you mean 'brax/ant'"):
        pgjax.make("brax/antt")
    with pytest.raises(ValueError, match="backend='warp' is not allowed; allowed: "
                                         "generalized, positional, spring, mjx"):
        pgjax.make("brax/ant", backend="warp")
    with pytest.raises(ValueError, match="backend='spring' is not allowed; allowed: "
                                         "generalized$"):
        pgjax.make("brax/swimmer", backend="spring")
    with pytest.raises(ValueError, match=r"unknown setting\(s\) \['ctrl_cost_wieght'\]; "
                                         r"allowed: .*ctrl_cost_weight.*Did you mean "
                                         "'ctrl_cost_weight'"):
        pgjax.make("brax/ant", ctrl_cost_wieght=0.5)
    with pytest.raises(ValueError, match="max_steps=0 is not allowed"):
        pgjax.make("brax/reacher", max_steps=0)
    env, params = pendulum.env, None
    state, _ = pendulum.reset(jax.random.key(0))
    with pytest.raises(ValueError, match="outside the action space"):
        env.step(jax.random.key(0), state, jnp.zeros(2), params)  # eager check_action
    with pytest.raises(ValueError, match=r"action of shape \(2,\) is not allowed"):
        jax.eval_shape(lambda a: env.step(jax.random.key(0), state, a, params),
                       jnp.zeros(2))  # traced: the adapter checks the static shape
    import brax.envs

    with pytest.raises(ValueError, match="wrapped by brax's AutoResetWrapper"):
        BraxEnv(brax.envs.create("inverted_pendulum"))


def test_options_reach_brax_and_max_steps_none_removes_the_limit() -> None:
    env, _ = pgjax.make("brax/ant", backend="spring", ctrl_cost_weight=0.25, max_steps=None)
    assert env.max_episode_steps is None and isinstance(env, BraxEnv)
    assert env.env.backend == "spring" and env.env._ctrl_cost_weight == 0.25
    wider, _ = pgjax.make("brax/ant", exclude_current_positions_from_observation=False)
    assert wider.observation_space.shape == (29,)  # sizes come from the env, not the table


@pytest.mark.parametrize("name", sorted(BRAX_ENVS))
def test_size_table_matches_brax(name: str, tmp_path: Path,
                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """Constructed and traced (abstractly), never compiled."""
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its model warnings to ./MUJOCO_LOG.TXT
    info = BRAX_ENVS[name]
    cls = pgjax.envs.brax._brax_class(info)
    import brax.envs

    assert brax.envs.get_environment(name).__class__ is cls
    assert "backend" in constructor_options(cls)
    for backend in ("generalized", "positional", "spring", "mjx"):
        if backend in info.backends:
            assert cls(backend=backend).backend == backend
        else:
            with pytest.raises(ValueError):
                cls(backend=backend)
    import brax.fluid

    if name == "swimmer" and "a_min" in inspect.getsource(brax.fluid):
        with pytest.raises(ValueError, match="a_min"):  # brax 0.14.2 with jax >= 0.10
            pgjax.make(f"brax/{name}")
        obs = jax.eval_shape(cls().reset, jax.random.key(0)).obs  # the sizes from brax
        assert obs.shape == (info.obs_size,) and cls().action_size == info.action_size
        return
    env, _ = pgjax.make(f"brax/{name}")  # traces reset and one step
    assert env.spec == table_spec(f"brax/{name}")
    assert env.action_space == pgjax.Box(-1.0, 1.0, (info.action_size,))


def test_brax_is_imported_only_when_a_brax_env_is_made() -> None:
    code = (
        "import sys\n"
        "import pgjax\n"
        "from pgjax.cli import main\n"
        "assert main(['envs']) == 0\n"
        "assert 'brax' not in sys.modules, 'pgjax envs imported brax'\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    lines = {line.split()[0]: line for line in out.stdout.splitlines()}
    assert "obs (27,)  act Box(8,) in [-1.0, 1.0]" in lines["brax/ant"]
    assert "obs (4,)  act Discrete(2)" in lines["CartPole-v1"]
    assert set(lines) >= {f"brax/{n}" for n in BRAX_ENVS}


@pytest.mark.slow  # 45 s here; the default set: the adapter's contract above, PPO on Pendulum
def test_ppo_learns_inverted_pendulum_well_above_random() -> None:
    result = pgjax.train("brax/inverted_pendulum", "ppo", num_envs=128, num_steps=40,
                         total_steps=131_072, num_epochs=4, num_minibatches=8,
                         learning_rate=1e-3, anneal_lr=False, gamma=0.97,
                         normalize_observations=True, entropy_coef=1e-3, eval_episodes=16)
    start = float(np.nanmean(np.asarray(result.metrics["episode_return"])[:4]))
    final = float(np.mean(result.eval_returns))
    # on PPO's defaults for brax's tasks under these settings, measured: about 16 at the
    # start (the pole falls within steps), 1000 after 131k steps
    assert start < 30 and final > 300, (start, final)
