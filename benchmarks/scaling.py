"""Steps per second of PPO over 1, 2 and 4 devices along each mesh axis.

``runs``: four seeds split over the devices (``pgjax.train(num_seeds=4, devices=n)``),
each device computing its runs one at a time (``run_batch=1``, the default for 4 runs on a
machine of 4 devices) or all at once (``run_batch="all"``: one vmap);
``envs``: one run whose environments are split over the devices (``devices=n,
env_devices=n``). Tasks: CartPole-v1 and brax/inverted_pendulum. Each configuration runs in
its own process with ``--xla_force_host_platform_device_count=4`` (the device count is fixed
when JAX starts), and the single-device row of each axis runs under the same flag.

On a CPU the forced devices share the machine's cores (two here), so more devices do not
add compute: the rows measure the cost of the partitioning and its collectives, not a
speed-up. On a machine with several GPUs the same command measures real scaling::

    python benchmarks/scaling.py --out benchmarks/results --devices 1 2 4 8

(with ``--forced 0`` to use the real devices instead of forced host ones).

Rows: ``system``, ``task``, ``config`` (axis and devices), ``compile_s``, ``wall_s``,
``env_steps_per_s`` (all runs' steps over the run's seconds, compile excluded),
``final_train_return`` (mean training return of the last 10 iterations), ``run_batch``,
``params_sha256`` (of the final parameters' bytes) and ``bitwise_as_one_device`` (whether
they equal the one-device row's of the same axis, task and ``run_batch``), ``ratio``
(against one device on the same axis, task and ``run_batch``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parse_args, write_rows  # noqa: E402

TASKS = {
    "CartPole-v1": {"runs": dict(num_envs=16, num_steps=128),
                    "envs": dict(num_envs=64, num_steps=128)},
    "brax/inverted_pendulum": {"runs": dict(num_envs=16, num_steps=40, num_minibatches=4),
                               "envs": dict(num_envs=64, num_steps=40, num_minibatches=4)},
}


def one(task: str, axis: str, devices: int, steps: int, forced: int,
        run_batch: int | str = 1) -> dict[str, Any]:
    """One configuration in a fresh process; returns its row."""
    settings = dict(TASKS[task][axis], total_steps=steps, eval_episodes=0)
    call: dict[str, int | str] = dict(num_seeds=4 if axis == "runs" else 1, devices=devices,
                                      env_devices=devices if axis == "envs" else 1)
    if axis == "runs":
        call["run_batch"] = run_batch
    code = (
        "import hashlib, json, sys, jax, numpy as np, pgjax\n"
        f"r = pgjax.train({task!r}, 'ppo', **{call!r}, **{settings!r})\n"
        "ret = np.atleast_2d(r.metrics['episode_return'])[:, -10:]\n"
        "sha = hashlib.sha256(b''.join(np.asarray(x).tobytes()\n"
        "                              for x in jax.tree.leaves(r.state.params)))\n"
        "print(json.dumps({**r.timing, 'final': float(np.nanmean(ret)),\n"
        "                  'sha': sha.hexdigest(), 'run_batch': r.config['run_batch']}))\n"
    )
    env = dict(os.environ)
    if forced:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                            f" --xla_force_host_platform_device_count={forced}").strip()
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=1800, check=True)
    timing = json.loads(done.stdout.strip().splitlines()[-1])
    label = f", run_batch={run_batch}" if axis == "runs" else ""
    return {"system": "pgjax", "task": task,
            "config": f"{axis} axis, {devices} device(s){label}", "axis": axis,
            "devices": devices, "forced_host_devices": forced,
            "run_batch": run_batch if axis == "runs" else None,
            "run_batch_resolved": timing["run_batch"], "params_sha256": timing["sha"],
            "compile_s": timing["compile_s"], "wall_s": timing["run_s"],
            "env_steps": timing["env_steps"], "env_steps_per_s": timing["env_steps_per_s"],
            "final_train_return": timing["final"]}


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 3.6))
    tasks = sorted({r["task"] for r in rows})
    for i, task in enumerate(tasks):
        ax = fig.add_subplot(1, len(tasks), i + 1)
        for axis in ("runs", "envs"):
            mine = sorted((r for r in rows if r["task"] == task and r["axis"] == axis),
                          key=lambda r: r["devices"])
            if axis == "runs":
                mine = [r for r in mine if r["run_batch"] == 1]
                other = sorted((r for r in rows if r["task"] == task and r["axis"] == axis
                                and r["run_batch"] == "all"), key=lambda r: r["devices"])
                ax.plot([r["devices"] for r in other],
                        [r["env_steps_per_s"] for r in other], "s--",
                        label="runs axis, run_batch=all")
            ax.plot([r["devices"] for r in mine], [r["env_steps_per_s"] for r in mine],
                    "o-", label=f"{axis} axis" + (", run_batch=1" if axis == "runs" else ""))
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("devices")
        ax.set_ylabel("env steps / s")
        ax.set_xscale("log", base=2)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("PPO over forced host devices (they share the CPU's cores)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    def extra(p: argparse.ArgumentParser) -> None:
        p.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4])
        p.add_argument("--forced", type=int, default=4,
                       help="forced host devices (0: the real devices)")

    args = parse_args(__doc__.split("\n")[0], extra)
    tasks = ["CartPole-v1"] if args.quick else list(TASKS)
    devices = [1, 2] if args.quick else args.devices
    rows = []
    for task in tasks:
        steps = (4096 if args.quick else 200_000) if task == "CartPole-v1" else 51_200
        forced = max(args.forced, max(devices)) if args.forced else 0
        runs_batches: tuple[int | str, ...] = (1,) if args.quick else (1, "all")
        # the smoke run: the runs axis only (the envs axis is the same script path with
        # another flag; tests/test_devices.py checks the envs axis itself)
        axes = (("runs", runs_batches),) if args.quick else (("runs", runs_batches),
                                                             ("envs", (1,)))
        for axis, batches in axes:
            for run_batch in batches:
                for n in devices:
                    row = one(task, axis, n, steps, forced, run_batch)
                    rows.append(row)
                    print(f"{task:24s} {row['config']:36s} {row['env_steps_per_s']:12,.0f} "
                          f"steps/s (compile {row['compile_s']:.1f} s)", flush=True)
    for row in rows:
        base = next(r for r in rows if r["task"] == row["task"] and r["axis"] == row["axis"]
                    and r["run_batch"] == row["run_batch"] and r["devices"] == min(devices))
        row["ratio"] = row["env_steps_per_s"] / base["env_steps_per_s"]
        row["bitwise_as_one_device"] = row["params_sha256"] == base["params_sha256"]
    path = write_rows(args.out, __file__, rows)
    plot(rows, path.with_suffix(".png"))
    print(f"wrote {path.with_suffix('.png')}")


if __name__ == "__main__":
    main()
