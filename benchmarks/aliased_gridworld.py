"""Aliased gridworld: a learned stochastic policy against the best deterministic one.

REINFORCE with a learned baseline and a linear softmax over the 4-bit wall observation.
Reports pi(E | grey), the exact mean episode length of the learned policy from a uniform
start (optimum 3.8), its evaluation return, and how many start cells the best deterministic
policy over observations brings to the gold (3 of 5).

A second row trains recurrent PPO (a GRU, ``policy="gru"``) and sets its greedy return
beside the exact optimum of any memoryless policy (``exact.best_memoryless``: -3.8) and the
exact optimum with memory (``exact.best_with_memory``: -2.6).
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import parse_args, write_rows  # noqa: E402

import pgjax  # noqa: E402
from pgjax import exact  # noqa: E402
from pgjax.algos import ReinforceConfig, reinforce_policy  # noqa: E402
from pgjax.planner import run_keys  # noqa: E402
from pgjax.reproductions import (  # noqa: E402
    ALIASED_OPTIMAL_LENGTH,
    aliased_hparams,
    aliased_trainer,
    best_deterministic_coverage,
)
from pgjax.trainer import BatchedTrainer, drive  # noqa: E402
from pgjax.writers import plot_curves  # noqa: E402


def main() -> None:
    args = parse_args(__doc__.split("\n")[0])
    seeds, iterations = (2, 100) if args.quick else (8, 600)
    trainer = aliased_trainer(iterations, 32)
    # seeds 0 .. seeds-1, run i with jax.random.key(i), as pgjax.train(num_seeds=seeds)
    out, timing = drive(BatchedTrainer(trainer, seeds), run_keys(0, seeds), aliased_hparams())
    env = trainer.env
    model = env.model(trainer.env_params)
    policy = reinforce_policy(env.spec, ReinforceConfig(policy="linear"))
    p_east, lengths = [], []
    for i in range(seeds):
        params = jax.tree.map(lambda x, i=i: x[i], out.state.policy_params)
        probs = policy.apply(params, model.obs).probs
        p_east.append(float(probs[1, 1]))
        lengths.append(float(exact.expected_length(model, jnp.asarray(probs))))
    covered, det_policy = best_deterministic_coverage()
    row = {
        "system": "pgjax",
        "task": "AliasedGridworld-v0",
        "config": {"algo": "reinforce_baseline (linear softmax)", "seeds": seeds,
                   "iterations": iterations, "num_envs": 32},
        "compile_s": timing.compile_s,
        "wall_s": timing.run_s,
        "env_steps_per_s": timing.env_steps_per_s,
        "pi_east_given_grey": p_east,
        "mean_pi_east_given_grey": float(np.mean(p_east)),
        "exact_mean_length": lengths,
        "optimal_mean_length": ALIASED_OPTIMAL_LENGTH,
        "final_return": float(np.asarray(out.eval_returns).mean()),
        "best_deterministic_start_cells_reaching_gold": covered,
        "best_deterministic_policy_actions": det_policy,
    }
    print(f"pi(E | grey) = {np.round(p_east, 3).tolist()}; exact mean length "
          f"{np.round(lengths, 2).tolist()} (optimum {ALIASED_OPTIMAL_LENGTH}); best "
          f"deterministic policy reaches the gold from {covered} of 5 start cells")
    memory_row, memory_curve = recurrent_row(seeds, model, 20_000 if args.quick else 100_000)
    write_rows(args.out, __file__, [row, memory_row])
    x = np.arange(1, trainer.num_iterations + 1)
    plot_curves(Path(args.out) / "aliased_gridworld.png",
                {"memoryless stochastic policy (REINFORCE, 32 episodes per iteration)":
                     (x, np.asarray(out.metrics["episode_length"])),
                 "GRU policy (recurrent PPO, 16 x 32 steps per iteration)": memory_curve},
                "iteration", "mean episode length", "Aliased gridworld (Silver, lecture 7)",
                hline=(ALIASED_OPTIMAL_LENGTH, "memoryless optimum 3.8"))


def recurrent_row(seeds: int, model: object, total_steps: int
                  ) -> tuple[dict, tuple[np.ndarray, np.ndarray]]:
    """Recurrent PPO's row (the settings of tests/test_recurrent.py's aliased test) and
    its mean episode length per iteration."""
    settings = {"policy": "gru", "memory_size": 16, "hidden_sizes": (16,), "num_envs": 16,
                "num_steps": 32, "total_steps": total_steps, "learning_rate": 3e-3,
                "eval_episodes": 100, "gamma": 1.0}
    trainer, hparams = pgjax.make_trainer("AliasedGridworld-v0", "ppo", **settings)
    out, timing = drive(BatchedTrainer(trainer, seeds), run_keys(0, seeds), hparams)
    returns = np.asarray(out.eval_returns).mean(axis=-1)
    memoryless = exact.best_memoryless(model).value  # type: ignore[arg-type]
    with_memory = exact.best_with_memory(model, 100)  # type: ignore[arg-type]
    row = {
        "system": "pgjax",
        "task": "AliasedGridworld-v0",
        "config": {"algo": "ppo (policy=gru)", "seeds": seeds, **settings},
        "compile_s": timing.compile_s,
        "wall_s": timing.run_s,
        "env_steps_per_s": timing.env_steps_per_s,
        "final_return": float(returns.mean()),
        "final_return_per_seed": returns.tolist(),
        "memoryless_optimum_return": memoryless,
        "optimum_with_memory_return": with_memory,
        "seeds_above_memoryless_optimum": int(np.sum(returns > memoryless)),
    }
    print(f"recurrent PPO: greedy return {np.round(returns, 2).tolist()} against the "
          f"memoryless optimum {memoryless:.2f} and the optimum with memory {with_memory:.2f}")
    lengths = np.asarray(out.metrics["episode_length"])  # [seeds, iterations]
    return row, (np.arange(1, lengths.shape[1] + 1), lengths)


if __name__ == "__main__":
    main()
