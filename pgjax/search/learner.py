"""Gradient-free search as a learner of the one trainer.

``make_search_learner(env_spec, config, shape, make_searcher)`` wraps a ``Searcher`` over
the flat parameters of a policy network into a ``Learner`` with ``rollout_mode =
"candidates"``: each iteration the trainer rolls out ``episodes_per_candidate`` episodes of
every candidate (``vmap`` over candidates and over episodes, one loop that stops when every
episode has ended), the fitness is each candidate's mean undiscounted return, and
``update`` tells the searcher and asks for the next candidates, all in the same compiled
loop. ``act`` and ``distribution`` are the policy of the searcher's current solution
(``Searcher.mean``), so evaluation, ``Result.policy`` and ``export_policy`` work as for
gradient learners.

Observation normalisation (``normalize_observations``, ARS's V2): the candidates act on
``(x - mu) / sigma`` with ``mu`` and ``sigma^2`` the mean and diagonal (population)
variance of every observation the candidates have acted on since training began, merged
once per iteration; a coordinate whose variance is below ``1e-8`` is mapped to 0; before
any observation has been seen the map is the identity; evaluation never updates it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from pgjax.distributions import env_action as to_env_action
from pgjax.envs.core import Environment, EnvSpec
from pgjax.nets import ACTIVATIONS, GaussianHead, Network, make_policy
from pgjax.normalize import merge_moments
from pgjax.ops import all_finite
from pgjax.rollout import EpisodeReturns, reset_batch, rollout_returns
from pgjax.search.core import Searcher
from pgjax.settings import check_fields, setting
from pgjax.types import Array, Learner, Metrics, Population, PRNGKey, RunShape

POLICIES = ("linear", "mlp")
MIN_VARIANCE = 1e-8


@dataclass(frozen=True)
class SearchSettings:
    """The settings every gradient-free method's config shares (its first fields)."""

    policy: str = setting("linear", "policy network: linear (no bias, zeros at start, as "
                          "ARS) or mlp", choices=POLICIES)
    hidden_sizes: tuple[int, ...] = setting((16,), "hidden layer sizes of an mlp policy",
                                            low=1, min_items=1)
    activation: str = setting("tanh", "hidden activation of an mlp policy",
                              choices=tuple(ACTIVATIONS))
    episodes_per_candidate: int = setting(1, "episodes averaged into each candidate's "
                                          "fitness", low=1)
    common_random_numbers: bool = setting(False, "the candidates of one iteration see the "
                                          "same environment keys (resets, steps and sampled "
                                          "actions of each episode slot)")
    normalize_observations: bool = setting(False, "act on observations normalised by the "
                                           "running mean and variance of all states seen "
                                           "(ARS V2)")
    reward_shift: float = setting(0.0, "subtracted from every training reward (ARS: 1 for "
                                  "Hopper, Walker2d and Ant); evaluation uses the true reward")
    sample_actions: bool = setting(False, "candidates sample from the policy's distribution "
                                   "instead of acting with its mode (needed where J is the "
                                   "return of a stochastic policy)")
    init_log_std: float = setting(0.0, "log-std of sampled Gaussian actions "
                                  "(sample_actions, Box actions)")
    center_episodes: int = setting(0, "greedy episodes of the current solution after every "
                                   "iteration, reported as center_return (0: none)", low=0)

    def __post_init__(self) -> None:
        check_fields(self)


class ObsFilter(NamedTuple):
    """Running mean and diagonal variance of the observations seen (``num_seen`` of them)."""

    num_seen: Array
    mean: Array
    var: Array


def init_filter(shape: tuple[int, ...]) -> ObsFilter:
    """No observation seen: the identity map."""
    return ObsFilter(jnp.zeros((), jnp.float32), jnp.zeros(shape, jnp.float32),
                     jnp.ones(shape, jnp.float32))


