"""Distributions and networks against closed forms."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax.distributions import Categorical, DiagGaussian, floor_probabilities
from pgjax.nets import (
    make_linear_gaussian,
    make_linear_softmax,
    make_linear_value,
    make_mlp_categorical,
    make_mlp_gaussian,
    make_mlp_value,
)


def test_categorical_closed_forms() -> None:
    logits = jnp.log(jnp.array([0.2, 0.3, 0.5]))
    d = Categorical(logits)
    np.testing.assert_allclose(d.probs, [0.2, 0.3, 0.5], rtol=1e-6)
    assert float(d.log_prob(jnp.int32(2))) == pytest.approx(math.log(0.5), rel=1e-6)
    h = -(0.2 * math.log(0.2) + 0.3 * math.log(0.3) + 0.5 * math.log(0.5))
    assert float(d.entropy()) == pytest.approx(h, rel=1e-6)
    assert int(d.mode()) == 2
    n = 40000
    samples = jax.vmap(d.sample)(jax.random.split(jax.random.key(0), n))
    freq = np.bincount(np.asarray(samples), minlength=3) / n
    se = np.sqrt(np.array([0.2, 0.3, 0.5]) * (1 - np.array([0.2, 0.3, 0.5])) / n)
    assert np.all(np.abs(freq - [0.2, 0.3, 0.5]) < 4 * se)


def test_gaussian_closed_forms() -> None:
    mean, log_std = jnp.array([0.5, -1.0]), jnp.log(jnp.array([2.0, 0.5]))
    d = DiagGaussian(mean, log_std)
    x = jnp.array([1.0, 0.0])
    expected = sum(
        -0.5 * ((xi - m) / s) ** 2 - math.log(s) - 0.5 * math.log(2 * math.pi)
        for xi, m, s in [(1.0, 0.5, 2.0), (0.0, -1.0, 0.5)]
    )
    assert float(d.log_prob(x)) == pytest.approx(expected, rel=1e-6)
    ent = sum(0.5 * math.log(2 * math.pi * math.e * s**2) for s in (2.0, 0.5))
    assert float(d.entropy()) == pytest.approx(ent, rel=1e-6)
    np.testing.assert_allclose(d.mode(), mean)
    n = 20000
    s = jax.vmap(d.sample)(jax.random.split(jax.random.key(1), n))
    np.testing.assert_allclose(np.asarray(s).mean(0), mean, atol=4 * 2.0 / math.sqrt(n))
    np.testing.assert_allclose(np.asarray(s).std(0), [2.0, 0.5], rtol=0.03)


def test_squashed_gaussian_density_integrates_to_one() -> None:
    d = DiagGaussian(jnp.array([0.3]), jnp.array([math.log(0.8)]), squash=True)
    xs = jnp.linspace(-0.999999, 0.999999, 200001)[:, None]
    density = jnp.exp(jax.vmap(d.log_prob_squashed)(xs))
    total = float(jnp.trapezoid(density, xs[:, 0]))
    assert total == pytest.approx(1.0, abs=2e-3)


def test_floor_probabilities_values_and_score() -> None:
    logits = jnp.array([-1.47 * 3, 1.47 * 3])  # p(right) far below 0.05
    floored = floor_probabilities(logits, 0.05)
    np.testing.assert_allclose(jax.nn.softmax(floored), [0.05, 0.95], rtol=1e-6)
    # gradient of log pi(right) is e_right - pmf (the companion code's score)
    g = jax.grad(lambda lg: jax.nn.log_softmax(floor_probabilities(lg, 0.05))[0])(logits)
    np.testing.assert_allclose(g, [0.95, -0.95], rtol=1e-5)
    # above the floor it is the plain softmax
    mid = jnp.array([0.2, -0.1])
    np.testing.assert_allclose(jax.nn.softmax(floor_probabilities(mid, 0.05)),
                               jax.nn.softmax(mid), rtol=1e-6)


def test_networks_shapes_and_linear_features() -> None:
    key = jax.random.key(0)
    obs = jnp.ones((5, 3))
    lin = make_linear_softmax((3,), 2, init_weights=(1.0, 0.0, 0.0, 1.0, 0.5, 0.5))
    p = lin.init(key, jnp.ones(3))
    np.testing.assert_allclose(lin.apply(p, obs).logits[0], [1.5, 1.5])
    with pytest.raises(ValueError, match="init_weights has 3 values"):
        make_linear_softmax((3,), 2, init_weights=(1.0, 2.0, 3.0)).init(key, jnp.ones(3))
    with pytest.raises(ValueError, match="min_prob=0.6"):
        make_linear_softmax((3,), 2, min_prob=0.6)
    mlp = make_mlp_categorical((3,), 4, (8, 8))
    assert mlp.apply(mlp.init(key, jnp.ones(3)), obs).logits.shape == (5, 4)
    g = make_linear_gaussian((3,), 2)
    dist = g.apply(g.init(key, jnp.ones(3)), obs)
    assert dist.mean.shape == (5, 2) and dist.log_std.shape == (5, 2)
    mg = make_mlp_gaussian((3,), 2, (8,))
    assert mg.apply(mg.init(key, jnp.ones(3)), obs).sample(key).shape == (5, 2)
    for v in (make_linear_value((3,)), make_mlp_value((3,), (8,))):
        assert v.apply(v.init(key, jnp.ones(3)), obs).shape == (5,)
