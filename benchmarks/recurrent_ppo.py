"""Recurrent PPO: pgjax's GRU policy against PureJaxRL's ``ppo_rnn.py``, on CartPole-v1.

Both systems train on PureJaxRL's own configuration of ``ppo_rnn.py``: CartPole-v1, 4 envs
x 128 steps, 500,000 steps, 4 epochs of 4 minibatches (one environment's whole sequence per
minibatch), lr 2.5e-4 annealed, gamma 0.99, lambda 0.95, clip 0.2 (value clip 0.2),
entropy 0.01, value coefficient 0.5, max grad norm 0.5; one shared network of a Dense 128
+ ReLU embedding, a GRU of 128, and actor and critic heads of Dense 128 + ReLU each (pgjax:
``policy="gru"``, ``memory_size=128``, ``hidden_sizes=(128,)``, ``head_sizes=(128,)``,
``activation="relu"``, ``shared_network=True``). Then both on position-only CartPole (the
velocities hidden: pgjax's ``env_options={"observe": "positions"}``, observation
``[x, theta]``; PureJaxRL's gymnax CartPole wrapped to keep the same two indices, see
``peers/purejaxrl_rnn_cartpole.py``), beside pgjax's memoryless PPO (``policy="mlp"``) on
the same budget and a network as close as a memoryless one gets: the same shared torso
of three ReLU layers of 128 (embedding, then a dense layer where the GRU was, then the
heads' layer, shared here because an MLP's heads have no hidden layers of their own).

PureJaxRL runs in its own environment (``benchmarks/peers/setup.sh`` builds
``peers/.venv-purejaxrl`` and copies ``ppo_rnn.py``), as a subprocess that compiles the
whole run ahead and times its first call; a missing environment gives rows with
``status: unavailable``. pgjax runs as ``cartpole_ppo.py``'s one-chunk row does
(``pgjax.train`` without a callback: one compiled program, no progress reports), so the
two compare the same way. The runs go in interleaved pairs, pgjax and PureJaxRL on the
same seed (pair ``i`` uses seed ``seed + i``; which system goes first alternates), so that
a slow spell of a shared machine falls on both alike. Reported per task: the median
steps/s of each system (compile excluded), the ratio pgjax / PureJaxRL of the medians and
of each pair, and the final return of each: pgjax's greedy evaluation over
``eval_episodes`` episodes (``final_return``) and, for both, the mean return of the
training episodes that ended in the last iteration (``final_train_return``; PureJaxRL
reports only that), averaged over the seeds. The PNG draws the training return against
environment steps.

``--quick`` (the test suite's smoke run) trains 2,048 steps once per system on the
position-only task only (the CartPole-v1 rows say ``skipped``), so that the smoke run
stays short while still going through the peer's shim and wrapper;
``--peer-python PATH`` names another interpreter for the peer (a path that does not exist
gives the ``unavailable`` rows). The JSON and PNG go to ``benchmarks/results/`` unless
``--out DIR`` says otherwise. The full run::

    python benchmarks/recurrent_ppo.py --repeats 3
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent))
from _common import (  # noqa: E402
    PEERS,
    parse_args,
    report_rows,
    report_run,
    seeds_curve,
    set_speed_ratios,
    summarise_runs,
    train_row,
    write_rows,
)
from _common import run_peer as run_common_peer  # noqa: E402

import pgjax  # noqa: E402
from pgjax.writers import plot_curves  # noqa: E402

PEER_SCRIPT = "purejaxrl_rnn_cartpole.py"
PEER_PYTHON = PEERS / ".venv-purejaxrl" / "bin" / "python"
# the shared PPO configuration of benchmarks/cartpole_ppo.py, which is ppo_rnn.py's too
SHARED: dict[str, Any] = {
    "num_envs": 4, "num_steps": 128, "total_steps": 500_000, "num_epochs": 4,
    "num_minibatches": 4, "learning_rate": 2.5e-4, "gamma": 0.99, "gae_lambda": 0.95,
    "clip_eps": 0.2, "value_clip_eps": 0.2, "entropy_coef": 0.01, "value_coef": 0.5,
    "max_grad_norm": 0.5, "eval_episodes": 100, "seed": 0,
}
RECURRENT: dict[str, Any] = {
    "policy": "gru", "memory_size": 128, "hidden_sizes": (128,), "head_sizes": (128,),
    "activation": "relu", "shared_network": True,
}
MEMORYLESS: dict[str, Any] = {
    "policy": "mlp", "hidden_sizes": (128, 128, 128), "activation": "relu",
    "shared_network": True,
}
TASKS = {"full": "CartPole-v1 recurrent PPO",
         "positions": "CartPole-v1 positions only [x, theta] recurrent PPO"}


def pgjax_settings(cfg: dict[str, Any], network: dict[str, Any]) -> dict[str, Any]:
    """pgjax's settings of the configuration ``cfg`` with ``network``: every key but the
    seed."""
    return {**{k: v for k, v in cfg.items() if k != "seed"}, **network}


def run_pgjax(cfg: dict[str, Any], observe: str, network: dict[str, Any], seed: int
              ) -> dict[str, Any]:
    """One pgjax training run on CartPole-v1 observing ``observe`` (``"full"`` or
    ``"positions"``) with ``network``, as one compiled chunk without a callback (the way
    PureJaxRL runs).

    Returns:
        The run's row: ``compile_s``, ``wall_s``, ``env_steps_per_s``, ``final_return``
        (greedy evaluation), ``final_train_return`` and ``curve`` (``[env steps, training
        return]`` per iteration).
    """
    result = pgjax.train("CartPole-v1", "ppo", seed=seed,
                         env_options={"observe": observe} if observe != "full" else None,
                         **pgjax_settings(cfg, network))
    return train_row(result, f"pgjax {pgjax.__version__} ({network['policy']})", seed)


def run_peer(cfg: dict[str, Any], observe: str, seed: int, python: Path) -> dict[str, Any]:
    """PureJaxRL's ``ppo_rnn.py`` on ``cfg`` in its own environment (``python``): its row,
    or ``status: unavailable`` / ``failed`` with the reason."""
    row = run_common_peer(PEER_SCRIPT, python, {**cfg, "seed": seed, "observe": observe},
                          needs=(PEERS / ".purejaxrl" / "ppo_rnn.py",))
    if row.get("status"):
        return row
    row["seed"] = seed
    row["final_train_return"] = row["final_return"]  # PureJaxRL has no separate evaluation
    return row


def interleaved_runs(cfg: dict[str, Any], repeats: int, quick: bool, python: Path
                     ) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Every run, keyed by ``(task, system)``, in interleaved pairs (see the module
    docstring); ``quick`` runs the position-only task only."""
    runs: dict[tuple[str, str], list[dict[str, Any]]] = {}
    skipped = {"status": "skipped", "reason": "--quick runs the position-only task only"}
    for i in range(repeats):
        seed = cfg["seed"] + i
        for observe in TASKS:
            def pg(observe: str = observe, seed: int = seed) -> dict[str, Any]:
                if quick and observe == "full":
                    return dict(skipped)
                return run_pgjax(cfg, observe, RECURRENT, seed)

            def peer(observe: str = observe, seed: int = seed) -> dict[str, Any]:
                if quick and observe == "full":
                    return dict(skipped)
                return run_peer(cfg, observe, seed, python)

            order = [("pgjax", pg), ("purejaxrl", peer)]
            for name, fn in order if i % 2 == 0 else order[::-1]:
                row = fn()
                runs.setdefault((observe, name), []).append(row)
                report(i, repeats, observe, name, row)
            if observe == "positions":
                row = run_pgjax(cfg, observe, MEMORYLESS, seed)
                runs.setdefault((observe, "memoryless"), []).append(row)
                report(i, repeats, observe, "memoryless", row)
    return runs


