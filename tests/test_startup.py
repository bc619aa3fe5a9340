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
