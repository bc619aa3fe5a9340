"""PureJaxRL's ``ppo_rnn.py`` on gymnax's CartPole-v1, on its own configuration.

Run by ``benchmarks/recurrent_ppo.py`` in its own environment (``.venv-purejaxrl``, made by
``benchmarks/peers/setup.sh``, which also puts PureJaxRL's ``ppo_rnn.py`` and
``wrappers.py`` of commit 31756b19 in ``benchmarks/peers/.purejaxrl/``); prints one JSON
row. argv: the benchmark's configuration as JSON (the shared keys of
``benchmarks/cartpole_ppo.py`` plus ``"observe"``: ``"full"`` or ``"positions"``).
PureJaxRL's configuration is the benchmark's (4 envs x 128 steps, 500,000 steps, 4 epochs
of 4 minibatches, lr 2.5e-4 annealed, gamma 0.99, lambda 0.95, clip 0.2, entropy 0.01,
value 0.5, grad norm 0.5; its network is fixed in the file: Dense 128 + ReLU, a GRU of
128, actor and critic heads of Dense 128 + ReLU); ``DEBUG`` is off (its per-step host
callback would time the printing).

The file runs as it is, with one compatibility shim, for flax rather than gymnax (gymnax
0.0.9's five-value step is the one the file expects): ``ppo_rnn.py`` at that commit uses
the flax API before 0.7.1, ``nn.GRUCell()`` without ``features`` (the width came from the
carry) and the static ``nn.GRUCell.initialize_carry(key, batch_dims, size)``, while this
environment has flax 0.12.8 (pgjax's lock), whose ``GRUCell`` needs ``features`` and whose
``initialize_carry(key, input_shape)`` is a method. The module's ``nn`` is replaced, after
import, by a view of ``flax.linen`` whose ``GRUCell`` is flax 0.12.8's own cell with
``features=128`` (the only width the file uses) by default and a static
``initialize_carry(key, batch_dims, size)`` returning zeros, as the old one did. Nothing
else is changed; the cell, its initialisers and the rest of the file are the installed
flax's and PureJaxRL's.

``observe="positions"`` (CartPole with the velocities hidden; gymnax has no such option):
the environment that the file gets from ``gymnax.make`` is wrapped in
``PositionsObservation``, a wrapper written here in the shape of PureJaxRL's own
(``wrappers.GymnaxWrapper``, jitted ``reset`` and ``step``) that keeps observation indices
[0, 2] (cart position, pole angle); the file's own ``FlattenObservationWrapper`` and
``LogWrapper`` go on top of it as usual. It is put in by replacing the module's
``gymnax`` with a view whose ``make`` wraps the environment.

The whole run is one ``jit`` (PureJaxRL's way: no progress between chunks), compiled
ahead and timed on its first call (a run of minutes: its buffers' allocation is noise); the
final return is the mean return of the training episodes (the sampling policy) that ended
in the last update.
"""

from __future__ import annotations

import json
import sys
import time
import types
from functools import partial
from pathlib import Path
from typing import Any

from purejaxrl_common import episode_curve, purejaxrl_config  # beside this file (sys.path[0])

SOURCE = Path(__file__).resolve().parent / ".purejaxrl"
KEEP = (0, 2)  # CartPole's [x, x_dot, theta, theta_dot] -> [x, theta]


def flax_compat() -> types.ModuleType:
    """A view of ``flax.linen`` with the pre-0.7.1 ``GRUCell`` API that ``ppo_rnn.py``
    calls (see the module docstring)."""
    import flax.linen as nn
    import jax.numpy as jnp

    class GRUCell(nn.GRUCell):
        features: int = 128

        @staticmethod
        def initialize_carry(rng: Any, batch_dims: tuple[int, ...], size: int) -> Any:
            del rng  # the old default carry was zeros, whatever the key
            return jnp.zeros((*batch_dims, size), jnp.float32)

    view = types.ModuleType("flax.linen (pre-0.7.1 GRUCell API)")
    view.__dict__.update({k: v for k, v in vars(nn).items() if not k.startswith("__")})
    view.GRUCell = GRUCell  # type: ignore[attr-defined]
    return view


