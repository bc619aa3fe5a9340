"""The AIBO walk, simulated: Kohl and Stone's policy gradient on a 12-parameter open-loop
gait of brax's ant.

Kohl and Stone (2004) learned a fast AIBO trot with a finite-difference policy gradient:
each iteration 15 random perturbations of the 12 gait parameters (each parameter +eps, 0
or -eps), every one timed 3 times on the field, the per-parameter group averages giving
the step, normalised and scaled by eta = 2; about 23 iterations. Here the same protocol
(``pgjax.search.kohl_stone``: 15 policies, 3 episodes each, eta = 2, the step in units of
each parameter's eps, eps = ``GAIT_SCALES``) searches ``pgjax.gait``'s gait (elliptical
foot loci mapped to the ant's hips and ankles, a PD position servo between the gait's
joint targets and the ant's torque motors) through ``pgjax.train``. Fitness is the forward
distance of the torso in a fixed time (10 s in the full run).

The curve is the speed (distance / time) of the current gait after every iteration,
averaged over 3 fresh episodes (the trainer's ``center_return``), with the mean over the
15 x 3 perturbed evaluations beside it; iteration 0 is the initial gait. The initial and
final gaits are measured on 10 fresh episodes each and drawn as GIFs
(``aibo_gait_initial.gif``, ``aibo_gait_final.gif``, pgjax's renderer helpers on the
recorded brax states: ``render_episode`` cannot drive an open-loop policy through the servo
wrapper, since it steps ``env.unwrapped``).

``--quick`` (the CI smoke run) uses the ``spring`` backend (about a third less compile
time than ``generalized``), 2 iterations of 1-second episodes, one episode per policy, no
separate evaluation and no GIFs: one compiled program. Its initial and final speeds are
the perturbed policies' mean speed in the first and last iteration.

Rows: ``system``, ``task``, ``config``, ``compile_s`` (the training program),
``ant_compile_s`` (the evaluation program: one episode batch of the ant with the servo),
``wall_s`` (training only), ``env_steps_per_s``, ``initial_speed``, ``final_speed`` (m/s),
``iterations``, ``env_steps`` (the candidates' steps) and the curves.
"""

from __future__ import annotations

import functools
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import parse_args, write_rows  # noqa: E402

import pgjax  # noqa: E402
from pgjax.algos import AlgoSpec  # noqa: E402
from pgjax.gait import DEFAULT_GAIT, GAIT_PARAM_NAMES, GAIT_SCALES, make_gait_env, make_gait_network  # noqa: E402,E501
from pgjax.search.kohl_stone import KohlStoneConfig, KohlStoneHParams, make_kohl_stone  # noqa: E402,E501
from pgjax.search.learner import searcher_factory  # noqa: E402
from pgjax.trainer import SearchTrainConfig  # noqa: E402

FULL = {"backend": "generalized", "num_steps": 200, "iterations": 25, "num_policies": 15,
        "episodes_per_candidate": 3, "center_episodes": 3, "eval_episodes": 10}
QUICK = {"backend": "spring", "num_steps": 20, "iterations": 2, "num_policies": 15,
         "episodes_per_candidate": 1, "center_episodes": 0, "eval_episodes": 0}
CONTROL_DT = 0.05  # s per control step
EPSILON, ETA = 1.0, 2.0  # eps_n = GAIT_SCALES[n]; Kohl and Stone's eta
SEED = 0


def make_evaluate(env: Any, net: Any, num_episodes: int, num_steps: int) -> Any:
    """``evaluate(key, x[12]) -> (distances[N], brax states of episode 0 [T + 1])``."""
    space = env.action_space
    low, high = jnp.asarray(space.low), jnp.asarray(space.high)

    def evaluate(key: jax.Array, x: jax.Array) -> tuple[jax.Array, Any]:
        k_reset, k_run = jax.random.split(key)
        state, ts = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(k_reset, num_episodes), None)

        def body(carry: Any, k: jax.Array) -> tuple[Any, Any]:
            s, obs = carry
            action = jnp.clip(net.apply({"gait": x}, obs).mode(), low, high)
            s, ts = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k, num_episodes), s, action, None)
            return (s, ts.obs), (ts.reward, jax.tree.map(lambda a: a[0], s.inner.inner))

        first = jax.tree.map(lambda a: a[0], state.inner.inner)
        _, (rewards, states) = jax.lax.scan(body, (state, ts.obs),
                                            jax.random.split(k_run, num_steps))
        states = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, states)
        return jnp.sum(rewards, axis=0), states

    return jax.jit(evaluate)


def write_gif(env: Any, states: Any, path: Path, title: str, renderer: str,
              every: int = 2) -> None:
    """Draw the recorded brax states (every ``every``-th) with pgjax's renderer helpers."""
    from pgjax.envs.drawing import _brax_frames
    from pgjax.render import _caption, _write_gif

    base = env.unwrapped
    count = int(jax.tree.leaves(states)[0].shape[0])
    picked = list(range(0, count, every))
    frames_states = [jax.tree.map(lambda a, i=i: np.asarray(a[i]), states) for i in picked]
    frames = _brax_frames(base, frames_states, 480, 320, renderer)
    x = np.asarray(states.pipeline_state.x.pos[:, 0, 0])
    images = [_caption(f, f"{title}  t={i * CONTROL_DT:4.1f} s  x={x[i] - x[0]:+.2f} m")
              for f, i in zip(frames, picked, strict=True)]
    _write_gif(path, images, int(1000 * CONTROL_DT * every))


