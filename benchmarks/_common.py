"""Helpers shared by the benchmark scripts: arguments, timing and the JSON row format.

Every script takes ``--quick`` (a small smoke budget) and ``--out DIR`` and writes
``DIR/<script name>.json``: a list of rows, one per system and configuration, each with at
least ``system``, ``task``, ``config``, ``compile_s``, ``wall_s``, ``env_steps_per_s`` and
the result numbers it reports.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jax
import numpy as np

REQUIRED = ("system", "task", "config", "compile_s", "wall_s", "env_steps_per_s")
PEERS = Path(__file__).parent / "peers"


def parse_args(
    description: str, extra: Callable[[argparse.ArgumentParser], None] | None = None
) -> argparse.Namespace:
    """``--quick`` and ``--out DIR``, plus what ``extra`` adds to the parser."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--quick", action="store_true", help="small budget for smoke runs")
    parser.add_argument("--out", default="bench_out", help="output folder")
    if extra is not None:
        extra(parser)
    return parser.parse_args()


def compile_timed(fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
    """AOT-compile ``jax.jit(fn)`` for ``args``: ``(compiled, compile_s)``."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - t0


# JAX's own timings of every program it makes: tracing, lowering to MLIR, XLA's compile
COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
                  "/jax/core/compile/jaxpr_to_mlir_module_duration",
                  "/jax/core/compile/backend_compile_duration")


@contextlib.contextmanager
def compile_log() -> Iterator[list[tuple[str, str, float]]]:
    """Record every trace, lowering and XLA compile JAX does inside the block, by JAX's
    own monitoring events: a list of ``(event, function name, seconds)`` that fills as
    the block runs. Both systems of a comparison are measured this way, so a program
    compiled again (a changed input layout, a cache miss) counts wherever it happens."""
    from jax import monitoring

    log: list[tuple[str, str, float]] = []

    def listen(event: str, duration: float, **kwargs: Any) -> None:
        if event in COMPILE_EVENTS:
            log.append((event.rsplit("/", 1)[-1], str(kwargs.get("fun_name", "")), duration))

    monitoring.register_event_duration_secs_listener(listen)
    try:
        yield log
    finally:
        monitoring.unregister_event_duration_listener(listen)


def compile_seconds(log: list[tuple[str, str, float]]) -> dict[str, float]:
    """A :func:`compile_log`'s totals: seconds per event and ``total``, and ``programs``,
    the number of XLA compiles."""
    totals = {event.rsplit("/", 1)[-1]: 0.0 for event in COMPILE_EVENTS}
    for event, _, seconds in log:
        totals[event] += seconds
    totals["total"] = sum(totals.values())
    totals["programs"] = float(sum(e == "backend_compile_duration" for e, _, _ in log))
    return totals


def compile_and_run(fn: Callable[..., Any], *args: Any) -> tuple[Any, float, float]:
    """AOT-compile ``jax.jit(fn)`` for ``args``, then run it once.

    Returns:
        ``(output, compile_s, run_s)``.
    """
    compiled, compile_s = compile_timed(fn, *args)
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, compile_s, time.perf_counter() - t1


def write_rows(out_dir: str, script: str, rows: list[dict[str, Any]]) -> Path:
    """Check the required keys and write ``out_dir/<script>.json``."""
    for row in rows:
        missing = [k for k in REQUIRED if k not in row]
        if missing:
            raise ValueError(f"benchmark row lacks {missing}: {row}")
        row.setdefault("machine", f"{platform.machine()} {jax.devices()[0].platform}")
    path = Path(out_dir)
    path.mkdir(parents=True, exist_ok=True)
    target = path / f"{Path(script).stem}.json"
    target.write_text(json.dumps(rows, indent=2))
    print(f"wrote {target}")
    return target


def run_peer(script: str, python: Path, cfg: dict[str, Any], needs: tuple[Path, ...] = (),
             timeout: float = 7200) -> dict[str, Any]:
    """A peer's runner ``peers/<script>`` in the peer's environment (``python``), given
    ``cfg`` as JSON: the JSON row it prints last, or ``status: unavailable`` (``python``
    or one of the files ``needs`` missing) or ``failed`` with the reason."""
    for path in (python, *needs):
        if not path.exists():
            return {"status": "unavailable",
                    "reason": f"{path} missing; run benchmarks/peers/setup.sh"}
    proc = subprocess.run([str(python), str(PEERS / script), json.dumps(cfg)],
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        return {"status": "failed", "reason": proc.stderr[-2000:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def summarise_runs(runs: list[dict[str, Any]], system: str,
                   results: tuple[str, ...] = ("final_return", "final_train_return")
                   ) -> dict[str, Any]:
    """One row from the repeated runs of a system: the run with the median steps/s (its
    compile and wall times), every run's steps/s, and each of ``results`` averaged over
    the runs (seeds) with every run's value kept (``<name>_per_seed``). Runs that did not
    train (a peer unavailable, failed or skipped) give the first one's status and reason."""
    timed = sorted((r for r in runs if r.get("env_steps_per_s")),
                   key=lambda r: r["env_steps_per_s"])
    if not timed:
        return {"system": system, **runs[0], "compile_s": None, "wall_s": None,
                "env_steps_per_s": None, **dict.fromkeys(results)}
    row = {k: v for k, v in timed[len(timed) // 2].items() if k not in ("curve", "seed")}
    row["env_steps_per_s_runs"] = [r["env_steps_per_s"] for r in timed]
    row["repeats"] = len(timed)
    row["seeds"] = [r["seed"] for r in runs if r.get("env_steps_per_s")]
    for key in results:
        values = [r.get(key) for r in runs if r.get("env_steps_per_s")]
        row[f"{key}_per_seed"] = values
        known = [v for v in values if v is not None]
        row[key] = float(np.mean(known)) if known else None
    return row


def report_run(head: str, row: dict[str, Any]) -> None:
    """Print one run's line: its speed, compile time and returns, or why it did not run."""
    if not row.get("env_steps_per_s"):
        print(f"{head} {row.get('status')} ({row.get('reason', '')[-300:]})")
        return
    print(f"{head} {row['env_steps_per_s']:,.0f} steps/s, compile {row['compile_s']:.1f}s, "
          f"final return {row['final_return']}, last training return "
          f"{row.get('final_train_return')}", flush=True)


def time_compiled(fn: Callable[..., Any], *args: Any, repeats: int = 5
                  ) -> tuple[float, float]:
    """Compile ``jax.jit(fn)`` for ``args``, call it once to warm up (the timed calls reuse
    buffers), then time ``repeats`` calls.

    Returns:
        ``(compile_s, median wall seconds of a call)``.
    """
    compiled, compile_s = compile_timed(fn, *args)
    jax.block_until_ready(compiled(*args))
    walls = []
    for _ in range(repeats):
        t1 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        walls.append(time.perf_counter() - t1)
    return compile_s, float(np.median(walls))


def part_ceilings(trainer: Any, hparams: Any, seed: int, iterations: int
                  ) -> dict[str, tuple[float, float]]:
    """A stream learner's iteration in its two parts, each timed alone over
    ``iterations`` iterations in a scan (``time_compiled``): ``"rollout only"`` (policy and
    environment, no update) and ``"update only"`` (the learner's update on one fixed
    batch, with its GAE, epochs and minibatches).

    Returns:
        ``{part: (compile_s, wall_s)}``.
    """
    from pgjax.rollout import rollout_stream, training_env

    carry = jax.jit(trainer.init)(jax.random.key(seed), hparams)
    state = carry.learner_state
    wrapped = training_env(trainer.env)  # what the trainer rolls out
    params = trainer.env_params

    def act(k: Any, o: Any) -> Any:
        return trainer.learner.act(k, state, o)

    def rollouts(c: Any) -> Any:
        def body(rc: Any, k: Any) -> Any:
            rc, b = rollout_stream(k, wrapped, params, act, rc, trainer.num_steps)
            return rc, b.obs.sum() + b.log_prob.sum()
        return jax.lax.scan(body, c.rollout, jax.random.split(c.key, iterations))[1].sum()

    _, batch = jax.jit(lambda c: rollout_stream(c.key, wrapped, params, act, c.rollout,
                                                trainer.num_steps))(carry)

    def updates(c: Any, b: Any) -> Any:
        def body(s: Any, k: Any) -> Any:
            s, m = trainer.learner.update(s, b, k, hparams)
            return s, m["value_loss"]
        return jax.lax.scan(body, c.learner_state,
                            jax.random.split(c.key, iterations))[1].sum()

    return {"rollout only": time_compiled(rollouts, carry),
            "update only": time_compiled(updates, carry, batch)}


def train_row(result: Any, system: str, seed: int) -> dict[str, Any]:
    """A ``pgjax.train`` run's row: its timing, the greedy evaluation (``final_return``),
    the mean return of the training episodes of the last iteration that ended some
    (``final_train_return``) and ``curve`` (``[env steps, training return or None]`` per
    iteration)."""
    returns = np.asarray(result.metrics["episode_return"], np.float64)
    steps = np.asarray(result.metrics["env_steps"], np.float64)
    ended = np.asarray(result.metrics["num_episodes"]) > 0
    train = returns[ended]
    return {"system": system,
            "compile_s": result.timing["compile_s"], "wall_s": result.timing["run_s"],
            "env_steps_per_s": result.timing["env_steps_per_s"],
            "env_steps": result.timing["env_steps"], "seed": seed,
            "final_return": float(np.mean(result.eval_returns)),
            "final_train_return": float(train[-1]) if train.size else None,
            "curve": [[int(s), float(r) if e else None]
                      for s, r, e in zip(steps, returns, ended, strict=True)]}


def set_speed_ratios(ours: dict[str, Any], peer: dict[str, Any],
                     our_runs: list[dict[str, Any]], peer_runs: list[dict[str, Any]],
                     key: str = "speed_ratio_pgjax_to_purejaxrl") -> None:
    """Put on both summarised rows the ratio ours / peer of the median steps/s (``key``)
    and of each interleaved pair (``speed_ratio_per_pair``); ``None`` where either did
    not train."""
    ratio = per_pair = None
    if ours["env_steps_per_s"] and peer["env_steps_per_s"]:
        ratio = ours["env_steps_per_s"] / peer["env_steps_per_s"]
        per_pair = [a["env_steps_per_s"] / b["env_steps_per_s"]
                    for a, b in zip(our_runs, peer_runs, strict=True)
                    if b.get("env_steps_per_s")]
    for row in (ours, peer):
        row[key] = ratio
        row["speed_ratio_per_pair"] = per_pair


def seeds_curve(runs: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray] | None:
    """``(env steps[N], return[seeds, N])`` of the runs' ``curve`` rows (``None`` as NaN,
    cut to the shortest), for ``plot_curves``; ``None`` if no run has a curve."""
    pts = [r["curve"] for r in runs if r.get("curve")]
    if not pts:
        return None
    n = min(len(p) for p in pts)
    x = np.asarray([p[0] for p in pts[0][:n]], np.float64)
    y = np.asarray([[np.nan if v is None else v for _, v in p[:n]] for p in pts], np.float64)
    return x, y


def report_rows(rows: list[dict[str, Any]], ratio_on: str) -> None:
    """Print each row's speed and returns; rows whose system names ``ratio_on`` also get
    their ``speed_ratio_pgjax_to_purejaxrl``."""
    for row in rows:
        ratio = row.get("speed_ratio_pgjax_to_purejaxrl")
        shown = (f", pgjax/PureJaxRL {ratio:.2f}x" if ratio and ratio_on in row["system"]
                 else "")
        print(f"{row['task']} | {row['system']}: {row['env_steps_per_s']} steps/s, final "
              f"return {row['final_return']}, last training return "
              f"{row['final_train_return']}{shown}")
