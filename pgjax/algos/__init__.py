"""Algorithm registry: names to learner factories with their default settings."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pgjax.algos.common import linear_decay, make_optimizer, sgd_epochs
from pgjax.algos.online_ac import OnlineACConfig, OnlineACHParams, make_online_actor_critic
from pgjax.algos.ppo import (
    ActorCriticConfig,
    ActorCriticHParams,
    ActorCriticState,
    actor_critic_loss,
    clipped_surrogate,
    make_actor_critic,
)
from pgjax.algos.reinforce import (
    Baseline,
    ReinforceConfig,
    ReinforceHParams,
    ReinforceState,
    baseline_step,
    make_baseline,
    make_reinforce,
    reinforce_policy,
)
from pgjax.algos.trpo import (
    TRPOConfig,
    TRPOHParams,
    conjugate_gradient,
    fisher_vector_product,
    make_trpo,
)
from pgjax.envs.brax import BRAX_ENVS
from pgjax.envs.core import EnvSpec
from pgjax.envs.registry import close_match, unknown_name
from pgjax.settings import SettingInfo, settings_of
from pgjax.trainer import EvalConfig, TrainConfig
from pgjax.types import Learner, RunShape

ROLLOUT_MODES = ("episodes", "stream", "candidates")
RECURRENT = ("gru", "lstm")


@dataclass(frozen=True)
class AlgoSpec:
    """A registered algorithm: its factory and default static and numeric settings.

    Attributes:
        make: ``make(env_spec, config, shape: RunShape) -> Learner``; the trainer calls it
            with the run's shape.
        config: default static config of the learner (a frozen dataclass).
        hparams: default numeric hyperparameters (a pytree dataclass).
        train: default loop settings (a ``TrainConfig``; a ``SearchTrainConfig`` for
            gradient-free methods).
        description: one line for ``pgjax algos``.
        rollout_mode: ``"episodes"`` (whole episodes from fresh resets, the rollout length
            defaults to the time limit), ``"stream"`` (continuing environments, 128 steps
            by default) or ``"candidates"`` (gradient-free search: the population's
            episodes each generation); it must match the learner's.
        base: the registered name this spec was derived from (``pgjax.search_algo``):
            its per-environment defaults and its name in ``Result.config`` apply.
    """

    make: Callable[[EnvSpec, Any, RunShape], Learner]
    config: Any
    hparams: Any
    train: EvalConfig = field(default_factory=TrainConfig)
    description: str = ""
    rollout_mode: str = "stream"
    base: str | None = None

    def __post_init__(self) -> None:
        if self.rollout_mode not in ROLLOUT_MODES:
            raise ValueError(f"rollout_mode={self.rollout_mode!r} is not allowed: one of "
                             f"{list(ROLLOUT_MODES)}")
        seen: dict[str, str] = {}
        for obj in (self.config, self.hparams, self.train):
            for name in _field_names(obj):
                if name in seen:
                    raise ValueError(f"setting {name!r} is declared by both {seen[name]} "
                                     f"and {type(obj).__name__}; names must be unique")
                seen[name] = type(obj).__name__

    def settings(self) -> dict[str, SettingInfo]:
        """Every declared setting of the algorithm (learner, hyperparameters, loop)."""
        out: dict[str, SettingInfo] = {}
        for obj in (self.config, self.hparams, self.train):
            if dataclasses.is_dataclass(obj):
                out.update({i.name: i for i in settings_of(type(obj))})
        return out


def _field_names(obj: Any) -> list[str]:
    return [f.name for f in dataclasses.fields(obj)] if dataclasses.is_dataclass(obj) else []


_ALGOS: dict[str, AlgoSpec] = {}


def register_algo(name: str, spec: AlgoSpec) -> None:
    """Register (or replace) an algorithm under ``name``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"register_algo: name={name!r} must be a non-empty string")
    if not isinstance(spec, AlgoSpec):
        raise ValueError(f"register_algo: spec must be an AlgoSpec, got {type(spec).__name__}")
    _ALGOS[name] = spec


def get_algo(name: str) -> AlgoSpec:
    """The ``AlgoSpec`` of a registered name; ``ValueError`` listing the names otherwise."""
    if name not in _ALGOS:
        raise unknown_name("algorithm", name, sorted(_ALGOS))
    return _ALGOS[name]


