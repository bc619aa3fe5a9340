"""Short corridor with switched actions (Sutton & Barto 2018, Example 13.1)."""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from pgjax.envs.core import TabularModel
from pgjax.envs.spaces import Box, Discrete
from pgjax.envs.tabular import TabularEnv, deterministic_transitions

RIGHT, LEFT = 0, 1


@struct.dataclass
class CorridorParams:
    """Reward per step (the book uses -1)."""

    step_reward: float = -1.0


class ShortCorridor(TabularEnv):
    """Three non-terminal states and a goal; reward -1 per step; gamma 1.

    Actions are ``0 = right`` and ``1 = left`` (the book's feature order). Moving left in
    the first state stays put; in the second state the actions are reversed. Every state
    emits the same observation ``[1.0]``, so a policy over observations is a single
    probability of "right". The value of the start state under p = P(right) is
    ``(2p - 4) / (p (1 - p))``, maximal at ``p* = 2 - sqrt(2)``.
    """

    name = "ShortCorridor-v0"

    @property
    def default_params(self) -> CorridorParams:
        return CorridorParams()

    @property
    def observation_space(self) -> Box:
        return Box(1.0, 1.0, (1,))

    @property
    def action_space(self) -> Discrete:
        return Discrete(2)

    def model(self, params: CorridorParams) -> TabularModel:
        # next state per (state, [right, left]); state 3 is the goal.
        nxt = jnp.array([[1, 0], [0, 2], [3, 1], [3, 3]], jnp.int32)
        return TabularModel(
            transitions=deterministic_transitions(nxt, 4).at[3].set(0.0),
            rewards=jnp.full((4, 2), params.step_reward, jnp.float32).at[3].set(0.0),
            start=jnp.array([1.0, 0.0, 0.0, 0.0]),
            obs=jnp.ones((4, 1), jnp.float32),
            terminal=jnp.array([False, False, False, True]),
            gamma=1.0,
        )
