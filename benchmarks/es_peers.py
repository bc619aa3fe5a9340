"""OpenAI-ES, ARS and CMA-ES: pgjax against evosax 0.3.2 on CartPole-v1, the same work.

Every system searches an MLP 4-16-2 tanh policy (orthogonal init, zero biases, greedy
actions) with a population of 64, one episode of at most 500 steps per candidate, Adam
0.03 and noise std 0.1 where the method has them (REFERENCES.md, "evosax (0.3.2) on
CartPole, measured here"), and evaluates its mean greedily on ``center_episodes`` episodes
after every generation. ``G`` generations from the same start, per seed:

* pgjax: ``openai_es`` (population 64, Adam 0.03, noise 0.1, no weight decay, as evosax's
  ``Open_ES``), ``ars_v1t`` (32 directions = 64 candidates, the top 16 kept as evosax's
  elite ratio 0.5, noise 0.1; pgjax's ARS takes a plain step, step size 0.1, where evosax's
  uses Adam) and ``cmaes`` (population 64, sigma0 0.1, active weights as evosax's),
  through ``pgjax.make_trainer``: the
  rollout of a generation stops once every episode has ended;
* evosax: ``Open_ES``, ``ARS`` and ``CMA_ES`` on gymnax's CartPole-v1
  (``peers/evosax_cartpole.py`` in ``peers/.venv-evosax``): a fixed-length 500-step scan
  masked after each episode ends;
* (full runs) pgjax's loop running evosax's strategies through the adapter
  (``pgjax.search.evosax``): the same update rules as the evosax rows with pgjax's rollout.

Both step counts are reported for both systems: ``simulated_steps`` (environment steps
computed, padding included: 64 x 500 per generation for evosax's scan, fewer for pgjax's
early stop) and ``live_steps`` (steps of live episodes); ``env_steps_per_s`` is live steps
per second. The greedy evaluation of the mean is timed in both (its steps are not counted).
Generations per second are over the ``G`` generations after compiling (the median over
seeds); generations to 475 count the tells until the mean's evaluation first reaches 475.
pgjax and the peer alternate method by method so that a slow spell of a shared machine
falls on both. ``--quick`` runs pgjax's methods for 3 generations and skips the peer.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import compile_timed, parse_args, write_rows  # noqa: E402

import pgjax  # noqa: E402
from pgjax.algos import registered_algos  # noqa: E402

PEERS = Path(__file__).parent / "peers"
PEER_PYTHON = PEERS / ".venv-evosax" / "bin" / "python"
SHARED: dict[str, Any] = {
    "env": "CartPole-v1", "policy": "mlp 4-16-2 tanh", "hidden": 16, "population_size": 64,
    "episode_steps": 500, "episodes_per_candidate": 1, "learning_rate": 0.03,
    "std_init": 0.1, "center_episodes": 5, "threshold": 475.0, "num_generations": 100,
    "seeds": list(range(11)),
}
QUICK = {"num_generations": 3, "seeds": [0], "center_episodes": 1}
# (label, pgjax algorithm, its settings, the evosax strategy)
METHODS: list[tuple[str, str, dict[str, Any], str]] = [
    ("OpenAI-ES", "openai_es", {"population_size": 64, "learning_rate": 0.03,
                                "noise_std": 0.1, "weight_decay": 0.0}, "Open_ES"),
    ("ARS", "ars_v1t", {"num_directions": 32, "top_directions": 16, "step_size": 0.1,
                        "noise_std": 0.1}, "ARS"),
    # evosax's CMA_ES uses negative (active) weights: so does pgjax's here
    ("CMA-ES", "cmaes", {"population_size": 64, "sigma0": 0.1, "active": True}, "CMA_ES"),
]


def first_hit(curve: np.ndarray, threshold: float) -> int | None:
    """Generations (tells) until ``curve`` first reaches ``threshold`` (1-based)."""
    hit = np.flatnonzero(np.asarray(curve) >= threshold)
    return int(hit[0]) + 1 if hit.size else None


def run_pgjax(algo: Any, settings: dict[str, Any], cfg: dict[str, Any]) -> dict[str, Any]:
    """Compile ``algo``'s trainer once, then one timed call per seed."""
    trainer, hp = pgjax.make_trainer(
        cfg["env"], algo, policy="mlp", hidden_sizes=(cfg["hidden"],),
        episodes_per_candidate=cfg["episodes_per_candidate"],
        center_episodes=cfg["center_episodes"], num_generations=cfg["num_generations"],
        max_steps=cfg["episode_steps"], eval_episodes=0, **settings)
    compiled, compile_s = compile_timed(trainer, jax.random.key(0), hp)
    seeds = []
    for seed in cfg["seeds"]:
        t1 = time.perf_counter()
        out = jax.block_until_ready(compiled(jax.random.key(seed), hp))
        wall = time.perf_counter() - t1
        m = {k: np.asarray(v) for k, v in out.metrics.items()}
        center = m["center_return"]
        seeds.append({"seed": seed, "wall_s": wall, "live_steps": float(m["env_steps"][-1]),
                      "simulated_steps": float(np.sum(m["simulated_steps"])),
                      "generations_to_threshold": first_hit(center, cfg["threshold"]),
                      "final_center_return": float(center[-1]),
                      "center_return": center.tolist()})
    return {"compile_s": compile_s, "seeds": seeds}