def registered_algos() -> dict[str, str]:
    """Registered algorithm names with their descriptions."""
    return {name: spec.description for name, spec in sorted(_ALGOS.items())}


_PENDULUM_ARS = {"policy": "mlp", "hidden_sizes": (32,), "num_directions": 16,
                 "top_directions": 8, "step_size": 0.1, "noise_std": 0.05,
                 "episodes_per_candidate": 8, "common_random_numbers": True,
                 "num_generations": 250}

_PENDULUM_LINEAR_ARS = {"episodes_per_candidate": 4, "common_random_numbers": True,
                        "step_size": 0.05, "noise_std": 0.1, "num_generations": 200}
_RANDOM_SEARCH = ("brs", "ars_v1", "ars_v1t", "ars_v2", "ars_v2t")
_STREAMING = ("ppo", "ppo_kl", "a2c", "trpo", "npg", "actor_critic")

# Named sets of settings (``pgjax.train(..., preset=NAME)``), applied after the
# per-environment defaults and before the user's settings.
PRESETS: dict[str, dict[str, Any]] = {
    # brax.training's PPO (brax/training/agents/ppo): its networks, its loss (V-trace
    # advantages from lambda-returns, recomputed with the current critic in every minibatch
    # of whole unroll_length segments, the observation statistics updated with the batch
    # first and not clipped, no value or gradient clipping, a constant learning rate) and
    # the numbers of its published locomotion configurations (ant: unroll 5, 4 epochs of
    # 32 minibatches, discount 0.97, lr 3e-4, entropy 1e-2, reward scaling 10; 16 unrolls
    # per environment and update). One difference stays: a time limit bootstraps from
    # V(final_obs) (brax masks it out of the loss).
    "brax": {
        "hidden_sizes": (32,) * 4, "value_hidden_sizes": (256,) * 5, "activation": "swish",
        "kernel_init": "lecun_uniform", "policy_std": "state", "squash": True,
        "min_std": 1e-3, "advantage": "vtrace", "advantage_segment": 5,
        "advantage_recompute": "minibatch", "normalize_observations": True,
        "obs_stats_first": True, "noise_per_epoch": True, "obs_clip": 1e6,
        "normalize_advantages": True,
        "clip_value": False, "anneal_lr": False, "clip_eps": 0.3, "gae_lambda": 0.95,
        "value_coef": 0.5, "max_grad_norm": 1e9, "num_epochs": 4, "num_minibatches": 32,
        "num_steps": 80, "gamma": 0.97, "learning_rate": 3e-4, "entropy_coef": 1e-2,
        "reward_scale": 10.0, "eval_deterministic": False,
        # brax scales rewards by a constant only: no running-std scaling, even where an
        # environment's own defaults turn it on (Pendulum-v1)
        "scale_rewards": False,
    },
}


# PPO's defaults on brax's tasks: the brax preset (brax.training's networks, loss and
# published locomotion numbers) with a batch sized for a few CPU cores: 512 environments x
# 80 steps, 40,960 steps per update in 32 minibatches of 256 five-step segments; a time
# limit bootstraps from V(final_obs). Measured (benchmarks/results/brax_ppo_defaults.json,
# brax_ppo.py --pgjax-defaults; mean final return, 3 seeds unless said): on ant at 491,520
# steps these 483 (std 8), the same with pgjax's GAE over the whole rollout computed once
# 370 (at every epoch 380) and PPO's general defaults (4 x 128 steps, 64 x 64 tanh MLPs,
# no observation normalisation) -13; on hopper, where the seeds spread wider, at 245,760
# steps 238, 272 and 231 (6, 6 and 3 seeds) and at 491,520 307, 313 and 326 (std 51-89).
_BRAX_PPO: dict[str, Any] = {
    **{k: v for k, v in PRESETS["brax"].items() if k != "eval_deterministic"},
    "num_envs": 512,
}

