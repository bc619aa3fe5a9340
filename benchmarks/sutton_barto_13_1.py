"""Sutton & Barto (2018) Figure 13.1: REINFORCE on the short corridor.

Three step sizes (2^-12, 2^-13, 2^-14) x 100 runs x 1000 episodes in one compiled call
(vmapped over runs and step sizes), with the dashed line at v*(s0) = -(6 + 4 sqrt 2).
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

ALPHAS = (2.0**-12, 2.0**-13, 2.0**-14)


def main() -> None:
    args = parse_args(__doc__.split("\n")[0])
    runs, episodes = (10, 100) if args.quick else (100, 1000)
    trainer = corridor_trainer(episodes)
    alphas = np.repeat(np.array(ALPHAS, np.float32), runs)
    n = alphas.size
    hp = broadcast_hparams(corridor_hparams(alphas), n)
    keys = jax.random.split(jax.random.key(0), n)
    out, compile_s, run_s = compile_and_run(jax.vmap(trainer, in_axes=(0, 0)), keys, hp)
    returns = np.asarray(out.metrics["episode_return"]).reshape(len(ALPHAS), runs, episodes)
    steps = float(np.asarray(out.metrics["env_steps"])[:, -1].sum())
    rows, curves = [], {}
    x = np.arange(1, episodes + 1)
    for i, alpha in enumerate(ALPHAS):
        label = f"alpha = 2^{int(np.log2(alpha))}"
        curves[label] = (x, returns[i])
        rows.append({
            "system": "pgjax",
            "task": "ShortCorridor-v0 (S&B Fig. 13.1)",
            "config": {"algo": "REINFORCE", "alpha": alpha, "runs": runs, "episodes": episodes},
            "compile_s": compile_s,
            "wall_s": run_s,
            "env_steps_per_s": steps / run_s,
            "final_return": float(np.nanmean(returns[i, :, -max(episodes // 10, 1):])),
            "first_10_return": float(np.nanmean(returns[i, :, :10])),
            "v_star": CORRIDOR_V_STAR,
            "total_env_steps_all_configs": steps,
        })
        print(f"{label}: mean return over the last {max(episodes // 10, 1)} episodes "
              f"{rows[-1]['final_return']:.3f} (v* = {CORRIDOR_V_STAR:.3f})")
    print(f"compile {compile_s:.1f}s, run {run_s:.1f}s for {n} runs x {episodes} episodes")
    write_rows(args.out, __file__, rows)
    plot_curves(Path(args.out) / "sutton_barto_13_1.png", curves, "episode",
                f"total reward per episode (mean of {runs} runs)",
                "REINFORCE on the short corridor (Sutton & Barto Fig. 13.1)",
                hline=(CORRIDOR_V_STAR, "v*(s0)"), band="sem")


if __name__ == "__main__":
    main()