def report(i: int, repeats: int, observe: str, name: str, row: dict[str, Any]) -> None:
    """Print one run's line."""
    report_run(f"[{i + 1}/{repeats}] {observe} {name}:", row)


def rows_of(cfg: dict[str, Any], runs: dict[tuple[str, str], list[dict[str, Any]]]
            ) -> list[dict[str, Any]]:
    """The JSON rows: per task pgjax's GRU row and PureJaxRL's (each with the speed ratio
    pgjax / PureJaxRL, of the medians and of each pair), and on the position-only task the
    memoryless PPO's row."""
    rows = []
    for observe, task in TASKS.items():
        config = {**cfg, "observe": observe}
        pg = summarise_runs(runs[(observe, "pgjax")], f"pgjax {pgjax.__version__} (gru)")
        peer = summarise_runs(runs[(observe, "purejaxrl")], "PureJaxRL ppo_rnn.py")
        set_speed_ratios(pg, peer, runs[(observe, "pgjax")], runs[(observe, "purejaxrl")])
        pg["network"] = {**RECURRENT, "hidden_sizes": list(RECURRENT["hidden_sizes"]),
                         "head_sizes": list(RECURRENT["head_sizes"])}
        pg["final_return_kind"] = (f"greedy evaluation, {cfg['eval_episodes']} episodes "
                                   "(final_train_return: last iteration's training episodes)")
        rows += [{**pg, "task": task, "config": config},
                 {**peer, "task": task, "config": config}]
        if observe == "positions":
            ml = summarise_runs(runs[(observe, "memoryless")],
                                f"pgjax {pgjax.__version__} (mlp)")
            ml["network"] = {**MEMORYLESS, "hidden_sizes": list(MEMORYLESS["hidden_sizes"])}
            ml["final_return_kind"] = pg["final_return_kind"]
            rows.append({**ml, "task": task.replace("recurrent", "memoryless"),
                         "config": config})
    return rows


