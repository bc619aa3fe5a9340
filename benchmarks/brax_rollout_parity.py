"""Rollout parity at a fixed policy: pgjax's PPO rollout on a brax task against
brax.training's ``acting.generate_unroll``, the same policy on both sides.

The policy is brax.training's PPO network (``make_ppo_networks``, its default sizes, the
``brax`` preset's) initialised from one key; pgjax's trainer (the benchmark's settings of
``benchmarks/brax_ppo.py``: the ``brax`` preset and a pool of fresh resets) is given the
same parameters, and both start from the identity normaliser. Each side then collects
``ROLLOUTS`` consecutive batches of ``num_envs x steps_per_env`` steps (the benchmark's
per-update batch; brax: ``batch_size x num_minibatches / num_envs`` unrolls of
``unroll_length``) from a reset, as one training run's first updates would, but without
learning. Per side: the mean reward per step, the episodes ended per 1,000 steps, the mean
absolute action, the mean log-probability of the actions taken, and each observation
coordinate's mean and std; each with its standard error over environments, and the
difference as a z-score. With the update already shown equal to brax.training's
(``tests/test_advantage_settings.py::test_brax_preset_whole_update_equals_brax_trainings_
training_step``), equal rollouts leave only the random streams between the two trainers.

Writes ``brax_rollout_parity.json`` (one row per task: each quantity's means, standard
error and z-score, ``final_max_abs_z`` the largest ``|z|`` of all; ``compile_s`` and
``env_steps_per_s`` of pgjax's rollout program, ``brax_compile_s`` and
``brax_env_steps_per_s`` of brax's, and ``wall_s`` of both sides with their setup: a
by-product, the point is the statistics) and ``brax_rollout_parity.png`` (the
z-scores). ``--quick`` runs brax_ppo's smoke-run settings on inverted_pendulum (spring).
"""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import compile_timed, parse_args, write_rows  # noqa: E402
from brax_ppo import CONFIGS, QUICK, episode_length, pgjax_settings  # noqa: E402

import pgjax  # noqa: E402
from pgjax.rollout import rollout_stream  # noqa: E402

ROLLOUTS = 4


def brax_policy(task: str, cfg: dict, key: Any) -> tuple[Any, Any, Any]:
    """brax.training's PPO networks, their parameters from ``key`` and its initial
    normaliser."""
    with contextlib.redirect_stdout(sys.stderr):  # mujoco's import prints to stdout
        from brax import envs
        from brax.training.acme import running_statistics, specs
        from brax.training.agents.ppo import networks as ppo_networks
    env = envs.get_environment(task, backend=cfg["backend"])
    nets = ppo_networks.make_ppo_networks(
        env.observation_size, env.action_size,
        preprocess_observations_fn=running_statistics.normalize)
    k_pol, k_val = jax.random.split(key)
    params = (nets.policy_network.init(k_pol), nets.value_network.init(k_val))
    stats = running_statistics.init_state(
        specs.Array((env.observation_size,), jnp.dtype("float32")))
    return nets, params, stats


def per_env_stats(obs: Any, reward: Any, ended: Any, action: Any, log_prob: Any) -> dict:
    """``[N, B, ...]`` steps of ``B`` environments: per environment, each quantity's
    mean (``[B]``, or ``[B, obs_size]`` for the observations' means and stds)."""
    return {"reward": np.asarray(reward.mean(0)),
            "ended_per_1000": np.asarray(ended.mean(0)) * 1000.0,
            "abs_action": np.asarray(jnp.abs(action).mean((0, 2))),
            "log_prob": np.asarray(log_prob.mean(0)),
            "obs_mean": np.asarray(obs.mean(0)), "obs_std": np.asarray(obs.std(0))}


