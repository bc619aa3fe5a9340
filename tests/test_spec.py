"""RunSpec -> plan -> run: one checked description of a run, built once."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import pgjax
from pgjax.planner import plan, run
from pgjax.spec import RunSpec, config_label, configurations, grid, read_spec_file


@pytest.mark.parametrize(("changes", "message"), [
    ({"num_seeds": 0}, "num_seeds=0 is not allowed: a positive integer"),
    ({"seed": -1}, "seed=-1 is not allowed: a non-negative integer"),
    ({"sweep": {"learning_rate": []}}, "sweep={'learning_rate': []} is not allowed"),
    ({"sweep": {"learning_rate": ["a"]}}, "is not allowed: null or a table"),
    ({"run_batch": 0}, "run_batch=0 is not allowed: a positive integer or 'all'"),
    ({"devices": "some"}, "devices='some' is not allowed"),
    ({"loggers": ("tensorbored",)}, "loggers=['tensorbored'] is not allowed"),
    ({"keep_checkpoints": 0}, "keep_checkpoints=0 is not allowed"),
    ({"out": "a", "resume": "b"}, "out='a' and resume='b' differ"),
])
def test_a_bad_spec_is_refused_where_it_is_made(changes: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):
        RunSpec(**changes)


def test_the_sweep_grid_is_one_function() -> None:
    spec = RunSpec(sweep={"a": [1, 2], "b": [0.5, 0.25, 0.125]}, num_seeds=2)
    combos = spec.combos()
    assert combos == grid({"a": [1, 2], "b": [0.5, 0.25, 0.125]})
    assert combos == configurations(spec.to_config())
    assert [c["a"] for c in combos] == [1.0, 1.0, 1.0, 2.0, 2.0, 2.0]  # product order
    assert spec.num_runs == 12
    assert config_label(combos[1]) == "a=1, b=0.25"
    assert RunSpec().combos() == [{}]


def test_plan_builds_once_and_says_what_will_run() -> None:
    p = plan(RunSpec(num_seeds=4, sweep={"learning_rate": [1e-3, 3e-4]}))
    assert p.num_runs == 8 and p.combos == [{"learning_rate": 1e-3}, {"learning_rate": 3e-4}]
    assert p.describe() == ("ppo on CartPole-v1, 2 configuration(s) x 4 seed(s), 977 "
                            "iterations of 4 envs x 128 steps = 500,224 steps per run "
                            "(total_steps 500,000 rounded up to whole rollouts)")
    assert p.config["run_batch"] == 8 and p.config["num_envs"] == 4  # resolved
    # config.json's form reads back as the same run
    again = RunSpec.from_config(json.loads(json.dumps(p.config)))
    assert again.to_config() == p.config


def test_a_config_file_is_a_spec_and_a_run_reproduces_from_its_config(tmp_path: Path) -> None:
    spec = RunSpec(env="ShortCorridor-v0", algo="reinforce", seed=3,
                   settings={"num_envs": 2, "num_steps": 20, "total_steps": 160,
                             "eval_episodes": 2})
    result = run(plan(spec))
    file = tmp_path / "run.json"
    file.write_text(json.dumps(result.config))
    again = pgjax.train(**result.config)
    assert again.config == result.config
    assert (again.metrics["episode_return"] == result.metrics["episode_return"]).all()
    assert read_spec_file(file).to_config() == result.config
