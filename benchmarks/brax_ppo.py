"""PPO on Brax: pgjax against brax.training's own PPO on the same work, in one run.

Both systems train the same networks (Brax's defaults: policy 4 x 32, value 5 x 256, swish,
lecun-uniform weights, tanh-normal actions with a softplus state-dependent std) with the
same loss: pgjax runs its ``brax`` preset (V-trace advantages from lambda-returns over
``unroll_length`` segments, recomputed with the current critic in every minibatch of whole
segments; the normaliser updated with the batch first; no value, gradient or observation
clipping) with each configuration's numbers (``CONFIGS``: brax's published
inverted_pendulum settings, and a small budget of ant's settings on hopper and ant), three
seeds each, interleaved. brax.training collects ``batch_size x num_minibatches`` unrolls of
``unroll_length`` steps from ``num_envs`` environments per update and runs
``num_updates_per_batch`` epochs of ``num_minibatches`` minibatches; pgjax's run takes the
same number of environment steps per update (``num_steps = batch_size x num_minibatches x
unroll_length / num_envs`` per environment), the same epochs and minibatches of
``batch_size`` segments, and the same number of updates. Both evaluate the stochastic
policy on 128 fresh episodes after every ``eval_every`` updates (brax's evaluator; pgjax's
``Trainer.evaluate``); evaluation time is not training time on either side.

Differences that remain (they are the point of pgjax): pgjax bootstraps a timeout from the
real last observation (brax by default masks it out of the loss:
``bootstrap_on_timeout=False``) and starts each episode from a fresh reset, handed out by
a pool drawn ahead (``reset_pool=1``; brax's ``AutoResetWrapper`` restores the first state
it drew for that environment; measured on hopper, brax.training with fresh resets
learns the same: ``--brax-fresh-resets``); brax draws its entropy estimate's noise per
minibatch, pgjax per epoch (``noise_per_epoch``). brax.training's ``jax.device_put_replicated`` was
removed in jax 0.10: the benchmark gives it a stand-in that puts the replicated value on
the local device, never a change in pgjax.

Rows: ``system``, ``task``, ``config``, ``compile_s`` (every trace, lowering and XLA compile
of the run, summed from JAX's own monitoring events on both sides, so a program compiled
again counts: ``compile_s_jax_events`` splits it, and brax's row adds its costliest
functions and how many times its evaluator compiled) and ``compile_s_pieces`` (wall
clock; pgjax: its init, training chunk and evaluation programs, each compiled on its own;
brax: its setup before the first evaluation, that evaluation's time less the quickest
one's, and the first update's time less the median of the later ones), ``start_s``
(from the call to the end of the first evaluated update: what a user waits for a first
result), ``wall_s``
(training only), training ``env_steps_per_s`` (steady state: brax's own ``training/sps``
of the updates after the first, pgjax's steps over training time), ``final_return`` (mean
over seeds), the return at every evaluation point (mean, min, max, std over seeds),
``time_to_threshold`` (compilation plus training time to the first evaluation at or above
``THRESHOLDS``, per seed and median), per-seed lists and the curves; pgjax's row adds its
ratios to brax's (steps/s: ``speed_ratio_vs_brax`` of the medians,
``speed_ratio_per_pair`` of each interleaved seed pair and their median
``speed_ratio_paired_median``, which the machine's drift within a run moves less) and
``parity_vs_brax`` (from 40% of the budget on, is pgjax's mean at
least brax's less the larger seed std; at the end at least equal; Welch's p at those
points). ``ceiling`` rows time
the bare environment step (random actions) through brax's API and through pgjax's adapter
(with AutoReset's per-step resets and with a pool of fresh resets), the bound on either
trainer's speed.
Experiments: ``--first-seed`` and ``--no-ceilings`` (more seeds), ``--pgjax-set K=V``
(pgjax alone with a setting changed), ``--pgjax-defaults`` (pgjax alone with its own
defaults for the task, on the same budget and evaluation points),
``--brax-fresh-resets``; ``--pool FILES`` compares every seed of a task stored in result
files (``pooled``, Welch's t-test per point).
``--quick`` (the test suite's smoke run) trains pgjax on inverted_pendulum with one seed
(brax.training's row says ``skipped``: its compile would double the smoke run).
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import (  # noqa: E402
    compile_log,
    compile_seconds,
    compile_timed,
    parse_args,
    set_speed_ratios,
    write_rows,
)

import pgjax  # noqa: E402
from pgjax.cli import parse_settings  # noqa: E402

# brax.training's names; pgjax's are derived in pgjax_settings
CONFIGS: dict[str, dict[str, Any]] = {
    "inverted_pendulum": {
        "backend": "generalized", "num_timesteps": 2_000_000, "num_envs": 2048,
        "batch_size": 1024, "num_minibatches": 32, "num_updates_per_batch": 4,
        "unroll_length": 5, "discounting": 0.97, "learning_rate": 3e-4,
        "entropy_cost": 1e-2, "reward_scaling": 10.0, "eval_every": 2,
    },
    # ant's published settings (4,096 envs, batch 2,048) scaled to a 2-core budget
    "hopper": {
        "backend": "generalized", "num_timesteps": 245_760, "num_envs": 512,
        "batch_size": 256, "num_minibatches": 32, "num_updates_per_batch": 4,
        "unroll_length": 5, "discounting": 0.97, "learning_rate": 3e-4,
        "entropy_cost": 1e-2, "reward_scaling": 10.0, "eval_every": 2,
    },
    # the same small budget of ant's settings on ant, on the spring backend (generalized
    # ant compiles and steps several times slower on this CPU)
    "ant": {
        "backend": "spring", "num_timesteps": 491_520, "num_envs": 512,
        "batch_size": 256, "num_minibatches": 32, "num_updates_per_batch": 4,
        "unroll_length": 5, "discounting": 0.97, "learning_rate": 3e-4,
        "entropy_cost": 1e-2, "reward_scaling": 10.0, "eval_every": 2,
    },
}
# Returns whose first evaluation at or above them times a run (wall time to threshold,
# compilation included): brax's solved pendulum; on the locomotion tasks two thirds of
# brax.training's mean final return in the budget, to the nearest 50 (hopper 294 -> 200,
# ant 492 -> 350)
THRESHOLDS = {"inverted_pendulum": 950.0, "hopper": 200.0, "ant": 350.0}
# The smoke run: two updates, 8 evaluation episodes of at most 100 steps, on the spring
# backend, which both systems compile faster than the generalized one (the script's path
# is the same)
QUICK = {"num_timesteps": 2 * 64 * 4 * 5, "num_envs": 64, "batch_size": 64,
         "num_minibatches": 4, "eval_every": 1, "eval_episodes": 8, "backend": "spring",
         "episode_length": 100}
EVAL_EPISODES = 128
EPISODE_LENGTH = 1000


def episode_length(cfg: dict) -> int:
    """The time limit of training and evaluation episodes, on both systems."""
    return int(cfg.get("episode_length", EPISODE_LENGTH))


def steps_per_update(cfg: dict) -> int:
    return cfg["batch_size"] * cfg["num_minibatches"] * cfg["unroll_length"]


def num_updates(cfg: dict) -> int:
    """Updates of a run: enough for ``num_timesteps``, rounded up to a multiple of
    ``eval_every`` (brax.training runs ``num_evals - 1`` equal epochs between
    evaluations, so both systems then do exactly this many updates)."""
    every = cfg["eval_every"]
    return every * -(-cfg["num_timesteps"] // (steps_per_update(cfg) * every))


def pgjax_settings(cfg: dict) -> dict:
    """pgjax's settings of a brax.training configuration: the ``brax`` preset (brax's
    networks and loss) with the configuration's numbers, the same steps per update, epochs,
    minibatch size (``batch_size`` segments of ``unroll_length`` steps) and number of
    updates, and a pool of fresh resets; with ``pgjax_defaults`` (``--pgjax-defaults``),
    pgjax's own defaults for the task instead, on the same budget. Either way the
    stochastic policy is evaluated, as brax's evaluator does."""
    budget = {"total_steps": num_updates(cfg) * steps_per_update(cfg),
              "eval_episodes": cfg.get("eval_episodes", EVAL_EPISODES),
              "eval_max_steps": episode_length(cfg), "eval_deterministic": False}
    if cfg.get("pgjax_defaults"):  # pgjax's own settings for the task, the same budget
        return {**budget, **cfg.get("pgjax", {})}
    per_env, rem = divmod(steps_per_update(cfg), cfg["num_envs"])
    if rem:
        raise ValueError(f"batch_size x num_minibatches x unroll_length must divide by "
                         f"num_envs: {cfg}")
    return {
        **budget, "preset": "brax", "advantage_segment": cfg["unroll_length"],
        "reset_pool": 1, "num_envs": cfg["num_envs"], "num_steps": per_env,
        "num_epochs": cfg["num_updates_per_batch"], "num_minibatches": cfg["num_minibatches"],
        "learning_rate": cfg["learning_rate"], "gamma": cfg["discounting"],
        "entropy_coef": cfg["entropy_cost"], "reward_scale": cfg["reward_scaling"],
        **cfg.get("pgjax", {}),  # an experiment's settings (--pgjax-set)
    }


