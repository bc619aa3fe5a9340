"""PPO on MinAtar (gymnax): pgjax's MLP and CNN policies against PureJaxRL's ``ppo.py``.

Two of MinAtar's 10x10 games as gymnax ships them (``Breakout-MinAtar``: 4 channels,
``SpaceInvaders-MinAtar``: 6), through pgjax's adapter (``gymnax/<name>``: gymnax's time
limit as pgjax's ``TimeLimit``, a timeout reported as truncation and bootstrapped). One
PPO configuration for all (``SHARED``): 64 envs x 128 steps, 4 epochs of 8 minibatches,
lr 5e-4 annealed, gamma 0.99, lambda 0.95, clip 0.2 (value clip 0.2), entropy 0.01, value
coefficient 0.5, max grad norm 0.5, 5M steps per run. Three systems per game:

* **PureJaxRL** ``ppo.py`` with ``ENV_NAME`` set to the game, unmodified: its actor and
  critic MLPs of 64 x 64 tanh on the flattened frame (``FlattenObservationWrapper``), in
  its own environment (``benchmarks/peers/setup.sh``; ``peers/purejaxrl_ppo.py``).
* **pgjax MLP**: the same networks (``hidden_sizes=(64, 64)``, tanh, separate actor and
  critic, the frame flattened): the speed ratio pgjax / PureJaxRL is measured on these two
  (equal work), in interleaved pairs on the same seed (which goes first alternates).
* **pgjax CNN**: ``torso="cnn"`` (Young & Tian's MinAtar baseline: one 3x3 convolution of
  16 channels, stride 1, then a dense layer of 128, ReLU, one network under the policy and
  value heads as theirs) for the return curve, in the first repeat only (seed 0: about 12k
  steps/s here, 7 minutes a game, against the MLP's 55k).

Each pgjax run is one compiled program without progress reports (``pgjax.train`` without
a callback), as PureJaxRL runs. Reported per game and system: the median steps/s
(compile excluded), compile time, the mean return of the training episodes that ended in
the last iteration (``final_train_return``, the one figure PureJaxRL reports) and, for
pgjax, the greedy evaluation (``final_return``); the PNG draws the training return against
environment steps.

``--ceilings-only`` adds the ceiling rows (``ceiling_rows``: pgjax's rollout alone and
update alone, gymnax's bare step) to the rows already written. ``--quick`` (the test
suite's smoke run) trains pgjax's CNN for 2 iterations of 8 envs on
Breakout only (the other rows say ``skipped``); ``--games`` picks games, ``--repeats`` the
interleaved pairs (seeds ``0 .. repeats - 1``). Results go to ``benchmarks/results/``
unless ``--out DIR``::

    python benchmarks/minatar_ppo.py
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import jax

sys.path.insert(0, str(Path(__file__).parent))
from _common import (  # noqa: E402
    PEERS,
    parse_args,
    part_ceilings,
    report_rows,
    report_run,
    run_peer,
    seeds_curve,
    set_speed_ratios,
    summarise_runs,
    time_compiled,
    train_row,
    write_rows,
)

import pgjax  # noqa: E402
from pgjax.writers import plot_curves  # noqa: E402

PEER_PYTHON = PEERS / ".venv-purejaxrl" / "bin" / "python"
GAMES = ("Breakout-MinAtar", "SpaceInvaders-MinAtar")
SHARED: dict[str, Any] = {
    "num_envs": 64, "num_steps": 128, "total_steps": 5_000_000, "num_epochs": 4,
    "num_minibatches": 8, "learning_rate": 5e-4, "gamma": 0.99, "gae_lambda": 0.95,
    "clip_eps": 0.2, "value_clip_eps": 0.2, "entropy_coef": 0.01, "value_coef": 0.5,
    "max_grad_norm": 0.5, "eval_episodes": 32,
}
NETWORKS: dict[str, dict[str, Any]] = {
    "mlp": {"hidden_sizes": (64, 64), "activation": "tanh"},
    "cnn": {"torso": "cnn", "hidden_sizes": (128,), "activation": "relu",
            "shared_network": True},
}


def run_pgjax(cfg: dict[str, Any], game: str, network: str, seed: int) -> dict[str, Any]:
    """One pgjax PPO run on ``gymnax/<game>`` with ``NETWORKS[network]``, as one compiled
    chunk: its row with the training curve (``[env steps, return]`` per iteration)."""
    result = pgjax.train(f"gymnax/{game}", "ppo", seed=seed, **cfg, **NETWORKS[network])
    return train_row(result, f"pgjax {pgjax.__version__} ({network})", seed)


def run_purejaxrl(cfg: dict[str, Any], game: str, seed: int, python: Path) -> dict[str, Any]:
    """PureJaxRL's ``ppo.py`` on ``game``: its row (``curve`` as pgjax's), or why not."""
    row = run_peer("purejaxrl_ppo.py", python,
                   {**cfg, "seed": seed, "env_name": game, "activation": "tanh"},
                   needs=(PEERS / ".purejaxrl" / "ppo.py",))
    if row.get("status"):
        return row
    row.update(system="PureJaxRL ppo.py", seed=seed, final_train_return=row["final_return"],
               final_return=None, curve=[[s, r] for _, s, r in row["curve"]])
    return row


def interleaved_runs(cfg: dict[str, Any], games: list[str], repeats: int, quick: bool,
                     python: Path) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Every run, keyed by ``(game, system)``: per repeat and game the MLP pair (pgjax and
    PureJaxRL, the order alternating), then in the first repeat pgjax's CNN."""
    runs: dict[tuple[str, str], list[dict[str, Any]]] = {}

    def record(i: int, game: str, name: str, row: dict[str, Any]) -> None:
        runs.setdefault((game, name), []).append(row)
        report_run(f"[{i + 1}/{repeats}] {game} {name}:", row)

    skipped = {"status": "skipped", "reason": "--quick runs pgjax's CNN only"}
    for i in range(repeats):
        for game in games:
            pair = [("mlp", lambda g=game, s=i: (
                        dict(skipped) if quick else run_pgjax(cfg, g, "mlp", s))),
                    ("purejaxrl", lambda g=game, s=i: (
                        dict(skipped) if quick else run_purejaxrl(cfg, g, s, python)))]
            for name, fn in pair if i % 2 == 0 else pair[::-1]:
                record(i, game, name, fn())
            if i == 0:
                record(i, game, "cnn", run_pgjax(cfg, game, "cnn", i))
    return runs