def plot(path: Path, curve: list[float], perturbed: list[float], cfg: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    its = np.arange(len(curve))
    ax.plot(its, curve, "o-", color="#c0533a", label="current gait (fresh episodes)")
    # generation g's candidates perturb the gait of iteration g (before its update)
    ax.plot(np.arange(len(perturbed)), perturbed, "-", color="#8fa5bf",
            label=f"mean of its {cfg['num_policies']} perturbed gaits "
                  f"(x {cfg['episodes_per_candidate']} episodes)")
    ax.set_xlabel("iteration")
    ax.set_ylabel("forward speed (m/s)")
    ax.set_title(f"Kohl-Stone policy gradient, 12-parameter ant gait "
                 f"({cfg['backend']}, {cfg['num_steps'] * CONTROL_DT:g} s episodes)",
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    args = parse_args(__doc__.splitlines()[0])
    cfg = dict(QUICK if args.quick else FULL)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    duration = cfg["num_steps"] * CONTROL_DT
    t0 = time.perf_counter()
    env, _ = make_gait_env(cfg["backend"], num_steps=cfg["num_steps"], control_dt=CONTROL_DT)
    construct_s = time.perf_counter() - t0
    net = make_gait_network(DEFAULT_GAIT)
    x0 = jnp.asarray(DEFAULT_GAIT, jnp.float32)

    ant_compile_s, initial = None, None
    if cfg["eval_episodes"]:
        evaluate = make_evaluate(env, net, cfg["eval_episodes"], cfg["num_steps"])
        t0 = time.perf_counter()
        evaluate = evaluate.lower(jax.random.key(0), x0).compile()
        ant_compile_s = time.perf_counter() - t0
        print(f"brax/ant ({cfg['backend']}) with the servo: construct {construct_s:.1f} s, "
              f"compile of {cfg['eval_episodes']} x {cfg['num_steps']} steps "
              f"{ant_compile_s:.1f} s", flush=True)
        initial = evaluate(jax.random.key(SEED + 1), x0)

    config = KohlStoneConfig(num_policies=cfg["num_policies"],
                             episodes_per_candidate=cfg["episodes_per_candidate"],
                             center_episodes=cfg["center_episodes"],
                             parameter_scales=GAIT_SCALES, step_units="epsilon")
    spec = AlgoSpec(functools.partial(searcher_factory(make_kohl_stone), network=net), config,
                    KohlStoneHParams(epsilon=EPSILON, step_size=ETA),
                    SearchTrainConfig(num_generations=cfg["iterations"], eval_episodes=0),
                    "Kohl and Stone's policy gradient on the open-loop gait", "candidates")
    result = pgjax.train((env, None), spec, seed=SEED)
    timing, metrics = result.timing, result.metrics
    perturbed = (np.asarray(metrics["fitness_mean"]) / duration).tolist()
    x_final = np.asarray(result.state.search.mean)

    gifs: dict[str, str] = {}
    if initial is not None:
        final = evaluate(jax.random.key(SEED + 2), jnp.asarray(x_final))
        initial_speed = float(np.mean(initial[0])) / duration
        final_speed = float(np.mean(final[0])) / duration
        initial_std = float(np.std(initial[0])) / duration
        final_std = float(np.std(final[0])) / duration
        curve = [initial_speed] + (np.asarray(metrics["center_return"]) / duration).tolist()
    else:
        initial_speed, final_speed = perturbed[0], perturbed[-1]
        initial_std = final_std = None
        curve = [initial_speed] + perturbed
    plot(out / "aibo_gait.png", curve, perturbed, cfg)

    row = {
        "system": "pgjax " + pgjax.__version__,
        "task": f"brax/ant open-loop gait ({cfg['backend']}, {duration:g} s)",
        "config": {**cfg, "epsilon": EPSILON, "parameter_scales": list(GAIT_SCALES),
                   "step_size": ETA, "step_units": "epsilon", "control_dt": CONTROL_DT,
                   "seed": SEED},
        "compile_s": timing["compile_s"], "wall_s": timing["run_s"],
        "env_steps_per_s": timing["env_steps_per_s"],
        "construct_s": construct_s, "ant_compile_s": ant_compile_s,
        "initial_speed": initial_speed, "initial_speed_std": initial_std,
        "final_speed": final_speed, "final_speed_std": final_std,
        "speed_source": ("mean of fresh episodes of the gait" if initial is not None else
                         "mean of the perturbed gaits in the first / last iteration"),
        "iterations": cfg["iterations"], "env_steps": float(metrics["env_steps"][-1]),
        "final_gait": dict(zip(GAIT_PARAM_NAMES, np.round(x_final, 4).tolist(), strict=True)),
        "initial_gait": dict(zip(GAIT_PARAM_NAMES, DEFAULT_GAIT, strict=True)),
        "curve_speed": curve, "curve_perturbed_speed": perturbed,
        "gifs": None,
    }
    write_rows(str(out), __file__, [row])  # before the GIFs, which take a while
    if initial is not None:
        from pgjax.envs.drawing import _brax_renderer

        # Decided once: pgjax.render's OpenGL probe aborts the process when it runs a
        # second time where MuJoCo's renderer does not start (seen here with mujoco 4.0.1).
        renderer = _brax_renderer(env.unwrapped, "auto")
        for name, (_, states) in (("initial", initial), ("final", final)):
            path = out / f"aibo_gait_{name}.gif"
            write_gif(env, states, path, f"{name} gait", renderer)
            gifs[name] = path.name
        row["gifs"] = {**gifs, "renderer": renderer}
        write_rows(str(out), __file__, [row])
    print(f"initial speed {initial_speed:.3f} m/s -> final {final_speed:.3f} m/s after "
          f"{cfg['iterations']} iterations ({row['env_steps']:,.0f} env steps; compile "
          f"{timing['compile_s']:.1f} s, train {timing['run_s']:.1f} s)")


if __name__ == "__main__":
    main()
