"""Gradient-free policy search: ``Searcher`` methods and their registered algorithms.

Every method is a ``Searcher`` (ask/tell over flat parameter vectors, fitness maximised)
built by a factory ``make(config, num_params, num_generations)``; registered under an
algorithm name it trains through ``pgjax.train`` like any gradient learner, with the
candidates' episodes evaluated in the same compiled loop (``pgjax.search.learner``).
``run_search`` runs a searcher on a plain function.
"""

from __future__ import annotations

from typing import Any

from pgjax.algos import AlgoSpec, register_algo
from pgjax.nets import Network
from pgjax.search.cmaes import (
    CMAESConfig,
    CMAESHParams,
    CMAESState,
    cmaes_constants,
    cmaes_step,
    make_cmaes,
)
from pgjax.search.core import (
    Searcher,
    SearchOutput,
    centered_ranks,
    mirrored,
    run_search,
    split_mirrored,
)
from pgjax.search.es import OpenAIESConfig, OpenAIESHParams, es_gradient, make_openai_es
from pgjax.search.evosax import EvosaxConfig, EvosaxHParams, from_evosax, make_evosax
from pgjax.search.finite_difference import (
    FDSAConfig,
    GainHParams,
    SPSAConfig,
    fdsa_candidates,
    fdsa_gradient,
    gains,
    make_fdsa,
    make_spsa,
    spsa_gradient,
)
from pgjax.search.kohl_stone import (
    KohlStoneConfig,
    KohlStoneHParams,
    kohl_stone_step,
    make_kohl_stone,
)
from pgjax.search.learner import (
    SearchSettings,
    SearchState,
    make_search_learner,
    searcher_factory,
)
from pgjax.search.local import (
    HillClimbConfig,
    HillClimbHParams,
    NelderMeadConfig,
    NelderMeadHParams,
    hill_climb_step,
    make_hill_climbing,
    make_nelder_mead,
    nelder_mead_points,
    nelder_mead_step,
)
from pgjax.search.population import (
    CEMConfig,
    CEMHParams,
    GAConfig,
    GAHParams,
    cem_step,
    make_cem,
    make_genetic,
    truncation_selection,
)
from pgjax.search.random_search import (
    RandomSearchConfig,
    RandomSearchHParams,
    ars_step,
    make_random_search,
)
from pgjax.trainer import SearchTrainConfig

_CARTPOLE = SearchTrainConfig(num_generations=50, eval_episodes=20)


def _register(name: str, make: Any, config: Any, hparams: Any, description: str,
              train: SearchTrainConfig = _CARTPOLE) -> None:
    register_algo(name, AlgoSpec(searcher_factory(make), config, hparams, train, description,
                                 "candidates"))


_RS = RandomSearchHParams()
# BRS's step grows with the returns: on CartPole alpha / nu must stay below about 0.01.
_register("brs", make_random_search, RandomSearchConfig(method="brs"),
          RandomSearchHParams(step_size=3e-4),
          "Basic random search (Mania et al. 2018): antithetic directions, step alpha / N.")
_register("ars_v1", make_random_search, RandomSearchConfig(), _RS,
          "ARS V1: BRS with the step divided by the std of the returns.")
_register("ars_v1t", make_random_search, RandomSearchConfig(top_directions=4), _RS,
          "ARS V1-t: V1 on the top b directions by max(r+, r-).")
_register("ars_v2", make_random_search, RandomSearchConfig(normalize_observations=True), _RS,
          "ARS V2: V1 with online state normalisation.")
_register("ars_v2t", make_random_search,
          RandomSearchConfig(normalize_observations=True, top_directions=4), _RS,
          "ARS V2-t: V2 on the top b directions (the paper's best variant).")
_register("openai_es", make_openai_es, OpenAIESConfig(),
          OpenAIESHParams(learning_rate=0.03, noise_std=0.1),
          "OpenAI-ES (Salimans et al. 2017): mirrored noise, centred ranks, Adam, L2 decay.")

# CartPole-v1, linear policy: greedy 500 within 10-30 generations (a sweep of a and c,
# one seed); a greedy policy is piecewise constant in theta, so c must not be tiny.
_register("fdsa", make_fdsa, FDSAConfig(), GainHParams(step_size=0.001, perturbation=0.2),
          "FDSA (Kiefer-Wolfowitz): coordinate finite differences, decaying gains.")
_register("spsa", make_spsa, SPSAConfig(num_perturbations=4),
          GainHParams(step_size=0.01, perturbation=0.2),
          "SPSA (Spall): simultaneous Rademacher perturbation, standard gain sequences.")

_register("kohl_stone", make_kohl_stone, KohlStoneConfig(), KohlStoneHParams(),
          "Kohl and Stone (2004): t random +eps/0/-eps perturbations, per-parameter group "
          "averages, a normalised step eta (the AIBO walk).")
_register("hill_climbing", make_hill_climbing, HillClimbConfig(), HillClimbHParams(),
          "Hill climbing: the best of N Gaussian perturbations if it beats the re-evaluated "
          "incumbent.")