def rows_of(cfg: dict[str, Any], games: list[str],
            runs: dict[tuple[str, str], list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per game the rows of pgjax's MLP and PureJaxRL (with the speed ratio of the medians
    and of each pair) and pgjax's CNN."""
    rows = []
    for game in games:
        mlp = summarise_runs(runs[(game, "mlp")], f"pgjax {pgjax.__version__} (mlp)")
        peer = summarise_runs(runs[(game, "purejaxrl")], "PureJaxRL ppo.py")
        cnn = summarise_runs(runs[(game, "cnn")], f"pgjax {pgjax.__version__} (cnn)")
        set_speed_ratios(mlp, peer, runs[(game, "mlp")], runs[(game, "purejaxrl")])
        for name, row in (("mlp", mlp), ("cnn", cnn)):
            row["network"] = {k: list(v) if isinstance(v, tuple) else v
                              for k, v in NETWORKS[name].items()}
            row["final_return_kind"] = (f"greedy evaluation, {cfg['eval_episodes']} episodes "
                                        "(final_train_return: last iteration's training "
                                        "episodes)")
        config = {**cfg, "game": game}
        rows += [{**row, "task": f"gymnax/{game} PPO", "config": config}
                 for row in (mlp, peer, cnn)]
    return rows


CEILING_ITERS = 10


def ceiling_rows(cfg: dict[str, Any], game: str) -> list[dict[str, Any]]:
    """What bounds the MLP runs' speed here, each part of an iteration timed alone over
    ``CEILING_ITERS`` iterations: pgjax's rollout alone and update alone, and gymnax's
    own step of the game (random actions, gymnax's automatic reset, vmapped over the
    environments): the environment's cost, which PureJaxRL pays as pgjax does."""
    import gymnax

    settings = {k: v for k, v in cfg.items() if k != "eval_episodes"}
    trainer, hparams = pgjax.make_trainer(f"gymnax/{game}", "ppo", **settings,
                                          **NETWORKS["mlp"])
    timed = part_ceilings(trainer, hparams, 0, CEILING_ITERS)
    env, params = gymnax.make(game)
    num_envs, steps = cfg["num_envs"], cfg["num_envs"] * cfg["num_steps"]

    def bare_steps(key: jax.Array) -> jax.Array:
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, num_envs),
                                                         params)

        def body(state: Any, k: jax.Array) -> tuple[Any, jax.Array]:
            k_act, k_step = jax.random.split(k)
            action = jax.random.randint(k_act, (num_envs,), 0, env.num_actions)
            # gymnax 1.0's step: (obs, state, reward, terminated, truncated, info)
            obs, state, reward = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k_step, num_envs), state, action, params)[:3]
            return state, reward.sum() + obs.sum()

        keys = jax.random.split(key, CEILING_ITERS * cfg["num_steps"])
        return jax.lax.scan(body, state, keys)[1].sum()

    timed["gymnax step alone (random actions)"] = time_compiled(bare_steps,
                                                                jax.random.key(0))
    return [{"system": f"pgjax {pgjax.__version__}" if "gymnax" not in name
             else "gymnax", "task": f"gymnax/{game} PPO ceiling: {name}",
             "config": {**cfg, "game": game, "iterations": CEILING_ITERS},
             "compile_s": compile_s, "wall_s": wall,
             "ms_per_iteration": wall / CEILING_ITERS * 1e3,
             "env_steps_per_s": steps * CEILING_ITERS / wall, "final_return": None}
            for name, (compile_s, wall) in timed.items()]


