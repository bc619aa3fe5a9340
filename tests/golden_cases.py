"""Golden outputs: a fixed set of runs whose every user-visible output is recorded once and
compared to the bit afterwards (``tests/test_golden.py``), so that a restructuring of the
code can show that nothing a user sees has changed.

Each case returns ``{name: array}``: the metrics, the final learner state's leaves (by
path), the final evaluation's returns, the saved policies' actions on fixed observations
and, for runs with a folder, the bytes of its files (``metrics.jsonl``, ``metrics.csv``,
``config.json``, and ``summary.json`` without its timings).

Record them (on the commit whose outputs are the reference; overwrites ``tests/golden/``)::

    python tests/golden_cases.py record

Bits depend on the machine (XLA compiles for the host CPU) and on the JAX release, so the
recording notes both (``fingerprint.json``); elsewhere the test checks the outputs' names,
shapes and dtypes only.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "golden"
# A run folder of the reference commit, stopped after chunk 2 of 4 (the "resume" case).
OLD_FOLDER = GOLDEN / "ppo-stopped-after-chunk-2-of-4.tar.gz"
TIMING_KEYS = ("compile_s", "run_s", "env_steps_per_s", "elapsed_s", "eval_s", "hooks_s",
               "phases_s")

# Small budgets: every case compiles in seconds.
PPO = dict(num_envs=4, num_steps=32, total_steps=4 * 4 * 32, num_minibatches=2,
           num_epochs=2, eval_episodes=3)
CLI_SMALL = ["--steps", "2048", "--set", "num_envs=4", "num_steps=64", "num_minibatches=2",
             "num_epochs=1", "eval_episodes=3"]
# The default set runs only the resume of the old folder (a folder written by the recording
# commit must resume anywhere); the others are in the slow set: their bits are checked only
# on the recording machine, and 2.5 minutes of compiling would buy CI nothing more than the
# names and shapes.
DEFAULT_SET = ("resume",)


def fingerprint() -> dict[str, str]:
    """What the bits of a run depend on besides the code: the JAX release, the CPU and the
    XLA flags."""
    import jax
    import jaxlib

    cpu = ""
    flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and not cpu:
                cpu = line.split(":", 1)[1].strip()
            if line.startswith("flags") and not flags:
                flags = hashlib.sha256(line.split(":", 1)[1].encode()).hexdigest()[:16]
    except OSError:
        cpu = platform.processor()
    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "cpu": cpu,
            "cpu_flags": flags, "machine": platform.machine(),
            "xla_flags": os.environ.get("XLA_FLAGS", "")}


def _tree(prefix: str, tree: Any) -> dict[str, np.ndarray]:
    import jax

    out = {}
    for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
        arr = np.asarray(leaf)
        if arr.dtype == object or str(arr.dtype).startswith("key"):
            continue
        out[prefix + jax.tree_util.keystr(path)] = arr
    return out


def _observations(env: Any, params: Any, n: int = 6) -> np.ndarray:
    """``[n, *obs]`` observations of ``env``: first observations and a few random-action
    steps from fixed keys."""
    import jax

    obs = []
    for i in range(n):
        state, ts = env.reset(jax.random.key(100 + i), params)
        space = env.spec.action_space
        for j in range(i):
            action = space.sample(jax.random.key(200 + 10 * i + j))
            state, ts = env.step(jax.random.key(300 + 10 * i + j), state, action, params)
        obs.append(np.asarray(ts.obs))
    return np.stack(obs)


def _result(result: Any) -> dict[str, np.ndarray]:
    """A ``Result``'s metrics, final state, evaluation returns and greedy policies' actions."""
    out = {f"metrics/{k}": np.asarray(v) for k, v in result.metrics.items()}
    out.update(_tree("state", result.state))
    out["eval_returns"] = np.asarray(result.eval_returns)
    obs = _observations(result.trainer.env, result.trainer.env_params)
    for run in range(result.num_runs):
        out[f"policy/run-{run}"] = np.asarray(result.policy_for(run)(obs))
    return out


def _folder(path: Path) -> dict[str, np.ndarray]:
    """A run folder's files (``summary.json`` without timings) and its saved policies'
    greedy and sampled actions on fixed observations."""
    import jax

    import pgjax
    from pgjax.policies import load_policy

    out = {}
    for name in ("metrics.jsonl", "metrics.csv", "config.json"):
        out[f"file/{name}"] = np.frombuffer((path / name).read_bytes(), np.uint8)
    summary = json.loads((path / "summary.json").read_text())
    for key in TIMING_KEYS:
        summary.pop(key, None)
    out["file/summary.json"] = np.frombuffer(json.dumps(summary, sort_keys=True).encode(),
                                             np.uint8)
    config = json.loads((path / "config.json").read_text())
    env, params = pgjax.make(config["env"], **dict(config.get("env_options") or {}))
    obs = _observations(env, params)
    runs = sorted((path / "policy").iterdir())
    for folder in runs:
        run = int(folder.name.split("-")[1])
        greedy = load_policy(path, run=run)
        out[f"saved/{folder.name}/greedy"] = np.asarray(greedy(obs))
        sampled = load_policy(path, run=run, greedy=False)
        out[f"saved/{folder.name}/sampled"] = np.asarray(sampled(obs, jax.random.key(7)))
    return out


def _cli(tmp: Path, words: list[str]) -> dict[str, np.ndarray]:
    from pgjax.cli import main

    path = tmp / "run"
    if main(["train", *words, "--out", str(path), "--quiet"]) != 0:
        raise RuntimeError(f"pgjax train {' '.join(words)} failed")
    return _folder(path)


def cli_small(tmp: Path) -> dict[str, np.ndarray]:
    """``pgjax train`` (PPO on CartPole) with a small budget."""
    return _cli(tmp, CLI_SMALL)


def cli_default(tmp: Path) -> dict[str, np.ndarray]:
    """``pgjax train`` with its defaults (PPO on CartPole, 500,000 steps)."""
    return _cli(tmp, [])


def ppo_sweep(tmp: Path) -> dict[str, np.ndarray]:
    """PPO, 4 seeds x a 2-value learning-rate sweep, in a folder."""
    import pgjax

    path = tmp / "run"
    result = pgjax.train("CartPole-v1", "ppo", seed=3, num_seeds=4, out=path, num_chunks=2,
                         sweep={"learning_rate": [1e-3, 3e-4]}, **PPO)
    return {**_result(result), **_folder(path)}


def _api(env: str, algo: str, **settings: Any) -> Callable[[Path], dict[str, np.ndarray]]:
    def case(tmp: Path) -> dict[str, np.ndarray]:
        import pgjax

        return _result(pgjax.train(env, algo, **settings))

    case.__doc__ = f"{algo} on {env}, {settings}"
    return case


reinforce_baseline = _api("CartPole-v1", "reinforce_baseline", seed=1, num_envs=4,
                          total_steps=4 * 4 * 500, eval_episodes=3)
trpo = _api("CartPole-v1", "trpo", seed=2, num_envs=4, num_steps=64, total_steps=4 * 4 * 64,
            eval_episodes=3)
ars_v2t = _api("CartPole-v1", "ars_v2t", seed=0, num_generations=4, eval_episodes=3)
cmaes = _api("CartPole-v1", "cmaes", seed=0, num_generations=4, eval_episodes=3)
pendulum_ppo = _api("Pendulum-v1", "ppo", seed=0, num_seeds=2, num_envs=4, num_steps=64,
                    total_steps=4 * 4 * 64, num_minibatches=2, num_epochs=2, eval_episodes=2)


def stop_after_chunk_2(path: Path) -> None:
    """A PPO run in ``path`` stopped by Ctrl-C after chunk 2 of 4."""
    import pgjax
    from pgjax.runs import TrainingInterrupted

    def callback(p: Any) -> None:
        if p.phase == "train" and p.iteration == 2:
            os.kill(os.getpid(), signal.SIGINT)

    try:
        pgjax.train("CartPole-v1", "ppo", seed=5, num_seeds=2, out=path, num_chunks=4,
                    callback=callback, **PPO)
    except TrainingInterrupted:
        return
    raise RuntimeError("the run was not interrupted")


def resume(tmp: Path) -> dict[str, np.ndarray]:
    """A run stopped after chunk 2 of 4, resumed: the folder and the result. The folder is
    the reference commit's (``OLD_FOLDER``), so a folder written by it still resumes."""
    import pgjax

    path = tmp / "run"
    if OLD_FOLDER.is_file():
        with tarfile.open(OLD_FOLDER) as tar:
            tar.extractall(tmp, filter="data")
    else:
        stop_after_chunk_2(path)
    result = pgjax.train(resume=path)
    return {**_result(result), **_folder(path)}


