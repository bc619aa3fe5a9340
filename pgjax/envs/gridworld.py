"""Gridworlds: a general map with walls, goals, pits and slip, and Silver's aliased gridworld."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np
from flax import struct

from pgjax.envs.core import TabularModel
from pgjax.envs.spaces import Box, Discrete
from pgjax.envs.tabular import TabularEnv
from pgjax.types import Array, PRNGKey

NORTH, EAST, SOUTH, WEST = 0, 1, 2, 3
_MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))
OBS_MODES = ("onehot", "coords", "walls", "pixels")

DEFAULT_MAP = (
    "S...",
    ".#.P",
    "...G",
)
ALIASED_MAP = (
    "SSSSS",
    "P#G#P",
)


@struct.dataclass
class GridworldParams:
    """Rewards for entering a cell, and the slip probability.

    With probability ``slip_prob`` the chosen action is replaced by one drawn uniformly
    from the four actions.
    """

    step_reward: float = -1.0
    goal_reward: float = 10.0
    pit_reward: float = -10.0
    slip_prob: float = 0.0


class Gridworld(TabularEnv):
    """A grid from a map of strings: ``#`` wall, ``G`` goal, ``P`` pit, ``S`` start, ``.`` free.

    Goals and pits are terminal. Actions: ``0 N, 1 E, 2 S, 3 W``; a move into a wall or off
    the grid stays put. Episodes start uniformly over the ``S`` cells (over all free cells
    if there is none). Observations (``obs_mode``): ``"onehot"`` of the cell, ``"coords"``
    (row, column scaled to [0, 1]), ``"walls"`` (the 4-bit pattern N, E, S, W of blocked
    moves, which aliases cells with the same surroundings) or ``"pixels"``, an image
    ``[H, W, 3]`` of the whole grid with one channel each for the agent, the walls and the
    goals (1) and pits (-1): a task for a convolutional torso.
    """

    name = "Gridworld-v0"

    def __init__(
        self,
        grid: Sequence[str] = DEFAULT_MAP,
        obs_mode: str = "onehot",
        gamma: float = 0.99,
        params: GridworldParams | None = None,
    ):
        if obs_mode not in OBS_MODES:
            raise ValueError(f"Gridworld: obs_mode={obs_mode!r} is not one of {OBS_MODES}")
        rows = [str(r) for r in grid]
        if not rows or len({len(r) for r in rows}) != 1:
            raise ValueError(f"Gridworld: grid={grid!r} must be non-empty rows of equal length")
        bad = set("".join(rows)) - set("#GPS.")
        if bad:
            raise ValueError(f"Gridworld: grid has unknown cells {sorted(bad)}; allowed: # G P S .")
        self.grid = tuple(rows)
        self.obs_mode = obs_mode
        self.gamma = float(gamma)
        self._params = params or GridworldParams()
        cells = [(r, c) for r, row in enumerate(rows) for c, ch in enumerate(row) if ch != "#"]
        index = {rc: i for i, rc in enumerate(cells)}
        self.cells = tuple(cells)
        kinds = [rows[r][c] for r, c in cells]
        nxt = np.zeros((len(cells), 4), np.int32)
        for i, (r, c) in enumerate(cells):
            for a, (dr, dc) in enumerate(_MOVES):
                nxt[i, a] = index.get((r + dr, c + dc), i)
        self._next = nxt
        self._terminal = np.array([k in "GP" for k in kinds])
        self._goal = np.array([k == "G" for k in kinds])
        self._pit = np.array([k == "P" for k in kinds])
        starts = np.array([k == "S" for k in kinds], np.float32)
        if starts.sum() == 0:
            starts = np.array([k == "." for k in kinds], np.float32)
        if starts.sum() == 0:
            raise ValueError("Gridworld: the grid has no start or free cell")
        self._start = starts / starts.sum()
        height, width = len(rows), len(rows[0])
        if obs_mode == "onehot":
            obs = np.eye(len(cells), dtype=np.float32)
        elif obs_mode == "coords":
            scale = np.array([max(height - 1, 1), max(width - 1, 1)], np.float32)
            obs = np.array(cells, np.float32) / scale
        elif obs_mode == "pixels":
            frame = np.zeros((height, width, 3), np.float32)
            for r, row in enumerate(rows):
                for c, ch in enumerate(row):
                    frame[r, c, 1] = ch == "#"
                    frame[r, c, 2] = 1.0 if ch == "G" else -1.0 if ch == "P" else 0.0
            obs = np.repeat(frame[None], len(cells), axis=0)
            for i, (r, c) in enumerate(cells):
                obs[i, r, c, 0] = 1.0
        else:
            obs = (nxt == np.arange(len(cells))[:, None]).astype(np.float32)
        self._obs = obs

    @property
    def num_states(self) -> int:
        return len(self.cells)

    @property
    def next_state_table(self) -> np.ndarray:
        """``[S, A]`` the cell each action leads to without slip."""
        return self._next.copy()

    @property
    def terminal_mask(self) -> np.ndarray:
        """``[S]`` goal or pit cells."""
        return self._terminal.copy()

    @property
    def goal_mask(self) -> np.ndarray:
        """``[S]`` goal cells."""
        return self._goal.copy()

    @property
    def default_params(self) -> GridworldParams:
        return self._params

    @property
    def observation_space(self) -> Box:
        return Box(-1.0 if self.obs_mode == "pixels" else 0.0, 1.0, self._obs.shape[1:])

    @property
    def action_space(self) -> Discrete:
        return Discrete(4)

    def _enter_reward(self, params: GridworldParams) -> Array:
        return jnp.where(
            jnp.asarray(self._goal),
            params.goal_reward,
            jnp.where(jnp.asarray(self._pit), params.pit_reward, params.step_reward),
        ).astype(jnp.float32)

    def model(self, params: GridworldParams) -> TabularModel:
        n = self.num_states
        moves = jnp.asarray(np.eye(n, dtype=np.float32)[self._next])  # [S, A, S]
        slip = jnp.asarray(params.slip_prob, jnp.float32)
        transitions = (1.0 - slip) * moves + slip * moves.mean(axis=1, keepdims=True)
        transitions = jnp.where(jnp.asarray(self._terminal)[:, None, None], 0.0, transitions)
        return TabularModel(
            transitions=transitions,
            rewards=transitions @ self._enter_reward(params),
            start=jnp.asarray(self._start),
            obs=jnp.asarray(self._obs),
            terminal=jnp.asarray(self._terminal),
            gamma=self.gamma,
        )

    def sample_reward(
        self,
        key: PRNGKey,
        state: Array,
        action: Array,
        next_state: Array,
        params: Any,
        model: TabularModel,
    ) -> Array:
        return self._enter_reward(params)[next_state]

    def __repr__(self) -> str:
        return f"Gridworld(grid={self.grid!r}, obs_mode={self.obs_mode!r})"


class AliasedGridworld(Gridworld):
    """The aliased gridworld of Silver's policy-gradient lecture.

    A top row c0..c4 (c1 and c3 grey) above skull, wall, gold, wall, skull. The observation
    is the 4-bit wall pattern, so c1 and c3 look the same and the best policy over
    observations is stochastic there. Reward -1 per step (entering the gold included);
    entering a skull ends the episode with ``pit_reward`` (default -100). Start uniform over
    the top row; gamma 1. Registered with a time limit of 100, reported as truncation.
    States are numbered c0..c4 = 0..4, left skull 5, gold 6, right skull 7.
    """

    name = "AliasedGridworld-v0"

    def __init__(self, params: GridworldParams | None = None):
        default = GridworldParams(step_reward=-1.0, goal_reward=-1.0, pit_reward=-100.0)
        super().__init__(ALIASED_MAP, obs_mode="walls", gamma=1.0, params=params or default)

    def __repr__(self) -> str:
        return "AliasedGridworld()"
