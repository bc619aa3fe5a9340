"""Run folders that survive: exact resume, Ctrl-C, cut-off checkpoints, non-finite stops,
metric files appended per chunk, saved policies and ``pgjax eval``."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pytest
from run_procs import signal_after_first_chunk

import pgjax
from pgjax.cli import main
from pgjax.planner import plan, resumed_spec, run
from pgjax.policies import evaluate_in_gymnasium, evaluate_policy, load_policy
from pgjax.runs import (
    TrainingInterrupted,
    append_text,
    checkpoint_steps,
    load_checkpoint,
)
from pgjax.trainer import NonFiniteError

# its module-scoped fixtures are made once: every test here on one xdist worker
pytestmark = pytest.mark.xdist_group("runs")

# Four iterations in four chunks: small enough to compile in seconds.
RUNS = {
    "ppo": dict(num_envs=4, num_steps=32, total_steps=4 * 4 * 32, num_minibatches=2,
                num_epochs=2, eval_episodes=3),
    "reinforce": dict(num_envs=4, num_steps=64, total_steps=4 * 4 * 64, eval_episodes=3),
}


def _interrupt_after(chunk: int) -> Any:
    """A progress callback that sends this process SIGINT after chunk ``chunk``."""

    def callback(p: pgjax.Progress) -> None:
        if p.phase == "train" and p.iteration == chunk:
            os.kill(os.getpid(), signal.SIGINT)

    return callback


def _same_tree(a: Any, b: Any) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.asarray(x).dtype == np.asarray(y).dtype and np.array_equal(x, y, equal_nan=True)
        for x, y in zip(la, lb, strict=True))


@pytest.fixture(scope="module")
def whole_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[pgjax.Result, Path]]:
    """Each algorithm's run of four chunks, uninterrupted, with its folder."""
    out = {}
    for algo, settings in RUNS.items():
        path = tmp_path_factory.mktemp(f"whole-{algo}") / "run"
        out[algo] = (pgjax.train("CartPole-v1", algo, out=path, num_chunks=4, **settings),
                     path)
    return out


@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(),
                    reason="signal handlers are installed from the main thread only")
