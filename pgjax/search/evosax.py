"""Any evosax strategy as a pgjax ``Searcher`` (evosax 0.3.2, ``pip install 'pgjax-rl[evosax]'``).

The adapter wraps one of evosax's distribution-based algorithms (``Open_ES``, ``ARS``,
``CMA_ES``, ``SNES``, ``PGPE``, ``xNES``, ...: those with a search distribution whose
``mean`` is the current solution) in the ask/tell shape of ``pgjax.search.core``:

* the strategy is built once, on a flat dummy solution of ``D`` zeros, as
  ``cls(population_size=P, solution=zeros[D], **kwargs)``;
* ``init`` runs ``strategy.init(key, x0, params)`` with ``params =
  strategy.default_params`` (``std_init`` replaced by the hyperparameter where the
  strategy's params have one);
* ``ask`` runs ``strategy.ask(key, state, params)`` and keeps a key for the next ``tell``
  (evosax's ``tell`` takes one, pgjax's does not);
* ``tell`` runs ``strategy.tell(key, candidates, -fitness, state, params)``: **evosax
  minimises**, so the adapter negates the fitness and maximisation holds at the pgjax
  interface (a candidate with a higher return is a better one for every strategy).

Hyperparameters that evosax 0.3.2 takes as constructor arguments are turned into
vmappable state, so ``jax.vmap`` over ``EvosaxHParams`` sweeps them as for pgjax's own
methods:

* ``learning_rate``: strategies that take an ``optimizer`` get
  ``optax.inject_hyperparams(optax.adam)`` (or ``sgd``), its learning rate set in the
  optimizer's state at ``init`` (``optimizer="default"`` keeps evosax's own optimizer;
  strategies without one, such as ``CMA_ES``, ignore ``learning_rate``);
* ``std_init``: written into the strategy's ``Params.std_init`` where it has one (``CMA_ES``,
  ``SNES``, ``PGPE``, ...), and for strategies whose std follows a ``std_schedule``
  (``Open_ES``, ``ARS``, ...: evosax 0.3.2's ``ARS`` ignores its own ``Params.std_init``)
  the std is held constant at ``std_init`` after ``init`` and after every ``tell``, which is
  what evosax does with ``std_schedule=optax.constant_schedule(std_init)``. A
  ``std_schedule`` given in ``strategy_kwargs`` is left alone.

evosax is imported inside this module's functions only, never by ``import pgjax``.
Population-based algorithms (``SimpleGA``, ``PSO``, ``DifferentialEvolution``, ...) have
no mean and need an evaluated first population, which the ``Searcher`` shape does not
give, so they are refused with that reason.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from pgjax.algos import AlgoSpec
from pgjax.envs.registry import close_match
from pgjax.search.core import Searcher
from pgjax.search.learner import SearchSettings, searcher_factory
from pgjax.settings import check_fields, setting
from pgjax.trainer import SearchTrainConfig
from pgjax.types import Array, DependencyError, Metrics, PRNGKey

EVOSAX_VERSION = "0.3.2"
INSTALL_HINT = "pip install 'pgjax-rl[evosax]'"
OPTIMIZERS = ("adam", "sgd", "default")


@dataclass(frozen=True)
class EvosaxConfig(SearchSettings):
    """Static settings of the evosax adapter (``strategy`` is checked against evosax's
    registry when the searcher is built, before anything is compiled)."""

    strategy: str = setting("Open_ES", "name of an evosax 0.3.2 distribution-based "
                            "algorithm: Open_ES, ARS, CMA_ES, SNES, PGPE, xNES, ...")
    population_size: int = setting(64, "P, candidates per generation (even for the "
                                   "antithetic strategies)", low=1)
    optimizer: str = setting("adam", "optimizer of strategies that take one (Open_ES, ARS, "
                             "SNES, PGPE, ...), stepped with learning_rate; default: "
                             "evosax's own", choices=OPTIMIZERS)
    # Not declared settings (no text form): other constructor arguments of the strategy
    # as (name, value) pairs, and a strategy class to use instead of the registry's.
    strategy_kwargs: tuple[tuple[str, Any], ...] = ()
    strategy_class: Any = None

    def __post_init__(self) -> None:
        check_fields(self)
        if not isinstance(self.strategy_kwargs, tuple) or not all(
                isinstance(p, tuple) and len(p) == 2 and isinstance(p[0], str)
                for p in self.strategy_kwargs):
            raise ValueError(f"strategy_kwargs={self.strategy_kwargs!r} is not allowed: a "
                             "tuple of (name, value) pairs")
        for name in ("population_size", "solution"):
            if name in dict(self.strategy_kwargs):
                raise ValueError(f"strategy_kwargs may not hold {name!r}: the adapter "
                                 "sets it (population_size is a setting of its own)")


@struct.dataclass
class EvosaxHParams:
    """The numeric hyperparameters the adapter passes to the strategy (vmappable)."""

    std_init: float | Array = setting(0.1, "initial std of the search distribution "
                                      "(Params.std_init, or the constant std of Open_ES, "
                                      "ARS and other std_schedule strategies)",
                                      low=0.0, low_open=True)
    learning_rate: float | Array = setting(0.03, "step size of the optimizer (optimizer "
                                           "adam or sgd; ignored by strategies without "
                                           "one, such as CMA_ES)", low=0.0, low_open=True)

    def __post_init__(self) -> None:
        check_fields(self)


class EvosaxState(NamedTuple):
    """The strategy's own state and params, the key of the next ``tell`` and the hparams."""

    inner: Any
    params: Any
    tell_key: PRNGKey
    hparams: Any


