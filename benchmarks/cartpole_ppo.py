"""PPO on CartPole-v1: pgjax against Stable-Baselines3, rejax and PureJaxRL on one configuration.

Every system trains 4 envs x 128 steps, 500,000 steps, 4 epochs, 4 minibatches, lr 2.5e-4
annealed, gamma 0.99, lambda 0.95, clip 0.2, entropy 0.01, value coefficient 0.5, max
grad norm 0.5, separate 64x64 tanh actor and critic. Peers run in their own virtual
environments (``benchmarks/peers/setup.sh``); a peer that is not installed gets a row with
``status: unavailable``, and ``--quick`` skips the peers. PureJaxRL's ``ppo.py`` runs on its
own configuration, which is the shared one. pgjax also runs 1, 8 and 64 seeds under vmap,
8 seeds with the default devices (every core) against one device, each in a fresh process
(``default_devices_rows``: the speed ratio, and whether the final parameters are bitwise
equal), the raw CartPole step throughput at 1, 64, 1024 and 16,384 parallel
environments, and what bounds its speed here (``ceilings``; the last ceiling row is the
rollout plus the update, and the single-seed run's fraction of it). The single-seed runs of all
systems are repeated ``--repeats`` times, interleaved, and the median is reported: timings
on a shared 2-core machine vary by about 10% from run to run. ``--compare-ref GITREF`` also
times the single-seed run of pgjax at another commit (checked out in a temporary git
worktree and run with that commit's API, 0.1's Trainer.fit or pgjax.train, in a
subprocess), interleaved with the current code, and reports both medians and their ratio.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

sys.path.insert(0, str(Path(__file__).parent))
from _common import (  # noqa: E402
    PEERS,
    compile_timed,
    parse_args,
    part_ceilings,
    run_peer,
    time_compiled,
    write_rows,
)

import pgjax  # noqa: E402
from pgjax.algos import ActorCriticHParams  # noqa: E402
from pgjax.planner import run_keys  # noqa: E402
from pgjax.trainer import BatchedTrainer, Progress, Trainer, drive  # noqa: E402
from pgjax.writers import plot_curves  # noqa: E402

SHARED = {
    "num_envs": 4, "num_steps": 128, "total_steps": 500_000, "num_epochs": 4,
    "num_minibatches": 4, "learning_rate": 2.5e-4, "gamma": 0.99, "gae_lambda": 0.95,
    "clip_eps": 0.2, "value_clip_eps": 0.2, "entropy_coef": 0.01, "value_coef": 0.5,
    "max_grad_norm": 0.5, "eval_episodes": 100, "seed": 0,
}


def pgjax_settings(cfg: dict) -> dict:
    """pgjax's settings of the shared configuration: every key but the seed (the network
    is the PPO default, spelled out as the peers build it)."""
    return {**{k: v for k, v in cfg.items() if k != "seed"}, "hidden_sizes": (64, 64)}


def pgjax_trainer(cfg: dict) -> tuple[Trainer, ActorCriticHParams]:
    return pgjax.make_trainer("CartPole-v1", "ppo", **pgjax_settings(cfg))


def run_pgjax(cfg: dict, num_seeds: int | None, progress: bool = True) -> dict:
    """One training run (``num_seeds=None``), the batched path with one run (``1``) or
    ``num_seeds`` seeds under vmap, reporting progress in 50 chunks (``progress=False``:
    one run without a callback, so one compiled chunk and no report, as PureJaxRL runs)."""
    points: list[tuple[float, int, float]] = []
    per_iteration = cfg["num_envs"] * cfg["num_steps"]

    def on_chunk(p: Progress) -> None:
        if p.phase == "compile":  # the report before compiling, no curve point
            return
        points.append((p.elapsed_s, p.iteration * per_iteration, p.recent_return))

    if not progress:
        result = pgjax.train("CartPole-v1", "ppo", seed=cfg["seed"], **pgjax_settings(cfg))
        returns = np.asarray(result.eval_returns)
        return {"system": "pgjax " + pgjax.__version__,
                "compile_s": result.timing["compile_s"], "wall_s": result.timing["run_s"],
                "env_steps_per_s": result.timing["env_steps_per_s"], "time_to_475_s": None,
                "final_return": float(returns.mean())}
    if num_seeds == 1:
        # BatchedTrainer with one run computes it unbatched and adds the run axis (vmap
        # over a batch of one is slower); this row checks that path costs nothing.
        trainer, hp = pgjax_trainer(cfg)
        out, timed = drive(BatchedTrainer(trainer, 1), run_keys(cfg["seed"], 1), hp,
                           on_chunk, num_chunks=50)
        timing, eval_returns = timed._asdict(), out.eval_returns
    else:
        # the seeds vmapped together (run_batch="all", the default on a machine of one
        # device; said here so that the row measures that under forced devices too)
        result = pgjax.train("CartPole-v1", "ppo", seed=cfg["seed"], num_seeds=num_seeds or 1,
                             callback=on_chunk, num_chunks=50,
                             run_batch="all" if num_seeds else None, **pgjax_settings(cfg))
        timing, eval_returns = result.timing, result.eval_returns
    returns = np.asarray(eval_returns).reshape(num_seeds or 1, -1).mean(axis=1)
    hit = [t for t, _, r in points if r >= 475]
    return {
        "system": "pgjax " + pgjax.__version__,
        "compile_s": timing["compile_s"], "wall_s": timing["run_s"],
        "env_steps_per_s": timing["env_steps_per_s"],
        "time_to_475_s": hit[0] if hit else None,
        "final_return": float(returns.mean()),
        "final_return_per_seed": returns.tolist(),
        "seeds_reaching_475": int(np.sum(returns >= 475)),
        "curve": points,
    }


# The single-seed run at another commit, as the benchmark ran it there, with that commit's
# pgjax first on the path: the 0.1 API (build_learner, make_train, Trainer.fit) or the
# current one (pgjax.train). argv: the shared configuration as JSON, the worktree.
REF_SCRIPT = """
import json, sys
from pathlib import Path