def run_peer(strategy: str, cfg: dict[str, Any]) -> dict[str, Any]:
    """evosax's run of one strategy in its own environment (a subprocess)."""
    if not PEER_PYTHON.exists():
        return {"status": "unavailable", "reason": f"{PEER_PYTHON} missing; run "
                "benchmarks/peers/setup.sh"}
    peer_cfg = {**cfg, "strategies": [strategy]}
    proc = subprocess.run([str(PEER_PYTHON), str(PEERS / "evosax_cartpole.py"),
                           json.dumps(peer_cfg)], capture_output=True, text=True,
                          timeout=3600)
    if proc.returncode != 0:
        return {"status": "failed", "reason": proc.stderr[-2000:]}
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    row = out["rows"][0]
    steps = cfg["population_size"] * cfg["episode_steps"] * cfg["num_generations"]
    for s in row["seeds"]:
        s["simulated_steps"] = float(steps)
    return {"version": out["version"], "compile_s": row["compile_s"], "seeds": row["seeds"]}


def summarise(system: str, task: str, config: dict[str, Any], run: dict[str, Any],
              num_generations: int) -> dict[str, Any]:
    """One row: medians over seeds of the timings and counts, every seed kept."""
    row: dict[str, Any] = {"system": system, "task": task, "config": config}
    if "status" in run:
        return {**row, **run, "compile_s": None, "wall_s": None, "env_steps_per_s": None,
                "generations_per_s": None, "simulated_steps_per_s": None,
                "generations_to_475": None, "final_center_return": None}
    seeds = run["seeds"]
    wall = np.asarray([s["wall_s"] for s in seeds])
    live = np.asarray([s["live_steps"] for s in seeds])
    sim = np.asarray([s["simulated_steps"] for s in seeds])
    hits = [s["generations_to_threshold"] for s in seeds]
    reached = sorted(h for h in hits if h is not None)
    return {
        **row,
        "compile_s": run["compile_s"],
        "wall_s": float(np.median(wall)),
        "generations_per_s": float(np.median(num_generations / wall)),
        "env_steps_per_s": float(np.median(live / wall)),
        "simulated_steps_per_s": float(np.median(sim / wall)),
        "live_steps": float(np.median(live)),
        "simulated_steps": float(np.median(sim)),
        # the median over seeds, a seed that never reached 475 counting as more than G
        "generations_to_475": (float(np.median([h if h is not None else np.inf
                                                for h in hits]))
                               if len(reached) * 2 > len(hits) else None),
        "generations_to_475_per_seed": hits,
        "seeds_reaching_475": len(reached),
        "final_center_return": float(np.median([s["final_center_return"] for s in seeds])),
        "center_return_median": np.median([s["center_return"] for s in seeds],
                                          axis=0).tolist(),
        "per_seed": [{k: v for k, v in s.items() if k != "center_return"} for s in seeds],
    }


def add_ratios(pg: dict[str, Any], peer: dict[str, Any]) -> None:
    """pgjax / evosax: generations per second (target >= 1.5) and generations to 475
    (target <= 1), on the pgjax row."""
    ok = pg.get("generations_per_s") and peer.get("generations_per_s")
    pg["ratio_generations_per_s"] = (pg["generations_per_s"] / peer["generations_per_s"]
                                     if ok else None)
    a, b = pg.get("generations_to_475"), peer.get("generations_to_475")
    pg["ratio_generations_to_475"] = a / b if a and b else None


