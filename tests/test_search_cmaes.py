"""CMA-ES (Hansen's tutorial): one generation against a numpy hand computation (positive
weights and active CMA), the constants for n = 10 (and the active weights), the 10-D sphere
within pycma's evaluations, active CMA beating positive weights on the 10-D ellipsoid,
CartPole through ``pgjax.train``, and bad input before compiling."""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pgjax
from pgjax.algos import AlgoSpec
from pgjax.search.cmaes import (
    CMAESConfig,
    CMAESHParams,
    CMAESState,
    cmaes_constants,
    make_cmaes,
)
from pgjax.search.core import run_search
from pgjax.search.learner import searcher_factory
from pgjax.trainer import SearchTrainConfig

# -- one generation by hand -------------------------------------------------------------


def tutorial_active_weights(n: int, lam: int) -> tuple[np.ndarray, dict[str, float]]:
    """The tutorial's ``lambda`` weights (2016, Table 1) with negative ones, in float64:
    ``w[lambda]`` and the three ``alpha`` candidates, ``mu_eff`` and ``mu_eff^-``."""
    mu = lam // 2
    w_raw = np.array([math.log((lam + 1) / 2) - math.log(i) for i in range(1, lam + 1)])
    pos_sum = sum(abs(v) for v in w_raw if v >= 0)
    neg_sum = sum(abs(v) for v in w_raw if v < 0)
    mu_eff = sum(w_raw[:mu]) ** 2 / sum(v**2 for v in w_raw[:mu])
    mu_eff_minus = sum(w_raw[mu:]) ** 2 / sum(v**2 for v in w_raw[mu:])
    c1 = 2 / ((n + 1.3) ** 2 + mu_eff)
    cmu = min(1 - c1, 2 * (mu_eff - 2 + 1 / mu_eff) / ((n + 2) ** 2 + 2 * mu_eff / 2))
    alphas = {"alpha_mu": 1 + c1 / cmu,
              "alpha_mu_eff": 1 + 2 * mu_eff_minus / (mu_eff + 2),
              "alpha_posdef": (1 - c1 - cmu) / (n * cmu)}
    alpha = min(alphas.values())
    w = np.array([v / pos_sum if v >= 0 else alpha * v / neg_sum for v in w_raw])
    return w, dict(alphas, mu_eff=mu_eff, mu_eff_minus=mu_eff_minus, c1=c1, cmu=cmu)


def tutorial_generation(m: np.ndarray, sigma: float, cov: np.ndarray, p_sigma: np.ndarray,
                        p_c: np.ndarray, g: int, x: np.ndarray, fitness: np.ndarray,
                        active: bool = False) -> dict[str, Any]:
    """The tutorial's equations in float64 from the candidates ``x[lambda, n]`` (positive
    weights, or with ``active`` all ``lambda`` weights in the covariance update; fitness
    maximised), written out term by term."""
    lam, n = x.shape
    mu = lam // 2
    raw = np.array([math.log((lam + 1) / 2) - math.log(i) for i in range(1, mu + 1)])
    w = raw / raw.sum()
    mu_eff = 1.0 / np.sum(w**2)
    cs = (mu_eff + 2) / (n + mu_eff + 5)
    ds = 1 + 2 * max(0.0, math.sqrt((mu_eff - 1) / (n + 1)) - 1) + cs
    cc = (4 + mu_eff / n) / (n + 4 + 2 * mu_eff / n)
    c1 = 2 / ((n + 1.3) ** 2 + mu_eff)
    cmu = min(1 - c1, 2 * (mu_eff - 2 + 1 / mu_eff) / ((n + 2) ** 2 + mu_eff))
    chi = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n**2))

    best_first = sorted(range(lam), key=lambda k: -fitness[k])[:mu]
    ys = [(x[k] - m) / sigma for k in best_first]
    y_w = sum(w[i] * ys[i] for i in range(mu))
    m_new = m + sigma * y_w
    vals, vecs = np.linalg.eigh(cov)
    c_inv_sqrt = vecs @ np.diag(vals**-0.5) @ vecs.T
    ps_new = (1 - cs) * p_sigma + math.sqrt(cs * (2 - cs) * mu_eff) * c_inv_sqrt @ y_w
    norm = np.linalg.norm(ps_new)
    h = 1.0 if norm / math.sqrt(1 - (1 - cs) ** (2 * (g + 1))) < (1.4 + 2 / (n + 1)) * chi \
        else 0.0
    pc_new = (1 - cc) * p_c + h * math.sqrt(cc * (2 - cc) * mu_eff) * y_w
    delta = (1 - h) * cc * (2 - cc)
    if active:
        w_all, _ = tutorial_active_weights(n, lam)
        np.testing.assert_allclose(w_all[:mu], w, rtol=1e-12)  # the same positive weights
        everyone = sorted(range(lam), key=lambda k: -fitness[k])
        ys_all = [(x[k] - m) / sigma for k in everyone]
        w_o = [w_all[i] if w_all[i] >= 0
               else w_all[i] * n / np.linalg.norm(c_inv_sqrt @ ys_all[i]) ** 2
               for i in range(lam)]
        rank_mu = sum(w_o[i] * np.outer(ys_all[i], ys_all[i]) for i in range(lam))
        cov_new = (1 + c1 * delta - c1 - cmu * sum(w_all)) * cov \
            + c1 * np.outer(pc_new, pc_new) + cmu * rank_mu
    else:
        rank_mu = sum(w[i] * np.outer(ys[i], ys[i]) for i in range(mu))
        cov_new = (1 + c1 * delta - c1 - cmu) * cov + c1 * np.outer(pc_new, pc_new) \
            + cmu * rank_mu
    sigma_new = sigma * math.exp(cs / ds * (norm / chi - 1))
    return {"mean": m_new, "sigma": sigma_new, "cov": cov_new, "p_sigma": ps_new,
            "p_c": pc_new, "h_sigma": h}


