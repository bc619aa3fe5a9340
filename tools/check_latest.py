"""Helpers of tools/check_latest.sh: what differs from the lock, and a smoke run.

``python tools/check_latest.py report`` lists the installed versions that differ from
``constraints.txt`` and the newest releases that pyproject's upper bounds hold back;
``python tools/check_latest.py smoke`` builds and steps a brax environment, trains PPO for a
few iterations and a search method for a few generations, saves a policy and loads it back.
Both run in the environment being checked (the fresh one check_latest.sh makes).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
import time
import tomllib
from importlib.metadata import PackageNotFoundError, distributions, version
from pathlib import Path
from typing import Any

from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]


def lock_pins(path: Path = ROOT / "constraints.txt") -> dict[str, list[tuple[str, str]]]:
    """The lock's pins: canonical name -> [(version, marker text or "")], several where
    the lock forks by platform or Python.

    Raises:
        ValueError: for a line that is neither a comment nor ``name==version[ ; marker]``.
    """
    pins: dict[str, list[tuple[str, str]]] = {}
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        match = re.fullmatch(r"([A-Za-z0-9_.\-]+)==([^\s;]+)\s*(?:;\s*(.*))?", line)
        if match is None:
            raise ValueError(f"{path.name}: {line!r} is not a pin (name==version[ ; marker])")
        name, pinned, marker = match.groups()
        pins.setdefault(canonicalize_name(name), []).append((pinned, marker or ""))
    return pins


def requirements() -> list[Any]:
    """Every requirement pyproject names (``packaging`` Requirements): the core dependencies
    and every extra's."""
    from packaging.requirements import Requirement

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    lines = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        lines += extra
    return [Requirement(line) for line in lines]


def _newest_release(name: str) -> str | None:
    """The newest release on the package index (``pip index versions``), or ``None``."""
    proc = subprocess.run([sys.executable, "-m", "pip", "index", "versions", name],
                          capture_output=True, text=True, timeout=120)
    match = re.search(rf"^{re.escape(name)} \(([^)]+)\)", proc.stdout, re.M | re.I)
    return match.group(1) if match else None


def report() -> int:
    """Print the packages whose installed version differs from the lock, and the direct
    dependencies whose newest release lies outside pyproject's range."""
    from packaging.version import Version

    pins = {name: {v for v, _ in found} for name, found in lock_pins().items()}
    installed = {canonicalize_name(d.metadata["Name"]): d.version for d in distributions()}
    differ = sorted((n, ",".join(sorted(pins[n])), v) for n, v in installed.items()
                    if n in pins and v not in pins[n])
    print(f"check_latest: {len(differ)} installed package(s) differ from constraints.txt:")
    for name, pinned, found in differ:
        print(f"  {name:28s} lock {pinned:14s} here {found}")
    missing = sorted(set(pins) - set(installed))
    if missing:
        print(f"  (pinned but not installed here, other extras or platforms: {len(missing)})")
    held = []
    ranges = {canonicalize_name(r.name): r.specifier for r in requirements()}
    for name, allowed in sorted(ranges.items()):
        newest = _newest_release(name)
        if newest is not None and Version(newest) not in allowed:
            held.append((name, newest, str(allowed)))
    print(f"check_latest: {len(held)} newer release(s) held back by pyproject's ranges:")
    for name, newest, allowed in held:
        print(f"  {name:28s} newest {newest:12s} allowed {allowed}")
    return 0


def smoke() -> int:
    """A few seconds of each path a new release tends to break; non-zero on a failure."""
    import jax
    import numpy as np

    import pgjax

    versions = {n: _version(n) for n in ("jax", "flax", "optax", "brax", "mujoco",
                                         "mujoco-mjx", "orbax-checkpoint", "gymnasium")}
    print("check_latest: smoke with " + ", ".join(f"{k} {v}" for k, v in versions.items()))
    steps = []

    def step(name: str, fn: object) -> None:
        start = time.perf_counter()
        try:
            detail = fn()  # type: ignore[operator]
        except Exception as exc:  # report every failure, then fail
            steps.append((name, False, f"{type(exc).__name__}: {str(exc)[:300]}"))
        else:
            steps.append((name, True, f"{detail} ({time.perf_counter() - start:.1f} s)"))
        print(f"  {'ok  ' if steps[-1][1] else 'FAIL'} {name}: {steps[-1][2]}", flush=True)

    def brax_env() -> str:
        env, params = pgjax.make("brax/inverted_pendulum", backend="generalized")
        reset, stepper = jax.jit(env.reset), jax.jit(env.step)
        state, ts = reset(jax.random.key(0), params)
        for i in range(3):
            state, ts = stepper(jax.random.key(i + 1), state, env.action_space.dummy(), params)
        assert np.isfinite(np.asarray(ts.obs)).all(), ts.obs
        return f"brax/inverted_pendulum stepped, obs {np.asarray(ts.obs).round(3).tolist()}"

    folder = Path(tempfile.mkdtemp(prefix="pgjax-check-latest-"))

    def ppo() -> str:
        result = pgjax.train("CartPole-v1", "ppo", num_envs=4, num_steps=32,
                             total_steps=4 * 32 * 4, eval_episodes=2, out=folder / "ppo")
        assert np.isfinite(result.eval_returns).all()
        return f"4 PPO iterations, greedy return {float(result.eval_returns.mean()):.1f}"

    def search() -> str:
        result = pgjax.train("CartPole-v1", "ars_v1", num_generations=3)
        assert np.isfinite(result.eval_returns).all()
        return f"3 ARS generations, return {float(result.eval_returns.mean()):.1f}"

    def policy() -> str:
        loaded = pgjax.load_policy(folder / "ppo")
        action = loaded(np.zeros(4, np.float32))
        return f"load_policy: action {np.asarray(action).tolist()} for a zero observation"

    for name, fn in (("brax", brax_env), ("ppo + run folder", ppo), ("search", search),
                     ("saved policy", policy)):
        step(name, fn)
    failed = [name for name, ok, _ in steps if not ok]
    print(json.dumps({"smoke": "failed" if failed else "passed", "failed": failed}))
    return 1 if failed else 0


def _version(name: str) -> str:
    try:
        return version(name)
    except PackageNotFoundError:
        return "missing"


if __name__ == "__main__":
    commands = {"report": report, "smoke": smoke}
    if len(sys.argv) != 2 or sys.argv[1] not in commands:
        sys.exit(f"usage: python tools/check_latest.py {{{'|'.join(commands)}}}")
    sys.exit(commands[sys.argv[1]]())