def run_pgjax(task: str, cfg: dict, seed: int) -> dict:
    """One pgjax run, evaluated at the configuration's points (every ``eval_every``
    updates of ``steps_per_update`` steps); training time excludes evaluation."""
    return logged_compiles(_run_pgjax, task, cfg, seed)[0]


def logged_compiles(fn: Any, *args: Any) -> tuple[dict, list[tuple[str, str, float]]]:
    """``fn(*args)``'s run dict with ``compile_s`` (every trace, lowering and XLA compile
    while it ran, by JAX's events) and their split ``compile``, and the events' log."""
    with compile_log() as log:
        run = fn(*args)
    totals = compile_seconds(log)
    return {**run, "compile_s": totals["total"], "compile": totals}, log


def _run_pgjax(task: str, cfg: dict, seed: int) -> dict:
    options = {"backend": cfg["backend"], "max_steps": episode_length(cfg)}
    t_start = time.perf_counter()
    trainer, hp = pgjax.make_trainer(f"brax/{task}", "ppo", options, **pgjax_settings(cfg))
    key = jax.random.key(seed)
    init, init_s = compile_timed(trainer.init, key, hp)
    carry = init(key, hp)
    per = trainer.num_envs * trainer.num_steps
    # pgjax's updates between evaluations: the configuration's evaluation points, in steps
    every, rem = divmod(cfg["eval_every"] * steps_per_update(cfg), per)
    if rem or not every:
        raise ValueError(f"pgjax's {per:,} steps per update (num_envs x num_steps) must "
                         f"divide the {cfg['eval_every'] * steps_per_update(cfg):,} steps "
                         "between evaluations; choose num_envs and num_steps to fit")
    step, run_s = compile_timed(lambda c, h: trainer.run(c, h, every), carry, hp)
    evaluate, eval_s = compile_timed(lambda k, s: trainer.evaluate(k, s), key, carry.learner_state)
    pieces = {"init": init_s, "training": run_s, "evaluation": eval_s}
    curve, train_s, start_s = [], 0.0, None
    for i in range(trainer.num_iterations // every):
        t1 = time.perf_counter()
        carry, _ = step(carry, hp)
        jax.block_until_ready(carry)
        train_s += time.perf_counter() - t1
        returns = evaluate(jax.random.fold_in(key, 10_000 + i), carry.learner_state)
        curve.append((train_s, (i + 1) * every * per, float(jnp.mean(returns))))
        start_s = start_s or time.perf_counter() - t_start
    steps = trainer.num_iterations * per
    return {"compile_s_pieces": pieces,
            "start_s": start_s, "wall_s": train_s, "env_steps": steps,
            "env_steps_per_s": steps / train_s, "final_return": curve[-1][2], "curve": curve}


@contextlib.contextmanager
def replicated_stand_in() -> Any:
    """``jax.device_put_replicated`` (removed in jax 0.10) for brax.training: the value
    with a leading axis of one per device, placed by an identity ``pmap`` so that it has
    the sharding brax's ``pmap``-ed steps return (a plain ``device_put`` would make the
    second update compile again for the other input sharding). The ``pmap`` names its
    axis ``"i"``, as brax's training ``pmap`` does: under jax 0.10 an array carries the
    axis names it was made under, and with the default name brax's evaluator compiled
    again for each kind of state it was given (measured: 4 evaluator compiles in a short
    run, 2 with the name; the 2 left are brax's own, its first evaluation's state comes
    from a plain ``jit``)."""
    missing = not hasattr(jax, "device_put_replicated")
    if missing:
        def put(x: Any, devices: list) -> Any:
            stacked = jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)
            return jax.pmap(lambda v: v, axis_name="i", devices=devices)(stacked)

        jax.device_put_replicated = put  # type: ignore[attr-defined]
    try:
        yield
    finally:
        if missing:
            del jax.device_put_replicated  # type: ignore[attr-defined]


