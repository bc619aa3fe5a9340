"""Sutton & Barto (2018) Figure 13.2: REINFORCE with baseline against REINFORCE.

REINFORCE with a learned baseline (alpha_theta = 2^-9, alpha_w = 2^-6) against plain
REINFORCE (alpha = 2^-13) on the short corridor, 100 runs x 1000 episodes each.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import compile_and_run, parse_args, write_rows  # noqa: E402

from pgjax.reproductions import CORRIDOR_V_STAR, corridor_hparams, corridor_trainer  # noqa: E402
from pgjax.trainer import broadcast_hparams  # noqa: E402
from pgjax.writers import plot_curves  # noqa: E402


def main() -> None:
    args = parse_args(__doc__.split("\n")[0])
    runs, episodes = (10, 100) if args.quick else (100, 1000)
    setups = [
        ("REINFORCE with baseline", True, 2.0**-9, 2.0**-6),
        ("REINFORCE", False, 2.0**-13, 2.0**-6),
    ]
    rows, curves = [], {}
    x = np.arange(1, episodes + 1)
    for label, baseline, alpha, alpha_w in setups:
        trainer = corridor_trainer(episodes, baseline=baseline)
        hp = broadcast_hparams(corridor_hparams(alpha, alpha_w), runs)
        keys = jax.random.split(jax.random.key(1), runs)
        out, compile_s, run_s = compile_and_run(jax.vmap(trainer, in_axes=(0, 0)), keys, hp)
        returns = np.asarray(out.metrics["episode_return"])
        steps = float(np.asarray(out.metrics["env_steps"])[:, -1].sum())
        curves[label] = (x, returns)
        last = max(episodes // 10, 1)
        rows.append({
            "system": "pgjax",
            "task": "ShortCorridor-v0 (S&B Fig. 13.2)",
            "config": {"algo": label, "alpha_theta": alpha,
                       "alpha_w": alpha_w if baseline else None,
                       "runs": runs, "episodes": episodes},
            "compile_s": compile_s,
            "wall_s": run_s,
            "env_steps_per_s": steps / run_s,
            "final_return": float(np.nanmean(returns[:, -last:])),
            "v_star": CORRIDOR_V_STAR,
        })
        print(f"{label}: mean return over the last {last} episodes "
              f"{rows[-1]['final_return']:.3f}; compile {compile_s:.1f}s run {run_s:.1f}s")
    write_rows(args.out, __file__, rows)
    plot_curves(Path(args.out) / "sutton_barto_13_2.png", curves, "episode",
                f"total reward per episode (mean of {runs} runs)",
                "REINFORCE with baseline (Sutton & Barto Fig. 13.2)",
                hline=(CORRIDOR_V_STAR, "v*(s0)"), band="sem")


if __name__ == "__main__":
    main()