def four_devices(tmp: Path) -> dict[str, np.ndarray]:
    """PPO, 4 seeds over 4 forced host devices (a subprocess)."""
    file = tmp / "out.npz"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    code = ("import sys, numpy as np; sys.path.insert(0, sys.argv[1]); import golden_cases "
            "as g; np.savez(sys.argv[2], **g.four_devices_here())")
    subprocess.run([sys.executable, "-c", code, str(HERE), str(file)], env=env, check=True,
                   timeout=600)
    with np.load(file) as data:
        return dict(data)


def four_devices_here() -> dict[str, np.ndarray]:
    import pgjax

    return _result(pgjax.train("CartPole-v1", "ppo", seed=0, num_seeds=4, devices=4, **PPO))


CASES: dict[str, Callable[[Path], dict[str, np.ndarray]]] = {
    "cli_small": cli_small, "cli_default": cli_default, "ppo_sweep": ppo_sweep,
    "reinforce_baseline": reinforce_baseline, "trpo": trpo, "ars_v2t": ars_v2t,
    "cmaes": cmaes, "pendulum_ppo": pendulum_ppo, "resume": resume,
    "four_devices": four_devices,
}


def run_case(name: str) -> dict[str, np.ndarray]:
    with tempfile.TemporaryDirectory(prefix=f"pgjax-golden-{name}-") as tmp:
        return CASES[name](Path(tmp))


def record(names: list[str]) -> None:
    """Write ``tests/golden/<case>.npz``, the old run folder and ``fingerprint.json``."""
    GOLDEN.mkdir(exist_ok=True)
    if "resume" in names:
        with tempfile.TemporaryDirectory() as tmp:
            stop_after_chunk_2(Path(tmp) / "run")
            with tarfile.open(OLD_FOLDER, "w:gz") as tar:
                tar.add(Path(tmp) / "run", arcname="run")
    for name in names:
        np.savez_compressed(GOLDEN / f"{name}.npz", **run_case(name))
        print(f"recorded {name}", flush=True)
    (GOLDEN / "fingerprint.json").write_text(json.dumps(fingerprint(), indent=2) + "\n")


if __name__ == "__main__":
    os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    if len(sys.argv) < 2 or sys.argv[1] != "record":
        sys.exit("usage: python tests/golden_cases.py record [CASE ...]")
    record(sys.argv[2:] or list(CASES))
    shutil.rmtree(HERE / "__pycache__", ignore_errors=True)
