"""The command line: listings, short training runs, typed settings, errors before compiling."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import pgjax
from pgjax.cli import main, parse_settings


def _strict_json(path: Path) -> Any:
    """Parse JSON refusing NaN and Infinity (Python's json accepts them by default)."""

    def refuse(name: str) -> None:
        raise ValueError(f"{path.name} holds {name}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_envs_and_algos_list(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["envs"]) == 0
    out = capsys.readouterr().out
    assert "CartPole-v1" in out and "ShortCorridor-v0" in out and "AliasedGridworld-v0" in out
    assert main(["algos"]) == 0
    out = capsys.readouterr().out
    assert "reinforce_baseline" in out and "reinforce_rtg" in out and "``" not in out


def test_algos_lists_every_setting_with_default_and_meaning(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["algos", "ppo"]) == 0
    out = capsys.readouterr().out
    for name in pgjax.get_algo("ppo").settings():
        assert f"  {name} " in out, name
    assert "learning_rate" in out and "0.00025" in out and "optimiser step size" in out
    assert "num_minibatches" in out and "total_steps" in out and "500000" in out
    assert main(["algos", "reinforce", "--env", "Bandit-v0"]) == 0
    out = capsys.readouterr().out
    assert "defaults for Bandit-v0" in out and "num_steps=1" in out
    assert main(["algos", "--env", "ShortCorridor-v0"]) == 0
    assert "gamma=1.0" in capsys.readouterr().out


def test_version_and_train_help(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and pgjax.__version__ in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["train", "--algo", "trpo", "--help"])
    out = capsys.readouterr().out
    assert "max_kl" in out and "cg_iterations" in out and "trust-region size" in out


def test_train_writes_metrics_config_and_curve(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    code = main([
        "train", "--env", "ShortCorridor-v0", "--algo", "reinforce", "--seeds", "2",
        "--steps", "4e3", "--set", "num_envs=4", "num_steps=100", "policy=linear",
        "eval_episodes=3", "--out", str(out),
    ])
    assert code == 0
    captured = capsys.readouterr()
    assert "steps/s" in captured.err and "left" in captured.err
    assert "greedy return" in captured.out and "defaults:" not in captured.out
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 2 * 10 and {r["run"] for r in rows} == {0, 1}
    assert "episode_return" in rows[0] and "grad_norm" in rows[0]
    config = _strict_json(out / "config.json")
    assert config["policy"] == "linear" and config["total_steps"] == 4000
    assert config["num_envs"] == 4 and config["max_grad_norm"] is None
    assert (out / "learning_curve.png").stat().st_size > 1000
    assert (out / "metrics.csv").read_text().startswith("run,iteration")
    summary = _strict_json(out / "summary.json")
    assert summary["iterations"] == 10
    assert len(summary["configs"]) == 1 and len(summary["configs"][0]["eval_per_seed"]) == 2
    # the config file reproduces the run through the Python API
    again = pgjax.train(**config)
    first = [r["episode_return"] for r in rows if r["run"] == 0]
    np.testing.assert_allclose(
        np.where(np.isnan(again.metrics["episode_return"][0]), -1, again.metrics[
            "episode_return"][0]), [-1 if v is None else v for v in first], rtol=1e-6)
    # a second run into the same folder is refused and the first run's files are kept
    before = (out / "metrics.jsonl").read_text()
    assert main(["train", "--env", "ShortCorridor-v0", "--out", str(out)]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert (out / "metrics.jsonl").read_text() == before


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "NoSuchEnv-v0"], "unknown environment name 'NoSuchEnv-v0'"),
        (["--algo", "ppo2"], "unknown algorithm name 'ppo2'"),
        (["--set", "learning_rate=-1"], "learning_rate=-1.0 is not allowed: the allowed range"),
        (["--set", "learning_rate=abc"], "learning_rate='abc' is not allowed: a number"),
        (["--set", "num_envs=0"], "num_envs=0 is not allowed: the allowed range is [1, inf)"),
        (["--set", "num_envs=2.7"], "num_envs=2.7 is not allowed: an integer"),
        (["--set", "num_envs=four"], "num_envs='four' is not allowed: an integer"),
        (["--set", "obs_clip=-1"], "obs_clip=-1.0 is not allowed: the allowed range is (0, inf)"),
        (["--set", "total_updates=5"], "unknown setting(s) 'total_updates' for ppo"),
        (["--set", "normalize_observations=maybe"],
         "normalize_observations='maybe' is not allowed: true or false"),
        (["--set", "nonsense=1"], "unknown setting(s) 'nonsense'"),
        (["--set", "novalue"], "must have the form key=value"),
        (["--seeds", "0"], "--seeds=0 must be at least 1"),
        (["--sweep", "num_envs=4,8"], "cannot sweep 'num_envs'"),
        (["--sweep", "learning_rate="], "must have the form key=v1,v2"),
        (["--sweep", "gamma=0.9,1.5"], "gamma=1.5 is not allowed"),
        (["--set", "num_minibatches=3"], "num_minibatches=3 does not divide"),
        (["--set", "gae_lambda=1.5"], "gae_lambda=1.5 is not allowed"),
        (["--set", "clip_eps=0"], "clip_eps=0.0 is not allowed"),
        (["--env-set", "gravity=high"], "gravity"),
        (["--import", "no_such_module_xyz"], "--import 'no_such_module_xyz' failed"),
        (["--seeds", "2", "--run-batch", "3"],
         "run_batch=3 is not allowed: it must divide the 2 run(s) of each device"),
        (["--run-batch", "many"], "--run-batch='many' is not allowed: a positive integer or "
                                  "'all'"),
    ],
)
def test_bad_input_fails_before_training(argv: list[str], message: str, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str],
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # a default run folder would appear under runs/ here
    out = tmp_path / "never"
    assert main(["train", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and "``" not in err
    assert not out.exists() and not (tmp_path / "runs").exists()


def test_settings_are_parsed_by_their_declared_type() -> None:
    algo = pgjax.get_algo("ppo")
    s = parse_settings(["normalize_observations=no", "scale_rewards=1", "num_envs=8",
                        "hidden_sizes=64", "target_kl=none", "learning_rate=3e-4",
                        "total_steps=1e5", "activation=relu"], algo, "ppo")
    assert s == {"normalize_observations": False, "scale_rewards": True, "num_envs": 8,
                 "hidden_sizes": (64,), "target_kl": None, "learning_rate": 3e-4,
                 "total_steps": 100_000, "activation": "relu"}
    assert isinstance(s["num_envs"], int) and isinstance(s["total_steps"], int)
    assert parse_settings(["hidden_sizes=32,16"], algo)["hidden_sizes"] == (32, 16)


def test_cli_trains_an_environment_from_a_user_module(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    (tmp_path / "my_corridor_module.py").write_text(textwrap.dedent("""
        import pgjax
        from pgjax.envs.corridor import ShortCorridor

        class MyCorridor(ShortCorridor):
            name = "MyCorridor-v0"

        pgjax.register("MyCorridor-v0", pgjax.env_factory(MyCorridor, max_steps=40))
    """))
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "mine"
    code = main(["train", "--import", "my_corridor_module", "--env", "MyCorridor-v0",
                 "--algo", "reinforce", "--steps", "2000", "--env-set", "max_steps=25",
                 "--set", "num_envs=4", "--out", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    config = _strict_json(out / "config.json")
    assert config["env"] == "MyCorridor-v0" and config["env_options"] == {"max_steps": 25}
    assert config["num_steps"] is None and _strict_json(out / "summary.json")[
        "iterations"] == 20  # 2000 / (4 envs x 25 steps, the time limit)


def test_environments_registered_through_the_entry_point_group(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import importlib.metadata

    from pgjax.envs.corridor import ShortCorridor

    class _EntryPoint:
        name, value = "plugin", "plugin_module:register"

        def load(self) -> None:
            pgjax.register("PluginCorridor-v0", pgjax.env_factory(ShortCorridor, max_steps=9))

    def entry_points(group: str) -> list[_EntryPoint]:
        return [_EntryPoint()] if group == "pgjax.envs" else []

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
    assert main(["envs"]) == 0
    assert "PluginCorridor-v0" in capsys.readouterr().out


def test_run_folders_are_unique_and_json_is_valid(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    argv = ["train", "--env", "Bandit-v0", "--algo", "reinforce", "--quiet", "--set",
            "eval_episodes=0", "--steps", "64"]
    assert main(argv) == 0 and main(argv) == 0  # within the same second
    folders = sorted((tmp_path / "runs").iterdir())
    assert len(folders) == 2 and all("Bandit-v0-reinforce-seed0" in f.name for f in folders)
    for folder in folders:
        summary = _strict_json(folder / "summary.json")  # no bare NaN anywhere
        assert summary["eval_mean_return"] is None and summary["eval_episodes"] == 0
        _strict_json(folder / "config.json")


def test_aliased_gridworld_headline_is_the_stochastic_evaluation(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "aliased"
    assert main(["train", "--env", "AliasedGridworld-v0", "--algo", "reinforce", "--steps",
                 "32000", "--set", "num_envs=32", "eval_episodes=20", "--out", str(out),
                 "--quiet", "--verbose"]) == 0
    captured = capsys.readouterr()
    printed = captured.out
    assert "stochastic return" in printed and "greedy return" in printed
    assert printed.index("stochastic return") < printed.index("greedy return")
    summary = _strict_json(out / "summary.json")
    assert summary["eval_mode"] == "stochastic" and "greedy_eval_mean_return" in summary
    # --verbose: where the wall time went, every phase in order, and the same in summary.json
    line = captured.err.strip().splitlines()[-1]
    match = re.fullmatch(r"pgjax: ([\d.]+) s wall: (.*)", line)
    assert match, line
    phases = [part.rsplit(" ", 1) for part in re.sub(r" \([^)]*\)", "", match[2]).split(", ")]
    names = [name for name, _ in phases]
    assert names == ["start and import", "plan", "folder", "compile", "run", "evaluation",
                     "policy export", "summary", "learning curve", "other"], line
    assert sum(float(s) for _, s in phases) == pytest.approx(float(match[1]), abs=0.05)
    recorded = summary["phases_s"]
    assert list(recorded) == [*names[:5], "run: files and checkpoints", *names[5:8]]
    assert 0 <= recorded["run: files and checkpoints"] <= recorded["run"]
    assert recorded["compile"] == pytest.approx(summary["compile_s"])


def test_final_train_return_skips_iterations_without_finished_episodes() -> None:
    from pgjax.runs import recent_mean as _recent_mean

    nan = np.nan
    curves = np.array([[10.0, nan, 30.0, nan, nan], [nan, nan, nan, nan, nan]])
    assert _recent_mean(curves, count=2) == 20.0  # run 2 finished no episode: left out
    assert _recent_mean(np.array([[1.0, 2.0, 3.0], [5.0, nan, 7.0]]), count=1) == 5.0
    assert _recent_mean(np.full((2, 3), nan)) is None


def test_sweep_reports_each_config_and_the_best(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sweep"
    code = main(["train", "--env", "CartPole-v1", "--algo", "ppo", "--seeds", "2",
                 "--sweep", "learning_rate=1e-3,3e-4", "--steps", "2048",
                 "--set", "eval_episodes=2", "--out", str(out), "--quiet"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "learning_rate=0.001" in printed and "<- best" in printed
    summary = _strict_json(out / "summary.json")
    assert [c["hparams"]["learning_rate"] for c in summary["configs"]] == pytest.approx(
        [1e-3, 3e-4])
    means = [c["eval_mean"] for c in summary["configs"]]
    assert summary["best_config"]["eval_mean"] == max(means)
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert {r["run"] for r in rows} == {0, 1, 2, 3}


def test_a_runs_config_file_reproduces_its_metrics_exactly(tmp_path: Path) -> None:
    first, second = tmp_path / "a", tmp_path / "b"
    assert main(["train", "--env", "ShortCorridor-v0", "--algo", "reinforce", "--seeds", "2",
                 "--steps", "2e3", "--set", "num_envs=4", "num_steps=100", "policy=linear",
                 "eval_episodes=2", "--sweep", "learning_rate=0.01,0.1", "--out", str(first),
                 "--quiet"]) == 0
    assert main(["train", "--config", str(first / "config.json"), "--out", str(second),
                 "--quiet"]) == 0
    assert (first / "metrics.jsonl").read_bytes() == (second / "metrics.jsonl").read_bytes()
    assert _strict_json(second / "config.json") == _strict_json(first / "config.json")


def test_a_toml_config_with_flags_overriding_it(tmp_path: Path) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text('env = "CartPole-v1"\nalgo = "ars_v1"\nseed = 3\nnum_generations = 4\n'
                   'hidden_sizes = [8]\npolicy = "mlp"\neval_episodes = 2\n'
                   '[sweep]\nnoise_std = [0.01, 0.1]\n')
    out = tmp_path / "run"
    assert main(["train", "--config", str(cfg), "--set", "num_generations=2", "--seed", "5",
                 "--out", str(out), "--quiet"]) == 0
    config = _strict_json(out / "config.json")
    assert config["algo"] == "ars_v1" and config["policy"] == "mlp"
    assert config["hidden_sizes"] == [8] and config["num_generations"] == 2  # flag wins
    assert config["seed"] == 5 and config["sweep"] == {"noise_std": [0.01, 0.1]}
    assert config["run_batch"] == 2  # the default on one device: both runs at once
    # run_batch from the file: one run at a time, recorded as given
    text = cfg.read_text().replace("eval_episodes = 2\n", "eval_episodes = 2\nrun_batch = 1\n")
    cfg.write_text(text)
    assert main(["train", "--config", str(cfg), "--set", "num_generations=2", "--out",
                 str(tmp_path / "ones"), "--quiet"]) == 0
    assert _strict_json(tmp_path / "ones" / "config.json")["run_batch"] == 1


@pytest.mark.parametrize(("text", "message"), [
    ('algo = "ppo"\nlearning_rat = 0.1\n', "unknown setting(s) 'learning_rat' (did you "
                                          "mean 'learning_rate'?) for ppo; allowed:"),
    ('algo = "ppo"\nlearning_rate = "fast"\n', "learning_rate='fast' is not allowed"),
    ('algo = "ppo"\nnum_seeds = 0\n', "num_seeds=0 is not allowed: a positive integer"),
    ('algo = "ppo"\nsweep = {learning_rate = "a"}\n', "sweep={'learning_rate': 'a'} is not "
                                                      "allowed"),
    ("this is not toml", "cannot be read"),
    ('algo = "ppo"\nrun_batch = 0\n', "run_batch=0 is not allowed: a positive integer or "
                                      "'all'"),
])
def test_a_bad_config_file_is_refused_before_anything_is_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text(text)
    out = tmp_path / "run"
    assert main(["train", "--config", str(cfg), "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
    assert main(["train", "--config", str(tmp_path / "missing.json")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_the_cli_caches_compiled_programs_unless_told_not_to(tmp_path: Path) -> None:
    # in subprocesses: the cache setting is process-wide
    def run(out: str, *extra: str) -> subprocess.CompletedProcess[str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
        env["PGJAX_CACHE_DIR"] = str(tmp_path / "cache")
        return subprocess.run([sys.executable, "-m", "pgjax.cli", "train", "--algo", "ars_v1",
                               "--set", "num_generations=3", "eval_episodes=2", "--quiet",
                               "--out", str(tmp_path / out), *extra],
                              capture_output=True, text=True, env=env, timeout=1200)

    assert run("off", "--no-cache").returncode == 0
    assert not (tmp_path / "cache").exists()
    first = run("a")
    assert first.returncode == 0, first.stderr
    entries = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert entries  # the first run stored its compiled programs
    second = run("b")
    assert second.returncode == 0, second.stderr
    # the second run found the run's programs in the cache: none of them was stored again
    # (a small one near the 0.1 s threshold may be stored by whichever run compiled it
    # slower, on a loaded machine)
    programs = ("jit_init-", "jit_run_flat-", "jit_finish-", "jit_one-")
    stored = {p for p in entries if p.startswith(programs)}
    assert len(stored) == len(programs)
    assert {p.name for p in (tmp_path / "cache").iterdir()
            if p.name.startswith(programs)} == stored
    assert (tmp_path / "a" / "metrics.jsonl").read_bytes() == \
        (tmp_path / "b" / "metrics.jsonl").read_bytes() == \
        (tmp_path / "off" / "metrics.jsonl").read_bytes()


def test_readme_config_file_example_is_a_valid_run(tmp_path: Path) -> None:
    from pgjax.planner import plan
    from pgjax.spec import read_spec_file

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = readme.split("```toml\n", 1)[1].split("```", 1)[0]
    path = tmp_path / "run.toml"
    path.write_text(block)
    run = read_spec_file(path)
    assert (run.env, run.algo, run.num_seeds) == ("Pendulum-v1", "ppo", 4)
    assert run.sweep == {"gamma": (0.95, 0.99)} and run.env_options == {"max_steps": 100}
    planned = plan(run)  # every setting checked against the method, nothing compiled
    trainer, hparams = planned.built.trainer, planned.built.hparams
    assert trainer.shape.num_envs > 0 and float(hparams.learning_rate) == 0.001