def merge_filter(f: ObsFilter, count: Array, mean: Array, var: Array) -> ObsFilter:
    """Merge a batch's ``count``, ``mean`` and population ``var`` (Chan et al.): the result
    is the mean and variance of all observations of both."""
    new = ObsFilter(*merge_moments(f.num_seen, f.mean, f.var, count, mean, var))
    return jax.tree.map(lambda a, b: jnp.where(count > 0, b, a), f, new)


def apply_filter(f: ObsFilter, obs: Array) -> Array:
    """``(obs - mean) / sqrt(var)``, 0 where ``var < 1e-8``; the identity while
    ``num_seen == 0``."""
    x = jnp.asarray(obs, jnp.float32)
    scale = jnp.where(f.var < MIN_VARIANCE, 0.0, jax.lax.rsqrt(jnp.maximum(f.var,
                                                                           MIN_VARIANCE)))
    return jnp.where(f.num_seen > 0, (x - f.mean) * scale, x)


class FlatParams(NamedTuple):
    """The network's parameters as one vector: ``D`` values and the map back."""

    num_params: int
    unravel: Callable[[Array], Any]


def flat_params(network: Network, dummy_obs: Array) -> FlatParams:
    """``D`` and ``unravel(x[D]) -> params`` of ``network``, from its parameters' shapes
    (nothing is computed; ``jax.flatten_util.ravel_pytree``'s order)."""
    shapes = jax.eval_shape(network.init, jax.random.key(0), dummy_obs)
    leaves, treedef = jax.tree.flatten(shapes)
    sizes = [math.prod(leaf.shape) for leaf in leaves]

    def unravel(x: Array) -> Any:
        parts, start = [], 0
        for leaf, size in zip(leaves, sizes, strict=True):
            parts.append(x[start:start + size].reshape(leaf.shape).astype(leaf.dtype))
            start += size
        return jax.tree.unflatten(treedef, parts)

    return FlatParams(int(sum(sizes)), unravel)


def search_policy(spec: EnvSpec, config: SearchSettings) -> Network:
    """The policy network ``config`` describes: Gaussian heads have a fixed std (no
    parameter), so the candidates are the mean's parameters only."""
    head = GaussianHead(0, "param", config.init_log_std, learn_std=False)
    return make_policy(spec.observation_space, spec.action_space, config.policy,
                       config.hidden_sizes, config.activation, gaussian=head)


def candidate_actions(key: PRNGKey, network: Network, unravel: Callable[[Array], Any],
                      candidates: Array, obs: Array, episodes: int, sample: bool = False,
                      common_random_numbers: bool = False) -> Array:
    """The actions of ``P`` candidate policies in their ``E`` episode slots each.

    Args:
        key: PRNG key of sampled actions.
        network: the policy network; ``unravel`` maps a flat ``[D]`` vector to its params.
        candidates: ``[P, D]``.
        obs: ``[P * E, ...]`` observations, candidate-major (slot ``b`` is candidate
            ``b // E``).
        episodes: ``E``.
        sample: sample from each policy's distribution instead of taking its mode.
        common_random_numbers: slot ``e`` samples with the same key for every candidate.

    Returns:
        ``[P * E, ...]`` actions.
    """
    num = candidates.shape[0]
    grouped = obs.reshape((num, episodes) + obs.shape[1:])
    dist = jax.vmap(network.apply)(jax.vmap(unravel)(candidates), grouped)
    if sample and common_random_numbers:
        ep_keys = jax.random.split(key, episodes)
        action = jax.vmap(lambda d: jax.vmap(lambda de, k: de.sample(k))(d, ep_keys))(dist)
    elif sample:
        action = jax.vmap(lambda d, k: d.sample(k))(dist, jax.random.split(key, num))
    else:
        action = dist.mode()
    return action.reshape((num * episodes,) + action.shape[2:])  # type: ignore[no-any-return]