# Defaults that depend on the environment: applied to any gradient learner that declares
# the setting (gradient-free methods take only their own entries), before the user's
# settings. CartPole-v1 uses each algorithm's own defaults.
ENV_DEFAULTS: dict[str, dict[str, Any]] = {
    "ShortCorridor-v0": {"gamma": 1.0, "policy": "linear", "baseline_net": "linear",
                         "num_envs": 16, "num_steps": 200, "total_steps": 200_000},
    "AliasedGridworld-v0": {"gamma": 1.0, "policy": "linear", "baseline_net": "linear",
                            "eval_deterministic": False, "eval_episodes": 100,
                            "total_steps": 500_000},
    "Gridworld-v0": {"policy": "linear", "baseline_net": "linear", "total_steps": 200_000},
    "Bandit-v0": {"policy": "linear", "num_envs": 16, "num_steps": 1,
                  "total_steps": 16_000, "learning_rate": 0.1, "eval_episodes": 100},
    "TenArmedTestbed-v0": {"policy": "linear", "num_envs": 16, "num_steps": 1,
                           "total_steps": 16_000, "learning_rate": 0.1,
                           "eval_episodes": 100},
    "RockPaperScissors-v0": {"policy": "linear", "num_envs": 16, "num_steps": 1,
                             "total_steps": 16_000, "learning_rate": 0.1,
                             "eval_deterministic": False, "eval_episodes": 100},
    **{f"Probe{i}-v0": {"num_envs": 8, "num_steps": 8, "total_steps": 20_000,
                        "eval_episodes": 10} for i in range(1, 6)},
    # Measured here (two seeds each unless said): PPO -160 to -170 over three seeds in 150k
    # steps, A2C about -157 in 2M, REINFORCE with a baseline about -920 in 1M (a random
    # policy: about -1,240). tests/test_classic_learning.py checks shorter runs.
    "Pendulum-v1": {"gamma": 0.95, "normalize_observations": True, "scale_rewards": True,
                    "ppo": {"num_envs": 16, "num_steps": 128, "num_epochs": 10,
                            "num_minibatches": 8, "learning_rate": 1e-3, "entropy_coef": 0.0,
                            "total_steps": 150_000},
                    "a2c": {"optimizer": "rmsprop", "entropy_coef": 0.0,
                            "total_steps": 2_000_000},
                    "reinforce_baseline": {"num_envs": 8, "learning_rate": 1e-3,
                                           "normalize_advantages": True,
                                           "total_steps": 1_000_000},
                    # A linear policy stalls near -850 here; an MLP with common random
                    # numbers reached -195, -173, -193 (one seed -891) in 250 generations.
                    "ars_v2t": _PENDULUM_ARS,
                    # linear policies (about -820 at best here, -1,200 at random):
                    # benchmarks/random_search.py reaches about -880 to -950
                    **{name: _PENDULUM_LINEAR_ARS for name in ("ars_v1", "ars_v1t", "ars_v2")},
                    "brs": {**_PENDULUM_LINEAR_ARS, "step_size": 3e-4, "noise_std": 0.3}},
    # On brax's tasks the learners of continuing rollouts take their fresh resets from a
    # pool (a physics init per ended episode, not one per environment and step: the
    # hopper rollout about 20% faster); PPO trains as _BRAX_PPO says; ARS's reward shift
    # removes the survival bonus while training (Mania et al.'s code)
    **{f"brax/{task}": {
        **{name: {"reset_pool": 1} for name in _STREAMING},
        "ppo": {"reset_pool": 1, **_BRAX_PPO},
        **({name: {"reward_shift": 1.0} for name in _RANDOM_SEARCH}
           if task in ("hopper", "walker2d", "ant") else {})} for task in BRAX_ENVS},
}


def preset_settings(algo: AlgoSpec, algo_name: str, preset: str | None) -> dict[str, Any]:
    """The settings of ``PRESETS[preset]`` (``{}`` for ``None``).

    Raises:
        ValueError: for an unknown preset, or one whose settings ``algo`` does not have.
    """
    if preset is None:
        return {}
    if preset not in PRESETS:
        raise unknown_name("preset", preset, sorted(PRESETS))
    table = PRESETS[preset]
    known = algo.settings()
    missing = sorted(k for k in table if k not in known)
    if missing:
        takers = sorted(n for n, spec in _ALGOS.items()
                        if all(k in spec.settings() for k in table))
        raise ValueError(f"preset={preset!r} is not allowed for {algo_name}: it has no "
                         f"setting(s) {', '.join(missing)}; the algorithms that take it: "
                         f"{', '.join(takers) or 'none'}")
    return dict(table)


