"""Probe environments with known answers, for debugging value and policy learning.

Each is a tiny finite MDP (so ``pgjax.exact`` knows its values):

1. ``Probe1-v0``: one action, constant observation, one step, reward +1. V = 1.
2. ``Probe2-v0``: observation +-1 drawn at random, one step, reward = observation. V(o) = o.
3. ``Probe3-v0``: two steps, observation 0 then 1, reward +1 at the end only.
   V(first) = gamma, V(second) = 1.
4. ``Probe4-v0``: two actions, constant observation, one step; action 0 gives +1,
   action 1 gives -1. The policy must pick action 0; V = 1 under it.
5. ``Probe5-v0``: observation +-1 at random, two actions, one step; +1 when the action
   matches the observation's sign (action 0 for -1, action 1 for +1), else -1.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
from flax import struct

from pgjax.envs.core import TabularModel
from pgjax.envs.spaces import Box, Discrete
from pgjax.envs.tabular import TabularEnv


@struct.dataclass
class ProbeParams:
    """Probes have no tunable values; gamma is that of the exact model."""

    gamma: float = 0.99


def _model(transitions: Any, rewards: Any, start: Any, obs: Any, terminal: Any, gamma: Any
           ) -> TabularModel:
    return TabularModel(
        transitions=jnp.asarray(transitions, jnp.float32),
        rewards=jnp.asarray(rewards, jnp.float32),
        start=jnp.asarray(start, jnp.float32),
        obs=jnp.asarray(obs, jnp.float32),
        terminal=jnp.asarray(terminal),
        gamma=gamma,
    )


class _Probe(TabularEnv):
    num_actions = 1

    @property
    def default_params(self) -> ProbeParams:
        return ProbeParams()

    @property
    def observation_space(self) -> Box:
        return Box(-1.0, 1.0, (1,))

    @property
    def action_space(self) -> Discrete:
        return Discrete(self.num_actions)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class Probe1(_Probe):
    """One action, constant observation, one step, reward +1."""

    name = "Probe1-v0"

    def model(self, params: ProbeParams) -> TabularModel:
        return _model([[[0, 1]], [[0, 0]]], [[1.0], [0.0]], [1, 0], [[0.0], [0.0]],
                      [False, True], params.gamma)


class Probe2(_Probe):
    """Observation +-1 at random, one step, reward equal to the observation."""

    name = "Probe2-v0"

    def model(self, params: ProbeParams) -> TabularModel:
        return _model([[[0, 0, 1]], [[0, 0, 1]], [[0, 0, 0]]], [[-1.0], [1.0], [0.0]],
                      [0.5, 0.5, 0], [[-1.0], [1.0], [0.0]], [False, False, True], params.gamma)


class Probe3(_Probe):
    """Two steps (observation 0 then 1), reward +1 only at the end."""

    name = "Probe3-v0"

    def model(self, params: ProbeParams) -> TabularModel:
        return _model([[[0, 1, 0]], [[0, 0, 1]], [[0, 0, 0]]], [[0.0], [1.0], [0.0]],
                      [1, 0, 0], [[0.0], [1.0], [0.0]], [False, False, True], params.gamma)


class Probe4(_Probe):
    """Two actions, constant observation, one step: action 0 gives +1, action 1 gives -1."""

    name = "Probe4-v0"
    num_actions = 2

    def model(self, params: ProbeParams) -> TabularModel:
        return _model([[[0, 1], [0, 1]], [[0, 0], [0, 0]]], [[1.0, -1.0], [0.0, 0.0]], [1, 0],
                      [[0.0], [0.0]], [False, True], params.gamma)


class Probe5(_Probe):
    """Observation +-1 at random, two actions: +1 when the action matches the sign."""

    name = "Probe5-v0"
    num_actions = 2

    def model(self, params: ProbeParams) -> TabularModel:
        to_end = [[0, 0, 1], [0, 0, 1]]
        return _model([to_end, to_end, [[0, 0, 0], [0, 0, 0]]],
                      [[1.0, -1.0], [-1.0, 1.0], [0.0, 0.0]], [0.5, 0.5, 0],
                      [[-1.0], [1.0], [0.0]], [False, False, True], params.gamma)


PROBES: tuple[type[_Probe], ...] = (Probe1, Probe2, Probe3, Probe4, Probe5)

