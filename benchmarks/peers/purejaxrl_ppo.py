"""PureJaxRL's ``ppo.py`` on gymnax's CartPole-v1 (or the ``env_name`` the JSON argument
names, with ``activation``: ``benchmarks/minatar_ppo.py``), on its own configuration.

Run by ``benchmarks/cartpole_ppo.py`` in its own environment (``.venv-purejaxrl``, made by
``benchmarks/peers/setup.sh``, which also puts PureJaxRL's ``ppo.py`` and ``wrappers.py``
in ``benchmarks/peers/.purejaxrl/``); prints one JSON row. PureJaxRL's configuration is
the shared one of the benchmark (4 envs x 128 steps, 500,000 steps, 4 epochs of 4
minibatches, lr 2.5e-4 annealed, gamma 0.99, lambda 0.95, clip 0.2, entropy 0.01, value
0.5, grad norm 0.5, 64x64 tanh actor and critic); ``DEBUG`` is off (its per-step host
callback would time the printing).

The whole run is one ``jit`` (PureJaxRL's way: no progress between chunks), compiled
ahead and timed on its second call, as PureJaxRL's own speed figures are measured.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from purejaxrl_common import episode_curve, purejaxrl_config  # beside this file (sys.path[0])

SOURCE = Path(__file__).resolve().parent / ".purejaxrl"


def main() -> None:
    cfg = json.loads(sys.argv[1])
    sys.path.insert(0, str(SOURCE))  # ppo.py imports its wrappers as a top-level module
    import jax
    import numpy as np
    from ppo import make_train

    config = {**purejaxrl_config(cfg), "ACTIVATION": cfg.get("activation", "tanh")}
    key = jax.random.PRNGKey(cfg["seed"])
    t0 = time.perf_counter()
    compiled = jax.jit(make_train(dict(config))).lower(key).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(key))  # first call: buffers allocated
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(key))
    wall = time.perf_counter() - t1
    curve = episode_curve(out["metrics"])
    steps = int(curve.shape[0]) * cfg["num_envs"] * cfg["num_steps"]
    hit = np.flatnonzero(curve >= 475)
    finite = curve[np.isfinite(curve)]
    print(json.dumps({
        "system": "PureJaxRL ppo.py", "compile_s": compile_s, "wall_s": wall,
        "env_steps_per_s": steps / wall,
        "time_to_475_s": None if not hit.size else float((hit[0] + 1) / len(curve) * wall),
        "final_return": float(finite[-1]) if finite.size else None,
        "curve": [((i + 1) / len(curve) * wall, int((i + 1) * steps / len(curve)), float(r))
                  for i, r in enumerate(curve) if np.isfinite(r)],
    }))


if __name__ == "__main__":
    main()