def env_defaults(algo: AlgoSpec, env_name: str | None) -> dict[str, Any]:
    """The per-environment defaults (``ENV_DEFAULTS``) that apply to ``algo``.

    An entry's plain keys apply to every gradient learner that declares them and allows
    the value (not to gradient-free methods, whose settings of the same names mean other
    things: observation normalisation is ARS's V2); a key that is the name ``algo`` is
    registered under holds a dict applying to that algorithm only (and wins over the
    plain keys).
    """
    table = dict(ENV_DEFAULTS.get(env_name or "", {}))
    if algo.rollout_mode == "candidates":
        table = {k: v for k, v in table.items() if isinstance(v, dict)}
    names = [n for n, spec in _ALGOS.items() if spec is algo]
    for name in names or ([algo.base] if algo.base else []):
        table.update(table.get(name, {}))
    known = algo.settings()
    # a plain key applies where the setting allows its value: "policy": "linear" is the
    # REINFORCE family's linear policy, not one of PPO's policies (mlp, gru, lstm)
    def allowed(name: str, value: Any) -> bool:
        choices = known[name].rule.choices
        return choices is None or value in choices

    return {k: v for k, v in table.items() if k in known and not isinstance(v, dict)
            and allowed(k, v)}


def unknown_settings(algo_name: str, algo: AlgoSpec, names: list[str]) -> ValueError:
    """The error for settings ``algo`` does not declare, with close matches."""
    allowed = sorted(algo.settings())
    parts = []
    for name in names:
        close = close_match(name, allowed)
        parts.append(f"{name!r}" + (f" (did you mean {close!r}?)" if close else ""))
    return ValueError(f"unknown setting(s) {', '.join(parts)} for {algo_name}; allowed: "
                      f"{', '.join(allowed)}")


def apply_settings(algo: AlgoSpec, settings: dict[str, Any], algo_name: str = "this algorithm"
                   ) -> tuple[Any, Any, Any]:
    """Override fields of the learner config, hyperparameters and loop config by name.

    Each value is checked against its declared type and range (the classes check
    themselves when built).

    Raises:
        ValueError: for a name that none of them declares, or a value not allowed.
    """
    known = algo.settings()
    memory = settings.get("policy") in RECURRENT
    if memory and ("policy" not in known or settings["policy"] not in
                   (known["policy"].rule.choices or ())):
        raise ValueError(
            f"policy={settings['policy']!r} is not allowed for {algo_name}: recurrent "
            "policies (gru, lstm) are trained by ppo, ppo_kl, a2c and the reinforce family, "
            "whose updates replay whole sequences; this method's policies have no memory")
    unknown = [k for k in settings if k not in known]
    if unknown:
        raise unknown_settings(algo_name, algo, unknown)
    out = []
    for target in (algo.config, algo.hparams, algo.train):
        fields = set(_field_names(target))
        own = {k: v for k, v in settings.items() if k in fields}
        out.append(dataclasses.replace(target, **own) if own else target)
    return out[0], out[1], out[2]


def used_settings(config: Any, hparams: Any, train: EvalConfig) -> dict[str, Any]:
    """Every declared setting's value, as plain Python values (JSON-ready except inf)."""
    out: dict[str, Any] = {}
    for obj in (config, hparams, train):
        for info in settings_of(type(obj)):
            value = getattr(obj, info.name)
            if hasattr(value, "tolist"):
                value = value.tolist()
            if isinstance(value, tuple):
                value = list(value)
            out[info.name] = value
    return out