def run_brax(task: str, cfg: dict, key: Any, policy_of: tuple[Any, Any, Any]) -> dict:
    """``ROLLOUTS`` batches of brax.training's unrolls with the fixed policy
    (``brax_policy``'s networks, parameters and normaliser)."""
    with contextlib.redirect_stdout(sys.stderr):
        from brax import envs
        from brax.training import acting
        from brax.training.agents.ppo import networks as ppo_networks
    nets, (pol, val), stats = policy_of
    env = envs.training.wrap(envs.get_environment(task, backend=cfg["backend"]),
                             episode_length=episode_length(cfg))
    policy = ppo_networks.make_inference_fn(nets)((stats, pol, val))
    unrolls = cfg["batch_size"] * cfg["num_minibatches"] // cfg["num_envs"]

    def batch(state: Any, k: Any) -> tuple[Any, Any]:
        def one(carry: Any, kk: Any) -> tuple[Any, Any]:
            s, data = acting.generate_unroll(env, carry, policy, kk, cfg["unroll_length"],
                                             extra_fields=("truncation",))
            return s, data

        return jax.lax.scan(one, state, jax.random.split(k, unrolls))

    k_reset, k_roll = jax.random.split(jax.random.fold_in(key, 1))
    # raw uint32 keys, as brax.training's: its EpisodeWrapper sizes its counters by the
    # key array's shape less its last axis
    reset_keys = jax.random.key_data(jax.random.split(k_reset, cfg["num_envs"]))
    state = jax.jit(env.reset)(reset_keys)
    step, compile_s = compile_timed(batch, state, k_roll)
    parts, t0 = [], time.perf_counter()
    for i in range(ROLLOUTS):
        state, data = step(state, jax.random.fold_in(k_roll, i))
        parts.append(jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), data))  # [N, B]
    d = jax.block_until_ready(jax.tree.map(lambda *x: jnp.concatenate(x), *parts))
    ended = (1.0 - d.discount) + d.extras["state_extras"]["truncation"]
    return per_env_stats(d.observation, d.reward, ended, d.extras["policy_extras"][
        "raw_action"], d.extras["policy_extras"]["log_prob"]), timing(
        compile_s, d.reward.size, time.perf_counter() - t0)


def run_pgjax(task: str, cfg: dict, key: Any, params: tuple[Any, Any]) -> dict:
    """``ROLLOUTS`` of pgjax's training rollouts with the same fixed policy (brax's
    policy and value parameters)."""
    pol, val = params
    options = {"backend": cfg["backend"], "max_steps": episode_length(cfg)}
    trainer, hp = pgjax.make_trainer(f"brax/{task}", "ppo", options, **pgjax_settings(cfg))
    carry = jax.jit(trainer.init)(jax.random.fold_in(key, 2), hp)
    state = carry.learner_state

    def to_pgjax(p: Any) -> Any:
        return {"params": {k.replace("hidden_", "Dense_"): v for k, v in p["params"].items()}}

    params = {**state.params, "policy": {**state.params["policy"], "net": to_pgjax(pol)},
              "value": to_pgjax(val)}
    if jax.tree.structure(params) != jax.tree.structure(state.params):
        raise ValueError("brax's PPO parameters do not map onto pgjax's brax preset's")
    state = state._replace(params=params)
    steps = trainer.num_steps

    def batch(rollout: Any, k: Any) -> tuple[Any, Any]:
        return rollout_stream(k, trainer._wrapped, trainer.env_params,
                              lambda kk, o: trainer.learner.act(kk, state, o), rollout,
                              steps, trainer.learner.env_action)

    rollout, parts = carry.rollout, []
    step, compile_s = compile_timed(batch, rollout, key)
    t0 = time.perf_counter()
    for i in range(ROLLOUTS):
        rollout, b = step(rollout, jax.random.fold_in(key, 100 + i))
        parts.append(b)
    b = jax.block_until_ready(jax.tree.map(lambda *x: jnp.concatenate(x), *parts))
    ended = (b.terminated | b.truncated).astype(jnp.float32)
    return per_env_stats(b.obs, b.reward, ended, b.action, b.log_prob), timing(
        compile_s, b.reward.size, time.perf_counter() - t0)


def timing(compile_s: float, steps: int, run_s: float) -> dict:
    """The rollout program's compile time and its steps per second."""
    return {"compile_s": compile_s, "env_steps_per_s": steps / run_s}