import jax
import numpy as np

import pgjax

cfg, root = json.loads(sys.argv[1]), Path(sys.argv[2]).resolve()
if root not in Path(pgjax.__file__).resolve().parents:
    raise SystemExit(f"imported {pgjax.__file__}, not the pgjax of {root}")
points = []

def on_chunk(p):
    if getattr(p, "phase", "train") != "compile":
        points.append((p.elapsed_s, p.iteration * per_iteration, p.recent_return))

per_iteration = cfg["num_envs"] * cfg["num_steps"]
if callable(getattr(pgjax, "train", None)):  # the one-call API
    settings = {k: v for k, v in cfg.items() if k != "seed"}
    result = pgjax.train("CartPole-v1", "ppo", seed=cfg["seed"], callback=on_chunk,
                         num_chunks=50, hidden_sizes=(64, 64), **settings)
    timing, eval_returns = result.timing, result.eval_returns
    num_iterations = result.trainer.num_iterations
else:  # pgjax 0.1
    from pgjax.algos import ActorCriticConfig, ActorCriticHParams, build_learner
    from pgjax.train import TrainConfig

    env, params = pgjax.make("CartPole-v1")
    loop = TrainConfig(num_envs=cfg["num_envs"], num_steps=cfg["num_steps"],
                       total_steps=cfg["total_steps"], eval_episodes=cfg["eval_episodes"])
    config = ActorCriticConfig(num_epochs=cfg["num_epochs"],
                               num_minibatches=cfg["num_minibatches"], hidden_sizes=(64, 64))
    learner = build_learner(pgjax.get_algo("ppo"), env.spec, config, loop)
    hp = ActorCriticHParams(
        learning_rate=cfg["learning_rate"], gamma=cfg["gamma"], gae_lambda=cfg["gae_lambda"],
        clip_eps=cfg["clip_eps"], value_clip_eps=cfg["value_clip_eps"],
        entropy_coef=cfg["entropy_coef"], value_coef=cfg["value_coef"],
        max_grad_norm=cfg["max_grad_norm"],
    )
    trainer = pgjax.make_train(env, params, learner, loop)
    out, timing = trainer.fit(jax.random.key(cfg["seed"]), hp, num_seeds=None,
                              callback=on_chunk, num_chunks=50)
    eval_returns, num_iterations = out.eval_returns, trainer.num_iterations
