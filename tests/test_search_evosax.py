"""The evosax adapter: maximisation at the interface, hyperparameters as state, training
through ``pgjax.train``, and its errors before anything is compiled."""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("evosax")

import pgjax  # noqa: E402
from pgjax.search.core import run_search  # noqa: E402
from pgjax.search.evosax import (  # noqa: E402
    EvosaxConfig,
    EvosaxHParams,
    evosax_strategy,
    from_evosax,
    make_evosax,
)

D = 8
TARGET = jnp.linspace(-1.0, 1.0, D)


def neg_quadratic(x: jax.Array) -> jax.Array:
    """``-||x - TARGET||^2`` per candidate: maximised at ``TARGET``."""
    return -jnp.sum((x - TARGET) ** 2, axis=-1)


@pytest.mark.parametrize("strategy", ["Open_ES", "CMA_ES"])
def test_mean_moves_toward_the_maximiser(strategy: str) -> None:
    # evosax minimises: were the fitness passed unnegated, the mean would run away from
    # TARGET; negated, it closes in on it (from 1.85 away to within 0.19).
    searcher = make_evosax(EvosaxConfig(strategy=strategy, population_size=32), D, 60)
    hp = EvosaxHParams(std_init=0.3, learning_rate=0.05)
    out = jax.jit(lambda k: run_search(k, searcher, neg_quadratic, jnp.zeros(D), hp, 60)
                  )(jax.random.key(0))
    start = float(jnp.linalg.norm(TARGET))
    end = float(jnp.linalg.norm(searcher.mean(out.state) - TARGET))
    assert end < 0.1 * start


def test_first_step_points_uphill() -> None:
    """One generation of Open_ES from 0: the step has a positive cosine with the ascent
    direction TARGET (64 mirrored candidates: the estimate's cosine is far above 0)."""
    searcher = make_evosax(EvosaxConfig(strategy="Open_ES", population_size=64), D, 1)
    out = run_search(jax.random.key(1), searcher, neg_quadratic, jnp.zeros(D),
                     EvosaxHParams(std_init=0.1, learning_rate=0.01), 1)
    step = np.asarray(searcher.mean(out.state))
    cosine = step @ np.asarray(TARGET) / (np.linalg.norm(step) * np.linalg.norm(TARGET))
    assert cosine > 0.5


def test_hyperparameters_reach_the_strategy_and_sweep_under_vmap() -> None:
    searcher = make_evosax(EvosaxConfig(strategy="Open_ES", population_size=64), D, 3)
    hp = EvosaxHParams(std_init=jnp.array([0.05, 0.2]), learning_rate=jnp.array([0.01, 0.1]))

    def run(h: EvosaxHParams) -> tuple[jax.Array, jax.Array]:
        key = jax.random.key(2)
        out = run_search(key, searcher, neg_quadratic, jnp.zeros(D), h, 3)
        cands, _ = searcher.ask(searcher.init(key, jnp.zeros(D), h), jax.random.key(3))
        return out.metrics["step_norm"], cands

    steps, cands = jax.jit(jax.vmap(run))(hp)
    # Adam's first step moves every coordinate by lr * g / (|g| + 1e-8), the learning rate
    # unless a coordinate's estimate is near 1e-8: the step's norm is lr * sqrt(D)
    np.testing.assert_allclose(steps[:, 0], np.array([0.01, 0.1]) * np.sqrt(D), rtol=1e-2)
    # the candidates' spread is std_init: x = std * z from x0 = 0, with 32 x 8 independent
    # z (the other half mirrors them), whose sample std has a standard error of about
    # 4.4%: 20% is 4.5 of them
    spread = np.std(np.asarray(cands).reshape(2, -1), axis=1)
    np.testing.assert_allclose(spread, [0.05, 0.2], rtol=0.2)
    for i in range(2):  # the sweep equals the separate runs
        one = EvosaxHParams(std_init=float(hp.std_init[i]),
                            learning_rate=float(hp.learning_rate[i]))
        s, c = jax.jit(run)(one)
        np.testing.assert_allclose(steps[i], s, rtol=1e-5)
        np.testing.assert_allclose(cands[i], c, rtol=1e-5, atol=1e-7)


def test_cma_es_std_init_sets_the_initial_step_size() -> None:
    searcher = make_evosax(EvosaxConfig(strategy="CMA_ES", population_size=64), 32, 1)

    def first_candidates(key: jax.Array) -> jax.Array:
        state = searcher.init(key, jnp.zeros(32), EvosaxHParams(std_init=0.5))
        return searcher.ask(state, jax.random.fold_in(key, 1))[0]

    cands = jax.jit(first_candidates)(jax.random.key(0))
    # 64 x 32 N(0, 0.5^2) entries: the sample std has a standard error of about 1.3%
    assert abs(float(jnp.std(cands)) - 0.5) < 0.05


def test_trains_cartpole_through_pgjax_train() -> None:
    result = pgjax.train("CartPole-v1", from_evosax("ARS", 16), seed=0, num_generations=12,
                         center_episodes=2, eval_episodes=5)
    center = result.metrics["center_return"]
    first = float(result.metrics["fitness_mean"][0])  # the start: the zero linear policy's
    assert first < 60
    assert float(np.max(center)) >= 400  # (seed 0 reaches 500)
    assert float(np.mean(result.eval_returns)) > 4 * first
    assert result.config["strategy"] == "ARS"


def test_bad_strategy_name_gives_a_close_match() -> None:
    with pytest.raises(ValueError, match=r"strategy='cmaes' is not allowed \(did you mean "
                                         r"'CMA_ES'\?\)"):
        from_evosax("cmaes")
    # through pgjax's settings: refused while building, before anything is compiled
    spec = from_evosax("Open_ES")
    with pytest.raises(ValueError, match=r"strategy='Open_Es' .*did you mean 'Open_ES'"):
        pgjax.make_trainer("CartPole-v1", spec, strategy="Open_Es")
    with pytest.raises(ValueError, match="population-based"):
        evosax_strategy("SimpleGA")
    with pytest.raises(ValueError, match="one of ARS, ASEBO"):
        evosax_strategy("NoSuchES")


def test_bad_arguments_before_compiling() -> None:
    with pytest.raises(ValueError, match="population_size=63 .*must be even"):
        make_evosax(EvosaxConfig(strategy="Open_ES", population_size=63), D, 1)
    with pytest.raises(ValueError, match=r"strategy_kwargs \['momentum'\] are not allowed "
                                         "for CMA_ES"):
        from_evosax("CMA_ES", momentum=0.9)
    with pytest.raises(ValueError, match="optimizer='rmsprop' is not allowed"):
        EvosaxConfig(optimizer="rmsprop")
    with pytest.raises(ValueError, match="std_init=0.0 is not allowed"):
        EvosaxHParams(std_init=0.0)


def test_import_pgjax_does_not_import_evosax() -> None:
    code = ("import sys, pgjax, pgjax.search, pgjax.search.evosax; "
            "assert 'evosax' not in sys.modules, 'evosax imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
