"""Shared data types: time steps, transitions, metrics and key aliases.

Everything here is a pytree (NamedTuple), so it passes through ``jit``, ``vmap`` and
``lax.scan`` unchanged.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import jax

PRNGKey = jax.Array
Array = jax.Array
Metrics = dict[str, Array]


class DependencyError(ImportError):
    """A package pgjax needs here is missing or of a version that does not work; the
    message is one line naming the versions and the command that fixes it (the CLI prints
    it as ``pgjax: error: ...`` without a traceback)."""


class TimeStep(NamedTuple):
    """What an environment returns from ``reset`` and ``step``.

    Attributes:
        obs: the observation the agent acts on next. After an automatic reset this is the
            first observation of the new episode.
        reward: scalar float32 reward of the transition (0 after ``reset``).
        terminated: a true end of the episode; never bootstrap past it.
        truncated: the episode was cut (time limit); bootstrap from ``final_obs``.
        final_obs: the observation the transition really reached. It differs from
            ``obs`` only on a step where an automatic reset fired.
        info: environment extras (a dict of arrays with a fixed structure).
    """

    obs: Any
    reward: Array
    terminated: Array
    truncated: Array
    final_obs: Any
    info: dict[str, Any]


class EpisodeInfo(NamedTuple):
    """Per-step record of completed episodes, written by ``EpisodeStats``.

    Attributes:
        done: true on the last step of an episode (terminated or truncated).
        episode_return: undiscounted return of the episode that ended on this step; only
            meaningful where ``done`` is true.
        episode_length: number of steps of that episode; only meaningful where ``done``.
    """

    done: Array
    episode_return: Array
    episode_length: Array


class Transition(NamedTuple):
    """One step of experience as stored by ``rollout``; leaves have leading ``[T, B]``.

    Attributes:
        obs: observation the action was chosen from.
        action: the action taken.
        reward: reward received.
        terminated: the step ended the episode for real.
        truncated: the step was the last before a cut (time limit or rollout end in
            episode mode).
        final_obs: the observation actually reached (pre-reset).
        valid: false for padding steps (after the episode ended in episode mode).
        log_prob: log-probability of the action under the behaviour policy.
        episode: ``EpisodeInfo`` of episodes completed on this step.
        info: environment extras.
        memory: the memory the policy chose the action with, before it saw ``obs``
            (zeros at an episode's first step); ``None`` for a policy without memory.
    """

    obs: Any
    action: Array
    reward: Array
    terminated: Array
    truncated: Array
    final_obs: Any
    valid: Array
    log_prob: Array
    episode: EpisodeInfo
    info: dict[str, Any]
    memory: Any = None


class RunShape(NamedTuple):
    """The shape of a training run, given to every learner factory by the trainer.

    Attributes:
        num_envs: parallel environments ``B`` per rollout.
        num_steps: rollout length ``T`` (steps per environment per iteration).
        num_iterations: iterations (rollouts and updates) of the run.
    """

    num_envs: int
    num_steps: int
    num_iterations: int


class Population(NamedTuple):
    """What the trainer needs to evaluate a gradient-free learner's candidates.

    Attributes:
        act: ``act(key, state, obs[B, ...]) -> (action[B, ...], _)``, each of the
            ``B = P x E`` environment slots acting with its candidate's policy (slots are
            candidate-major: slot ``b`` belongs to candidate ``b // E``).
        num_candidates: ``P``.
        episodes_per_candidate: ``E``.
        common_random_numbers: the ``P`` candidates of one iteration see the same ``E``
            environment keys (resets and steps).
        center_episodes: episodes of the search's current solution (greedy) evaluated
            after every update and reported as ``center_return`` (0: none); their steps
            are not counted in ``env_steps``.
    """

    act: Any
    num_candidates: int
    episodes_per_candidate: int = 1
    common_random_numbers: bool = False
    center_episodes: int = 0


class Loop(Protocol):
    """How a method runs in the one trainer (``Learner.loop``): the trainer never asks
    which kind of method it holds, it runs the method's loop (``GradientLoop`` of
    ``pgjax.trainer``, ``SearchLoop`` of ``pgjax.search.learner``).

    Attributes:
        nan_only: only NaN counts as non-finite in the method's fitness metrics (names
            holding ``fitness``: gradient-free methods score a diverged candidate -inf on
            purpose); every other metric must be finite.
        num_envs: the environments the loop steps per iteration, when it fixes them
            (``None``: the run shape's ``num_envs``).
        splits_envs: whether that batch may be split over devices (``env_devices``).
    """

    @property
    def nan_only(self) -> bool: ...

    @property
    def num_envs(self) -> int | None: ...

    @property
    def splits_envs(self) -> bool: ...

    def rollout_env(self, env: Any) -> Any:
        """The stack the method's rollouts step (the trainer resets it at ``init``)."""

    def state_finite(self, learner_state: Any) -> Any:
        """Whether one run's learner state is sound (a ``[]`` boolean array): the driver
        stops the run with ``NonFiniteError`` when it is not."""

    def iterate(self, trainer: Any, key: PRNGKey, carry: Any, hparams: Any,
                env_params: Any) -> tuple[Any, Metrics]:
        """One iteration from the ``TrainCarry`` ``carry`` with the iteration's key;
        ``trainer`` gives the run's environment, shape and layout."""

    def describe(self, trainer: Any) -> str:
        """What one run is, in words (``Plan.describe``)."""


class Learner(NamedTuple):
    """A gradient method as a bundle of pure functions (built by a factory).

    Factories have the signature ``make(env_spec, config, shape: RunShape) -> Learner``;
    the trainer calls them with the run's shape, so nothing copies loop settings into
    learner configs.

    Attributes:
        init: ``init(key, hparams) -> state``.
        act: ``act(key, state, obs[B, ...], deterministic=False) -> (action[B, ...],
            log_prob[B])``; the key comes first, as in every random function.
        update: ``update(state, batch: Transition[T, B], key, hparams) -> (state, metrics)``
            (gradient-free learners: ``batch`` is the population's ``EpisodeReturns`` and
            ``hparams`` is ``None``: their searcher keeps its hyperparameters in its state).
        rollout_mode: ``"episodes"`` (each update sees whole episodes, started afresh),
            ``"stream"`` (environments continue across updates) or ``"candidates"``
            (gradient-free search, whose ``SearchLoop`` gives ``update`` the
            ``EpisodeReturns`` of its candidates' episodes, not transitions).
        distribution: ``distribution(state, obs[B, ...])`` the policy's action distribution,
            with any observation normalisation applied as when acting.
        value: ``value(state, obs[B, ...]) -> [B]`` the critic or baseline (``None`` if the
            learner has none).
        spec: the ``EnvSpec`` the learner was built for (checked against the environment
            when the trainer is built; ``None`` skips that check).
        env_action: ``env_action(action[B, ...]) -> action[B, ...]``, the map from the
            learner's actions (what it stores and scores) to the environment's, applied
            only at the environment boundary: Gaussian actions clipped to a ``Box``, or
            tanh-squashed and scaled into it (``None``: the identity).
        loop: the method's own ``Loop`` (``None``: the trainer's loop of its
            ``rollout_mode``, ``"episodes"`` or ``"stream"``).
        observation_stats: ``observation_stats(state) -> record`` with ``mean`` and
            ``var`` fields, the observation statistics the policy normalises by (saved
            policies record them); ``None``: the policy does not normalise.
        initial_memory: a policy with memory (recurrent): ``initial_memory(B) -> memory``,
            a pytree of ``[B, ...]`` zeros, the state at every episode's start. Its ``act``
            is then ``act(key, state, obs[B, ...], deterministic, memory) -> (action,
            log_prob, memory)``: the memory after seeing ``obs``. The rollouts carry it
            (``RolloutCarry.memory``), reset it to zeros where an episode ends and store
            the memory each action was chosen with (``Transition.memory``). ``None``: a
            memoryless policy.
    """

    init: Any
    act: Any
    update: Any
    rollout_mode: str = "episodes"
    distribution: Any = None
    value: Any = None
    spec: Any = None
    env_action: Any = None
    loop: Loop | None = None
    observation_stats: Any = None
    initial_memory: Any = None