def plot(runs: dict[tuple[str, str], list[dict[str, Any]]], path: Path) -> None:
    """Training return against environment steps, every system and task (mean over the
    seeds, a band of one standard deviation)."""
    names = {"pgjax": "pgjax GRU", "purejaxrl": "PureJaxRL ppo_rnn.py",
             "memoryless": "pgjax MLP (no memory)"}
    curves = {}
    for (observe, name), rs in runs.items():
        curve = seeds_curve(rs)
        if curve is not None:
            where = "positions only" if observe == "positions" else "full"
            curves[f"{names[name]}, {where}"] = curve
    plot_curves(path, curves, "environment steps", "training episode return",
                "Recurrent PPO on CartPole-v1 (full and positions only)",
                hline=(500.0, "max"), fill="carry")


def main() -> None:
    def extra(parser: Any) -> None:
        parser.add_argument("--repeats", type=int, default=3,
                            help="interleaved pairs of runs per task (seeds seed .. seed + "
                                 "repeats - 1); the median steps/s is reported (1 with "
                                 "--quick)")
        parser.add_argument("--peer-python", type=Path, default=PEER_PYTHON,
                            help="the PureJaxRL environment's python (default: "
                                 "peers/.venv-purejaxrl; a missing path: rows unavailable)")
        parser.set_defaults(out=str(Path(__file__).parent / "results"))

    args = parse_args(__doc__.split("\n")[0], extra)
    cfg = dict(SHARED)
    repeats = 1 if args.quick else max(1, args.repeats)
    if args.quick:
        cfg.update(total_steps=2048, eval_episodes=5)
    runs = interleaved_runs(cfg, repeats, args.quick, args.peer_python)
    rows = rows_of(cfg, runs)
    report_rows(rows, "pgjax")
    write_rows(args.out, __file__, rows)
    plot(runs, Path(args.out) / "recurrent_ppo.png")


if __name__ == "__main__":
    main()