@pytest.mark.parametrize("algo", sorted(RUNS))
def test_stopped_after_chunk_2_of_4_and_resumed_equals_the_whole_run_bitwise(
        algo: str, whole_runs: dict[str, tuple[pgjax.Result, Path]], tmp_path: Path) -> None:
    whole, whole_dir = whole_runs[algo]
    path = tmp_path / "run"
    with pytest.raises(TrainingInterrupted) as stop:
        pgjax.train("CartPole-v1", algo, out=path, num_chunks=4,
                    callback=_interrupt_after(2), **RUNS[algo])
    assert stop.value.iteration == 2
    summary = json.loads((path / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["iterations_done"] == 2
    rows = [json.loads(line) for line in (path / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]  # complete up to the stop
    assert checkpoint_steps(path / "checkpoints")[-1] == 2
    resumed = pgjax.train(resume=path)
    for name in ("metrics.jsonl", "metrics.csv"):
        assert (path / name).read_bytes() == (whole_dir / name).read_bytes(), name
    assert set(resumed.metrics) == set(whole.metrics)
    for name, values in whole.metrics.items():
        assert np.array_equal(values, resumed.metrics[name], equal_nan=True), name
    assert _same_tree(whole.state, resumed.state)
    assert np.array_equal(whole.eval_returns, resumed.eval_returns)
    assert json.loads((path / "summary.json").read_text())["status"] == "complete"


@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(),
                    reason="signal handlers are installed from the main thread only")
def test_a_run_folder_from_before_run_batch_resumes_as_it_ran(tmp_path: Path) -> None:
    # Folders written before run_batch have no such key: their runs were one vmap over all
    # runs, and a resume (API or CLI) continues so, bitwise.
    from pgjax.cli import main

    whole = tmp_path / "whole"
    pgjax.train("CartPole-v1", "ppo", num_seeds=2, out=whole, num_chunks=4, run_batch="all",
                **RUNS["ppo"])
    for how in ("api", "cli"):
        path = tmp_path / how
        with pytest.raises(TrainingInterrupted):
            pgjax.train("CartPole-v1", "ppo", num_seeds=2, out=path, num_chunks=4,
                        run_batch="all", callback=_interrupt_after(2), **RUNS["ppo"])
        config = json.loads((path / "config.json").read_text())
        assert config.pop("run_batch") == 2
        (path / "config.json").write_text(json.dumps(config))
        if how == "api":
            pgjax.train(resume=path)
        else:
            assert main(["train", "--resume", str(path), "--quiet"]) == 0
        assert (path / "metrics.jsonl").read_bytes() == (whole / "metrics.jsonl").read_bytes()
        # the resume records the groups it used
        assert json.loads((path / "config.json").read_text())["run_batch"] == 2


def test_a_checkpoint_cut_off_mid_write_leaves_the_previous_one_loadable(
        whole_runs: dict[str, tuple[pgjax.Result, Path]], tmp_path: Path) -> None:
    whole, whole_dir = whole_runs["ppo"]
    path = tmp_path / "run"
    shutil.copytree(whole_dir, path)
    folder = path / "checkpoints"
    steps = checkpoint_steps(folder)
    assert steps[-1] == 4 and len(steps) == 3  # keep_checkpoints=3
    # What a writer killed mid-way leaves: orbax's temporary folder, half written, and a
    # step folder whose arrays were never finished.
    shutil.copytree(folder / "4", folder / "8.orbax-checkpoint-tmp-1234567")
    (folder / "8.orbax-checkpoint-tmp-1234567" / "_CHECKPOINT_METADATA").unlink()
    shutil.copytree(folder / "4", folder / "6")
    shutil.rmtree(folder / "6" / "arrays")
    (folder / "6" / "arrays").mkdir()
    (folder / "6" / "arrays" / "garbage").write_bytes(b"\0" * 10)
    trainer, hparams = pgjax.make_trainer("CartPole-v1", "ppo", **RUNS["ppo"])
    abstract = jax.eval_shape(trainer.init, jax.random.key(0), hparams)
    carry, metrics, meta, step = load_checkpoint(folder, abstract)
    assert step == 4 and meta["iteration"] == 4  # 6 is damaged, 8 never finished
    assert _same_tree(carry.learner_state, whole.state)
    assert np.array_equal(metrics["episode_return"], whole.metrics["episode_return"],
                          equal_nan=True)


def test_a_diverging_run_stops_with_a_report_and_its_last_good_checkpoint_loads(
        tmp_path: Path) -> None:
    path = tmp_path / "run"
    settings = dict(num_envs=4, num_steps=16, total_steps=4 * 4 * 16, learning_rate=1e30,
                    optimizer="sgd", eval_episodes=0)
    with pytest.raises(NonFiniteError) as err:
        pgjax.train("CartPole-v1", "a2c", out=path, num_chunks=4, checkpoint_every=1,
                    **settings)
    report = err.value.report
    message = str(err.value)
    assert report.iteration >= 2 and f"at iteration {report.iteration}" in message
    assert report.metric in message and "last good checkpoint" in message
    summary = json.loads((path / "summary.json").read_text())
    assert summary["status"] == "diverged" and summary["iteration"] == report.iteration
    assert summary["metric"] == report.metric
    assert err.value.checkpoint == summary["last_good_checkpoint"]
    good = Path(summary["last_good_checkpoint"])
    assert int(good.name) == report.iteration - 1
    trainer, hparams = pgjax.make_trainer("CartPole-v1", "a2c", **settings)
    abstract = jax.eval_shape(trainer.init, jax.random.key(0), hparams)
    carry, _, _, step = load_checkpoint(good.parent, abstract, int(good.name))
    assert step == report.iteration - 1
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(carry.learner_state)
               if np.issubdtype(np.asarray(x).dtype, np.floating))
    rows = [json.loads(line) for line in (path / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["iteration"] == report.iteration  # the rows up to the divergence
    # training on regardless is a choice
    pgjax.train("CartPole-v1", "a2c", stop_on_nonfinite=False, **settings)


def test_metric_files_grow_chunk_by_chunk(tmp_path: Path) -> None:
    path = tmp_path / "run"
    sizes: list[int] = []

    def look(p: pgjax.Progress) -> None:  # called before the chunk's rows are appended
        if p.phase == "train":
            sizes.append(len((path / "metrics.jsonl").read_text().splitlines())
                         if (path / "metrics.jsonl").exists() else 0)

    pgjax.train("CartPole-v1", "reinforce", out=path, num_chunks=4, callback=look,
                **RUNS["reinforce"])
    assert sizes == [0, 1, 2, 3]
    progress = [json.loads(line) for line in (path / "progress.jsonl").read_text().splitlines()]
    assert [p["iteration"] for p in progress] == [1, 2, 3, 4]
    assert all(p["elapsed_s"] > 0 and p["steps_per_s"] > 0 for p in progress)


def test_an_append_that_fails_leaves_the_file_as_it_was(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    file = tmp_path / "metrics.jsonl"
    append_text(file, '{"a": 1}\n')
    real_fsync = os.fsync

    def full_disk(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(OSError, match="could not write .*metrics.jsonl.*No space left"):
        append_text(file, '{"a": 2}\n' * 1000)
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert file.read_text() == '{"a": 1}\n'


def test_overwrite_moves_the_old_run_aside_before_writing(tmp_path: Path) -> None:
    path = tmp_path / "run"
    pgjax.train("CartPole-v1", "reinforce", out=path, **RUNS["reinforce"])
    first = (path / "metrics.jsonl").read_bytes()
    with pytest.raises(ValueError, match="already holds a run"):
        pgjax.train("CartPole-v1", "reinforce", out=path, **RUNS["reinforce"])
    assert (path / "metrics.jsonl").read_bytes() == first
    with pytest.raises(TrainingInterrupted):
        pgjax.train("CartPole-v1", "reinforce", out=path, overwrite=True, num_chunks=4,
                    seed=1, callback=_interrupt_after(1), **RUNS["reinforce"])
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("run.replaced-")]
    assert len(aside) == 1 and (aside[0] / "metrics.jsonl").read_bytes() == first
    assert json.loads((path / "config.json").read_text())["seed"] == 1  # nothing mixed
    assert not (path / "policy").exists()
    lines: list[str] = []
    run(plan(resumed_spec(path, {})), notify=lines.append)  # completes after a resume: the
    assert len(lines) == 1 and str(aside[0]) in lines[0]  # old run is left, and said where
    assert (aside[0] / "metrics.jsonl").read_bytes() == first
    pgjax.train("CartPole-v1", "reinforce", out=path, overwrite=True, **RUNS["reinforce"])
    # a run that completes in the process that moved the old one removes it
    assert [p for p in tmp_path.iterdir() if p.name.startswith("run.replaced-")] == aside


def test_resume_refuses_what_is_not_its_run(whole_runs: dict[str, tuple[pgjax.Result, Path]],
                                            tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    _, run = whole_runs["ppo"]
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    (tmp_path / "empty").mkdir()
    cases = [
        (["train", "--resume", str(tmp_path / "missing")], "no such folder"),
        (["train", "--resume", str(tmp_path / "empty")], "not a run folder: it has no config"),
        (["train", "--resume", str(run), "--algo", "reinforce"],
         "is a run of ppo on CartPole-v1, not of 'reinforce'"),
        (["train", "--resume", str(run), "--env", "Acrobot-v1"],
         "is a run of ppo on CartPole-v1, not on 'Acrobot-v1'"),
        (["train", "--resume", str(run), "--seeds", "3"], "with num_seeds=1, not 3"),
        (["train", "--resume", str(run), "--set", "learning_rate=0.1"],
         "--set cannot be given with it"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        assert message in capsys.readouterr().err, argv
    with pytest.raises(ValueError, match="not of 'a2c'"):
        pgjax.train(algo="a2c", resume=run)
    with pytest.raises(ValueError, match="with learning_rate=.*not 0.5"):
        pgjax.train(resume=run, learning_rate=0.5)
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before


def test_eval_of_a_folder_without_a_policy_is_a_clear_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "config.json").write_text("{}")
    assert main(["eval", str(tmp_path)]) == 2
    assert "holds no saved policy" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]


@pytest.fixture(scope="module")
def solved_cartpole(tmp_path_factory: pytest.TempPathFactory) -> tuple[pgjax.Result, Path]:
    """A CartPole PPO run whose greedy policy reaches 500 (the defaults: 500k steps, about
    5 s of training here)."""
    path = tmp_path_factory.mktemp("solved") / "run"
    result = pgjax.train("CartPole-v1", "ppo", out=path, eval_episodes=10)
    return result, path


def test_a_loaded_policy_reproduces_the_reported_greedy_return(
        solved_cartpole: tuple[pgjax.Result, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    result, path = solved_cartpole
    reported = json.loads((path / "summary.json").read_text())["eval_mean_return"]
    assert reported == pytest.approx(float(np.mean(result.eval_returns)))
    policy = load_policy(path)
    env, params = pgjax.make("CartPole-v1")
    # the same episodes as the learner's own evaluation with the same seed
    mine = evaluate_policy(policy, env, params, num_episodes=10, seed=7)
    np.testing.assert_array_equal(mine, result.evaluate(10, seed=7))
    # the policy alone, in pgjax's and in gymnasium's CartPole-v1
    assert reported == 500.0
    gym_returns = evaluate_in_gymnasium(policy, "CartPole-v1", num_episodes=10)
    assert np.mean(gym_returns) == reported
    # numpy and JAX, one observation and a batch; greedy and sampled
    obs = np.asarray([[0.01, 0.0, 0.02, 0.0], [0.0, 0.0, -0.05, -0.5]], np.float32)
    batch = policy(obs)
    assert isinstance(batch, np.ndarray) and batch.shape == (2,)
    assert policy(obs[1]) == batch[1] and isinstance(policy(jax.numpy.asarray(obs)), jax.Array)
    np.testing.assert_array_equal(batch, result.policy(obs))
    sampled = load_policy(path, greedy=False)
    with pytest.raises(ValueError, match="needs key="):
        sampled(obs)
    draws = np.stack([sampled(obs, jax.random.key(i)) for i in range(40)])
    assert set(np.unique(draws)) <= {0, 1} and draws.shape == (40, 2)
    # the command line, in both environments
    assert main(["eval", str(path), "--episodes", "5", "--gymnasium", "CartPole-v1",
                 "--out", str(path / "gym.json")]) == 0
    stats = json.loads((path / "gym.json").read_text())
    assert stats["episodes"] == 5 and stats["min"] <= stats["mean"] <= stats["max"]
    assert stats["mean"] == pytest.approx(float(np.mean(gym_returns)))
    assert main(["eval", str(path), "--episodes", "10", "--seed", "7"]) == 0
    assert "return" in capsys.readouterr().out
    assert json.loads((path / "eval.json").read_text())["returns"] == mine.tolist()


def test_a_saved_policy_needs_no_training_code(solved_cartpole: tuple[pgjax.Result, Path]
                                               ) -> None:
    _, path = solved_cartpole
    script = ("import sys, numpy as np\n"
              "sys.modules['pgjax'] = None  # no pgjax at all\n"
              "from jax import export\n"
              "f = export.deserialize(bytearray(open(sys.argv[1], 'rb').read()))\n"
              "print(np.asarray(f.call(np.zeros((3, 4), np.float32))).tolist())\n")
    done = subprocess.run([sys.executable, "-c", script,
                           str(path / "policy" / "run-0" / "greedy.jaxexport")],
                          capture_output=True, text=True, timeout=600, check=True)
    assert json.loads(done.stdout.strip()) == load_policy(path)(np.zeros((3, 4))).tolist()
    info = json.loads((path / "policy" / "run-0" / "policy.json").read_text())
    assert info["action_space"] == {"type": "Discrete", "n": 2}
    assert info["observation_space"]["shape"] == [4] and info["env"] == "CartPole-v1"
    assert info["settings"]["hidden_sizes"] == [64, 64]


def _pgjax(*args: str) -> list[str]:
    return [sys.executable, "-m", "pgjax.cli", *args]


def test_sigint_to_a_real_pgjax_train_then_resume_equals_the_whole_run(tmp_path: Path
                                                                       ) -> None:
    # 24 iterations of PPO on 16 x 128 steps, one per chunk: a few seconds of training
    flags = ["--algo", "ppo", "--steps", str(24 * 16 * 128), "--quiet", "--set",
             "num_envs=16", "num_steps=128", "eval_episodes=3", "--checkpoint-every", "100"]
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    subprocess.run(_pgjax("train", *flags, "--out", str(whole)), env=env, check=True,
                   capture_output=True, timeout=1200)
    proc = subprocess.Popen(_pgjax("train", *flags, "--out", str(cut)), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err = signal_after_first_chunk(proc, cut, signal.SIGINT)
    assert proc.returncode == 130, err
    assert "--resume" in err
    summary = json.loads((cut / "summary.json").read_text())
    done = summary["iterations_done"]
    assert summary["status"] == "interrupted" and 1 <= done < 24
    rows = (cut / "metrics.jsonl").read_text().splitlines()
    assert len(rows) == done and json.loads(rows[-1])["iteration"] == done
    assert checkpoint_steps(cut / "checkpoints")[-1] == done
    subprocess.run(_pgjax("train", "--resume", str(cut), "--quiet"), env=env, check=True,
                   capture_output=True, timeout=1200)
    assert (cut / "metrics.jsonl").read_bytes() == (whole / "metrics.jsonl").read_bytes()
    for name in ("eval_mean_return", "iterations"):
        assert json.loads((cut / "summary.json").read_text())[name] == \
            json.loads((whole / "summary.json").read_text())[name]
    a, b = load_policy(whole).params(), load_policy(cut).params()
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_train_with_tensorboard_and_wandb_then_plot(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    run = tmp_path / "run"
    assert main(["train", "--env", "ShortCorridor-v0", "--algo", "reinforce", "--seeds", "2",
                 "--steps", "4e3", "--set", "num_envs=4", "num_steps=100", "policy=linear",
                 "eval_episodes=2", "--quiet", "--tensorboard", "--wandb", "--out",
                 str(run)]) == 0
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    names = [k for k in rows[0] if k != "run"]
    for r in range(2):
        acc = EventAccumulator(str(run / "tensorboard" / f"run-{r}"),
                               size_guidance={"scalars": 0})
        acc.Reload()
        mine = [row for row in rows if row["run"] == r]
        for name in names:  # every metric at every logged step (its env_steps)
            want = {int(round(row["env_steps"])): row[name] for row in mine
                    if row[name] is not None}
            got = {e.step: e.value for e in acc.Scalars(name)} if want else {}
            assert sorted(got) == sorted(want), name
            np.testing.assert_allclose([got[s] for s in sorted(want)],
                                       [want[s] for s in sorted(want)], rtol=1e-6)
    assert len(list(run.glob("wandb/offline-run-*/run-*.wandb"))) == 2  # one per seed
    assert main(["plot", str(run), "--out", str(tmp_path / "curves.png")]) == 0
    assert (tmp_path / "curves.png").stat().st_size > 1000


def test_a_device_request_that_cannot_be_met_writes_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["train", "--devices", "64", "--out", str(out), "--quiet"]) == 2
    assert "devices=64 is not allowed: this machine has" in capsys.readouterr().err
    assert main(["train", "--devices", "two", "--out", str(out), "--quiet"]) == 2
    assert "--devices='two' is not allowed" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize(("algo", "settings", "normalises"), [
    ("cem", {}, False),  # its state holds (mean, var[D]): no observation statistics
    ("ars_v2", {}, True),
    ("ppo", {"normalize_observations": True}, True),
    ("ppo", {}, False),
])
def test_a_saved_policy_records_the_statistics_its_learner_declares(
        tmp_path: Path, algo: str, settings: dict[str, Any], normalises: bool) -> None:
    from pgjax.policies import save_policy

    trainer, hparams = pgjax.make_trainer("CartPole-v1", algo, **settings)
    learner = trainer.learner
    state = jax.jit(learner.init)(jax.random.key(0), hparams)
    save_policy(tmp_path / "p", learner, state)
    recorded = json.loads((tmp_path / "p" / "policy.json").read_text())
    stats = recorded["observation_normalizer"]
    assert len(stats) == int(normalises)
    if normalises:
        declared = learner.observation_stats(state)
        assert stats[0]["mean"] == np.asarray(declared.mean).tolist()
        assert stats[0]["var"] == np.asarray(declared.var).tolist()
