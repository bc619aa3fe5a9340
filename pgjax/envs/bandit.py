"""One-step games: the k-armed Gaussian bandit and rock-paper-scissors."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from pgjax.envs.core import TabularModel
from pgjax.envs.spaces import Box, Discrete
from pgjax.envs.tabular import TabularEnv
from pgjax.types import Array, PRNGKey


def _one_step_model(rewards: Array) -> TabularModel:
    """State 0 acts once and moves to the terminal state 1."""
    num_actions = rewards.shape[0]
    transitions = jnp.zeros((2, num_actions, 2)).at[0, :, 1].set(1.0)
    return TabularModel(
        transitions=transitions,
        rewards=jnp.stack([rewards, jnp.zeros_like(rewards)]).astype(jnp.float32),
        start=jnp.array([1.0, 0.0]),
        obs=jnp.ones((2, 1), jnp.float32),
        terminal=jnp.array([False, True]),
        gamma=1.0,
    )


class OneStepGame(TabularEnv):
    """A one-step episode on the constant observation ``[1.0]``: act once, then terminal.

    Subclasses give the expected reward of each action (``expected_rewards``) and may
    sample rewards around it (``sample_reward``).
    """

    def expected_rewards(self, params: Any) -> Array:
        """``[A]`` expected reward of each action."""
        raise NotImplementedError

    @property
    def observation_space(self) -> Box:
        return Box(1.0, 1.0, (1,))

    def model(self, params: Any) -> TabularModel:
        return _one_step_model(self.expected_rewards(params))


@struct.dataclass
class BanditParams:
    """Mean reward of each arm ``q_star`` (``[k]``) and the reward noise std."""

    q_star: Array
    reward_std: float = 1.0


class Bandit(OneStepGame):
    """k-armed bandit with Gaussian rewards ``N(q_star[a], reward_std^2)``; one-step episodes.

    The observation is the constant ``[1.0]``. ``info["optimal_action"]`` says whether the
    action taken has the highest ``q_star``. ``sample_params(key)`` draws a new testbed
    problem with ``q_star ~ N(q_mean, 1)`` (Sutton & Barto's 10-armed testbed, with
    ``q_mean = 4`` in Figure 2.5).
    """

    name = "Bandit-v0"

    def __init__(self, num_arms: int = 10, q_mean: float = 0.0, seed: int = 0):
        if int(num_arms) < 2:
            raise ValueError(f"Bandit: num_arms={num_arms!r} must be at least 2")
        self.num_arms = int(num_arms)
        self.q_mean = float(q_mean)
        self._default = self.sample_params(jax.random.key(seed))

    def sample_params(self, key: PRNGKey) -> BanditParams:
        """A random testbed problem: ``q_star ~ N(q_mean, 1)`` per arm."""
        q = self.q_mean + jax.random.normal(key, (self.num_arms,))
        return BanditParams(q_star=q, reward_std=1.0)

    @property
    def default_params(self) -> BanditParams:
        return self._default

    @property
    def action_space(self) -> Discrete:
        return Discrete(self.num_arms)

    def expected_rewards(self, params: BanditParams) -> Array:
        return jnp.asarray(params.q_star)

    def sample_reward(
        self,
        key: PRNGKey,
        state: Array,
        action: Array,
        next_state: Array,
        params: Any,
        model: TabularModel,
    ) -> Array:
        noise = params.reward_std * jax.random.normal(key)
        return model.rewards[state, action] + noise

    def step_info(self, state: Array, action: Array, params: BanditParams) -> dict[str, Array]:
        return {"optimal_action": action == jnp.argmax(params.q_star)}

    def __repr__(self) -> str:
        return f"Bandit(num_arms={self.num_arms}, q_mean={self.q_mean})"


ROCK, PAPER, SCISSORS = 0, 1, 2
# PAYOFF[a, b]: the agent's reward for playing a against b (numpy: importing pgjax must not
# start JAX's backend, or jax.distributed.initialize could not run after it).
PAYOFF = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]], np.float32)


@struct.dataclass
class RPSParams:
    """The opponent's mixed strategy over (rock, paper, scissors), ``[3]``."""

    opponent: Array


class RockPaperScissors(OneStepGame):
    """One round of rock-paper-scissors against an opponent with a fixed mixed strategy.

    Reward +1 win, 0 draw, -1 loss; observation ``[1.0]``. Against the uniform opponent every
    policy is worth 0; against a best-responding opponent only the uniform policy is safe,
    the classic case for stochastic policies.
    """

    name = "RockPaperScissors-v0"

    def __init__(self, opponent: tuple[float, float, float] = (0.5, 0.25, 0.25)):
        probs = jnp.asarray(opponent, jnp.float32)
        if probs.shape != (3,) or bool(jnp.any(probs < 0)) or abs(float(probs.sum()) - 1) > 1e-5:
            raise ValueError(
                f"RockPaperScissors: opponent={opponent!r} must be 3 probabilities summing to 1"
            )
        self._default = RPSParams(opponent=probs)

    @property
    def default_params(self) -> RPSParams:
        return self._default

    @property
    def action_space(self) -> Discrete:
        return Discrete(3)

    def expected_rewards(self, params: RPSParams) -> Array:
        return jnp.asarray(PAYOFF) @ params.opponent

    def sample_reward(
        self,
        key: PRNGKey,
        state: Array,
        action: Array,
        next_state: Array,
        params: Any,
        model: TabularModel,
    ) -> Array:
        opponent_action = jax.random.choice(key, 3, p=params.opponent)
        return jnp.asarray(PAYOFF)[action, opponent_action]