def run_brax(task: str, cfg: dict, seed: int, fresh_resets: bool = False) -> dict:
    """One brax.training PPO run with the same work, evaluated after every update
    (``fresh_resets``: its environments wrapped by ``fresh_reset_wrap``)."""
    with contextlib.redirect_stdout(sys.stderr):  # mujoco's import prints to stdout
        from brax import envs
        from brax.training.agents.ppo import train as ppo
    run, log = logged_compiles(_run_brax, envs, ppo, task, cfg, seed,
                               fresh_reset_wrap if fresh_resets else None)
    by_name: dict[str, float] = {}
    for _, name, seconds in log:
        by_name[name] = by_name.get(name, 0.0) + seconds
    evals = [n for e, n, _ in log if e == "backend_compile_duration" and "eval" in n]
    return {**run, "compile_by_function": dict(sorted(by_name.items(),
                                                      key=lambda kv: -kv[1])[:8]),
            "evaluation_compiles": len(evals)}


def fresh_reset_wrap(env: Any, episode_length: int = 1000, action_repeat: int = 1,
                     randomization_fn: Any = None) -> Any:
    """brax.training's own training wrappers (``brax.envs.training.wrap``) with one
    change, for an experiment on brax's side: an ended episode goes on from a fresh
    reset, drawn from a key the state carries, instead of the first state that
    environment drew (brax's ``AutoResetWrapper``), as pgjax's environments do. Every
    step computes every environment's reset (slower; not a speed comparison)."""
    from brax.envs.wrappers import training as wrappers

    if randomization_fn is not None:
        raise ValueError("fresh_reset_wrap: randomization_fn is not supported")
    inner = wrappers.EpisodeWrapper(wrappers.VmapWrapper(env), episode_length,
                                    action_repeat)

    class FreshAutoReset(wrappers.AutoResetWrapper):
        """brax's auto-reset, its "first state" replaced before every step by a reset
        drawn from the key the state carries (split at every step)."""

        def reset(self, rng: jax.Array) -> Any:
            state = super().reset(rng)
            state.info["reset_key"] = rng
            return state

        def step(self, state: Any, action: jax.Array) -> Any:
            keys = jax.vmap(jax.random.split)(state.info["reset_key"])
            fresh = self.env.reset(keys[:, 1])
            info = {**state.info, "first_pipeline_state": fresh.pipeline_state,
                    "first_obs": fresh.obs, "reset_key": keys[:, 0]}
            return super().step(state.replace(info=info), action)

    return FreshAutoReset(inner)