Z = np.array([[0.3, -1.2], [1.5, 0.4], [-0.7, 0.9], [0.1, 0.2], [-1.1, -0.6], [2.0, -0.3]])
FITNESS = np.array([-0.8, 0.4, -2.5, 1.1, 0.2, -0.1])


def _check(state: CMAESState, metrics: dict[str, Any], hand: dict[str, Any]) -> None:
    np.testing.assert_allclose(state.mean, hand["mean"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(state.sigma, hand["sigma"], rtol=1e-5)
    np.testing.assert_allclose(state.cov, hand["cov"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(state.p_sigma, hand["p_sigma"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(state.p_c, hand["p_c"], rtol=1e-5, atol=1e-6)
    assert float(metrics["h_sigma"]) == hand["h_sigma"]
    # the new decomposition: C' = B D^2 B^T, B orthogonal; the metrics read from it
    b, d = np.asarray(state.basis, np.float64), np.asarray(state.scales, np.float64)
    np.testing.assert_allclose(b @ np.diag(d**2) @ b.T, hand["cov"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(b.T @ b, np.eye(2), atol=1e-6)
    eig = np.linalg.eigvalsh(hand["cov"])
    np.testing.assert_allclose(metrics["condition"], eig[-1] / eig[0], rtol=1e-4)
    np.testing.assert_allclose(metrics["sigma"], hand["sigma"], rtol=1e-5)
    assert float(metrics["generation_best"]) == pytest.approx(FITNESS.max())


def test_first_generation_equals_the_tutorial_by_hand() -> None:
    searcher = make_cmaes(CMAESConfig(), 2, 1)
    assert searcher.num_candidates == 6  # 4 + floor(3 ln 2)
    m0, s0 = np.array([1.0, -0.5]), 0.3
    state = searcher.init(jax.random.key(0), jnp.asarray(m0, jnp.float32),
                          CMAESHParams(sigma0=s0))
    # ask draws m + sigma B D z with B = I, D = 1 at the start, and remembers z
    cands, asked = searcher.ask(state, jax.random.key(1))
    np.testing.assert_allclose(cands, m0 + s0 * np.asarray(asked.z), rtol=1e-6)
    # fixed candidates: the z that ask would have remembered for them
    x = m0 + s0 * Z
    state = asked._replace(z=jnp.asarray(Z, jnp.float32))
    new, metrics = searcher.tell(state, jnp.asarray(x, jnp.float32),
                                 jnp.asarray(FITNESS, jnp.float32))
    hand = tutorial_generation(m0, s0, np.eye(2), np.zeros(2), np.zeros(2), 0, x, FITNESS)
    assert hand["h_sigma"] == 1.0
    _check(new, metrics, hand)
    assert int(new.generation) == 1
    assert not np.allclose(hand["cov"], np.eye(2))  # the example moves every quantity
    assert hand["sigma"] != pytest.approx(s0, rel=1e-3)


@pytest.mark.parametrize("p_sigma_scale", [0.1, 8.0], ids=["h_sigma=1", "h_sigma=0"])
def test_a_later_generation_from_a_correlated_state_equals_the_tutorial(
        p_sigma_scale: float) -> None:
    """Non-identity ``C`` (so ``C^{-1/2}`` matters), non-zero paths, generation 3; a long
    ``p_sigma`` stalls the rank-one update (``h_sigma = 0``)."""
    searcher = make_cmaes(CMAESConfig(), 2, 10)
    m, sigma, g = np.array([0.4, 0.7]), 0.2, 3
    cov = np.array([[2.0, 0.6], [0.6, 0.5]])
    p_sigma, p_c = p_sigma_scale * np.array([0.5, -0.3]), np.array([0.2, 0.1])
    vals, vecs = np.linalg.eigh(cov)
    x = m + sigma * (Z * np.sqrt(vals)) @ vecs.T
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    state = CMAESState(f32(m), f32(sigma), f32(cov), f32(vecs), f32(np.sqrt(vals)),
                       f32(p_sigma), f32(p_c), jnp.asarray(g, jnp.int32), f32(Z),
                       CMAESHParams())
    new, metrics = searcher.tell(state, f32(x), f32(FITNESS))
    hand = tutorial_generation(m, sigma, cov, p_sigma, p_c, g, x, FITNESS)
    assert hand["h_sigma"] == (1.0 if p_sigma_scale < 1 else 0.0)
    _check(new, metrics, hand)


@pytest.mark.parametrize("case", ["first", "h_sigma=1", "h_sigma=0"])
def test_an_active_generation_equals_the_tutorial_by_hand(case: str) -> None:
    """Active CMA, ``lambda = 6`` on 2-D: the 3 worst enter ``C'`` with negative weights
    rescaled by ``n / ||C^{-1/2} y||^2``; mean, paths and ``sigma`` stay the positive-weight
    ones. From the start (``C = I``) and from a correlated state at generation 3."""
    searcher = make_cmaes(CMAESConfig(active=True), 2, 10)
    assert searcher.num_candidates == 6
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    if case == "first":
        m, sigma, g, cov = np.array([1.0, -0.5]), 0.3, 0, np.eye(2)
        p_sigma, p_c = np.zeros(2), np.zeros(2)
        state = searcher.init(jax.random.key(0), f32(m), CMAESHParams(sigma0=sigma))
        x = m + sigma * Z
        state = state._replace(z=f32(Z))
    else:
        m, sigma, g = np.array([0.4, 0.7]), 0.2, 3
        cov = np.array([[2.0, 0.6], [0.6, 0.5]])
        p_sigma = (0.1 if case == "h_sigma=1" else 8.0) * np.array([0.5, -0.3])
        p_c = np.array([0.2, 0.1])
        vals, vecs = np.linalg.eigh(cov)
        x = m + sigma * (Z * np.sqrt(vals)) @ vecs.T
        state = CMAESState(f32(m), f32(sigma), f32(cov), f32(vecs), f32(np.sqrt(vals)),
                           f32(p_sigma), f32(p_c), jnp.asarray(g, jnp.int32), f32(Z),
                           CMAESHParams())
    new, metrics = searcher.tell(state, f32(x), f32(FITNESS))
    hand = tutorial_generation(m, sigma, cov, p_sigma, p_c, g, x, FITNESS, active=True)
    assert hand["h_sigma"] == (0.0 if case == "h_sigma=0" else 1.0)
    _check(new, metrics, hand)
    # the negative weights change C' (and only C'): against the positive-weight hand values
    positive = tutorial_generation(m, sigma, cov, p_sigma, p_c, g, x, FITNESS)
    for key in ("mean", "sigma", "p_sigma", "p_c"):
        np.testing.assert_allclose(hand[key], positive[key], rtol=1e-12)
    assert np.max(np.abs(hand["cov"] - positive["cov"])) > 1e-2 * np.max(np.abs(cov))
    assert np.all(np.linalg.eigvalsh(hand["cov"]) > 0)


@pytest.mark.parametrize("g", [0, 1])
def test_h_sigma_switches_at_the_tutorials_threshold(g: int) -> None:
    """Over a fine grid of ``p_sigma`` lengths the stall starts where the hand computation
    says, in the early generations where the bias correction
    ``sqrt(1 - (1 - c_sigma)^(2 (g + 1)))`` matters."""
    searcher = make_cmaes(CMAESConfig(), 2, 10)
    tell = jax.jit(searcher.tell)
    m, sigma, x = np.array([1.0, -0.5]), 0.3, np.array([1.0, -0.5]) + 0.3 * Z
    state = searcher.init(jax.random.key(0), jnp.asarray(m, jnp.float32),
                          CMAESHParams(sigma0=sigma))
    state = state._replace(z=jnp.asarray(Z, jnp.float32),
                           generation=jnp.asarray(g, jnp.int32))
    got, want = [], []
    for scale in np.linspace(0.0, 6.0, 61):
        p_sigma = scale * np.array([0.6, 0.8])
        _, metrics = tell(state._replace(p_sigma=jnp.asarray(p_sigma, jnp.float32)),
                          jnp.asarray(x, jnp.float32), jnp.asarray(FITNESS, jnp.float32))
        got.append(float(metrics["h_sigma"]))
        want.append(tutorial_generation(m, sigma, np.eye(2), p_sigma, np.zeros(2), g, x,
                                        FITNESS)["h_sigma"])
    assert got == want
    assert 0.0 in want and 1.0 in want


def test_the_lazy_eigendecomposition_waits_eigen_every_generations() -> None:
    searcher = make_cmaes(CMAESConfig(eigen_every=2), 2, 10)
    state = searcher.init(jax.random.key(0), jnp.zeros(2), CMAESHParams())
    fit = lambda x: -jnp.sum(jnp.array([1.0, 30.0]) * x**2, axis=1)  # noqa: E731
    cands, state = searcher.ask(state, jax.random.key(1))
    one, _ = searcher.tell(state, cands, fit(cands))
    np.testing.assert_array_equal(one.basis, np.eye(2))  # generation 1: still B = I, D = 1
    np.testing.assert_array_equal(one.scales, np.ones(2))
    assert not np.allclose(one.cov, np.eye(2))
    cands, one = searcher.ask(one, jax.random.key(2))
    two, _ = searcher.tell(one, cands, fit(cands))
    b, d = np.asarray(two.basis), np.asarray(two.scales)  # generation 2: decomposed
    np.testing.assert_allclose(b @ np.diag(d**2) @ b.T, two.cov, rtol=1e-5, atol=1e-6)


def test_constants_for_ten_parameters_equal_the_hand_values() -> None:
    c = cmaes_constants(10)
    assert (c.population_size, c.mu) == (10, 5)
    # w_i = (ln 5.5 - ln i) / 3.7362487 for i = 1..5
    np.testing.assert_allclose(c.weights, [0.4562726, 0.2707531, 0.1622311, 0.0852335,
                                           0.0255096], atol=2e-7)
    assert c.mu_eff == pytest.approx(3.1672993, abs=2e-7)
    assert c.c_sigma == pytest.approx(0.2844286, abs=2e-7)   # (mu_eff + 2) / (n + mu_eff + 5)
    assert c.d_sigma == pytest.approx(1.2844286, abs=2e-7)   # sqrt((mu_eff-1)/11) < 1
    assert c.c_c == pytest.approx(0.2949904, abs=2e-7)
    assert c.c_1 == pytest.approx(0.0152838, abs=2e-7)
    assert c.c_mu == pytest.approx(0.0201543, abs=2e-7)
    assert c.chi_n == pytest.approx(3.0847266, abs=2e-7)
    assert c.eigen_every == 1  # floor(1 / (100 (c_1 + c_mu))) = floor(0.28) -> max(1, 0)
    assert cmaes_constants(10, 20).mu == 10
    assert cmaes_constants(2000).eigen_every == 14  # floor(14.96): lazy for large n


@pytest.mark.parametrize(("n", "lam", "smallest"), [
    (10, 10, "alpha_mu"), (2, 6, "alpha_mu_eff"), (2, 12, "alpha_posdef")])
def test_active_weights_equal_the_tutorials_formulas(n: int, lam: int, smallest: str) -> None:
    """All ``lambda`` weights against the tutorial's formulas in numpy, one case for each of
    the three bounds on the negative weights' total."""
    w, info = tutorial_active_weights(n, lam)
    assert min(info, key=lambda k: info[k] if k.startswith("alpha") else math.inf) \
        == smallest
    c = cmaes_constants(n, lam, active=True)
    assert c.active and c.all_weights.shape == (lam,)
    np.testing.assert_allclose(c.all_weights, w, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(c.weights, w[:lam // 2], rtol=1e-12)  # the mean's weights
    assert c.mu_eff == pytest.approx(info["mu_eff"], rel=1e-12)
    assert c.all_weights[:lam // 2].sum() == pytest.approx(1.0, rel=1e-12)
    assert c.all_weights[lam // 2:].sum() == pytest.approx(-info[smallest], rel=1e-12)
    assert np.all(np.diff(c.all_weights) < 0)  # decreasing, the worst most negative
    # without active: the same positive weights, zeros for the rest
    off = cmaes_constants(n, lam)
    assert not off.active
    np.testing.assert_array_equal(off.all_weights[:lam // 2], c.weights)
    np.testing.assert_array_equal(off.all_weights[lam // 2:], 0.0)


def test_active_weights_for_ten_parameters_equal_the_hand_values() -> None:
    """n = lambda = 10: alpha^- = alpha_mu^- = 1 + c_1 / c_mu = 1.7583413 is the smallest
    (alpha_mu_eff^- = 2.544, alpha_posdef^- = 4.786), so sum w = -c_1 / c_mu and the
    decay is 1 + c_1 delta; w_i = 1.7583413 (ln 5.5 - ln i) / 1.7931804 for i = 6..10."""
    c = cmaes_constants(10, 10, active=True)
    np.testing.assert_allclose(c.all_weights[5:], [-0.0853209, -0.2364766, -0.3674137,
                                                   -0.4829083, -0.5862218], atol=2e-7)
    assert c.all_weights.sum() == pytest.approx(-c.c_1 / c.c_mu, rel=1e-12)
    assert c.all_weights.sum() == pytest.approx(-0.7583413, abs=2e-7)


# -- the 10-D sphere against pycma's evaluations ------------------------------------------

PYCMA_SPHERE_10 = 1360  # pycma 4.5.0, x0 = 1, sigma0 = 0.5, median of 11 (REFERENCES.md)
SPHERE_SEEDS = 5
SPHERE_GENERATIONS = 300  # 3,000 evaluations, 2.2x pycma's median


def test_the_ten_dimensional_sphere_within_pycmas_evaluations() -> None:
    n = 10
    searcher = make_cmaes(CMAESConfig(), n, SPHERE_GENERATIONS)

    def best(key: jax.Array) -> jax.Array:
        out = run_search(key, searcher, lambda x: -jnp.sum(x**2, axis=1), jnp.ones(n),
                         CMAESHParams(sigma0=0.5), SPHERE_GENERATIONS)
        return out.metrics["best"]

    curves = np.asarray(jax.jit(jax.vmap(best))(
        jax.random.split(jax.random.key(0), SPHERE_SEEDS)))
    solved = -curves < 1e-8
    assert solved[:, -1].all()
    evaluations = (np.argmax(solved, axis=1) + 1) * searcher.num_candidates
    median = float(np.median(evaluations))
    # within 1.5x of pycma's median either way (the runs' spread is about 6%: 1,210-1,470
    # over pycma's 11 seeds), so a miscount or a lucky shortcut would show too
    assert PYCMA_SPHERE_10 / 1.5 <= median <= 1.5 * PYCMA_SPHERE_10, evaluations


# -- active CMA on the 10-D ellipsoid -----------------------------------------------------

PYCMA_ELLIPSOID_10 = 3970  # pycma 4.5.0 (active weights on), median of 11 (REFERENCES.md)
ELLIPSOID_SEEDS = 5
ELLIPSOID_GENERATIONS = 700  # 7,000 evaluations: both settings solve every seed


def test_active_cma_solves_the_ellipsoid_in_fewer_evaluations() -> None:
    """f = sum 10^(6 (i - 1) / (n - 1)) x_i^2 from x0 = 1, sigma0 = 0.5: the negative weights
    shrink the variance along the steep axes sooner (measured medians over these 5 seeds:
    5,600 evaluations positive-only, 4,010 active; pycma 3,970)."""
    n = 10
    scale = 10.0 ** (6 * jnp.arange(n) / (n - 1))

    def evaluations(active: bool) -> np.ndarray:
        searcher = make_cmaes(CMAESConfig(active=active), n, ELLIPSOID_GENERATIONS)

        def best(key: jax.Array) -> jax.Array:
            out = run_search(key, searcher, lambda x: -jnp.sum(scale * x**2, axis=1),
                             jnp.ones(n), CMAESHParams(sigma0=0.5), ELLIPSOID_GENERATIONS)
            return out.metrics["best"]

        curves = np.asarray(jax.jit(jax.vmap(best))(
            jax.random.split(jax.random.key(0), ELLIPSOID_SEEDS)))
        solved = -curves < 1e-8
        assert solved[:, -1].all(), (active, -curves[:, -1])
        return (np.argmax(solved, axis=1) + 1) * searcher.num_candidates

    positive, active = evaluations(False), evaluations(True)
    # the seeds' spread is about 4% either way, the gap about 30%
    assert np.median(active) <= 0.85 * np.median(positive), (positive, active)
    assert PYCMA_ELLIPSOID_10 / 1.25 <= np.median(active) <= 1.25 * PYCMA_ELLIPSOID_10, active


# -- CartPole through pgjax.train ---------------------------------------------------------


def cmaes_spec(**config: Any) -> AlgoSpec:
    return AlgoSpec(searcher_factory(make_cmaes), CMAESConfig(**config), CMAESHParams(),
                    SearchTrainConfig(num_generations=10, eval_episodes=10), "CMA-ES",
                    "candidates")


def test_cmaes_solves_cartpole_with_a_linear_policy() -> None:
    # 10 candidates x 3 episodes, 10 generations; 18 of 18 seeds tried reach 500
    r = pgjax.train("CartPole-v1", cmaes_spec(episodes_per_candidate=3), seed=0,
                    num_seeds=3)
    assert r.trainer.loop.population.num_candidates == 10
    assert np.all(r.eval_returns.mean(axis=1) >= 475.0), r.eval_returns.mean(axis=1)
    assert np.all(r.metrics["sigma"] > 0) and np.all(np.isfinite(r.metrics["condition"]))


# -- bad input, before anything is compiled -----------------------------------------------


@pytest.mark.parametrize(("make", "message"), [
    (lambda: CMAESConfig(population_size=1), "population_size=1 is not allowed"),
    (lambda: CMAESConfig(eigen_every=0), "eigen_every=0 is not allowed"),
    (lambda: CMAESConfig(active="yes"), "active='yes' is not allowed: true or false"),
    (lambda: CMAESHParams(sigma0=0.0), "sigma0=0.0 is not allowed"),
    (lambda: CMAESHParams(sigma0=-0.5), "sigma0=-0.5 is not allowed"),
    (lambda: cmaes_constants(10, 1), "population_size=1 is not allowed"),
])
def test_bad_settings_raise(make: Any, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize(("settings", "message"), [
    ({"population_size": 1}, r"population_size=1 is not allowed: the allowed range is \[2"),
    ({"sigma0": 0.0}, r"sigma0=0.0 is not allowed: the allowed range is \(0"),
    ({"sigma0": -1.0}, r"sigma0=-1.0 is not allowed"),
])
def test_bad_settings_fail_in_train_before_compiling(settings: dict[str, Any], message: str,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    def no_jit(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("compiled before validating")

    monkeypatch.setattr(jax, "jit", no_jit)
    with pytest.raises(ValueError, match=message):
        pgjax.train("CartPole-v1", cmaes_spec(), **settings)