# Nelder-Mead never re-evaluates a vertex, so a lucky score stays best: 10 episodes.
_register("nelder_mead", make_nelder_mead, NelderMeadConfig(episodes_per_candidate=10),
          NelderMeadHParams(), "Nelder-Mead simplex (Lagarias et al. rules), one iteration "
          "per generation.")
_register("genetic", make_genetic, GAConfig(), GAHParams(),
          "Simple GA (Such et al. 2017): truncation selection, Gaussian mutation, elitism.")
_register("cem", make_cem, CEMConfig(), CEMHParams(extra_noise=0.1),
          "Cross-entropy method: elite mean and diagonal variance, smoothing, decaying "
          "extra noise (Szita and Lorincz 2006).")
_register("cmaes", make_cmaes, CMAESConfig(episodes_per_candidate=3), CMAESHParams(),
          "CMA-ES (Hansen's tutorial): weighted recombination, cumulative step-size "
          "adaptation, rank-one and rank-mu covariance updates; active=True adds negative "
          "weights (active CMA).")
_register("evosax", make_evosax, EvosaxConfig(), EvosaxHParams(),
          "Any evosax 0.3.2 distribution-based strategy (strategy=Open_ES, ARS, CMA_ES, ...; "
          "needs pgjax-rl[evosax]); evosax minimises, the adapter negates the fitness.")


def search_algo(name: str, network: Network | None = None, **config: Any) -> AlgoSpec:
    """A registered search algorithm with another policy network and/or other defaults of
    its static config: ``pgjax.train(env, search_algo("fdsa", network=gait))``.

    The copy keeps the registered algorithm's name and per-environment defaults, which
    apply over these defaults as over the registered ones (a setting given to
    ``pgjax.train`` overrides both).

    Args:
        name: a registered gradient-free algorithm (``pgjax algos``).
        network: a policy ``Network`` to search instead of ``policy``'s (its ``apply``
            returns a distribution; its parameters are the candidates).
        **config: defaults of the method's static settings (``pgjax algos NAME``
            lists them; hyperparameters and loop settings go to ``pgjax.train``).

    Returns:
        An ``AlgoSpec`` for ``pgjax.train`` and ``pgjax.make_trainer``.

    Raises:
        ValueError: for a name that is not a gradient-free method or a setting its config
            does not declare.
    """
    import dataclasses
    import functools

    from pgjax.algos import get_algo, unknown_settings

    spec = get_algo(name)
    if spec.rollout_mode != "candidates":
        raise ValueError(f"search_algo: {name!r} is not a gradient-free method")
    fields = {f.name for f in dataclasses.fields(spec.config)}
    others = sorted(k for k in config if k not in fields)
    undeclared = [k for k in others if k not in spec.settings()]
    if undeclared:
        raise unknown_settings(f"search_algo({name!r})'s config", spec, others)
    if others:  # declared, but hyperparameters or loop settings
        raise ValueError(f"search_algo: {', '.join(others)} "
                         f"{'is' if len(others) == 1 else 'are'} not static settings of "
                         f"{name}; give hyperparameters and loop settings to pgjax.train")
    base: Any = spec.make
    make = base if network is None else functools.partial(base, network=network)
    cfg = dataclasses.replace(spec.config, **config) if config else spec.config
    return dataclasses.replace(spec, make=make, config=cfg, base=name)


__all__ = [
    "CEMConfig",
    "CEMHParams",
    "CMAESConfig",
    "CMAESHParams",
    "CMAESState",
    "EvosaxConfig",
    "EvosaxHParams",
    "FDSAConfig",
    "GAConfig",
    "GAHParams",
    "GainHParams",
    "HillClimbConfig",
    "HillClimbHParams",
    "KohlStoneConfig",
    "KohlStoneHParams",
    "NelderMeadConfig",
    "NelderMeadHParams",
    "OpenAIESConfig",
    "OpenAIESHParams",
    "RandomSearchConfig",
    "RandomSearchHParams",
    "SPSAConfig",
    "SearchOutput",
    "SearchSettings",
    "SearchState",
    "SearchTrainConfig",
    "Searcher",
    "ars_step",
    "cem_step",
    "centered_ranks",
    "cmaes_constants",
    "cmaes_step",
    "es_gradient",
    "fdsa_candidates",
    "fdsa_gradient",
    "from_evosax",
    "gains",
    "hill_climb_step",
    "kohl_stone_step",
    "make_cem",
    "make_cmaes",
    "make_evosax",
    "make_fdsa",
    "make_genetic",
    "make_hill_climbing",
    "make_kohl_stone",
    "make_nelder_mead",
    "make_openai_es",
    "make_random_search",
    "make_search_learner",
    "make_spsa",
    "mirrored",
    "nelder_mead_points",
    "nelder_mead_step",
    "run_search",
    "search_algo",
    "searcher_factory",
    "split_mirrored",
    "spsa_gradient",
    "truncation_selection",
]