def _run_brax(envs: Any, ppo: Any, task: str, cfg: dict, seed: int,
              wrap_env_fn: Any = None) -> dict:
    t_start = time.perf_counter()
    env = envs.get_environment(task, backend=cfg["backend"])
    points: list[tuple[int, dict]] = []
    stamps: list[float] = []

    def progress(num_steps: int, metrics: dict) -> None:
        stamps.append(time.perf_counter() - t_start)
        points.append((int(num_steps), {k: float(v) for k, v in metrics.items()}))

    with replicated_stand_in():
        ppo.train(
            environment=env, num_timesteps=num_updates(cfg) * steps_per_update(cfg),
            num_evals=num_updates(cfg) // cfg["eval_every"] + 1,
            episode_length=episode_length(cfg),
            num_envs=cfg["num_envs"], batch_size=cfg["batch_size"],
            num_minibatches=cfg["num_minibatches"],
            num_updates_per_batch=cfg["num_updates_per_batch"],
            unroll_length=cfg["unroll_length"], discounting=cfg["discounting"],
            learning_rate=cfg["learning_rate"], entropy_cost=cfg["entropy_cost"],
            reward_scaling=cfg["reward_scaling"], normalize_observations=True,
            num_eval_envs=cfg.get("eval_episodes", EVAL_EPISODES), seed=seed,
            progress_fn=progress, wrap_env_fn=wrap_env_fn)
    trained = [(s, m) for s, m in points if s > 0]
    walls = np.diff([0.0] + [m["training/walltime"] for _, m in trained])
    # brax's epochs compile on first use, and its second compiles again here (the
    # replicated state comes back from pmap with another sharding): an epoch's time above
    # the steady median is compilation; only the first epoch's counts as brax's own (the
    # second's comes from the stand-in), and neither counts as training time
    steady = float(np.median(walls[2:] if len(walls) > 2 else walls[-1:]))
    excess = np.maximum(walls - steady, 0.0)
    train_s = float(sum(walls)) - float(excess.sum())
    # the pieces before training: setup (the environment's reset, the networks' init)
    # until the first evaluation begins, and that evaluation's compile (its time less the
    # quickest evaluation's: brax's evaluator compiles again at later evaluations here, so
    # the quickest one still holds a compile and this piece is an underestimate)
    evals = [m["eval/epoch_eval_time"] for _, m in points]
    pieces = {"setup": stamps[0] - evals[0], "evaluation": evals[0] - min(evals),
              "training": float(excess[0])}
    steps = trained[-1][0]
    sps = [m["training/sps"] for _, m in trained[2:]] or [steps / train_s]
    curve, elapsed = [], 0.0
    for (s, m), w, e in zip(trained, walls, excess, strict=True):
        elapsed += float(w - e)
        curve.append((elapsed, s, m["eval/episode_reward"]))
    return {"compile_s_pieces": pieces, "start_s": stamps[1],
            "wall_s": train_s, "env_steps": steps,
            "env_steps_per_s": float(np.median(sps)), "final_return": curve[-1][2],
            "curve": curve}


