"""Sutton & Barto (2018) Figure 2.5: the gradient bandit algorithm with and without baseline.

The 10-armed testbed with q* ~ N(4, 1); alpha 0.1 and 0.4; % optimal action over 1000
steps, averaged over 2000 runs (each run a fresh testbed), all in one compiled call per
configuration.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import compile_and_run, parse_args, write_rows  # noqa: E402

from pgjax.algos import ReinforceHParams  # noqa: E402
from pgjax.reproductions import bandit_trainer  # noqa: E402
from pgjax.trainer import broadcast_hparams  # noqa: E402
from pgjax.writers import plot_curves  # noqa: E402


def main() -> None:
    args = parse_args(__doc__.split("\n")[0])
    runs, steps = (200, 200) if args.quick else (2000, 1000)
    rows, curves = [], {}
    x = np.arange(1, steps + 1)
    for baseline in (True, False):
        trainer = bandit_trainer(steps, baseline=baseline)
        env = trainer.env.unwrapped
        for alpha in (0.1, 0.4):
            hp = broadcast_hparams(
                ReinforceHParams(learning_rate=alpha, gamma=1.0, max_grad_norm=None), runs
            )
            keys = jax.random.split(jax.random.key(5), runs)
            problems = jax.vmap(env.sample_params)(jax.random.split(jax.random.key(6), runs))
            fn = jax.vmap(trainer, in_axes=(0, 0, 0))
            out, compile_s, run_s = compile_and_run(fn, keys, hp, problems)
            optimal = 100.0 * np.asarray(out.metrics["info/optimal_action"])  # [runs, steps]
            label = f"alpha = {alpha}, {'with' if baseline else 'without'} baseline"
            curves[label] = (x, optimal.mean(0, keepdims=True))
            rows.append({
                "system": "pgjax",
                "task": "TenArmedTestbed-v0 (S&B Fig. 2.5)",
                "config": {"alpha": alpha, "baseline": baseline, "runs": runs, "steps": steps},
                "compile_s": compile_s,
                "wall_s": run_s,
                "env_steps_per_s": runs * steps / run_s,
                "final_optimal_action_pct": float(optimal[:, -100:].mean()),
                "final_return": float(np.asarray(out.metrics["episode_return"])[:, -100:].mean()),
            })
            print(f"{label}: {rows[-1]['final_optimal_action_pct']:.1f}% optimal over the last "
                  f"100 steps; compile {compile_s:.1f}s run {run_s:.1f}s")
    write_rows(args.out, __file__, rows)
    plot_curves(Path(args.out) / "gradient_bandit.png", curves, "steps", "% optimal action",
                f"Gradient bandit, q* ~ N(4, 1), {runs} runs (Sutton & Barto Fig. 2.5)")


if __name__ == "__main__":
    main()
