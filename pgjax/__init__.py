"""pgjax: policy-gradient reinforcement learning and policy search in JAX.

Public names only; see the README for a tour.
"""

from pgjax import callbacks, exact, returns, rollout
from pgjax.algos import (
    AlgoSpec,
    ReinforceConfig,
    ReinforceHParams,
    apply_settings,
    estimate_gradient,
    get_algo,
    make_reinforce,
    register_algo,
    registered_algos,
)
from pgjax.distributions import Categorical, DiagGaussian
from pgjax.envs import (
    AutoReset,
    Box,
    Discrete,
    Environment,
    EnvSpec,
    EpisodeStats,
    TimeLimit,
    make,
    register,
    registered_envs,
)
from pgjax.export import export_policy
from pgjax.nets import Network, make_policy, make_value
from pgjax.testing import check_env
from pgjax.train import TrainConfig, Trainer, TrainOutput, make_train
from pgjax.types import EpisodeInfo, Learner, TimeStep, Transition

__version__ = "0.1.0"

__all__ = [
    "AlgoSpec",
    "AutoReset",
    "Box",
    "Categorical",
    "DiagGaussian",
    "Discrete",
    "EnvSpec",
    "Environment",
    "EpisodeInfo",
    "EpisodeStats",
    "Learner",
    "Network",
    "ReinforceConfig",
    "ReinforceHParams",
    "TimeLimit",
    "TimeStep",
    "TrainConfig",
    "TrainOutput",
    "Trainer",
    "Transition",
    "apply_settings",
    "callbacks",
    "check_env",
    "estimate_gradient",
    "exact",
    "export_policy",
    "get_algo",
    "make",
    "make_policy",
    "make_reinforce",
    "make_train",
    "make_value",
    "register",
    "register_algo",
    "registered_algos",
    "registered_envs",
    "returns",
    "rollout",
]