def candidate_returns(key: PRNGKey, env: Environment, env_params: Any, network: Network,
                      candidates: Array, episodes: int, max_steps: int, sample: bool = True,
                      common_random_numbers: bool = True) -> Array:
    """Monte-Carlo returns of candidate policies, rolled out as the trainer rolls out a
    population (``rollout_returns``, candidate-major slots, the same key layout), without
    observation normalisation or reward shift.

    With common random numbers every candidate sees the same ``E`` resets, environment
    steps and action noise, so differences between candidates are not masked by the
    episodes' luck. The defaults (sampled actions, common random numbers) estimate the
    return ``J`` of stochastic policies, as the finite-difference examples need; the
    trainer's defaults are greedy actions and independent episodes.

    Args:
        key: PRNG key of the resets, steps and actions.
        env, env_params: the environment (no automatic reset needed).
        network: the policy network whose flat parameters the candidates are.
        candidates: ``[P, D]``.
        episodes: ``E`` episodes per candidate.
        max_steps: the cut ``T`` of every episode.
        sample: sample actions (else the distribution's mode).
        common_random_numbers: share the ``E`` episodes' randomness across candidates.

    Returns:
        ``[P, E]`` undiscounted returns.
    """
    obs_space = env.spec.observation_space
    flat = flat_params(network, jnp.zeros((1,) + tuple(obs_space.shape), obs_space.dtype))
    num = candidates.shape[0]
    k_reset, k_run = jax.random.split(key)
    groups = episodes if common_random_numbers else None

    def act(k: PRNGKey, obs: Array) -> tuple[Array, Array]:
        a = candidate_actions(k, network, flat.unravel, candidates, obs, episodes, sample,
                              common_random_numbers)
        return a, jnp.zeros(a.shape[:1], jnp.float32)

    res = population_returns(k_reset, k_run, env, env_params, act, num * episodes, max_steps,
                             to_env_action(env.spec.action_space, squash=False), groups)
    return res.returns.reshape(num, episodes)


def population_returns(k_reset: PRNGKey, k_run: PRNGKey, env: Environment, env_params: Any,
                       act_fn: Callable[[PRNGKey, Array], tuple[Array, Array]],
                       num_envs: int, max_steps: int, env_action: Any,
                       key_groups: int | None) -> EpisodeReturns:
    """The episodes of a population (the one candidate evaluation of the trainer and of
    ``candidate_returns``): ``num_envs`` fresh resets (key ``b mod key_groups`` each
    with common random numbers) rolled out to their ends or ``max_steps``
    (``rollout_returns``)."""
    return rollout_returns(k_run, env, env_params, act_fn,
                           reset_batch(k_reset, env, env_params, num_envs, key_groups),
                           max_steps, env_action, key_groups)


