"""The multi-device checks of tests/test_devices.py, run in a subprocess with four forced
host devices (XLA_FLAGS must be set before JAX starts, so not in the test process).

Usage: python tests/devices_check.py OUT.json WORKDIR [--full | --more]; writes one JSON
object of results. ``--full`` runs only the whole default runs (500k steps) on one and two
devices, ``--more`` the further layouts of ``more_checks``: both are the slow set's checks
(tests/test_devices.py).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
from pathlib import Path

os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                           " --xla_force_host_platform_device_count=4").strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402

import pgjax  # noqa: E402
from pgjax.runs import TrainingInterrupted  # noqa: E402

SMALL = dict(num_envs=4, num_steps=32, total_steps=8 * 4 * 32, eval_episodes=3)
# Where a vmap over all of a device's runs differed in the last bits between 4 runs on one
# device and 2 on each of 2 (XLA's CPU reductions depend on the number of rows): 1.5e-8 in
# the parameters after one update before runs were computed run_batch at a time.
WIDE = dict(num_envs=16, num_steps=128, total_steps=2 * 16 * 128, eval_episodes=2)


def leaves_equal(a: object, b: object) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(la, lb, strict=True))


def metrics_equal(a: pgjax.Result, b: pgjax.Result) -> list[str]:
    return [k for k in a.metrics
            if not np.array_equal(a.metrics[k], b.metrics[k], equal_nan=True)]


def max_param_gap(a: pgjax.Result, b: pgjax.Result) -> float:
    gaps = [float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
            for x, y in zip(jax.tree.leaves(a.state.params), jax.tree.leaves(b.state.params),
                            strict=True)]
    return max(gaps)


def error_of(fn: object) -> str:
    try:
        fn()  # type: ignore[operator]
    except ValueError as exc:
        return str(exc)
    return ""


def full_runs() -> dict[str, object]:
    """A whole default run (500k steps) with its 4 environments on one and on two devices."""
    full = pgjax.train("CartPole-v1", "ppo", eval_episodes=20)
    full_split = pgjax.train("CartPole-v1", "ppo", eval_episodes=20, devices=2,
                             env_devices=2)
    curve = lambda r: np.nanmean(r.metrics["episode_return"][-100:])  # noqa: E731
    return {"devices": len(jax.devices()),
            "envs_full_eval": [float(full.eval_returns.mean()),
                               float(full_split.eval_returns.mean())],
            "envs_full_final_train_return": [float(curve(full)), float(curve(full_split))]}


def stop_at_4(p: pgjax.Progress) -> None:
    """Interrupt a run (as Ctrl-C would) after its fourth iteration."""
    if p.phase == "train" and p.iteration == 4:
        os.kill(os.getpid(), signal.SIGINT)


def more_checks(work: Path) -> dict[str, object]:
    """The slow set's further layouts: 2 devices for the sweep, each run alone on one
    device and on four (and equal to the run made alone), a 2 x 2 runs-by-envs mesh, runs 4
    side by side, and a resume in other groups."""
    res: dict[str, object] = {"devices": len(jax.devices())}
    sweep = {"learning_rate": [3e-4, 1e-3]}
    wide = {n: pgjax.train("CartPole-v1", "ppo", num_seeds=4, sweep=sweep, devices=n, **WIDE)
            for n in (None, 2)}
    res["wide2_equal"] = leaves_equal(wide[None].state, wide[2].state) and not \
        metrics_equal(wide[None], wide[2])
    ones = {n: pgjax.train("CartPole-v1", "ppo", num_seeds=4, sweep=sweep, devices=n,
                           run_batch=1, **WIDE) for n in (None, 4)}
    res["wide_alone_equal"] = leaves_equal(ones[None].state, ones[4].state) and not \
        metrics_equal(ones[None], ones[4])
    # one run at a time: every run of a sweep on 4 devices is the run made alone
    alone = pgjax.train("CartPole-v1", "ppo", seed=3, learning_rate=3e-4, **WIDE)
    res["alone_equal"] = leaves_equal(jax.tree.map(lambda x: x[3], ones[4].state),
                                      alone.state) and all(
        np.array_equal(ones[4].metrics[k][3], alone.metrics[k], equal_nan=True)
        for k in alone.metrics)
    # a 2 x 2 mesh: runs over 2 devices, each run's environments over 2
    c = pgjax.train("CartPole-v1", "ppo", num_seeds=4, **SMALL)
    mesh = pgjax.train("CartPole-v1", "ppo", num_seeds=4, devices=4, env_devices=2, **SMALL)
    res["mesh_param_gap"] = max_param_gap(c, mesh)
    # four runs side by side: groups of 4 on one device = 4 per device on 2
    quad1 = pgjax.train("CartPole-v1", "ppo", num_seeds=8, run_batch=4, **WIDE)
    quad2 = pgjax.train("CartPole-v1", "ppo", num_seeds=8, run_batch="all", devices=2,
                        **WIDE)
    res["quads_equal"] = leaves_equal(quad1.state, quad2.state) and not metrics_equal(
        quad1, quad2)
    res["quads_recorded"] = [quad1.config["run_batch"], quad2.config["run_batch"]]
    # a run of all 8 runs side by side on one device cannot resume on 4 devices in its own
    # groups; given run_batch=2 it continues in others
    whole = pgjax.train("CartPole-v1", "ppo", num_seeds=8, devices=4, num_chunks=4, **SMALL)
    with contextlib.suppress(TrainingInterrupted):
        pgjax.train("CartPole-v1", "ppo", num_seeds=8, run_batch="all", out=work / "regroup",
                    num_chunks=4, callback=stop_at_4, **SMALL)
    res["err_regroup"] = error_of(lambda: pgjax.train(resume=work / "regroup", devices=4))
    regrouped = pgjax.train(resume=work / "regroup", devices=4, run_batch=2)
    res["regroup_recorded"] = json.loads((work / "regroup" / "config.json").read_text())[
        "run_batch"]
    # (against the whole run in groups of 2: the two groupings differ by reduction order)
    res["regroup_param_gap"] = max_param_gap(whole, regrouped)
    return res


def main() -> None:
    out, work = Path(sys.argv[1]), Path(sys.argv[2])
    if "--full" in sys.argv[3:]:
        out.write_text(json.dumps(full_runs()))
        return
    if "--more" in sys.argv[3:]:
        out.write_text(json.dumps(more_checks(work)))
        return
    res: dict[str, object] = {"devices": len(jax.devices())}
    # runs axis: a sweep of 2 configurations x 4 seeds on 4 devices (16 envs x 128 steps,
    # where a vmap over all of a device's runs once differed), bitwise the same 8 runs on
    # one device (2 devices: the slow set's more_checks)
    sweep = {"learning_rate": [3e-4, 1e-3]}
    wide = {n: pgjax.train("CartPole-v1", "ppo", num_seeds=4, sweep=sweep, devices=n, **WIDE)
            for n in (None, 4)}
    one, four = wide[None], wide[4]
    res["runs_state_equal"] = leaves_equal(one.state, four.state)
    res["runs_metrics_differ"] = metrics_equal(one, four)
    res["runs_eval_equal"] = bool(np.array_equal(one.eval_returns, four.eval_returns))
    res["runs_sharded"] = len(jax.tree.leaves(four.state)[0].sharding.device_set) \
        if hasattr(jax.tree.leaves(four.state)[0], "sharding") else 0
    res["run_batch_recorded"] = wide[None].config["run_batch"]
    # envs axis: one run's 4 environments over 2 devices
    base = pgjax.train("CartPole-v1", "ppo", **SMALL)
    split = pgjax.train("CartPole-v1", "ppo", devices=2, env_devices=2, **SMALL)
    res["envs_param_gap"] = max_param_gap(base, split)
    res["envs_return_gap"] = float(np.nanmax(np.abs(
        base.metrics["episode_return"] - split.metrics["episode_return"])))
    res["envs_eval"] = [float(base.eval_returns.mean()), float(split.eval_returns.mean())]
    # a checkpoint of a sharded run resumes on one device as on four
    whole = pgjax.train("CartPole-v1", "ppo", num_seeds=8, devices=4, out=work / "whole",
                        num_chunks=4, **SMALL)
    for name, devices in (("cut1", None), ("cut4", 4)):
        with contextlib.suppress(TrainingInterrupted):
            pgjax.train("CartPole-v1", "ppo", num_seeds=8, devices=4, out=work / name,
                        num_chunks=4, callback=stop_at_4, **SMALL)
        resumed = pgjax.train(resume=work / name, devices=devices)
        res[f"resume_{name}_equal"] = (
            leaves_equal(whole.state, resumed.state) and not metrics_equal(whole, resumed)
            and (work / name / "metrics.jsonl").read_bytes()
            == (work / "whole" / "metrics.jsonl").read_bytes())
    # bad input, before compiling
    res["err_too_many"] = error_of(lambda: pgjax.train("CartPole-v1", "ppo", devices=8,
                                                       **SMALL))
    res["err_envs"] = error_of(lambda: pgjax.train("CartPole-v1", "ppo", devices=4,
                                                   env_devices=4, num_envs=6, num_steps=32,
                                                   total_steps=1000))
    res["err_runs"] = error_of(lambda: pgjax.train("CartPole-v1", "ppo", num_seeds=3,
                                                   devices=4, **SMALL))
    res["err_divide"] = error_of(lambda: pgjax.train("CartPole-v1", "ppo", devices=4,
                                                     env_devices=3, **SMALL))
    res["err_run_batch"] = error_of(lambda: pgjax.train("CartPole-v1", "ppo", num_seeds=8,
                                                        devices=2, run_batch=3, **SMALL))
    out.write_text(json.dumps(res))


if __name__ == "__main__":
    main()