def gymnax_positions() -> types.ModuleType:
    """A view of ``gymnax`` whose ``make`` wraps the environment in
    ``PositionsObservation``."""
    import chex
    import gymnax
    import jax
    import numpy as np
    from gymnax.environments import spaces
    from wrappers import GymnaxWrapper

    keep = np.asarray(KEEP)

    class PositionsObservation(GymnaxWrapper):
        """Keep observation indices ``KEEP`` (CartPole: position and angle)."""

        def observation_space(self, params: Any) -> spaces.Box:
            space = self._env.observation_space(params)
            return spaces.Box(low=space.low[keep], high=space.high[keep], shape=(len(keep),),
                              dtype=space.dtype)

        @partial(jax.jit, static_argnums=(0,))
        def reset(self, key: chex.PRNGKey, params: Any = None) -> tuple[Any, Any]:
            obs, state = self._env.reset(key, params)
            return obs[keep], state

        @partial(jax.jit, static_argnums=(0,))
        def step(self, key: chex.PRNGKey, state: Any, action: Any, params: Any = None
                 ) -> tuple[Any, Any, Any, Any, Any]:
            obs, state, reward, done, info = self._env.step(key, state, action, params)
            return obs[keep], state, reward, done, info

    def make(name: str, **kwargs: Any) -> tuple[Any, Any]:
        env, params = gymnax.make(name, **kwargs)
        return PositionsObservation(env), params

    view = types.ModuleType("gymnax (positions only)")
    view.__dict__.update({k: v for k, v in vars(gymnax).items() if not k.startswith("__")})
    view.make = make  # type: ignore[attr-defined]
    return view


def main() -> None:
    cfg = json.loads(sys.argv[1])
    observe = cfg.get("observe", "full")
    if observe not in ("full", "positions"):
        raise SystemExit(f"observe={observe!r} is not allowed: full or positions")
    sys.path.insert(0, str(SOURCE))  # ppo_rnn.py imports its wrappers as a top-level module
    import jax
    import numpy as np
    import ppo_rnn

    ppo_rnn.nn = flax_compat()
    if observe == "positions":
        ppo_rnn.gymnax = gymnax_positions()
    config = purejaxrl_config(cfg)
    key = jax.random.PRNGKey(cfg["seed"])
    t0 = time.perf_counter()
    compiled = jax.jit(ppo_rnn.make_train(dict(config))).lower(key).compile()
    compile_s = time.perf_counter() - t0
    # One timed call of the compiled run: a warm-up call (as purejaxrl_ppo.py makes)
    # would cost minutes here, and allocating the buffers is milliseconds of them.
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(key))
    wall = time.perf_counter() - t1
    curve = episode_curve(out["metric"])
    per_update = cfg["num_envs"] * cfg["num_steps"]
    steps = int(curve.shape[0]) * per_update
    finite = curve[np.isfinite(curve)]
    print(json.dumps({
        "system": "PureJaxRL ppo_rnn.py", "compile_s": compile_s, "wall_s": wall,
        "env_steps_per_s": steps / wall, "env_steps": steps,
        "final_return": float(finite[-1]) if finite.size else None,
        "final_return_kind": "training episodes ended in the last update (sampling policy)",
        "shim": "flax GRUCell API before 0.7.1 on flax 0.12.8 (see the runner's docstring)"
                + (", positions-only observation wrapper" if observe == "positions" else ""),
        # [env steps, mean return of the episodes ended in that update or None]
        "curve": [[(i + 1) * per_update, float(r) if np.isfinite(r) else None]
                  for i, r in enumerate(curve)],
    }))


if __name__ == "__main__":
    main()