def ceiling_rows(task: str, cfg: dict, num_steps: int) -> list[dict]:
    """Bare environment steps at the run's batch size, random actions: brax's API
    (jit(vmap(env.step))) and pgjax's adapter (TimeLimit + AutoReset rollout)."""
    with contextlib.redirect_stdout(sys.stderr):
        from brax import envs
    n = cfg["num_envs"]
    benv = envs.get_environment(task, backend=cfg["backend"])
    keys = jax.random.split(jax.random.key(0), n)
    state = jax.vmap(benv.reset)(keys)

    def brax_run(s: Any, k: jax.Array) -> Any:
        def body(s: Any, k: jax.Array) -> tuple[Any, None]:
            a = jax.random.uniform(k, (n, benv.action_size), minval=-1.0, maxval=1.0)
            return jax.vmap(benv.step)(s, a), None

        return jax.lax.scan(body, s, jax.random.split(k, num_steps))[0]

    env, params = pgjax.make(f"brax/{task}", backend=cfg["backend"])
    wrapped = pgjax.rollout.training_env(env)
    carry = pgjax.rollout.reset_batch(jax.random.key(1), wrapped, params, n)
    dim = env.action_space.shape[0]

    def pgjax_run(c: Any, k: jax.Array) -> Any:
        def act(key: jax.Array, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
            a = jax.random.uniform(key, (n, dim), minval=-1.0, maxval=1.0)
            return a, jnp.zeros((n,))

        return pgjax.rollout.rollout_stream(k, wrapped, params, act, c, num_steps)[0]

    pooled = carry._replace(pool=pgjax.rollout.draw_pool(jax.random.key(4), wrapped, params,
                                                         n))
    rows = []
    for system, fn, init in (("brax.envs (jit vmap step)", brax_run, state),
                             ("pgjax adapter (rollout_stream)", pgjax_run, carry),
                             ("pgjax adapter with reset_pool=1", pgjax_run, pooled)):
        compiled, compile_s = compile_timed(fn, init, jax.random.key(2))
        jax.block_until_ready(compiled(init, jax.random.key(2)))
        t1 = time.perf_counter()
        jax.block_until_ready(compiled(init, jax.random.key(3)))
        wall = time.perf_counter() - t1
        rows.append({"system": system, "task": f"brax/{task}", "config": "ceiling",
                     "compile_s": compile_s, "wall_s": wall,
                     "env_steps_per_s": n * num_steps / wall})
    return rows


def update_ceiling_rows(task: str, cfg: dict) -> list[dict]:
    """What one pgjax iteration of this configuration spends where: the rollout alone (the
    policy acting, ``num_envs x num_steps`` brax steps) and the PPO update alone (epochs of
    minibatch steps on the same networks, which both systems must do), each timed on its
    own, and the steps per second an iteration could reach if only the rollout cost time."""
    trainer, hp = pgjax.make_trainer(f"brax/{task}", "ppo", {"backend": cfg["backend"]},
                                     **pgjax_settings(cfg))
    learner, wrapped = trainer.learner, trainer._wrapped
    key = jax.random.key(0)
    carry = jax.jit(trainer.init)(key, hp)
    state = carry.learner_state

    def rollout(c: Any, k: jax.Array) -> Any:
        return pgjax.rollout.rollout_stream(
            k, wrapped, trainer.env_params, lambda kk, o: learner.act(kk, state, o),
            c.rollout, trainer.num_steps, learner.env_action)

    times, out = {}, None
    for name, fn, args in (("rollout", rollout, (carry, key)), ("update", None, None)):
        if fn is None:
            batch = out[1]
            fn, args = (lambda b, k: learner.update(state, b, k, hp)), (batch, key)
        compiled, compile_s = compile_timed(fn, *args)
        out = jax.block_until_ready(compiled(*args))
        walls = []
        for _ in range(3):
            t1 = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            walls.append(time.perf_counter() - t1)
        times[name] = (compile_s, float(np.median(walls)))
    steps = trainer.num_envs * trainer.num_steps
    rows = []
    for name, (compile_s, wall) in times.items():
        rows.append({"system": f"pgjax {name} alone", "task": f"brax/{task}",
                     "config": "ceiling", "compile_s": compile_s, "wall_s": wall,
                     "env_steps_per_s": steps / wall,
                     "share_of_iteration": wall / sum(w for _, w in times.values())})
    return rows


def time_to_threshold(run: dict, threshold: float) -> float | None:
    """Compilation plus training time until the first evaluation at or above
    ``threshold`` (``None``: never reached)."""
    for train_s, _, ret in run["curve"]:
        if ret >= threshold:
            return float(run["compile_s"] + train_s)
    return None


def curve_returns(curves: list) -> np.ndarray:
    """The returns ``[seeds, points]`` of per-seed curves of ``(time, steps, return)``."""
    return np.asarray([[p[2] for p in c] for c in curves])


def parity(ours: dict, peer: dict, from_fraction: float = 0.4) -> dict:
    """The learning comparison at the shared evaluation points: from ``from_fraction`` of
    the budget on, pgjax's mean return at least brax's less the larger of the two seed
    standard deviations, and at the end at least brax's mean; with Welch's t-test of the
    two sets of seeds at those points (``welch_p``: how likely a difference at least as
    large is between two trainers that are equal in distribution)."""
    from scipy import stats

    mine, theirs = curve_returns(ours["curves"]), curve_returns(peer["curves"])
    steps = [p[1] for p in ours["curves"][0]]
    late = [i for i, x in enumerate(steps) if x >= from_fraction * steps[-1]]
    margin = np.maximum(mine.std(0), theirs.std(0))
    holds = [bool(mine[:, i].mean() >= theirs[:, i].mean() - margin[i]) for i in late]
    welch = stats.ttest_ind(mine[:, late], theirs[:, late], axis=0, equal_var=False)
    return {"points_from": steps[late[0]], "within_a_std": holds,
            "end_at_least_equal": bool(mine[:, -1].mean() >= theirs[:, -1].mean()),
            "welch_p": np.atleast_1d(welch.pvalue).tolist()}


def pooled(paths: list[Path], task: str) -> dict:
    """Every seed of ``task`` in the result files ``paths`` (the benchmark's rows and its
    ``--first-seed`` and ``--brax-fresh-resets`` runs), per system: pgjax with the
    benchmark's settings, brax.training, and brax.training with fresh resets (a seed
    counted once per system). At each evaluation point: the number of seeds, the mean
    and its standard error, and Welch's t-test of pgjax against brax.training, alone
    and with its fresh-reset runs (which learn the same). ``ValueError`` where pgjax's
    rows trained with different settings (``pgjax_settings``; rows without it, from
    before it was stored, ran the benchmark's: the ``brax`` preset on ``CONFIGS``)."""
    from scipy import stats

    seeds: dict[str, dict[int, list[float]]] = {"pgjax": {}, "brax": {}, "brax_fresh": {}}
    steps: list[int] = []
    settings: dict[str, str] = {}  # pgjax's settings -> the first file with them
    for path in paths:
        for row in json.loads(path.read_text()):
            if row["task"] != f"brax/{task}" or not row.get("curves"):
                continue
            name = row["system"]
            kind = ("brax_fresh" if "fresh resets" in name else "brax"
                    if name.startswith("brax.training") else "pgjax"
                    if " with " not in name else None)  # (a --pgjax-set experiment)
            if kind is None:
                continue
            if kind == "pgjax":
                ran = row.get("pgjax_settings") or pgjax_settings(CONFIGS[task])
                settings.setdefault(json.dumps(ran, sort_keys=True), str(path))
            first = row["config"].get("first_seed", 0)
            for i, curve in enumerate(row["curves"]):
                seeds[kind].setdefault(first + i, [p[2] for p in curve])
                steps = [p[1] for p in curve]
    if len(settings) > 1:
        raise ValueError(f"pooled: the pgjax rows of {task} in {', '.join(settings.values())} "
                         "trained with different settings (their pgjax_settings); pool "
                         "runs of one configuration")
    arrays = {k: np.asarray([v[s] for s in sorted(v)]) for k, v in seeds.items() if v}
    out: dict[str, Any] = {"task": f"brax/{task}", "eval_steps": steps,
                           "seeds": {k: sorted(v) for k, v in seeds.items()}}
    for kind, a in arrays.items():
        out[kind] = {"mean": a.mean(0).tolist(),
                     "sem": ((a.std(0, ddof=1) / np.sqrt(len(a))).tolist() if len(a) > 1
                             else None),  # (one seed has none)
                     "final_per_seed": a[:, -1].tolist()}
    both = np.concatenate([arrays["brax"], arrays.get("brax_fresh", arrays["brax"][:0])])
    for name, peer in (("vs_brax", arrays["brax"]), ("vs_brax_and_fresh", both)):
        test = stats.ttest_ind(arrays["pgjax"], peer, axis=0, equal_var=False)
        out[name] = {"difference": (arrays["pgjax"].mean(0) - peer.mean(0)).tolist(),
                     "welch_p": np.atleast_1d(test.pvalue).tolist()}
    return out


def summarise(system: str, task: str, cfg: dict, runs: list[dict]) -> dict:
    finals = [r["final_return"] for r in runs]
    returns = curve_returns([r["curve"] for r in runs])  # [seeds, points]
    threshold = THRESHOLDS[task]
    reached = [time_to_threshold(r, threshold) for r in runs]
    return {
        "system": system, "task": f"brax/{task}",
        "config": {**cfg, "seeds": len(runs)},
        "compile_s": float(np.median([r["compile_s"] for r in runs])),
        # (seed 0 is the process's first run of its system: later ones find JAX's
        # in-process caches warm, brax's first run also JAX's first in the process)
        "compile_s_per_seed": [r["compile_s"] for r in runs],
        "compile_s_pieces": {k: float(np.median([r["compile_s_pieces"][k] for r in runs]))
                             for k in runs[0]["compile_s_pieces"]},
        "compile_s_jax_events": {k: float(np.median([r["compile"][k] for r in runs]))
                                 for k in runs[0]["compile"]},
        **({"evaluation_compiles": [r["evaluation_compiles"] for r in runs],
            "compile_by_function": runs[0]["compile_by_function"]}
           if "evaluation_compiles" in runs[0] else {}),
        "start_s": float(np.median([r["start_s"] for r in runs])),
        "eval_steps": [p[1] for p in runs[0]["curve"]],
        "eval_return_mean": returns.mean(0).tolist(),
        "eval_return_min": returns.min(0).tolist(),
        "eval_return_max": returns.max(0).tolist(),
        "eval_return_std": returns.std(0).tolist(),
        "threshold": threshold, "time_to_threshold_per_seed": reached,
        "time_to_threshold": (float(np.median(reached)) if None not in reached else None),
        "wall_s": float(np.median([r["wall_s"] for r in runs])),
        "env_steps_per_s": float(np.median([r["env_steps_per_s"] for r in runs])),
        "env_steps_per_s_per_seed": [r["env_steps_per_s"] for r in runs],
        "env_steps": runs[0]["env_steps"],
        "final_return": float(np.mean(finals)), "final_return_std": float(np.std(finals)),
        "final_return_per_seed": finals, "curves": [r["curve"] for r in runs],
        # what pgjax trained with (rows before the field: the brax preset's settings)
        **({"pgjax_settings": pgjax_settings(cfg)} if system.startswith("pgjax") else {}),
    }


def plot(rows: list[dict], out: Path) -> None:
    """Evaluation return against environment steps and against training time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trained = [r for r in rows if r.get("curves")]
    tasks = sorted({r["task"] for r in trained})
    fig, axes = plt.subplots(len(tasks), 2, figsize=(11, 3.6 * len(tasks)), squeeze=False)
    for row in trained:
        i = tasks.index(row["task"])
        curves = np.asarray(row["curves"], np.float64)  # [seeds, points, (time, steps, ret)]
        for j, x in enumerate((curves[:, :, 1].mean(0), curves[:, :, 0].mean(0))):
            ax = axes[i, j]
            mean, std = curves[:, :, 2].mean(0), curves[:, :, 2].std(0)
            ax.plot(x, mean, label=row["system"])
            ax.fill_between(x, mean - std, mean + std, alpha=0.2)
            ax.set_xlabel(("environment steps", "training time (s)")[j])
            ax.set_ylabel("evaluation return")
            ax.set_title(f"PPO on {row['task']}, same work")
            ax.legend(fontsize=8)
    fig.tight_layout()
    target = out / "brax_ppo.png"
    tmp = target.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(target)


def main() -> None:
    def extra(parser: Any) -> None:
        parser.add_argument("--seeds", type=int, default=3)
        parser.add_argument("--tasks", default=",".join(CONFIGS))
        parser.add_argument("--first-seed", type=int, default=0,
                            help="seeds first-seed .. first-seed + seeds - 1 (more seeds "
                                 "of a task, written to another --out)")
        parser.add_argument("--no-ceilings", action="store_true",
                            help="train only: leave out the ceiling rows")
        parser.add_argument("--pgjax-set", action="append", default=[], metavar="K=V",
                            help="an experiment: train pgjax alone with setting K=V (read "
                                 "as pgjax train --set reads it) over the benchmark's; "
                                 "repeatable")
        parser.add_argument("--pgjax-defaults", action="store_true",
                            help="an experiment: train pgjax alone with its own defaults "
                                 "for the task (no preset, none of the configuration's "
                                 "numbers), on the same budget and evaluation points; "
                                 "--pgjax-set then changes those")
        parser.add_argument("--brax-fresh-resets", action="store_true",
                            help="an experiment: brax.training alone, its episodes "
                                 "restarting from fresh resets (fresh_reset_wrap)")
        parser.add_argument("--pool", nargs="+", type=Path, metavar="JSON",
                            help="no training: pool every seed of --tasks in these result "
                                 "files and compare (OUT/brax_ppo_<task>_pooled.json)")
        parser.add_argument("--ceilings-only", action="store_true",
                            help="time only the ceiling rows and add them to the rows "
                                 "already in OUT/brax_ppo.json")

    args = parse_args(__doc__.split("\n")[0], extra)
    tasks = ["inverted_pendulum"] if args.quick else args.tasks.split(",")
    seeds = 1 if args.quick else args.seeds
    out = Path(args.out)
    rows: list[dict] = []
    if args.pool:
        out.mkdir(parents=True, exist_ok=True)  # (as write_rows makes it for the others)
        for task in tasks:
            result = pooled(args.pool, task)
            target = out / f"brax_ppo_{task}_pooled.json"
            target.write_text(json.dumps(result, indent=2))
            print(f"wrote {target}: " + "; ".join(
                f"{k} n={len(result['seeds'][k])} final {result[k]['mean'][-1]:.1f}"
                for k in ("pgjax", "brax", "brax_fresh") if k in result)
                + f"; Welch p at each point {np.round(result['vs_brax']['welch_p'], 2)}")
        return
    if args.ceilings_only:
        old = json.loads((out / "brax_ppo.json").read_text())
        rows = [r for r in old if r["config"] != "ceiling"]
        for task in tasks:
            cfg = CONFIGS[task]
            rows += ceiling_rows(task, cfg, pgjax_settings(cfg)["num_steps"])
            rows += update_ceiling_rows(task, cfg)
            rows += update_ceiling_rows(task, cfg)
        write_rows(str(out), __file__, rows)
        return
    for task in tasks:
        cfg = {**CONFIGS[task], **(QUICK if args.quick else {})}
        if args.pgjax_set:
            cfg["pgjax"] = parse_settings(args.pgjax_set, pgjax.get_algo("ppo"), "ppo")
        if args.pgjax_defaults:
            cfg["pgjax_defaults"] = True
        experiment = args.pgjax_set or args.pgjax_defaults
        runs: dict[str, list[dict]] = {"pgjax": [], "brax": []}
        # the smoke run trains pgjax only (brax.training's compile would double it)
        systems = ((("brax", run_brax),) if not args.quick else ()) + (("pgjax", run_pgjax),)
        if args.brax_fresh_resets:
            systems = (("brax", lambda t, c, s: run_brax(t, c, s, fresh_resets=True)),)
        elif experiment:
            systems = (("pgjax", run_pgjax),)
        for seed in range(args.first_seed, args.first_seed + seeds):
            for system, fn in systems:
                r = fn(task, cfg, seed)
                runs[system].append(r)
                print(f"{task} seed {seed} {system}: {r['env_steps_per_s']:,.0f} steps/s, "
                      f"compile {r['compile_s']:.1f} s, train {r['wall_s']:.1f} s, return "
                      f"{r['final_return']:.1f}", flush=True)
        if args.brax_fresh_resets or experiment:  # one system: an experiment
            what = " ".join(filter(None, (
                "its own defaults" if args.pgjax_defaults else "",
                str(cfg["pgjax"]) if args.pgjax_set else "")))
            rows.append(summarise(f"brax.training {_brax_version()} with fresh resets"
                                  if args.brax_fresh_resets else
                                  f"pgjax {pgjax.__version__} with {what}",
                                  task, cfg, runs["brax"] or runs["pgjax"]))
            write_rows(str(out), __file__, rows)
            continue
        pg = summarise("pgjax " + pgjax.__version__, task, cfg, runs["pgjax"])
        if runs["brax"]:
            bx = summarise("brax.training " + _brax_version(), task, cfg, runs["brax"])
            # the ratio of medians and, robust to the machine's drift within a run, each
            # interleaved pair's and their median
            set_speed_ratios(pg, bx, runs["pgjax"], runs["brax"], key="speed_ratio_vs_brax")
            pg["speed_ratio_paired_median"] = float(np.median(pg["speed_ratio_per_pair"]))
            pg["return_minus_brax"] = pg["final_return"] - bx["final_return"]
            pg["compile_ratio_vs_brax"] = pg["compile_s"] / bx["compile_s"]
            pg["parity_vs_brax"] = parity(pg, bx)
        else:
            bx = {"system": "brax.training " + _brax_version(), "task": f"brax/{task}",
                  "config": cfg, "status": "skipped", "reason": "--quick trains pgjax only",
                  "compile_s": None, "wall_s": None, "env_steps_per_s": None}
        if args.first_seed:
            for row in (pg, bx):
                row["config"] = {**row["config"], "first_seed": args.first_seed}
        rows += [pg, bx]
        if not (args.quick or args.no_ceilings):  # more compilations: not in a smoke run
            rows += ceiling_rows(task, cfg, pgjax_settings(cfg)["num_steps"])
            rows += update_ceiling_rows(task, cfg)
        write_rows(str(out), __file__, rows)
    plot(rows, out)
    for row in rows:
        if row.get("status"):
            print(f"{row['task']} {row['system']}: {row['status']} ({row['reason']})")
            continue
        extra_text = (f", ratio {row['speed_ratio_vs_brax']:.2f} (paired median "
                      f"{row['speed_ratio_paired_median']:.2f})"
                      if "speed_ratio_paired_median" in row else "")
        kind = "ceiling" if row["config"] == "ceiling" else "train"
        print(f"{row['task']} {row['system']} [{kind}]: "
              f"{row['env_steps_per_s']:,.0f} steps/s{extra_text}"
              + (f", return {row['final_return']:.1f}" if "final_return" in row else ""))


def _brax_version() -> str:
    from importlib.metadata import version

    return version("brax")


if __name__ == "__main__":
    main()
