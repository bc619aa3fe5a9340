"""rejax 0.1.3 PPO on gymnax's CartPole-v1 with the shared configuration.

Run by ``benchmarks/cartpole_ppo.py`` in its own environment (gymnax below 1.0, which
rejax 0.1.3 needs); prints one JSON row.
rejax 0.1.3 has no learning-rate annealing: its rate stays at 2.5e-4 throughout.
"""

from __future__ import annotations

import json
import sys
import time

import jax
import numpy as np
from rejax import PPO


def main() -> None:
    cfg = json.loads(sys.argv[1])
    algo = PPO.create(
        env="CartPole-v1", num_envs=cfg["num_envs"], num_steps=cfg["num_steps"],
        num_epochs=cfg["num_epochs"], num_minibatches=cfg["num_minibatches"],
        learning_rate=cfg["learning_rate"], gamma=cfg["gamma"],
        gae_lambda=cfg["gae_lambda"], clip_eps=cfg["clip_eps"], ent_coef=cfg["entropy_coef"],
        vf_coef=cfg["value_coef"], max_grad_norm=cfg["max_grad_norm"],
        total_timesteps=cfg["total_steps"], eval_freq=cfg["num_envs"] * cfg["num_steps"] * 20,
        agent_kwargs={"hidden_layer_sizes": (64, 64), "activation": "tanh"},
    )
    key = jax.random.PRNGKey(cfg["seed"])
    t0 = time.perf_counter()
    compiled = jax.jit(algo.train).lower(key).compile()
    compile_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    _, (_, returns) = jax.block_until_ready(compiled(key))
    wall = time.perf_counter() - t1
    curve = np.asarray(returns).mean(axis=-1)
    hit = np.flatnonzero(curve >= 475)
    frac = (hit[0] + 1) / len(curve) if hit.size else None
    print(json.dumps({
        "system": "rejax 0.1.3", "compile_s": compile_s, "wall_s": wall,
        "env_steps_per_s": cfg["total_steps"] / wall,
        "time_to_475_s": None if frac is None else frac * wall,
        "final_return": float(curve[-1]),
        "curve": [((i + 1) / len(curve) * wall, int((i + 1) / len(curve) * cfg["total_steps"]),
                   float(r)) for i, r in enumerate(curve)],
    }))


if __name__ == "__main__":
    main()
