"""Pure-JAX environments, spaces, wrappers and the registry."""

from pgjax.envs.bandit import Bandit, BanditParams, RockPaperScissors, RPSParams
from pgjax.envs.brax import register_brax_envs
from pgjax.envs.cartpole import CartPole, CartPoleParams
from pgjax.envs.classic import (
    Acrobot,
    AcrobotParams,
    MountainCar,
    MountainCarContinuous,
    MountainCarContinuousParams,
    MountainCarParams,
    Pendulum,
    PendulumParams,
)
from pgjax.envs.core import Environment, EnvSpec, TabularModel, check_action, make_timestep
from pgjax.envs.corridor import CorridorParams, ShortCorridor
from pgjax.envs.gridworld import AliasedGridworld, Gridworld, GridworldParams
from pgjax.envs.gymnax import register_gymnax_envs
from pgjax.envs.registry import EnvFactory, env_factory, make, register, registered_envs
from pgjax.envs.spaces import Box, Discrete
from pgjax.envs.tabular import TabularEnv
from pgjax.envs.wrappers import AutoReset, EpisodeStats, TimeLimit, Wrapper

register_brax_envs()  # here, above both modules: the registry imports no adapter (brax
# itself is imported only when one of its tasks is made)
register_gymnax_envs()  # likewise: gymnax is imported when a gymnax/ task is made

__all__ = [
    "Acrobot",
    "AcrobotParams",
    "AliasedGridworld",
    "AutoReset",
    "Bandit",
    "BanditParams",
    "Box",
    "CartPole",
    "CartPoleParams",
    "CorridorParams",
    "Discrete",
    "EnvFactory",
    "EnvSpec",
    "Environment",
    "EpisodeStats",
    "Gridworld",
    "GridworldParams",
    "MountainCar",
    "MountainCarContinuous",
    "MountainCarContinuousParams",
    "MountainCarParams",
    "Pendulum",
    "PendulumParams",
    "RPSParams",
    "RockPaperScissors",
    "ShortCorridor",
    "TabularEnv",
    "TabularModel",
    "TimeLimit",
    "Wrapper",
    "check_action",
    "env_factory",
    "make",
    "make_timestep",
    "register",
    "registered_envs",
]