@dataclass(frozen=True)
class SearchLoop:
    """A gradient-free learner's loop in the trainer (``pgjax.types.Loop``): each
    iteration the episodes of its ``population``'s candidates (the bare environment: the
    fitness needs returns only), then ``update`` (tell, then ask), and the current
    solution's greedy episodes as ``center_return`` when the method asks for them."""

    population: Population

    @property
    def nan_only(self) -> bool:
        return True  # a diverged candidate's fitness is -inf on purpose

    def state_finite(self, learner_state: Any) -> Array:
        # Every float of the state is finite (the candidates, the search mean, step sizes,
        # the optimiser's moments, the observation filter), except scores: fields whose
        # name says fitness or values may hold -inf or inf on purpose (a diverged
        # candidate's score, Nelder-Mead's unscored vertices), never NaN.
        ok = jnp.asarray(True)
        for path, leaf in jax.tree_util.tree_flatten_with_path(learner_state)[0]:
            name = jax.tree_util.keystr(path).lower()
            scores = "fitness" in name or "values" in name
            ok = ok & all_finite(leaf, nan_only=scores)
        return ok

    @property
    def splits_envs(self) -> bool:
        return False  # the candidates' episodes are one batch

    @property
    def num_envs(self) -> int:
        """``P x E``: every candidate's episode slots."""
        return int(self.population.num_candidates) * int(self.population.episodes_per_candidate)

    def rollout_env(self, env: Environment) -> Environment:
        return env

    def iterate(self, trainer: Any, key: PRNGKey, carry: Any, hparams: Any, params: Any
                ) -> tuple[Any, Metrics]:
        from pgjax.trainer import TrainCarry

        learner, env, pop = trainer.learner, trainer.env, self.population
        k_reset, k_roll, k_update, k_center = jax.random.split(key, 4)
        state = carry.learner_state
        groups = pop.episodes_per_candidate if pop.common_random_numbers else None

        def act_fn(k: PRNGKey, obs: Any) -> tuple[Array, Array]:
            return pop.act(k, state, obs)  # type: ignore[no-any-return]

        res = population_returns(k_reset, k_roll, env, params, act_fn, trainer.num_envs,
                                 trainer.num_steps, learner.env_action, groups)
        state, learner_metrics = learner.update(state, res, k_update, None)
        env_steps = carry.env_steps + jnp.sum(res.lengths).astype(jnp.float32)
        metrics = dict(learner_metrics)
        metrics.update(
            episode_return=jnp.mean(res.returns),
            episode_length=jnp.mean(res.lengths.astype(jnp.float32)),
            num_episodes=jnp.asarray(trainer.num_envs, jnp.int32),
            env_steps=env_steps,
            simulated_steps=res.simulated_steps,
        )
        if pop.center_episodes > 0:
            k_reset, k_run = jax.random.split(k_center)

            def greedy(k: PRNGKey, obs: Any) -> tuple[Array, Array]:
                return learner.act(k, state, obs, True)  # type: ignore[no-any-return]

            center = population_returns(k_reset, k_run, env, params, greedy,
                                        pop.center_episodes, trainer.eval_max_steps,
                                        learner.env_action, None)
            metrics["center_return"] = jnp.mean(center.returns)
        return TrainCarry(state, carry.rollout, carry.iteration + 1, env_steps,
                          carry.key), metrics

    def describe(self, trainer: Any) -> str:
        pop = self.population
        steps = trainer.num_iterations * trainer.steps_per_iteration
        return (f"{trainer.num_iterations} generations of {pop.num_candidates} "
                f"candidates x {pop.episodes_per_candidate} episode(s) of at most "
                f"{trainer.num_steps} steps = at most {steps:,} steps per run")


def worst_for_nan(fitness: Array) -> Array:
    """``fitness[P]`` with NaN (a diverged simulation) replaced by the generation's worst
    finite value (0 if none is finite), so that every method ranks it last and no update
    turns the solution into NaN."""
    finite = jnp.isfinite(fitness) | (fitness == -jnp.inf)
    worst = jnp.min(jnp.where(finite, fitness, jnp.inf))
    worst = jnp.where(jnp.isfinite(worst), worst, 0.0)
    return jnp.where(jnp.isnan(fitness), worst, fitness)


class SearchState(NamedTuple):
    """A gradient-free learner's state: the searcher's, the candidates it asked for and
    the observation filter."""

    search: Any
    candidates: Array
    obs_filter: ObsFilter


MakeSearcher = Callable[[Any, int, int], Searcher]


def _obs_filter(state: SearchState) -> ObsFilter:
    """Where a search state keeps its observation filter (``Learner.observation_stats``)."""
    return state.obs_filter


