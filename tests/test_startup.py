"""What ``import pgjax`` sets up: the CPU's straight-line threefry lowering, bitwise JAX's own."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import jax.extend.random as jex_random
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax import startup
from pgjax.cli import main

# Draws of the kinds a run makes (parameter init, sampling, minibatch permutations, key
# splits), of several shapes; printed as lists so that another process can compare them.
DRAWS = """
import json, jax, numpy as np
import pgjax
k = jax.random.key(7)
out = {
    "bits": np.asarray(jax.jit(lambda k: jax.random.bits(k, (3, 5)))(k)).tolist(),
    "normal": np.asarray(jax.jit(lambda k: jax.random.normal(k, (64, 4)))(k)).tolist(),
    "perm": np.asarray(jax.jit(lambda k: jax.random.permutation(k, 512))(k)).tolist(),
    "split": np.asarray(jax.jit(lambda k: jax.random.key_data(jax.random.split(k, 9)))(k)
                        ).tolist(),
    "lowering": pgjax.startup.threefry_lowering(),
}
print(json.dumps(out))
"""


def _draws(threefry: str) -> dict:
    env = dict(os.environ, PGJAX_THREEFRY=threefry)
    done = subprocess.run([sys.executable, "-c", DRAWS], env=env, capture_output=True,
                          text=True, timeout=600, check=True)
    return json.loads(done.stdout.splitlines()[-1])  # type: ignore[no-any-return]


def test_the_cpu_lowering_is_straight_line_code() -> None:
    assert startup.threefry_lowering() == "unrolled"
    text = jax.jit(lambda k: jax.random.bits(k, (16,))).lower(jax.random.key(0)).as_text()
    assert "threefry2x32" in text and "stablehlo.while" not in text


def test_the_hash_is_the_published_threefry2x32() -> None:
    # Random123's known-answer vector (Salmon et al. 2011, threefry2x32_20), jitted so that
    # it goes through the registered lowering
    key = jnp.array([0x13198A2E, 0x03707344], jnp.uint32)
    count = jnp.array([0x243F6A88, 0x85A308D3], jnp.uint32)
    out = np.asarray(jax.jit(jex_random.threefry_2x32)(key, count))
    assert out.tolist() == [0xC4923A9C, 0x483DF7A0]


def test_every_draw_is_bitwise_jax_own_lowering() -> None:
    ours, theirs = _draws("unrolled"), _draws("rolled")
    assert ours.pop("lowering") == "unrolled" and theirs.pop("lowering") == "rolled"
    assert ours == theirs


def test_a_bad_choice_is_refused_naming_the_variable(capsys: pytest.CaptureFixture[str],
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ValueError, match="PGJAX_THREEFRY='fast' is not allowed: one of "
                                         "unrolled, rolled"):
        startup.threefry_choice({"PGJAX_THREEFRY": "fast"})
    assert startup.threefry_choice({}) == "unrolled"
    assert startup.threefry_choice({"PGJAX_THREEFRY": "Rolled"}) == "rolled"
    monkeypatch.setenv("PGJAX_THREEFRY", "fast")
    with pytest.warns(UserWarning, match="PGJAX_THREEFRY='fast'.*JAX's own lowering is kept"):
        startup.configure()
    assert main(["envs"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["pgjax: error: PGJAX_THREEFRY='fast' is not allowed: one of unrolled, "
                   "rolled"]


# --------------------------------------------------------------------------- every core


@pytest.mark.parametrize("environ, runs, started, cores, expected", [
    ({}, 8, False, 2, (2, None)),                                   # nothing set: every core
    ({}, 1, False, 2, (None, None)),                                # one run: nothing changes
    ({}, 8, False, 1, (None, None)),                                # one core
    ({"XLA_FLAGS": "--xla_force_host_platform_device_count=1"}, 8, False, 2, (None, None)),
    ({"XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}, 8, False, 4, (4, None)),
    ({"PGJAX_HOST_DEVICES": "off"}, 8, False, 2, (None, None)),     # the opt-out
    ({"PGJAX_HOST_DEVICES": "1"}, 8, False, 2, (None, None)),
    ({"PGJAX_HOST_DEVICES": "4"}, 8, False, 2, (4, None)),
])
def test_the_host_device_count_is_asked_for_only_when_nothing_was_set(
        environ: dict[str, str], runs: int, started: bool, cores: int,
        expected: tuple[int | None, str | None]) -> None:
    assert startup.host_device_request(environ, runs, started, cores) == expected


def test_a_started_backend_is_reported_and_a_bad_request_refused() -> None:
    want, line = startup.host_device_request({}, 8, True, 2)
    assert want is None and line is not None and "backend started before pgjax" in line
    with pytest.raises(ValueError, match="PGJAX_HOST_DEVICES='many' is not allowed"):
        startup.host_device_request({"PGJAX_HOST_DEVICES": "many"}, 8, False, 2)


SPREAD = """
import json, warnings, numpy as np, jax, pgjax
kw = dict(num_seeds=8, total_steps=2 * 4 * 32, num_envs=4, num_steps=32, num_minibatches=2,
          num_epochs=2, eval_episodes=1, hidden_sizes=(16, 16))
a = pgjax.train("CartPole-v1", "ppo", **kw)
b = pgjax.train("CartPole-v1", "ppo", devices=1, **kw)
same = all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a.state), jax.tree.leaves(b.state)))
print(json.dumps({"devices": jax.device_count(), "run_batch": a.config["run_batch"],
                  "same": same}))
"""

STARTED = """
import json, warnings, jax, pgjax
from pgjax.planner import plan
from pgjax.spec import RunSpec
jax.devices()  # the user's own JAX code starts the backend first
with warnings.catch_warnings(record=True) as seen:
    warnings.simplefilter("always")
    p = plan(RunSpec(num_seeds=2))
    plan(RunSpec(num_seeds=4))
print(json.dumps({"devices": jax.device_count(), "layout": p.layout is None,
                  "told": [str(w.message) for w in seen if "backend started" in str(w.message)]}))
"""


def _fresh(code: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "PGJAX_HOST_DEVICES")}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


@pytest.mark.skipif(startup.usable_cores() < 2, reason="one core: one device either way")
def test_many_runs_use_every_core_by_default_bitwise_as_one_device() -> None:
    out = _fresh(SPREAD)
    assert out["devices"] == startup.usable_cores()
    assert out["same"] is True
    import math

    splits = [d for d in range(1, min(out["devices"], 8) + 1) if 8 % d == 0]
    assert out["run_batch"] == 8 // math.lcm(*splits)  # the groups every split computes


def test_a_backend_started_first_is_reported_once_and_used() -> None:
    out = _fresh(STARTED)
    assert out["devices"] == 1 and out["layout"] is True
    assert len(out["told"]) == (1 if startup.usable_cores() > 1 else 0)


def test_phases_line_adds_parts_inside_their_phase_and_names_the_rest() -> None:
    from pgjax.startup import Phases, process_age_s

    phases = Phases()
    phases.add("compile", 1.0)
    phases.add("run", 2.0)
    phases.add("run: files and checkpoints", 0.5)  # a part of run, not counted again
    phases.add("compile", 0.25)
    with phases("plot"):
        pass
    assert list(phases.seconds) == ["compile", "run", "run: files and checkpoints", "plot"]
    line = phases.line(4.0)
    assert line.startswith("4.00 s wall: compile 1.25, run 2.00 (files and checkpoints "
                           "0.50), plot 0.00, other 0.75"), line
    age = process_age_s()
    assert age is None or 0 < age < 3600  # this process started before the test ran