def main() -> None:
    args = parse_args(__doc__.split("\n")[0])
    cfg = {**SHARED, **(QUICK if args.quick else {})}
    known = set(registered_algos())
    version = "pgjax " + pgjax.__version__
    rows: list[dict[str, Any]] = []
    for label, algo, settings, strategy in METHODS:
        task = (f"CartPole-v1 {label} (MLP 4-16-2, population {cfg['population_size']}, "
                f"{cfg['num_generations']} generations)")
        config = {**cfg, "pgjax_algo": algo, "pgjax_settings": settings,
                  "evosax_strategy": strategy}
        if algo in known:
            pg_run = run_pgjax(algo, settings, cfg)
        else:
            pg_run = {"status": "unavailable",
                      "reason": f"{algo!r} is not registered in pgjax yet"}
        pg = summarise(version, task, config, pg_run, cfg["num_generations"])
        rows.append(pg)
        print(f"{label} pgjax: {pg.get('status', 'ok')} gen/s {pg['generations_per_s']} "
              f"compile {pg['compile_s']} to 475 {pg['generations_to_475']}")
        if args.quick:
            peer_run: dict[str, Any] = {"status": "skipped", "reason": "--quick"}
        else:
            peer_run = run_peer(strategy, cfg)
        peer = summarise(f"evosax {peer_run.get('version', '0.3.2')}", task, config,
                         peer_run, cfg["num_generations"])
        rows.append(peer)
        print(f"{label} evosax: {peer.get('status', 'ok')} gen/s "
              f"{peer['generations_per_s']} compile {peer['compile_s']} to 475 "
              f"{peer['generations_to_475']}")
        add_ratios(pg, peer)
        if not args.quick and "status" not in peer_run:
            rows.append(adapter_row(strategy, task, config, cfg, version))
    write_rows(args.out, __file__, rows)
    plot(rows, Path(args.out) / "es_peers.png")


def adapter_row(strategy: str, task: str, config: dict[str, Any], cfg: dict[str, Any],
                version: str) -> dict[str, Any]:
    """evosax's strategy in pgjax's loop (the adapter): the same update, pgjax's rollout."""
    try:
        from pgjax.search.evosax import from_evosax

        spec = from_evosax(strategy, cfg["population_size"], std_init=cfg["std_init"],
                           learning_rate=cfg["learning_rate"])
        run = run_pgjax(spec, {}, cfg)
    except ImportError as err:
        run = {"status": "unavailable", "reason": str(err)}
    row = summarise(f"{version} + evosax {strategy} (adapter)", task, config, run,
                    cfg["num_generations"])
    print(f"{strategy} via the adapter: gen/s {row['generations_per_s']}")
    return row


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Median greedy return of the mean against generations, and generations per second."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_curve, ax_bar) = plt.subplots(1, 2, figsize=(12, 4.5))
    colours = {"OpenAI-ES": "C0", "ARS": "C1", "CMA-ES": "C2"}
    bars: dict[str, dict[str, float]] = {}
    last_below = 1  # the last generation where some curve is still below 475
    for row in rows:
        label = next(k for k in colours if f" {k} " in row["task"])
        system = ("adapter" if "adapter" in row["system"]
                  else row["system"].split()[0])
        if row.get("center_return_median"):
            style = {"pgjax": "-", "evosax": "--", "adapter": ":"}[system]
            curve = row["center_return_median"]
            below = np.flatnonzero(np.asarray(curve) < 475)
            last_below = max(last_below, int(below[-1]) + 1 if below.size else 1)
            ax_curve.plot(np.arange(1, len(curve) + 1), curve, style,
                          color=colours[label], label=f"{label} {system}")
        if row.get("generations_per_s"):
            bars.setdefault(label, {})[system] = row["generations_per_s"]
    ax_curve.axhline(475, color="grey", lw=0.8)
    ax_curve.set_xlim(1, max(2, last_below + 10))  # the rest of the run stays at 500
    ax_curve.set(xlabel="generation", ylabel="greedy return of the mean (median of seeds)",
                 title="CartPole-v1, MLP 4-16-2, population 64")
    ax_curve.legend(fontsize=8)
    systems = ["pgjax", "evosax", "adapter"]
    x = np.arange(len(bars))
    for i, system in enumerate(systems):
        vals = [bars[m].get(system, 0.0) for m in bars]
        ax_bar.bar(x + (i - 1) * 0.27, vals, 0.27, label=system)
    ax_bar.set_xticks(x, list(bars))
    ax_bar.set(ylabel="generations per second", title="speed (median over seeds)")
    ax_bar.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