def compare(ours: dict, peer: dict) -> dict:
    """Means over environments, standard errors and the z-score of each difference (for
    the observations: each coordinate's, and the largest in absolute value)."""
    out: dict[str, Any] = {}
    for name in ours:
        a, b = ours[name], peer[name]
        ma, mb = a.mean(0), b.mean(0)
        se = np.sqrt(a.var(0) / len(a) + b.var(0) / len(b))
        z = (ma - mb) / np.maximum(se, 1e-12)
        if np.ndim(ma):
            worst = int(np.argmax(np.abs(z)))
            out[name] = {"pgjax": ma.tolist(), "brax": mb.tolist(), "z": z.tolist(),
                         "max_abs_z": float(abs(z[worst])), "coordinate": worst}
        else:
            out[name] = {"pgjax": float(ma), "brax": float(mb), "se": float(se),
                         "z": float(z)}
    return out


def main() -> None:
    args = parse_args(__doc__.split("\n")[0], lambda p: p.add_argument(
        "--tasks", default="hopper,ant"))
    rows = []
    tasks = ["inverted_pendulum"] if args.quick else args.tasks.split(",")
    for task in tasks:
        # (brax_ppo's smoke run's settings: the test suite's compilation cache has their
        # pgjax trainer's programs)
        cfg = {**CONFIGS[task], **(QUICK if args.quick else {})}
        key = jax.random.key(0)
        t0 = time.perf_counter()
        policy_of = brax_policy(task, cfg, key)
        ours, our_time = run_pgjax(task, cfg, key, policy_of[1])
        peer, peer_time = run_brax(task, cfg, key, policy_of)
        cmp = compare(ours, peer)
        steps = ROLLOUTS * cfg["batch_size"] * cfg["num_minibatches"] * cfg["unroll_length"]
        worst = max(abs(v["z"]) if "se" in v else v["max_abs_z"] for v in cmp.values())
        rows.append({"system": "pgjax " + pgjax.__version__, "peer": "brax.training",
                     "task": f"brax/{task}", "config": {**cfg, "rollouts": ROLLOUTS},
                     **our_time, "wall_s": time.perf_counter() - t0,
                     "brax_compile_s": peer_time["compile_s"],
                     "brax_env_steps_per_s": peer_time["env_steps_per_s"],
                     "steps_per_side": steps,
                     "final_max_abs_z": worst, **cmp})
        print(f"{task}: " + ", ".join(
            f"{k} {v['pgjax']:.4g} vs {v['brax']:.4g} (z {v['z']:+.2f})"
            for k, v in cmp.items() if not isinstance(v["pgjax"], list))
            + ", obs max |z| " + ", ".join(f"{k} {cmp[k]['max_abs_z']:.2f}"
                                           for k in ("obs_mean", "obs_std")), flush=True)
    write_rows(args.out, __file__, rows)
    plot(rows, Path(args.out))


def plot(rows: list[dict], out: Path) -> None:
    """Each quantity's z-score (pgjax less brax.training over the standard error), per
    task, with the two-sided 5% band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(rows), 1, figsize=(9, 3 * len(rows)), squeeze=False)
    for ax, row in zip(axes[:, 0], rows, strict=True):
        names, zs = [], []
        for name, v in row.items():
            if isinstance(v, dict) and "z" in v:
                z = v["z"] if isinstance(v["z"], list) else [v["z"]]
                names += [f"{name}[{i}]" if len(z) > 1 else name for i in range(len(z))]
                zs += z
        ax.bar(range(len(zs)), zs)
        ax.axhline(1.96, color="k", lw=0.5, ls="--")
        ax.axhline(-1.96, color="k", lw=0.5, ls="--")
        ax.set_xticks(range(len(zs)), names, rotation=90, fontsize=6)
        ax.set_ylabel("z (pgjax - brax)")
        ax.set_title(f"{row['task']}: rollout statistics at a fixed policy")
    fig.tight_layout()
    fig.savefig(out / "brax_rollout_parity.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