def _algorithms() -> tuple[dict[str, type], dict[str, type]]:
    """evosax's distribution-based and population-based algorithms by name.

    Raises:
        ImportError: when evosax is not installed, naming the extra that installs it.
    """
    try:
        from evosax.algorithms import (
            distribution_based_algorithms,
            population_based_algorithms,
        )
    except ImportError as err:
        raise DependencyError(f"the evosax adapter needs evosax {EVOSAX_VERSION}, which is not "
                              f"installed: {INSTALL_HINT}") from err
    return dict(distribution_based_algorithms), dict(population_based_algorithms)


def evosax_strategies() -> list[str]:
    """The names of the evosax strategies the adapter runs (distribution-based ones)."""
    return sorted(_algorithms()[0])


def evosax_strategy(name: str) -> type:
    """The evosax class of a strategy name.

    Args:
        name: a key of evosax's ``distribution_based_algorithms`` (``"Open_ES"``, ...).

    Raises:
        ValueError: for an unknown name (with the closest name, if one is close) or a
            population-based algorithm.
        ImportError: when evosax is not installed.
    """
    dist, pop = _algorithms()
    if name in dist:
        return dist[name]
    allowed = ", ".join(sorted(dist))
    if name in pop:
        raise ValueError(f"strategy={name!r} is not allowed: it is a population-based "
                         "evosax algorithm (no mean, and its init needs an evaluated "
                         f"population); the adapter runs the distribution-based ones: "
                         f"{allowed}")
    close = close_match(name, sorted(dist))
    hint = f" (did you mean {close!r}?)" if close else ""
    raise ValueError(f"strategy={name!r} is not allowed{hint}: an evosax {EVOSAX_VERSION} "
                     f"distribution-based algorithm, one of {allowed}")


def _strategy_class(config: EvosaxConfig) -> type:
    if config.strategy_class is None:
        return evosax_strategy(config.strategy)
    from evosax.algorithms.distribution_based.base import DistributionBasedAlgorithm

    cls = config.strategy_class
    if not (inspect.isclass(cls) and issubclass(cls, DistributionBasedAlgorithm)):
        raise ValueError(f"strategy_class={cls!r} is not allowed: a subclass of evosax's "
                         "DistributionBasedAlgorithm")
    return cls  # type: ignore[no-any-return]


def _accepted_kwargs(cls: type, name: str, strategy_kwargs: tuple[tuple[str, Any], ...]
                     ) -> list[str]:
    """The constructor arguments of ``cls`` the adapter may pass; ``ValueError`` for any
    other name in ``strategy_kwargs``."""
    accepted = [p for p in inspect.signature(cls.__init__).parameters  # type: ignore[misc]
                if p not in ("self", "population_size", "solution")]
    unknown = sorted(set(dict(strategy_kwargs)) - set(accepted))
    if unknown:
        raise ValueError(f"strategy_kwargs {unknown} are not allowed for {name}: its "
                         f"constructor takes {accepted}")
    return accepted