_CARTPOLE_TRAIN = TrainConfig(num_envs=16, total_steps=16 * 500 * 150)
_EPISODES = "episodes"
register_algo(
    "reinforce",
    AlgoSpec(
        make_reinforce,
        ReinforceConfig(estimator="return", baseline="none", hidden_sizes=(32, 32)),
        ReinforceHParams(learning_rate=5e-3),
        _CARTPOLE_TRAIN,
        "REINFORCE: every step weighted by the whole return R(tau).",
        _EPISODES,
    ),
)
register_algo(
    "reinforce_rtg",
    AlgoSpec(
        make_reinforce,
        ReinforceConfig(estimator="reward_to_go", baseline="none", hidden_sizes=(32, 32)),
        ReinforceHParams(learning_rate=5e-3),
        _CARTPOLE_TRAIN,
        "REINFORCE with reward-to-go weights G_t.",
        _EPISODES,
    ),
)
register_algo(
    "reinforce_baseline",
    AlgoSpec(
        make_reinforce,
        ReinforceConfig(estimator="reward_to_go", baseline="learned", hidden_sizes=(32, 32)),
        ReinforceHParams(learning_rate=5e-3, baseline_learning_rate=1e-2),
        _CARTPOLE_TRAIN,
        "REINFORCE with reward-to-go and a learned baseline b(s) (vanilla policy gradient).",
        _EPISODES,
    ),
)

_PPO_TRAIN = TrainConfig(num_envs=4, num_steps=128, total_steps=500_000, eval_episodes=20)
register_algo(
    "ppo",
    AlgoSpec(
        make_actor_critic,
        ActorCriticConfig(objective="clip"),
        ActorCriticHParams(),
        _PPO_TRAIN,
        "PPO with the clipped surrogate, GAE, minibatch epochs (Schulman et al. 2017).",
    ),
)
register_algo(
    "ppo_kl",
    AlgoSpec(
        make_actor_critic,
        ActorCriticConfig(objective="kl_penalty"),
        ActorCriticHParams(),
        _PPO_TRAIN,
        "PPO with the adaptive KL penalty objective.",
    ),
)
register_algo(
    "a2c",
    AlgoSpec(
        make_actor_critic,
        ActorCriticConfig(objective="a2c", num_epochs=1, num_minibatches=1,
                          normalize_advantages=False, anneal_lr=False),
        ActorCriticHParams(learning_rate=7e-4, gae_lambda=1.0, entropy_coef=0.01),
        TrainConfig(num_envs=16, num_steps=8, total_steps=500_000, eval_episodes=20),
        "A2C: synchronous advantage actor-critic over parallel environments.",
    ),
)

register_algo(
    "actor_critic",
    AlgoSpec(make_online_actor_critic, OnlineACConfig(optimizer="adam", hidden_sizes=(32, 32),
                                                      discount_weights=False),
             OnlineACHParams(learning_rate=3e-4, value_learning_rate=3e-3),
             TrainConfig(num_envs=16, num_steps=1, total_steps=400_000, eval_episodes=20),
             "One-step actor-critic (S&B 13.5): online TD(0) critic, optional traces."),
)
register_algo(
    "trpo",
    AlgoSpec(make_trpo, TRPOConfig(method="trpo"), TRPOHParams(),
             TrainConfig(num_envs=8, num_steps=256, total_steps=500_000, eval_episodes=20),
             "TRPO: natural gradient by conjugate gradient, line search on the KL constraint."),
)
register_algo(
    "npg",
    AlgoSpec(make_trpo, TRPOConfig(method="npg"), TRPOHParams(),
             TrainConfig(num_envs=8, num_steps=256, total_steps=500_000, eval_episodes=20),
             "Natural policy gradient with a KL-normalised step (no line search)."),
)

__all__ = [
    "ENV_DEFAULTS",
    "PRESETS",
    "ActorCriticConfig",
    "ActorCriticHParams",
    "ActorCriticState",
    "AlgoSpec",
    "Baseline",
    "OnlineACConfig",
    "OnlineACHParams",
    "ReinforceConfig",
    "ReinforceHParams",
    "ReinforceState",
    "TRPOConfig",
    "TRPOHParams",
    "actor_critic_loss",
    "apply_settings",
    "baseline_step",
    "clipped_surrogate",
    "conjugate_gradient",
    "env_defaults",
    "preset_settings",
    "fisher_vector_product",
    "get_algo",
    "linear_decay",
    "make_actor_critic",
    "make_baseline",
    "make_online_actor_critic",
    "make_optimizer",
    "make_reinforce",
    "make_trpo",
    "register_algo",
    "registered_algos",
    "reinforce_policy",
    "sgd_epochs",
    "used_settings",
]
