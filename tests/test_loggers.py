"""TensorBoard and W&B loggers of metric rows, plots of run folders and `pgjax plot`."""

from __future__ import annotations

import argparse
import json
import math
import struct
import subprocess
import sys
import time
import types
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pgjax.cli import add_plot_parser, cmd_plot
from pgjax.loggers import TensorBoardLogger, WandbLogger
from pgjax.plotting import plot_runs
from pgjax.spec import configurations
from pgjax.writers import metrics_rows


def _rows(iterations: Sequence[int], num_runs: int) -> list[dict[str, Any]]:
    """Rows as a chunk writes them (by iteration, then run); env_steps differ per run, so a
    step taken from iteration instead would show; some values are None or NaN."""
    out = []
    for it in iterations:
        for r in range(num_runs):
            out.append({
                "run": r, "iteration": it, "step_slots": it * 8,
                "env_steps": float(it * 8 + r),
                "episode_return": None if (it + r) % 3 == 0 else 10.0 * it + r + 0.1,
                "loss": float("nan") if (it, r) == (2, 1) else 1.0 / (it + r),
                "info/episode_length": float(it + 100 * r),
                "note": "text is not a metric",
            })
    return out


def _expected(rows: Sequence[Mapping[str, Any]]) -> dict[int, dict[str, dict[int, float]]]:
    """run -> tag -> {step: value} that a logger should write for rows."""
    out: dict[int, dict[str, dict[int, float]]] = {}
    for row in rows:
        step = int(row["env_steps"]) if "env_steps" in row else int(row["iteration"])
        for k, v in row.items():
            if k in ("run", "note") or v is None or (isinstance(v, float) and math.isnan(v)):
                continue
            out.setdefault(row["run"], {}).setdefault(k, {})[step] = float(v)
    return out


# --------------------------------------------------------------------------- TensorBoard


