"""Environment protocol and conventions.

An environment is an immutable object with pure functions::

    state, timestep = env.reset(key, params)
    state, timestep = env.step(key, state, action, params)

``params`` is a pytree of values (vmappable); shapes are fixed at construction. The state
never holds a PRNG key. Subclasses implement ``reset_env`` and ``step_env``; the public
``step`` adds an eager check of the action against the action space (skipped under
tracing, where no Python error can be raised).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.envs.spaces import Box, Discrete
from pgjax.types import Array, PRNGKey, TimeStep


class EnvSpec(NamedTuple):
    """Static description of an environment that learners are built from."""

    observation_space: Discrete | Box
    action_space: Discrete | Box


class TabularModel(NamedTuple):
    """The model of a finite MDP, used by ``pgjax.exact``.

    Attributes:
        transitions: ``[S, A, S]`` probabilities P(s' | s, a); rows of terminal states are 0.
        rewards: ``[S, A]`` expected reward of taking a in s.
        start: ``[S]`` start distribution.
        obs: ``[S, *obs_shape]`` the observation emitted in each state.
        terminal: ``[S]`` boolean, absorbing terminal states.
        gamma: the discount of the problem (1.0 for episodic tasks).
    """

    transitions: Array
    rewards: Array
    start: Array
    obs: Array
    terminal: Array
    gamma: float


def _is_concrete(x: Any) -> bool:
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(x))


class Environment:
    """Base class of pgjax environments (pure functions, immutable object)."""

    name: str = "Environment"

    @property
    def default_params(self) -> Any:
        """The default ``EnvParams`` pytree."""
        raise NotImplementedError

    @property
    def observation_space(self) -> Discrete | Box:
        raise NotImplementedError

    @property
    def action_space(self) -> Discrete | Box:
        raise NotImplementedError

    @property
    def spec(self) -> EnvSpec:
        return EnvSpec(self.observation_space, self.action_space)

    @property
    def max_episode_steps(self) -> int | None:
        """The time limit, when a ``TimeLimit`` wrapper sets one."""
        return None

    @property
    def unwrapped(self) -> Environment:
        return self

    def unwrapped_state(self, state: Any) -> Any:
        """The state of ``self.unwrapped`` inside ``state`` (this environment's own state;
        wrappers reach through theirs)."""
        return state

    def reset(self, key: PRNGKey, params: Any) -> tuple[Any, TimeStep]:
        """Start an episode. Returns ``(state, timestep)`` with reward 0 and no flags set."""
        return self.reset_env(key, params)

    def step(self, key: PRNGKey, state: Any, action: Array, params: Any,
             predrawn: Any = None) -> tuple[Any, TimeStep]:
        """Advance one step. Raises ``ValueError`` eagerly for an action outside the space.

        ``predrawn`` is this step's slice of what ``predraw`` returned (``None`` if
        nothing was drawn ahead); an environment that draws nothing ahead ignores it.
        """
        if _is_concrete(action):
            check_action(self.action_space, action)
        return self.step_env(key, state, action, params)

    def predraw(self, keys: PRNGKey, params: Any) -> tuple[PRNGKey, Any]:
        """Draw ahead the randomness of many steps, one batched call.

        Args:
            keys: step keys with any leading shape (a rollout passes ``[T, B]``).
            params: the params.

        Returns:
            ``(step_keys, predrawn)``: the keys to pass to ``step`` and a pytree with the
            same leading shape (or ``None``) whose slices go to ``step(..., predrawn)``.
            The default draws nothing: ``(keys, None)``.
        """
        return keys, None

    def below_autoreset(self) -> Environment | None:
        """The environment under this one's automatic reset, when this environment is an
        automatic reset whose resets a rollout may hand out itself (``reset_pool``: the
        rollout steps what this returns and continues ended episodes from its pool, with
        the same fresh-reset semantics); ``None`` (the default): it is not. Wrappers do not
        forward it: a wrapper above the automatic reset has steps of its own."""
        return None

    def reset_env(self, key: PRNGKey, params: Any) -> tuple[Any, TimeStep]:
        raise NotImplementedError

    def step_env(
        self, key: PRNGKey, state: Any, action: Array, params: Any
    ) -> tuple[Any, TimeStep]:
        raise NotImplementedError

    def model(self, params: Any) -> TabularModel:
        """The exact model of a finite environment (tabular environments only)."""
        raise NotImplementedError(f"{self.name} has no tabular model")

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def check_action(space: Discrete | Box, action: Any) -> None:
    """Raise ``ValueError`` if a concrete action (or batch of actions) is outside ``space``."""
    a = np.asarray(action)
    if isinstance(space, Discrete):
        ok = np.issubdtype(a.dtype, np.integer) and a.size > 0
        ok = ok and bool(np.all((a >= 0) & (a < space.n)))
        allowed = f"integers in [0, {space.n - 1}]"
    else:
        low, high = space._bounds()
        ok = a.shape[a.ndim - len(space.shape) :] == space.shape
        ok = ok and bool(np.all((a >= low) & (a <= high)))
        allowed = f"arrays of shape {space.shape} within [{space.low}, {space.high}]"
    if not ok:
        raise ValueError(
            f"action={a.tolist()!r} is outside the action space: allowed are {allowed}"
        )


OBSERVE = ("full", "positions")


def check_observe(env_name: str, observe: str) -> str:
    """An environment's ``observe`` option (``"full"`` or ``"positions"``: velocities
    hidden), or ``ValueError`` naming the value and the choices."""
    if observe not in OBSERVE:
        raise ValueError(f"{env_name}: observe={observe!r} is not allowed; allowed: "
                         f"{', '.join(repr(o) for o in OBSERVE)} (positions hides the "
                         "velocities)")
    return observe


def make_timestep(
    obs: Any,
    reward: Array | float,
    terminated: Array | bool,
    truncated: Array | bool | None = None,
) -> TimeStep:
    """Build a ``TimeStep`` with ``final_obs = obs`` and an empty ``info``."""
    if truncated is None:
        truncated = jnp.zeros_like(jnp.asarray(terminated, bool))
    return TimeStep(
        obs=obs,
        reward=jnp.asarray(reward, jnp.float32),
        terminated=jnp.asarray(terminated, bool),
        truncated=jnp.asarray(truncated, bool),
        final_obs=obs,
        info={},
    )