def make_search_learner(env_spec: EnvSpec, config: SearchSettings, shape: RunShape,
                        make_searcher: MakeSearcher, network: Network | None = None
                        ) -> Learner:
    """A ``Learner`` running ``make_searcher(config, D, shape.num_iterations)`` on the flat
    parameters of a policy network.

    Args:
        env_spec: the environment's spaces.
        config: the method's config (a ``SearchSettings`` subclass).
        shape: the run's shape (``num_iterations`` is the number of generations).
        make_searcher: the method's factory.
        network: a policy network to search instead of ``config.policy``'s (any
            ``Network`` whose ``apply`` returns a distribution: an open-loop gait, a
            custom MLP).

    Raises:
        ValueError: for a policy without parameters (before anything is compiled).
    """
    net = network if network is not None else search_policy(env_spec, config)
    obs_space = env_spec.observation_space
    dummy = jnp.zeros((1,) + tuple(obs_space.shape), obs_space.dtype)
    flat = flat_params(net, dummy)
    if flat.num_params == 0:
        raise ValueError("the policy has no parameters to search (D = 0): give a network "
                         "with at least one parameter")
    searcher = make_searcher(config, flat.num_params, int(shape.num_iterations))
    num_candidates = int(searcher.num_candidates)
    episodes = int(config.episodes_per_candidate)
    normalize = bool(config.normalize_observations)
    crn = bool(config.common_random_numbers)
    obs_shape = tuple(obs_space.shape)
    env_action = to_env_action(env_spec.action_space, squash=False)  # clip Box actions

    def normed(state: SearchState, obs: Array) -> Array:
        return apply_filter(state.obs_filter, obs) if normalize else obs

    def init(key: PRNGKey, hparams: Any) -> SearchState:
        k_net, k_search, k_ask = jax.random.split(key, 3)
        x0 = ravel_pytree(net.init(k_net, dummy))[0].astype(jnp.float32)  # flat_params' order
        s = searcher.init(k_search, x0, hparams)
        candidates, s = searcher.ask(s, k_ask)
        return SearchState(s, candidates, init_filter(obs_shape))

    def center_distribution(state: SearchState, obs: Array) -> Any:
        return net.apply(flat.unravel(searcher.mean(state.search)), normed(state, obs))

    def act(key: PRNGKey, state: SearchState, obs: Array, deterministic: bool = False
            ) -> tuple[Array, Array]:
        dist = center_distribution(state, obs)
        action = dist.mode() if deterministic else dist.sample(key)
        return action, jnp.zeros(action.shape[:1], jnp.float32)

    def population_act(key: PRNGKey, state: SearchState, obs: Array) -> tuple[Array, Array]:
        action = candidate_actions(key, net, flat.unravel, state.candidates,
                                   normed(state, obs), episodes, config.sample_actions, crn)
        return action, jnp.zeros(action.shape[:1], jnp.float32)

    def update(state: SearchState, batch: EpisodeReturns, key: PRNGKey, hparams: Any
               ) -> tuple[SearchState, Metrics]:
        shifted = batch.returns - config.reward_shift * batch.lengths.astype(jnp.float32)
        fitness = worst_for_nan(jnp.mean(shifted.reshape(num_candidates, episodes), axis=1))
        s, metrics = searcher.tell(state.search, state.candidates, fitness)
        obs_filter = state.obs_filter
        if normalize:
            obs_filter = merge_filter(obs_filter, batch.obs_count, batch.obs_mean,
                                      batch.obs_var)
        candidates, s = searcher.ask(s, key)
        out = dict(metrics, fitness_mean=jnp.mean(fitness), fitness_max=jnp.max(fitness))
        return SearchState(s, candidates, obs_filter), out

    population = Population(population_act, num_candidates, episodes, crn,
                            int(config.center_episodes))
    return Learner(init=init, act=act, update=update, rollout_mode="candidates",
                   distribution=center_distribution, value=None, spec=env_spec,
                   env_action=env_action, loop=SearchLoop(population),
                   observation_stats=_obs_filter if normalize else None)


def searcher_factory(make: MakeSearcher) -> Callable[..., Learner]:
    """The ``AlgoSpec.make`` of a search method: ``make(env_spec, config, shape)``."""
    return functools.partial(make_search_learner, make_searcher=make)