hit = [t for t, _, r in points if r >= 475]
print(json.dumps({
    "version": pgjax.__version__, "compile_s": timing["compile_s"],
    "wall_s": timing["run_s"], "env_steps_per_s": timing["env_steps_per_s"],
    "env_steps": timing["env_steps"], "num_iterations": num_iterations,
    "progress_reports": len(points),
    "time_to_475_s": hit[0] if hit else None,
    "final_return": float(np.asarray(eval_returns).mean()),
}))
"""


class RefCheckout:
    """A detached ``git worktree`` of ``ref`` in a temporary folder, removed on exit."""

    def __init__(self, ref: str):
        self.ref = ref
        self.repo = Path(__file__).resolve().parent.parent
        self.path = Path()
        self.commit = ""

    def __enter__(self) -> RefCheckout:
        self.commit = self._git("rev-parse", "--verify", f"{self.ref}^{{commit}}").strip()
        self.path = Path(tempfile.mkdtemp(prefix="pgjax-ref-"))
        try:
            self._git("worktree", "add", "--detach", str(self.path), self.commit)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        subprocess.run(["git", "-C", str(self.repo), "worktree", "remove", "--force",
                        str(self.path)], capture_output=True, text=True)
        shutil.rmtree(self.path, ignore_errors=True)
        subprocess.run(["git", "-C", str(self.repo), "worktree", "prune"],
                       capture_output=True, text=True)

    def _git(self, *args: str) -> str:
        proc = subprocess.run(["git", "-C", str(self.repo), *args], capture_output=True,
                              text=True)
        if proc.returncode != 0:
            raise SystemExit(f"git {' '.join(args)} failed: {proc.stderr.strip()}")
        return proc.stdout

    def run(self, cfg: dict) -> dict:
        """The reference commit's single-seed run of ``cfg``, in a subprocess that imports the
        worktree's pgjax (``PYTHONPATH``; run from the worktree, so the current checkout
        is not on the path)."""
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(self.path), env.get("PYTHONPATH", "")) if p)
        proc = subprocess.run([sys.executable, "-c", REF_SCRIPT, json.dumps(cfg),
                               str(self.path)], capture_output=True, text=True,
                              timeout=3600, cwd=self.path, env=env)
        if proc.returncode != 0:
            return {"status": "failed", "reason": proc.stderr[-2000:]}
        return json.loads(proc.stdout.strip().splitlines()[-1])


def compare_rows(ref: str, commit: str, cfg: dict, current: list[dict], old: list[dict]
                 ) -> list[dict]:
    """Rows of the reference commit's and the current single-seed speed (medians of the
    interleaved runs) and their ratio (current / old; above 1: the current code is
    faster). Each row gives its iteration count and number of progress reports (compiled
    chunks), which may differ between the two versions for the same configuration."""
    task = f"CartPole-v1 PPO (speed vs {ref})"
    config = {**cfg, "git_ref": ref, "commit": commit}
    old_row = median_run(old)
    versions = {r.get("version") for r in old if r.get("version")}
    old_row.pop("version", None)
    old_row.setdefault("compile_s", None)
    old_row.setdefault("wall_s", None)
    old_row.setdefault("env_steps_per_s", None)
    old_row.setdefault("final_return", None)
    old_row["system"] = f"pgjax {'/'.join(sorted(versions)) or '?'} @ {ref} ({commit[:10]})"
    cur_row = {k: v for k, v in median_run(current).items() if k != "curve"}
    cur_row["system"] = f"pgjax {pgjax.__version__} (working tree)"
    trainer, _ = pgjax_trainer(cfg)
    cur_row["env_steps"] = trainer.num_iterations * trainer.steps_per_iteration
    cur_row["num_iterations"] = trainer.num_iterations
    cur_row["progress_reports"] = len(median_run(current).get("curve") or [])
    ratio = None
    per_repeat = None
    if old_row.get("env_steps_per_s"):
        ratio = cur_row["env_steps_per_s"] / old_row["env_steps_per_s"]
        per_repeat = [c["env_steps_per_s"] / o["env_steps_per_s"]
                      for c, o in zip(current, old, strict=True) if o.get("env_steps_per_s")]
    for row in (old_row, cur_row):
        row["speed_ratio_current_to_ref"] = ratio
        row["speed_ratio_per_repeat"] = per_repeat
    return [{**old_row, "task": task, "config": config},
            {**cur_row, "task": task, "config": {**config, "code": "working tree"}}]


def raw_throughput(num_envs: int, num_steps: int) -> dict:
    """CartPole alone: uniform random actions through the rollout that training uses
    (auto-reset, episode statistics, transitions written), ``num_steps`` x ``num_envs``."""
    env, params = pgjax.make("CartPole-v1")
    wrapped = pgjax.rollout.training_env(env)

    def act(key: jax.Array, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        logits = jnp.zeros(obs.shape[:1] + (2,))
        return jax.random.categorical(key, logits).astype(jnp.int32), jnp.zeros(obs.shape[0])

    def run(key: jax.Array) -> jax.Array:
        k_reset, k_run = jax.random.split(key)
        carry = pgjax.rollout.reset_batch(k_reset, wrapped, params, num_envs)
        _, batch = pgjax.rollout.rollout_stream(k_run, wrapped, params, act, carry, num_steps)
        # depend on every step, so the compiler cannot fold the dynamics away
        return batch.reward.sum() + batch.obs[..., 2].sum()

    compiled, compile_s = compile_timed(run, jax.random.key(0))
    jax.block_until_ready(compiled(jax.random.key(2)))  # warm: buffers allocated once
    t1 = time.perf_counter()
    jax.block_until_ready(compiled(jax.random.key(1)))
    wall = time.perf_counter() - t1
    return {"system": "pgjax " + pgjax.__version__, "task": "CartPole-v1 raw env steps",
            "config": {"num_envs": num_envs, "num_steps": num_steps, "policy": "uniform"},
            "compile_s": compile_s, "wall_s": wall,
            "env_steps_per_s": num_envs * num_steps / wall}


CEILING_ITERS = 200


def ceilings(cfg: dict) -> list[dict]:
    """What bounds training speed here: each part of an iteration timed alone.

    Rows (steps/s = the rollout's ``num_envs * num_steps`` over the median time of the
    part over five calls):
    - the rollout alone (policy and environment, no update);
    - the learner update alone on a fixed batch (GAE, 4 epochs x 4 minibatches);
    - the bare arithmetic of the update: 16 Adam steps with global-norm clipping of the
      two 64x64 tanh MLPs on 128-sample minibatches, with a minimal loss (log-probability
      plus squared value) -- no PPO objective, no shuffling, no GAE. Any implementation of
      this configuration does at least this work per iteration.
    """
    trainer, hp = pgjax_trainer(cfg)
    timed = part_ceilings(trainer, hp, cfg["seed"], CEILING_ITERS)
    state = jax.jit(trainer.init)(jax.random.key(cfg["seed"]), hp).learner_state
    steps = trainer.steps_per_iteration
    n = CEILING_ITERS

    spec = trainer.env.spec
    pi = pgjax.nets.make_policy(spec.observation_space, spec.action_space, "mlp", (64, 64),
                                "tanh")
    vf = pgjax.nets.make_value(spec.observation_space, "mlp", (64, 64), "tanh")
    opt = optax.chain(optax.clip_by_global_norm(cfg["max_grad_norm"]),
                      optax.adam(cfg["learning_rate"]))
    mb = steps // cfg["num_minibatches"]
    per_iter = cfg["num_epochs"] * cfg["num_minibatches"]
    obs = jax.random.normal(jax.random.key(1), (n * per_iter, mb, 4))

    flat, unravel = ravel_pytree(state.params)  # the leanest form found: one vector

    def bare(p, xs):
        def loss(p, o):
            tree = unravel(p)
            dist = pi.apply(tree["policy"], o)
            return (jnp.mean(dist.log_prob(jnp.zeros(mb, jnp.int32)))
                    + jnp.mean(vf.apply(tree["value"], o) ** 2))

        def body(c, o):
            p, s = c
            u, s = opt.update(jax.grad(loss)(p, o), s, p)
            return (p + u, s), None
        return jax.lax.scan(body, (p, opt.init(p)), xs)[0]

    rows = []
    timed["bare update arithmetic"] = time_compiled(bare, flat, obs)
    for name, (compile_s, wall) in timed.items():
        rows.append({"system": "pgjax " + pgjax.__version__,
                     "task": f"CartPole-v1 PPO ceiling: {name}",
                     "config": {**cfg, "iterations": n},
                     "compile_s": compile_s, "wall_s": wall,
                     "ms_per_iteration": wall / n * 1e3,
                     "env_steps_per_s": steps * n / wall})
    return rows


# One run of 8 seeds with pgjax's default devices, in a fresh process (the host device
# count is chosen before JAX's backend starts, so it cannot follow the single-seed runs in
# the benchmark's own process); argv: pgjax's settings (``pgjax_settings``) as JSON, the
# seed, the seeds. Prints its row.
SEEDS_CHILD = """
import hashlib, json, sys

