"""What both PureJaxRL peer runners read from a finished run (imported in the peer's own
environment, beside them)."""

from __future__ import annotations

from typing import Any

import numpy as np


def episode_curve(info: dict[str, Any]) -> np.ndarray:
    """``[updates]`` the mean return of the training episodes that ended in each update
    (NaN where none ended), from PureJaxRL's ``LogWrapper`` metrics (``returned_episode``
    and ``returned_episode_returns``, ``[updates, steps, envs]``)."""
    done = np.asarray(info["returned_episode"])
    returns = np.asarray(info["returned_episode_returns"])
    ended = done.sum(axis=(1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ended > 0, np.where(done, returns, 0.0).sum(axis=(1, 2)) / ended,
                        np.nan)


def purejaxrl_config(cfg: dict[str, Any]) -> dict[str, Any]:
    """PureJaxRL's upper-case config of the benchmark's shared settings, on gymnax's
    ``cfg["env_name"]`` (default CartPole-v1), annealed learning rate, ``DEBUG`` off (its
    per-step host callback would time the printing)."""
    return {
        "LR": cfg["learning_rate"], "NUM_ENVS": cfg["num_envs"], "NUM_STEPS": cfg["num_steps"],
        "TOTAL_TIMESTEPS": cfg["total_steps"], "UPDATE_EPOCHS": cfg["num_epochs"],
        "NUM_MINIBATCHES": cfg["num_minibatches"], "GAMMA": cfg["gamma"],
        "GAE_LAMBDA": cfg["gae_lambda"], "CLIP_EPS": cfg["clip_eps"],
        "ENT_COEF": cfg["entropy_coef"], "VF_COEF": cfg["value_coef"],
        "MAX_GRAD_NORM": cfg["max_grad_norm"], "ENV_NAME": cfg.get("env_name", "CartPole-v1"),
        "ANNEAL_LR": True, "DEBUG": False,
    }
