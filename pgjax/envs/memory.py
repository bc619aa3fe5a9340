"""Tasks that need memory, with known answers: the T-maze (Bakker 2002)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from pgjax.envs.core import TabularModel
from pgjax.envs.spaces import Box, Discrete
from pgjax.envs.tabular import TabularEnv

NORTH, EAST, SOUTH, WEST = 0, 1, 2, 3
# Bakker's three observation bits: the cue (goal north or south) at the start, the
# corridor, the junction.
_CUE_NORTH, _CUE_SOUTH = (0.0, 1.0, 1.0), (1.0, 1.0, 0.0)
_CORRIDOR, _JUNCTION = (1.0, 0.0, 1.0), (0.0, 1.0, 0.0)


@struct.dataclass
class TMazeParams:
    """Rewards of the T-maze."""

    goal_reward: float = 4.0
    wrong_reward: float = -0.1
    step_reward: float = 0.0


class TMaze(TabularEnv):
    """The T-maze of Bakker (2002): a corridor of ``length`` steps to a junction, where the
    agent turns north or south; the goal's side is shown only at the first step.

    Actions ``0 N, 1 E, 2 S, 3 W``. In the corridor east and west move (west stays at the
    start), north and south stay put; at the junction east stays, west goes back, and north
    or south ends the episode with ``goal_reward`` (+4) on the cue's side and
    ``wrong_reward`` (-0.1) on the other. Every other step gives ``step_reward`` (0).
    Observations are Bakker's three bits: ``[0, 1, 1]`` (goal north) or ``[1, 1, 0]`` (goal
    south) at the start, ``[1, 0, 1]`` in the corridor, ``[0, 1, 0]`` at the junction. The
    cue is drawn uniformly at each reset.

    Optimal return (undiscounted, ``step_reward = 0``): ``goal_reward = 4``, by walking east
    and turning to the cue's side. A memoryless policy sees the same junction for both
    cues, so whatever it does there its expected return is at most
    ``(goal_reward + wrong_reward) / 2 = 1.95``. Registered as ``TMaze-v0`` with a time
    limit of 100 steps reported as truncation (``max_steps=`` for long corridors).

    States are numbered ``cue (length + 1) + position`` (cue 0 north, 1 south; position 0
    the start, ``length`` the junction), then one terminal state.
    """

    name = "TMaze-v0"

    def __init__(self, length: int = 10, gamma: float = 1.0):
        if isinstance(length, bool) or not isinstance(length, int | np.integer) or length < 1:
            raise ValueError(f"TMaze: length={length!r} is not allowed: a positive integer "
                             "(the corridor's steps to the junction)")
        self.length = int(length)
        self.gamma = float(gamma)

    @property
    def default_params(self) -> TMazeParams:
        return TMazeParams()

    @property
    def observation_space(self) -> Box:
        return Box(0.0, 1.0, (3,))

    @property
    def action_space(self) -> Discrete:
        return Discrete(4)

    @property
    def num_states(self) -> int:
        return 2 * (self.length + 1) + 1

    def model(self, params: TMazeParams) -> TabularModel:
        n, num = self.length, self.num_states
        end = num - 1
        nxt = np.zeros((num, 4), np.int32)
        goal = np.zeros((num, 4), bool)
        wrong = np.zeros((num, 4), bool)
        obs = np.zeros((num, 3), np.float32)
        for cue in (0, 1):
            for pos in range(n + 1):
                s = cue * (n + 1) + pos
                west = s if pos == 0 else s - 1
                if pos < n:
                    nxt[s] = (s, s + 1, s, west)
                else:
                    nxt[s] = (end, s, end, west)
                    goal[s, NORTH if cue == 0 else SOUTH] = True
                    wrong[s, SOUTH if cue == 0 else NORTH] = True
                obs[s] = ((_CUE_NORTH if cue == 0 else _CUE_SOUTH) if pos == 0
                          else _JUNCTION if pos == n else _CORRIDOR)
        nxt[end] = end
        transitions = np.zeros((num, 4, num), np.float32)
        transitions[np.arange(num)[:, None], np.arange(4)[None, :], nxt] = 1.0
        transitions[end] = 0.0
        rewards = jnp.where(jnp.asarray(goal), params.goal_reward,
                            jnp.where(jnp.asarray(wrong), params.wrong_reward,
                                      params.step_reward))
        rewards = jnp.asarray(rewards, jnp.float32).at[end].set(0.0)
        start = np.zeros(num, np.float32)
        start[[0, n + 1]] = 0.5
        terminal = np.zeros(num, bool)
        terminal[end] = True
        return TabularModel(jnp.asarray(transitions), rewards, jnp.asarray(start),
                            jnp.asarray(obs), jnp.asarray(terminal), self.gamma)

    def __repr__(self) -> str:
        return f"TMaze(length={self.length})"