import jax
import numpy as np

import pgjax

settings, seed, seeds = json.loads(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
result = pgjax.train("CartPole-v1", "ppo", seed=seed, num_seeds=seeds,
                     callback=lambda p: None, num_chunks=50, **settings)
digest = hashlib.sha256()
for leaf in jax.tree.leaves(result.state.params):
    digest.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
print(json.dumps({"devices": len(jax.devices()), "compile_s": result.timing["compile_s"],
                  "wall_s": result.timing["run_s"],
                  "env_steps_per_s": result.timing["env_steps_per_s"],
                  "final_return": float(np.mean(result.eval_returns)),
                  "params_sha256": digest.hexdigest()}))
"""


def default_devices_rows(cfg: dict, seeds: int = 8, repeats: int = 3) -> list[dict]:
    """``seeds`` seeds as a user runs them (no device flags: pgjax spreads them over every
    core) and on one device (``PGJAX_HOST_DEVICES=off``), each in a fresh process,
    ``repeats`` pairs interleaved: the median steps/s of each, the ratio of the medians and
    of each pair, and whether the final parameters are bitwise equal."""
    runs: dict[str, list[dict]] = {"default devices": [], "one device": []}
    for _ in range(repeats):
        for label, value in (("default devices", None), ("one device", "off")):
            env = {k: v for k, v in os.environ.items()
                   if k not in ("PGJAX_HOST_DEVICES", "XLA_FLAGS")}
            if value is not None:
                env["PGJAX_HOST_DEVICES"] = value
            proc = subprocess.run([sys.executable, "-c", SEEDS_CHILD,
                                   json.dumps(pgjax_settings(cfg)), str(cfg["seed"]),
                                   str(seeds)], capture_output=True, text=True, env=env,
                                  timeout=3600)
            if proc.returncode != 0:
                raise RuntimeError(f"the {label} run of {seeds} seeds failed:\n"
                                   f"{proc.stderr[-3000:]}")
            runs[label].append(json.loads(proc.stdout.strip().splitlines()[-1]))
    rows = []
    for label, value in (("default devices", None), ("one device", "off")):
        rows.append({"system": "pgjax " + pgjax.__version__,
                     "task": f"CartPole-v1 PPO ({seeds} seeds, {label}, a fresh process)",
                     "config": {**cfg, "seeds": seeds,
                                "PGJAX_HOST_DEVICES": value or "unset (auto)"},
                     **median_run(runs[label])})
    rows[0]["speedup_over_one_device"] = (rows[0]["env_steps_per_s"]
                                          / rows[1]["env_steps_per_s"])
    rows[0]["speedup_per_pair"] = [a["env_steps_per_s"] / b["env_steps_per_s"] for a, b in
                                   zip(runs["default devices"], runs["one device"],
                                       strict=True)]
    digests = {r["params_sha256"] for label in runs for r in runs[label]}
    rows[0]["params_bitwise_equal_to_one_device"] = len(digests) == 1
    return rows


def ceiling_total(rows: list[dict], single: dict, peers: dict[str, dict], one_chunk: dict
                  ) -> dict:
    """The rollout and the update of one iteration together (the sum of their times):
    what one single-seed iteration costs without anything else; the single-seed run's
    fraction of it and its ratio to each peer, with progress reports (``single``) and as
    one chunk without them (``one_chunk``, as PureJaxRL runs)."""
    parts = {r["task"].rsplit(": ", 1)[1]: r for r in rows}
    ms = parts["rollout only"]["ms_per_iteration"] + parts["update only"]["ms_per_iteration"]
    steps = single["config"]["num_envs"] * single["config"]["num_steps"]
    ceiling = steps / (ms / 1e3)
    row = {"system": single["system"], "task": "CartPole-v1 PPO ceiling: rollout + update",
           "config": parts["rollout only"]["config"],
           "compile_s": sum(parts[k]["compile_s"] for k in ("rollout only", "update only")),
           "wall_s": sum(parts[k]["wall_s"] for k in ("rollout only", "update only")),
           "ms_per_iteration": ms, "env_steps_per_s": ceiling,
           "single_seed_fraction_of_ceiling": single["env_steps_per_s"] / ceiling}
    row["one_chunk_fraction_of_ceiling"] = one_chunk["env_steps_per_s"] / ceiling
    for name, peer in peers.items():
        if peer.get("env_steps_per_s"):
            row[f"single_seed_over_{name}"] = single["env_steps_per_s"] / peer["env_steps_per_s"]
            row[f"one_chunk_over_{name}"] = (one_chunk["env_steps_per_s"]
                                             / peer["env_steps_per_s"])
    return row


def median_run(runs: list[dict]) -> dict:
    """The run with the median steps/s, with every run's steps/s kept."""
    timed = sorted((r for r in runs if r.get("env_steps_per_s")),
                   key=lambda r: r["env_steps_per_s"])
    if not timed:
        return runs[0]
    row = dict(timed[len(timed) // 2])
    row["env_steps_per_s_runs"] = [r["env_steps_per_s"] for r in runs
                                   if r.get("env_steps_per_s")]
    row["repeats"] = len(runs)
    return row


def interleaved_runs(cfg: dict, repeats: int, quick: bool, peers: dict, runs: dict,
                     checkout: RefCheckout | None) -> None:
    """The single-seed runs, appended to ``runs``. They are interleaved (pgjax, sb3, rejax,
    the reference commit, pgjax, ...) so that a slow spell of a shared machine falls on every
    system alike."""
    for i in range(repeats):
        pg = run_pgjax(cfg, None)
        runs["pgjax"].append(pg)
        print(f"[{i + 1}/{repeats}] pgjax: {pg['env_steps_per_s']:,.0f} steps/s, compile "
              f"{pg['compile_s']:.1f}s, greedy {pg['final_return']:.1f}, time to 475 "
              f"{pg['time_to_475_s']}")
        one = run_pgjax(cfg, None, progress=False)
        runs["pgjax_one_chunk"].append(one)
        print(f"[{i + 1}/{repeats}] pgjax, one chunk: {one['env_steps_per_s']:,.0f} steps/s, "
              f"compile {one['compile_s']:.1f}s")
        for name, (script, python) in peers.items():
            if quick:  # smoke runs check pgjax's rows only
                row = {"status": "skipped", "reason": "--quick"}
            else:
                row = run_peer(script, python, cfg, timeout=3600)
            runs[name].append(row)
            print(f"[{i + 1}/{repeats}] {name}: {row.get('status', 'ok')} "
                  f"{row.get('env_steps_per_s')}")
        if checkout is not None:
            row = checkout.run(cfg)
            runs["ref"].append(row)
            print(f"[{i + 1}/{repeats}] pgjax @ {checkout.ref}: {row.get('status', 'ok')} "
                  f"{row.get('env_steps_per_s')}" + (f"\n{row['reason']}" if "reason" in row
                                                     else ""))


def main() -> None:
    def extra(parser):
        parser.add_argument("--repeats", type=int, default=3,
                            help="timed runs of each system, interleaved; the median is "
                                 "reported (1 with --quick)")
        parser.add_argument("--compare-ref", metavar="GITREF", default=None,
                            help="also time the single-seed run of pgjax at this git commit "
                                 "(a temporary worktree, run with that commit's API), "
                                 "interleaved with the current code")

    args = parse_args(__doc__.split("\n")[0], extra)
    cfg = dict(SHARED)
    repeats = 1 if args.quick else max(1, args.repeats)
    if args.quick:
        cfg.update(total_steps=16_384, eval_episodes=5)
    task = "CartPole-v1 PPO"
    peers = {"sb3": ("sb3_cartpole.py", PEERS / ".venv-sb3" / "bin" / "python"),
             "rejax": ("rejax_cartpole.py", PEERS / ".venv-rejax" / "bin" / "python"),
             "purejaxrl": ("purejaxrl_ppo.py",
                           PEERS / ".venv-purejaxrl" / "bin" / "python")}
    runs: dict[str, list[dict]] = {"pgjax": [], "pgjax_one_chunk": [], "ref": [],
                                   **{name: [] for name in peers}}
    with contextlib.ExitStack() as stack:
        checkout = None
        if args.compare_ref:
            checkout = stack.enter_context(RefCheckout(args.compare_ref))
            print(f"comparing with {args.compare_ref} = {checkout.commit} in {checkout.path}")
        interleaved_runs(cfg, repeats, args.quick, peers, runs, checkout)
    rows = [{**median_run(runs["pgjax"]), "task": task, "config": cfg}]
    for name in peers:
        row = median_run(runs[name])
        row.setdefault("system", name)
        row.setdefault("compile_s", None)
        row.setdefault("wall_s", None)
        row.setdefault("env_steps_per_s", None)
        rows.append({**row, "task": task, "config": cfg})
    one_chunk = {**median_run(runs["pgjax_one_chunk"]),
                 "task": task + " (one chunk, no progress reports: PureJaxRL's way)",
                 "config": cfg}
    rows.append(one_chunk)
    if checkout is not None:
        rows.extend(compare_rows(args.compare_ref, checkout.commit, cfg, runs["pgjax"],
                                 runs["ref"]))
    for seeds in (1, 8, 64) if not args.quick else (8,):
        r = run_pgjax(cfg, seeds)
        # BatchedTrainer(num_runs=1) runs the one seed unbatched: vmap over one run is slower
        label = "1 seed, BatchedTrainer(num_runs=1)" if seeds == 1 else f"{seeds} seeds vmapped"
        rows.append({**r, "task": task + f" ({label})",
                     "config": {**cfg, "seeds": seeds}})
        print(f"pgjax x{seeds} seeds: {r['env_steps_per_s']:,.0f} steps/s, "
              f"{r['seeds_reaching_475']}/{seeds} seeds >= 475")
    if not args.quick:  # two fresh processes compiling 8 seeds: tests/test_startup.py
        for row in default_devices_rows(cfg):  # checks the same in CI
            rows.append(row)
            print(f"pgjax x8 seeds, {row['config']['PGJAX_HOST_DEVICES']}: "
                  f"{row['env_steps_per_s']:,.0f} steps/s on {row['devices']} device(s)")
        print(f"8 seeds, default over one device: {rows[-2]['speedup_over_one_device']:.2f}x, "
              f"bitwise {rows[-2]['params_bitwise_equal_to_one_device']}")
    for n in (1, 1024) if args.quick else (1, 64, 1024, 16_384):  # one program per size
        steps = 256 if args.quick else 2048
        rows.append(raw_throughput(n, max(16, steps // max(1, n // 1024))))
        print(f"raw CartPole x{n}: {rows[-1]['env_steps_per_s']:,.0f} steps/s")
    parts = ceilings(cfg)
    parts.append(ceiling_total(parts, rows[0], {name: rows[1 + i]
                                                for i, name in enumerate(peers)}, one_chunk))
    for row in parts:
        rows.append(row)
        print(f"{row['task']}: {row['ms_per_iteration']:.3f} ms per iteration, at most "
              f"{row['env_steps_per_s']:,.0f} steps/s")
    for mode in ("single_seed", "one_chunk"):
        print(f"{mode}: {parts[-1][mode + '_fraction_of_ceiling']:.0%} of the ceiling"
              + "".join(f", {v:.2f}x {k.split('_over_')[1]}" for k, v in parts[-1].items()
                        if k.startswith(mode + "_over_")))
    base = rows[0]["env_steps_per_s"]
    for row in rows[1:1 + len(peers)]:
        if row.get("env_steps_per_s"):
            row["pgjax_speedup"] = base / row["env_steps_per_s"]
    for row in rows:  # one schema for every row; None where a number does not apply
        row.setdefault("final_return", None)
        row.setdefault("time_to_475_s", None)
    write_rows(args.out, __file__, rows)
    plot(rows, Path(args.out))


def plot(rows: list[dict], out: Path) -> None:
    """Return against wall time of the single-seed systems (log time axis)."""
    curves = {}
    for row in rows[:4]:
        pts = row.get("curve")
        if pts:
            arr = np.asarray([(p[0], p[-1]) for p in pts], np.float64)
            curves[row["system"]] = (arr[:, 0], arr[None, :, 1])
    plot_curves(out / "cartpole_ppo.png", curves, "wall time (s, log scale)",
                "mean episode return", "PPO on CartPole-v1, same configuration",
                xscale="log")


if __name__ == "__main__":
    main()