def plot(runs: dict[tuple[str, str], list[dict[str, Any]]], path: Path) -> None:
    """Training return against environment steps, every game and system (mean over the
    seeds, a band of one standard deviation)."""
    names = {"mlp": "pgjax MLP", "cnn": "pgjax CNN", "purejaxrl": "PureJaxRL ppo.py (MLP)"}
    curves = {}
    for (game, name), rs in runs.items():
        curve = seeds_curve(rs)
        if curve is not None:
            curves[f"{names[name]}, {game.split('-')[0]}"] = curve
    plot_curves(path, curves, "environment steps", "training episode return",
                "PPO on MinAtar (gymnax)", fill="carry")


def main() -> None:
    def extra(parser: Any) -> None:
        parser.add_argument("--repeats", type=int, default=1,
                            help="interleaved pairs per game (seeds 0 .. repeats - 1; 1 "
                                 "with --quick)")
        parser.add_argument("--games", nargs="+", default=list(GAMES), choices=GAMES,
                            help="MinAtar games (gymnax names)")
        parser.add_argument("--ceilings-only", action="store_true",
                            help="time only the ceiling rows and add them to the rows "
                                 "already in OUT/minatar_ppo.json")
        parser.add_argument("--peer-python", type=Path, default=PEER_PYTHON,
                            help="the PureJaxRL environment's python (a missing path: "
                                 "rows unavailable)")
        parser.set_defaults(out=str(Path(__file__).parent / "results"))

    args = parse_args(__doc__.split("\n")[0], extra)
    cfg = dict(SHARED)
    games = list(args.games)
    if args.ceilings_only:
        import json

        path = Path(args.out) / "minatar_ppo.json"
        rows = [r for r in json.loads(path.read_text()) if "ceiling" not in r["task"]]
        for game in games:
            rows += ceiling_rows(cfg, game)
            for row in rows[-3:]:
                print(f"{row['task']}: {row['ms_per_iteration']:.1f} ms per iteration, "
                      f"{row['env_steps_per_s']:,.0f} steps/s")
        write_rows(args.out, __file__, rows)
        return
    repeats = 1 if args.quick else max(1, args.repeats)
    if args.quick:
        cfg.update(num_envs=8, num_steps=32, total_steps=2 * 8 * 32, num_minibatches=2,
                   eval_episodes=2)
        games = games[:1]
    runs = interleaved_runs(cfg, games, repeats, args.quick, args.peer_python)
    rows = rows_of(cfg, games, runs)
    report_rows(rows, "mlp")
    write_rows(args.out, __file__, rows)
    plot(runs, Path(args.out) / "minatar_ppo.png")


if __name__ == "__main__":
    main()
