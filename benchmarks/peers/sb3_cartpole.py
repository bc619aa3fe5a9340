"""Stable-Baselines3 PPO on gymnasium's CartPole-v1 with the shared configuration.

Run by ``benchmarks/cartpole_ppo.py`` in its own environment; prints one JSON row.
"""

from __future__ import annotations

import json
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env


class Curve(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.points: list[tuple[float, int, float]] = []
        self.t0 = time.perf_counter()
        self.time_to_475: float | None = None

    def _on_step(self) -> bool:
        buf = self.model.ep_info_buffer
        if buf and self.num_timesteps % 512 == 0:
            mean = float(np.mean([e["r"] for e in list(buf)[-20:]]))
            t = time.perf_counter() - self.t0
            self.points.append((t, self.num_timesteps, mean))
            if self.time_to_475 is None and mean >= 475:
                self.time_to_475 = t
        return True


def main() -> None:
    cfg = json.loads(sys.argv[1])
    torch.set_num_threads(int(cfg.get("threads", 2)))
    env = make_vec_env("CartPole-v1", n_envs=cfg["num_envs"], seed=cfg["seed"])
    total_updates = cfg["total_steps"] // (cfg["num_envs"] * cfg["num_steps"])
    lr = cfg["learning_rate"]
    model = PPO(
        "MlpPolicy", env, n_steps=cfg["num_steps"],
        batch_size=cfg["num_envs"] * cfg["num_steps"] // cfg["num_minibatches"],
        n_epochs=cfg["num_epochs"], learning_rate=lambda frac: lr * frac,
        gamma=cfg["gamma"], gae_lambda=cfg["gae_lambda"], clip_range=cfg["clip_eps"],
        clip_range_vf=cfg["value_clip_eps"], ent_coef=cfg["entropy_coef"],
        vf_coef=cfg["value_coef"], max_grad_norm=cfg["max_grad_norm"],
        policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]},
                       "activation_fn": torch.nn.Tanh},
        seed=cfg["seed"], device="cpu", verbose=0,
    )
    curve = Curve()
    t0 = time.perf_counter()
    model.learn(total_timesteps=cfg["total_steps"], callback=curve)
    wall = time.perf_counter() - t0
    ev = gym.make("CartPole-v1")
    returns = []
    for i in range(cfg["eval_episodes"]):
        obs, _ = ev.reset(seed=10_000 + i)
        done, ret = False, 0.0
        while not done:
            a, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, _ = ev.step(int(a))
            ret += float(r)
            done = term or trunc
        returns.append(ret)
    print(json.dumps({
        "system": "stable-baselines3 " + __import__("stable_baselines3").__version__,
        "compile_s": 0.0, "wall_s": wall, "env_steps_per_s": cfg["total_steps"] / wall,
        "time_to_475_s": curve.time_to_475, "final_return": float(np.mean(returns)),
        "updates": total_updates, "curve": curve.points,
    }))


if __name__ == "__main__":
    main()