def _read_tensorboard(run_dir: Path) -> dict[str, dict[int, float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    out: dict[str, dict[int, float]] = {}
    for tag in acc.Tags()["scalars"]:
        events = acc.Scalars(tag)
        steps = [e.step for e in events]
        assert steps == sorted(steps), f"{tag} steps are out of order: {steps}"
        out[tag] = {e.step: e.value for e in events}
    return out


def _assert_same(got: dict[str, dict[int, float]], want: dict[str, dict[int, float]]) -> None:
    assert sorted(got) == sorted(want)
    for tag, values in want.items():
        assert sorted(got[tag]) == sorted(values), tag
        for step, value in values.items():
            np.testing.assert_allclose(got[tag][step], value, rtol=1e-6, err_msg=tag)


def test_tensorboard_round_trip_two_runs_two_chunks(tmp_path: Path) -> None:
    first, second = _rows([1, 2], 2), _rows([3, 4], 2)
    logger = TensorBoardLogger(tmp_path / "tb", num_runs=2)
    logger.log(first)
    # Flushed: readable before close, as after a killed process.
    for r in range(2):
        _assert_same(_read_tensorboard(tmp_path / "tb" / f"run-{r}"), _expected(first)[r])
    logger.log(list(reversed(second)))  # any order: each run's rows go in order of iteration
    logger.close()
    logger.close()  # a second close does nothing
    assert sorted(p.name for p in (tmp_path / "tb").iterdir()) == ["run-0", "run-1"]
    want = _expected(first + second)
    for r in range(2):
        got = _read_tensorboard(tmp_path / "tb" / f"run-{r}")
        _assert_same(got, want[r])
        assert "note" not in got and "run" not in got
    # The NaN loss of run 1 at iteration 2 (env_steps 17) and the None return of run 0 at
    # iteration 3 (env_steps 24) are absent.
    assert 17 not in _read_tensorboard(tmp_path / "tb" / "run-1")["loss"]
    assert 24 not in _read_tensorboard(tmp_path / "tb" / "run-0")["episode_return"]


def test_tensorboard_step_is_iteration_without_env_steps_and_one_run_is_run0(
        tmp_path: Path) -> None:
    rows = metrics_rows({"loss": np.array([0.5, 0.25, 0.125])}, steps_per_iteration=4)
    with TensorBoardLogger(tmp_path, num_runs=1) as logger:
        logger.log(rows[:2])
        logger.log(rows[2:])
    assert logger.closed
    got = _read_tensorboard(tmp_path / "run-0")
    assert got["loss"] == {1: 0.5, 2: 0.25, 3: 0.125}
    assert got["step_slots"] == {1: 4.0, 2: 8.0, 3: 12.0}


def test_tensorboard_resumed_logger_adds_files_in_order(tmp_path: Path) -> None:
    rows = _rows([1, 2, 3, 4], 1)
    for part in (rows[:2], rows[2:]):  # two loggers in the same second, as after a resume
        with TensorBoardLogger(tmp_path, num_runs=1) as logger:
            logger.log(part)
    assert len(list((tmp_path / "run-0").iterdir())) == 2
    _assert_same(_read_tensorboard(tmp_path / "run-0"), _expected(rows)[0])


def test_tensorboard_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="num_runs=0"):
        TensorBoardLogger(tmp_path, num_runs=0)
    logger = TensorBoardLogger(tmp_path, num_runs=2)
    with pytest.raises(ValueError, match=r"run=2.*\[0, 2\)"):
        logger.log([{"run": 0, "iteration": 1, "loss": 1.0}, {"run": 2, "iteration": 1}])
    with pytest.raises(ValueError, match="no step"):
        logger.log([{"run": 0, "loss": 1.0}])
    logger.close()
    # Nothing of a refused call was written.
    assert _read_tensorboard(tmp_path / "run-0") == {}
    with pytest.raises(ValueError, match="closed"):
        logger.log(_rows([1], 2))


# --------------------------------------------------------------------------- W&B


def _wandb_records(path: Path) -> list[Any]:
    """The protobuf records of a ``.wandb`` file: a 7-byte header, then records framed as in
    LevelDB's log (32 KiB blocks; each piece has a 4-byte CRC, a 2-byte little-endian
    length and a 1-byte type: 1 full, 2 first, 3 middle, 4 last)."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:4] == b":W&B"
    block, pos, pieces, records = 32768, 7, b"", []
    while pos + 7 <= len(data):
        left = block - pos % block
        if left < 7:  # the block's zero-filled trailer
            pos += left
            continue
        _, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        if kind == 0:
            pos += left
            continue
        if pos + 7 + length > len(data):  # a piece still being written
            break
        piece = data[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind == 1:
            records.append(piece)
        elif kind == 2:
            pieces = piece
        elif kind == 3:
            pieces += piece
        elif kind == 4:
            records.append(pieces + piece)
    record_type: Any = wandb_internal_pb2.Record  # type: ignore[attr-defined]
    return [record_type.FromString(r) for r in records]


def _finished_records(path: Path, wait_s: float = 120.0) -> list[Any]:
    """The records of an offline run file once its ``exit`` record is there.

    ``run.finish()`` returns when wandb's service has the run's end, and the service (its
    own process) writes the file behind it: on a loaded machine the file can still be short
    when ``finish`` returns (CI once read one without its ``run`` record)."""
    deadline = time.monotonic() + wait_s
    while True:
        records = _wandb_records(path)
        if any(r.WhichOneof("record_type") == "exit" for r in records):
            return records
        assert time.monotonic() < deadline, f"{path} has no exit record after {wait_s:g} s"
        time.sleep(0.2)


def _wandb_run(path: Path) -> tuple[Any, dict[str, Any], dict[str, dict[int, float]]]:
    """``(run record, config, {key: {step: value}})`` of one offline run file."""
    run: Any = None
    config: dict[str, Any] = {}
    history: dict[str, dict[int, float]] = {}
    for record in _finished_records(path):
        kind = record.WhichOneof("record_type")
        if kind == "run":
            run = record.run
            config = {i.key: json.loads(i.value_json) for i in record.run.config.update}
        elif kind == "history":
            step = record.history.step.num
            for item in record.history.item:
                key = item.key or "/".join(item.nested_key)
                if not key.startswith("_"):
                    history.setdefault(key, {})[step] = json.loads(item.value_json)
    assert run is not None
    return run, config, history


def test_wandb_offline_one_run_per_seed_with_sweep_config(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("wandb", reason="wandb is an optional dependency")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    monkeypatch.setenv("WANDB_CONFIG_DIR", str(tmp_path / "config"))
    monkeypatch.setenv("WANDB_CACHE_DIR", str(tmp_path / "cache"))
    config = {"env": "CartPole-v1", "algo": "ppo", "seed": 5, "num_seeds": 1,
              "sweep": {"learning_rate": [0.1, 0.2]}, "learning_rate": 0.3}
    first, second = _rows([1, 2], 2), _rows([3], 2)
    with WandbLogger(project="pgjax-test", run_name="sweep", config=config,
                     dir=tmp_path / "wb", mode="offline") as logger:
        assert logger.num_runs == 2  # from the config: 2 configurations x 1 seed
        logger.log(first)
        logger.log(second)
    assert logger.closed
    files = sorted((tmp_path / "wb" / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(files) == 2
    want = _expected(first + second)
    seen = set()
    for file in files:
        run, cfg, history = _wandb_run(file)
        r = cfg["run"]
        seen.add(r)
        assert run.display_name == f"sweep-run{r}" and run.run_group == "sweep"
        assert cfg["learning_rate"] == [0.1, 0.2][r] and cfg["seed"] == 5
        assert cfg["configuration"] == f"learning_rate={[0.1, 0.2][r]:g}"
        assert sorted(history) == sorted(want[r])
        for key, values in want[r].items():
            assert history[key] == pytest.approx(values), key
    assert seen == {0, 1}


class _FakeRun:
    def __init__(self, kwargs: dict[str, Any], fail: bool = False) -> None:
        self.kwargs = kwargs
        self.logged: list[tuple[int, dict[str, float]]] = []
        self.finished: int | None = None
        if fail:
            raise RuntimeError("no network")

    def log(self, values: dict[str, float], step: int) -> None:
        self.logged.append((step, dict(values)))

    def finish(self, exit_code: int = 0) -> None:
        self.finished = exit_code


def _fake_wandb(monkeypatch: pytest.MonkeyPatch, version: str = "0.31.0",
                fail_at: int | None = None) -> list[_FakeRun]:
    made: list[_FakeRun] = []

    def init(**kwargs: Any) -> _FakeRun:
        run = _FakeRun(kwargs, fail=len(made) == fail_at)
        made.append(run)
        return run

    module = types.ModuleType("wandb")
    module.__version__ = version  # type: ignore[attr-defined]
    module.init = init  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "wandb", module)
    return made


def test_wandb_logs_steps_in_order_and_per_seed_configs(monkeypatch: pytest.MonkeyPatch,
                                                        tmp_path: Path) -> None:
    made = _fake_wandb(monkeypatch)
    config = {"env": "E", "algo": "a", "seed": 7, "num_seeds": 2, "sweep": None}
    logger = WandbLogger(config=config, dir=tmp_path / "new", mode="offline")
    assert (tmp_path / "new").is_dir()
    assert len(made) == 2 and logger.group is not None and logger.group.startswith("E-a-")
    assert [m.kwargs["config"]["seed"] for m in made] == [7, 8]
    assert {m.kwargs["reinit"] for m in made} == {"create_new"}
    assert all(m.kwargs["name"] is None and m.kwargs["group"] == logger.group for m in made)
    rows = _rows([1, 2, 3], 2)
    logger.log(list(reversed(rows)))
    for r, run in enumerate(made):
        assert [s for s, _ in run.logged] == [8 + r, 16 + r, 24 + r]
        got: dict[str, dict[int, float]] = {}
        for step, values in run.logged:
            for k, v in values.items():
                got.setdefault(k, {})[step] = v
        assert got == _expected(rows)[r]
    logger.close()
    assert [m.finished for m in made] == [0, 0]
    with pytest.raises(ValueError, match="closed"):
        logger.log(rows)


def test_wandb_one_run_and_failures(monkeypatch: pytest.MonkeyPatch) -> None:
    made = _fake_wandb(monkeypatch)
    with WandbLogger(project="p", run_name="solo"):
        pass
    assert made[0].kwargs["name"] == "solo" and made[0].kwargs["group"] is None
    assert made[0].kwargs["config"] == {"run": 0} and made[0].finished == 0
    with pytest.raises(ValueError, match=r"num_runs=3 does not match config: 2 .*= 4 runs"):
        WandbLogger(config={"num_seeds": 2, "sweep": {"lr": [1, 2]}}, num_runs=3)
    assert len(made) == 1  # refused before any run was made
    with pytest.raises(RuntimeError), WandbLogger(run_name="x", num_runs=2):
        raise RuntimeError("training failed")
    assert [m.finished for m in made[1:]] == [1, 1]  # marked failed
    made = _fake_wandb(monkeypatch, fail_at=1)
    with pytest.raises(RuntimeError, match="no network"):
        WandbLogger(num_runs=3)
    assert made[0].finished == 1  # the run made before the failure is finished


def test_wandb_missing_or_old_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "wandb", None)
    with pytest.raises(ImportError, match=r'pip install "pgjax-rl\[wandb\]"'):
        WandbLogger(mode="offline")
    _fake_wandb(monkeypatch, version="0.17.5")
    with pytest.raises(ImportError, match=r"wandb>=0\.19\.10.*found 0\.17\.5"):
        WandbLogger(mode="offline")


# --------------------------------------------------------------------------- run folders


def _write_run(path: Path, returns: np.ndarray, env_steps: np.ndarray, *, num_seeds: int,
               sweep: dict[str, list[float]] | None = None,
               progress: Sequence[tuple[int, float]] | None = None,
               chunks: Sequence[slice] = (slice(0, 2), slice(2, None))) -> None:
    """A run folder of ``returns[runs, I]`` (NaN: null) written chunk by chunk, each chunk
    by iteration then run, as `pgjax train` appends them."""
    path.mkdir(parents=True)
    config = {"env": "Bandit", "algo": "reinforce", "seed": 0, "num_seeds": num_seeds,
              "sweep": sweep}
    (path / "config.json").write_text(json.dumps(config))
    num_runs, num_its = returns.shape
    lines = []
    for chunk in chunks:
        for it in range(num_its)[chunk]:
            for r in range(num_runs):
                y = returns[r, it]
                lines.append(json.dumps({
                    "run": r, "iteration": it + 1, "step_slots": (it + 1) * 10,
                    "env_steps": float(env_steps[r, it]),
                    "episode_return": None if np.isnan(y) else float(y), "loss": 0.5}))
    (path / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    if progress is not None:
        (path / "progress.jsonl").write_text("".join(
            json.dumps({"iteration": it, "env_steps": 0.0, "elapsed_s": t,
                        "steps_per_s": 1.0}) + "\n" for it, t in progress))


@pytest.fixture
def two_runs(tmp_path: Path) -> tuple[Path, Path, np.ndarray, np.ndarray]:
    # "sweep": 2 configurations x 2 seeds, 3 iterations; the seeds' env_steps differ.
    sweep_returns = np.array([[1.0, 2.0, 3.0], [3.0, 6.0, 9.0],     # lr=0.1, seeds 0, 1
                              [10.0, 20.0, 30.0], [0.0, 0.0, 0.0]])  # lr=0.2
    sweep_steps = np.array([[10, 20, 30], [12, 22, 32]] * 2, np.float64)
    _write_run(tmp_path / "sweep", sweep_returns, sweep_steps, num_seeds=2,
               sweep={"lr": [0.1, 0.2]}, progress=[(2, 4.0), (3, 10.0)])
    plain = np.array([[5.0, np.nan, 7.0], [1.0, 2.0, 3.0]])
    _write_run(tmp_path / "plain", plain, np.array([[10, 20, 30]] * 2, np.float64),
               num_seeds=2, progress=[(1, 1.0), (3, 3.0)])
    return tmp_path / "sweep", tmp_path / "plain", sweep_returns, plain


def test_plot_runs_mean_over_seeds_against_env_steps(two_runs: Any, tmp_path: Path) -> None:
    sweep, plain, sweep_returns, _ = two_runs
    data = plot_runs([sweep, plain], tmp_path / "fig.png")
    assert data.path.stat().st_size > 0 and data.xlabel == "environment steps"
    curves = {c.label: c for c in data.curves}
    assert list(curves) == ["sweep: lr=0.1", "sweep: lr=0.2", "plain"]
    for c, label in enumerate(["sweep: lr=0.1", "sweep: lr=0.2"]):
        seeds = sweep_returns[2 * c:2 * c + 2]
        np.testing.assert_allclose(curves[label].x, [11.0, 21.0, 31.0])  # mean env_steps
        np.testing.assert_allclose(curves[label].center, seeds.mean(axis=0))
        low, high = curves[label].low, curves[label].high
        assert low is not None and high is not None
        np.testing.assert_allclose(high, seeds.mean(0) + seeds.std(0))
        np.testing.assert_allclose(low, seeds.mean(0) - seeds.std(0))
    # The null return of seed 0 at iteration 2 carries its 5.0 forward: mean (5 + 2) / 2.
    np.testing.assert_allclose(curves["plain"].center, [3.0, 3.5, 5.0])
    no_fill = plot_runs([plain], tmp_path / "fig2.png", fill="none", band="sem")
    np.testing.assert_allclose(no_fill.curves[0].center, [3.0, 2.0, 5.0])
    high = no_fill.curves[0].high
    assert high is not None
    np.testing.assert_allclose(high, [3.0 + 2 / np.sqrt(2), 2.0, 5.0 + 2 / np.sqrt(2)])


def test_plot_runs_against_wall_time(two_runs: Any, tmp_path: Path) -> None:
    sweep, plain, sweep_returns, _ = two_runs
    data = plot_runs([sweep, plain], tmp_path / "time.png", x="time", band="quantile")
    curves = {c.label: c for c in data.curves}
    assert data.xlabel == "training wall time (s)"
    # Chunk rows (0, 0), (2, 4 s), (3, 10 s): iteration 1 is half way to 4 s.
    np.testing.assert_allclose(curves["sweep: lr=0.1"].x, [2.0, 4.0, 10.0])
    np.testing.assert_allclose(curves["plain"].x, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(curves["sweep: lr=0.2"].center,
                               np.median(sweep_returns[2:], axis=0))


def test_plot_runs_ragged_resumed_and_cut_folders(tmp_path: Path) -> None:
    returns = np.array([[1.0, 2.0, 3.0, 4.0], [3.0, 4.0, 5.0, 6.0]])
    _write_run(tmp_path / "run", returns, np.array([[1, 2, 3, 4]] * 2, np.float64),
               num_seeds=2, progress=[(2, 2.0), (3, 3.0)])
    metrics = tmp_path / "run" / "metrics.jsonl"
    lines = metrics.read_text().splitlines()
    # A resume repeats iteration 2 of run 0 (the last line wins); the file ends in a line
    # cut by a killed writer; run 1 lacks its last row.
    redo = json.dumps({"run": 0, "iteration": 2, "env_steps": 2.0, "episode_return": 8.0})
    metrics.write_text("\n".join([ln for ln in lines if not ln.startswith('{"run": 1, '
                                                                          '"iteration": 4')]
                                 + [redo, '{"run": 0, "iter']))
    data = plot_runs([tmp_path / "run"], tmp_path / "r.png")
    np.testing.assert_allclose(data.curves[0].x, [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(data.curves[0].center, [2.0, 6.0, 4.0, 4.0])
    timed = plot_runs([tmp_path / "run"], tmp_path / "t.png", x="time")
    np.testing.assert_allclose(timed.curves[0].x, [1.0, 2.0, 3.0])  # no time after chunk 3


def test_plot_runs_bad_input(two_runs: Any, tmp_path: Path) -> None:
    sweep, plain, _, _ = two_runs
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"'.*empty' is not a run folder \(no config.json or "
                                         r"metrics.jsonl\)"):
        plot_runs([sweep, tmp_path / "empty"], tmp_path / "f.png")
    with pytest.raises(ValueError, match="no such folder"):
        plot_runs([tmp_path / "missing"], tmp_path / "f.png")
    with pytest.raises(ValueError, match=r"metric='retrun' .*available: env_steps, "
                                         r"episode_return, loss, step_slots"):
        plot_runs([sweep], tmp_path / "f.png", metric="retrun")
    with pytest.raises(ValueError, match=r"x='steps' is not one of \['env_steps', 'time'\]"):
        plot_runs([sweep], tmp_path / "f.png", x="steps")
    with pytest.raises(ValueError, match="band='iqr'"):
        plot_runs([sweep], tmp_path / "f.png", band="iqr")
    with pytest.raises(ValueError, match="run_dirs is empty"):
        plot_runs([], tmp_path / "f.png")
    (plain / "progress.jsonl").unlink()
    with pytest.raises(ValueError, match="no progress.jsonl"):
        plot_runs([plain], tmp_path / "f.png", x="time")
    (plain / "config.json").write_text(json.dumps({"num_seeds": 1, "sweep": None}))
    with pytest.raises(ValueError, match=r"has run 1, but config.json describes 1 "
                                         r"configuration\(s\) x 1 seed"):
        plot_runs([plain], tmp_path / "f.png")
    assert not (tmp_path / "f.png").exists()


def test_configurations_grid_order() -> None:
    grid = configurations({"sweep": {"a": [1, 2], "b": [0.5, 0.25, 0.125]}})
    assert grid[:4] == [{"a": 1, "b": 0.5}, {"a": 1, "b": 0.25}, {"a": 1, "b": 0.125},
                        {"a": 2, "b": 0.5}]
    assert configurations({"sweep": None}) == [{}]
    with pytest.raises(ValueError, match="sweep="):
        configurations({"sweep": {"a": []}})


def test_plot_command(two_runs: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
                      ) -> None:
    sweep, plain, _, _ = two_runs
    parser = argparse.ArgumentParser(prog="pgjax")
    add_plot_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "figs" / "curves.png"
    args = parser.parse_args(["plot", str(sweep), str(plain), "--out", str(out), "--x", "time",
                              "--metric", "loss", "--band", "sem"])
    assert args.fn is cmd_plot
    assert args.fn(args) == 0
    assert out.stat().st_size > 0
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and "3 curve(s)" in printed and "loss" in printed
    elsewhere = tmp_path / "new" / "deeper" / "f.png"
    bad = parser.parse_args(["plot", str(sweep), "--out", str(elsewhere), "--metric", "nope"])
    with pytest.raises(ValueError, match="available"):
        cmd_plot(bad)
    assert not (tmp_path / "new").exists()  # no empty folders left by a refused plot
    with pytest.raises(SystemExit):
        parser.parse_args(["plot", str(sweep), "--out", str(out), "--x", "steps"])


def test_loggers_module_imports_no_heavy_backends() -> None:
    # tensorboardX, wandb and matplotlib are imported when used, never by the import.
    code = ("import sys, pgjax.loggers; "
            "print(sorted(m for m in ('tensorboardX', 'wandb', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
