"""pgjax: policy-gradient reinforcement learning and policy search in JAX.

Public names only; see the README for a tour. ``pgjax.train`` is the one-call entry
point; ``pgjax.make_trainer`` gives the pure function underneath.
"""

from pgjax import (
    callbacks,
    estimators,
    exact,
    loggers,
    returns,
    rollout,
    runs,
    search,
    startup,
    writers,
)
from pgjax.algos import (
    AlgoSpec,
    ReinforceConfig,
    ReinforceHParams,
    get_algo,
    make_reinforce,
    register_algo,
    registered_algos,
)
from pgjax.api import Result, make_trainer, train
from pgjax.distributions import Categorical, DiagGaussian
from pgjax.envs import (
    AutoReset,
    Box,
    Discrete,
    Environment,
    EnvSpec,
    EpisodeStats,
    TimeLimit,
    Wrapper,
    env_factory,
    make,
    register,
    registered_envs,
)
from pgjax.envs.core import make_timestep
from pgjax.envs.gymnasium import from_gymnasium, to_gymnasium, to_gymnasium_vector
from pgjax.estimators import estimate_gradient
from pgjax.export import export_policy
from pgjax.nets import Network, make_policy, make_value
from pgjax.policies import LoadedPolicy, load_policy
from pgjax.render import render_episode
from pgjax.runs import TrainingInterrupted
from pgjax.search import Searcher, run_search, search_algo
from pgjax.testing import check_env
from pgjax.trainer import (
    NonFiniteError,
    Progress,
    SearchTrainConfig,
    TrainConfig,
    Trainer,
    TrainOutput,
)
from pgjax.types import EpisodeInfo, Learner, RunShape, TimeStep, Transition

startup.configure()  # JAX's straight-line threefry on the CPU, before any pgjax program


def _installed_version() -> str:
    # One source of truth: pyproject.toml's version, as the installed distribution records it.
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pgjax-rl")
    except PackageNotFoundError:  # a source tree on sys.path without an install
        return "0+unknown"


__version__ = _installed_version()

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
    "LoadedPolicy",
    "Network",
    "NonFiniteError",
    "Progress",
    "ReinforceConfig",
    "ReinforceHParams",
    "Result",
    "RunShape",
    "SearchTrainConfig",
    "Searcher",
    "TimeLimit",
    "TimeStep",
    "TrainConfig",
    "TrainOutput",
    "Trainer",
    "TrainingInterrupted",
    "Transition",
    "Wrapper",
    "callbacks",
    "check_env",
    "env_factory",
    "estimate_gradient",
    "from_gymnasium",
    "estimators",
    "exact",
    "export_policy",
    "get_algo",
    "load_policy",
    "loggers",
    "make",
    "make_policy",
    "make_reinforce",
    "make_timestep",
    "make_trainer",
    "make_value",
    "register",
    "register_algo",
    "registered_algos",
    "registered_envs",
    "render_episode",
    "returns",
    "rollout",
    "run_search",
    "runs",
    "search",
    "search_algo",
    "to_gymnasium",
    "to_gymnasium_vector",
    "train",
    "writers",
]