def _strong(tree: Any) -> Any:
    """Every leaf as an array of its own dtype, not weakly typed: evosax builds some state
    from Python numbers (``generation_counter=0``), and a scan carry must keep its types."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.asarray(x).dtype), tree)


def make_evosax(config: EvosaxConfig, num_params: int, num_generations: int) -> Searcher:
    """The ``Searcher`` running ``config.strategy`` over ``num_params`` parameters.

    Args:
        config: the adapter's settings.
        num_params: ``D``.
        num_generations: unused (evosax's strategies take no horizon).

    Returns:
        A ``Searcher`` with ``P = config.population_size`` candidates ``[P, D]``; fitness
        is maximised (evosax is told ``-fitness``).

    Raises:
        ValueError: for an unknown strategy (with a close match), constructor arguments it
            does not take, or a strategy evosax refuses to build for ``P`` and ``D`` (an
            odd population for an antithetic one), all before anything is compiled.
        ImportError: when evosax is not installed (``pip install 'pgjax-rl[evosax]'``).
    """
    cls = _strategy_class(config)
    name = config.strategy
    accepted = _accepted_kwargs(cls, name, config.strategy_kwargs)
    kwargs = dict(config.strategy_kwargs)
    inject_lr = ("optimizer" in accepted and "optimizer" not in kwargs
                 and config.optimizer != "default")
    if inject_lr:
        make_opt = getattr(optax, config.optimizer)
        kwargs["optimizer"] = optax.inject_hyperparams(make_opt)(learning_rate=1.0)
    constant_std = "std_schedule" in accepted and "std_schedule" not in kwargs
    if constant_std:
        kwargs["std_schedule"] = optax.constant_schedule(1.0)  # replaced by std_init
    P = int(config.population_size)
    try:
        strategy = cls(population_size=P, solution=jnp.zeros((num_params,), jnp.float32),
                       **kwargs)
    except (AssertionError, TypeError, ValueError) as err:
        raise ValueError(f"strategy={name!r} cannot be built with population_size={P} "
                         f"for {num_params} parameters: {err or type(err).__name__}"
                         ) from None

    def set_std(inner: Any, hparams: EvosaxHParams) -> Any:
        if constant_std and hasattr(inner, "std"):
            std = jnp.broadcast_to(jnp.asarray(hparams.std_init, jnp.float32),
                                   jnp.shape(inner.std))
            return inner.replace(std=std)
        return inner

    def init(key: PRNGKey, x0: Array, hparams: EvosaxHParams) -> EvosaxState:
        params = strategy.default_params
        if hasattr(params, "std_init"):
            params = params.replace(std_init=jnp.asarray(hparams.std_init, jnp.float32))
        k_init, k_tell = jax.random.split(key)
        inner = strategy.init(k_init, jnp.asarray(x0, jnp.float32), params)
        inner = set_std(inner, hparams)
        opt_state: Any = getattr(inner, "opt_state", None)
        if inject_lr and hasattr(opt_state, "hyperparams"):
            lr = jnp.asarray(hparams.learning_rate, jnp.float32)
            inner = inner.replace(opt_state=opt_state._replace(
                hyperparams={**opt_state.hyperparams, "learning_rate": lr}))
        return _strong(EvosaxState(inner, params, k_tell, hparams))

    def ask(state: EvosaxState, key: PRNGKey) -> tuple[Array, EvosaxState]:
        k_ask, k_tell = jax.random.split(key)
        population, inner = strategy.ask(k_ask, state.inner, state.params)
        cands = jnp.asarray(population, jnp.float32)
        return cands, state._replace(inner=_strong(inner), tell_key=k_tell)

    def tell(state: EvosaxState, candidates: Array, fitness: Array
             ) -> tuple[EvosaxState, Metrics]:
        inner, _ = strategy.tell(state.tell_key, candidates, -jnp.asarray(fitness),
                                 state.inner, state.params)
        inner = _strong(set_std(inner, state.hparams))
        metrics = {"mean_norm": jnp.linalg.norm(inner.mean),
                   "step_norm": jnp.linalg.norm(inner.mean - state.inner.mean)}
        if hasattr(inner, "std"):
            metrics["std"] = jnp.mean(jnp.asarray(inner.std, jnp.float32))
        return state._replace(inner=inner), metrics

    searcher = Searcher(init, ask, tell, lambda s: s.inner.mean, P)
    _check_shapes(searcher, name, num_params)
    return searcher


def _check_shapes(searcher: Searcher, name: str, num_params: int) -> None:
    """Trace ``init`` and ``ask`` abstractly (nothing is compiled): the mean must be
    ``[D]`` and the candidates ``[P, D]``."""
    x0 = jax.ShapeDtypeStruct((num_params,), jnp.float32)
    try:
        state = jax.eval_shape(searcher.init, jax.random.key(0), x0, EvosaxHParams())
        cands, _ = jax.eval_shape(searcher.ask, state, jax.random.key(1))
    except (AssertionError, TypeError, ValueError) as err:
        raise ValueError(f"strategy={name!r} does not run through the adapter: {err}"
                         ) from None
    mean_shape = tuple(searcher.mean(state).shape)
    want = (searcher.num_candidates, num_params)
    if mean_shape != (num_params,) or tuple(cands.shape) != want:
        raise ValueError(f"strategy={name!r} is not allowed: its mean is {mean_shape} and "
                         f"its population {tuple(cands.shape)}, the adapter needs "
                         f"({num_params},) and {want} (one search distribution)")


def from_evosax(strategy: str | type, population_size: int = 64, *,
                optimizer: str = "adam", std_init: float = 0.1, learning_rate: float = 0.03,
                train: SearchTrainConfig | None = None, **strategy_kwargs: Any) -> AlgoSpec:
    """An ``AlgoSpec`` running an evosax strategy through ``pgjax.train``.

    ``pgjax.train("CartPole-v1", from_evosax("CMA_ES", 32, std_init=0.5),
    num_generations=50, policy="mlp")``; the policy and evaluation settings
    (``SearchSettings``, ``SearchTrainConfig``) are given to ``pgjax.train`` as usual.

    Args:
        strategy: an evosax strategy name (``"Open_ES"``) or a subclass of evosax's
            ``DistributionBasedAlgorithm``.
        population_size: ``P``.
        optimizer: ``"adam"``, ``"sgd"`` or ``"default"`` (see ``EvosaxConfig``).
        std_init, learning_rate: the default ``EvosaxHParams``.
        train: the default loop settings (50 generations, 20 evaluation episodes).
        **strategy_kwargs: other constructor arguments of the strategy
            (``use_antithetic_sampling=False``, ``fitness_shaping_fn=...``).

    Raises:
        ValueError: for an unknown strategy (with a close match) or constructor arguments
            it does not take, at once.
        ImportError: when evosax is not installed (``pip install 'pgjax-rl[evosax]'``).
    """
    if isinstance(strategy, str):
        config = EvosaxConfig(strategy=strategy, population_size=population_size,
                              optimizer=optimizer,
                              strategy_kwargs=tuple(sorted(strategy_kwargs.items())))
    else:
        config = EvosaxConfig(strategy=getattr(strategy, "__name__", "custom"),
                              population_size=population_size, optimizer=optimizer,
                              strategy_kwargs=tuple(sorted(strategy_kwargs.items())),
                              strategy_class=strategy)
    _accepted_kwargs(_strategy_class(config), config.strategy, config.strategy_kwargs)
    hparams = EvosaxHParams(std_init=std_init, learning_rate=learning_rate)
    loop = train or SearchTrainConfig(num_generations=50, eval_episodes=20)
    return AlgoSpec(searcher_factory(make_evosax), config, hparams, loop,
                    f"evosax {config.strategy} (population {population_size})", "candidates")


__all__ = [
    "EvosaxConfig",
    "EvosaxHParams",
    "EvosaxState",
    "evosax_strategies",
    "evosax_strategy",
    "from_evosax",
    "make_evosax",
]
