"""Progress bar (compile ticker, notebook mode) and the files a run writes."""

from __future__ import annotations

import csv
import dataclasses
import datetime
import gc
import io
import json
import math
import re
import sys
import threading
import time
import types
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from pgjax import callbacks, runs
from pgjax.callbacks import ProgressBar
from pgjax.runs import unique_run_dir
from pgjax.trainer import Progress
from pgjax.writers import (
    curve_stats,
    fill_gaps,
    json_safe,
    metrics_rows,
    plot_curves,
    plot_training_run,
    write_csv,
    write_json,
    write_jsonl,
)

COMPILE = Progress(0, 3, 0, math.nan, 0.0, 0.0, math.nan, 0.0, "compile")


def _train(it: int, ret: float = 12.5, compile_s: float = 4.1, n: int = 3) -> Progress:
    return Progress(it, n, it * 1000, ret, it * 1.0, 1000.0, (n - it) * 1.0, compile_s)


class FakeStream(io.StringIO):
    """Records each write (the ticker thread writes too)."""

    def __init__(self, tty: bool):
        super().__init__()
        self.tty = tty
        self.writes: list[str] = []
        self._lock = threading.Lock()

    def isatty(self) -> bool:
        return self.tty

    def write(self, s: str) -> int:
        with self._lock:
            self.writes.append(s)
        return super().write(s)

    def snapshot(self) -> list[str]:
        with self._lock:
            return list(self.writes)


def _tickers() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == callbacks._TICKER_NAME]


def _wait_for(condition: Any, limit_s: float = 60.0) -> None:
    """Wait until ``condition()`` holds: a busy machine may run the ticker late, never
    fail a test for it (the limit only ends a test whose ticker never ticks)."""
    deadline = time.monotonic() + limit_s
    while not condition():
        assert time.monotonic() < deadline, "the ticker did not tick"
        time.sleep(0.02)


# --------------------------------------------------------------------------- ProgressBar


def test_tty_compile_ticks_then_stops_and_reports_compile_time() -> None:
    stream = FakeStream(tty=True)
    bar = ProgressBar(stream)
    assert bar.mode == "tty"
    bar(COMPILE)
    _wait_for(lambda: len({w for w in stream.snapshot() if "compiling" in w}) >= 2)
    compiling = [w for w in stream.snapshot() if "compiling" in w]
    assert len(compiling) >= 2, compiling  # the first draw and at least one redraw
    assert len(set(compiling)) >= 2, compiling  # the elapsed time moved on
    assert all(re.search(r"compiling \.\.\. \d+\.\d s", w) for w in compiling)
    assert all(t.daemon for t in _tickers()) and _tickers()
    bar(_train(1))
    after = len(stream.snapshot())
    time.sleep(0.7)
    assert len(stream.snapshot()) == after  # no tick after the training line
    assert not _tickers()
    line = stream.snapshot()[-1]
    assert line.startswith("\r") and "compiled in 4.1 s" in line
    assert "steps/s" in line and "left" in line and "train return     12.50 (sampled)" in line
    bar(_train(2))
    assert "compiled in" not in bar.lines[-1]  # only the first training line says it
    bar(_train(3))
    assert stream.getvalue().endswith("\n")  # the last iteration ends the line
    assert bar.lines[0] == "compiling ..." and len(bar.lines) == 4


def test_tty_redraw_clears_a_longer_previous_line() -> None:
    stream = FakeStream(tty=True)
    bar = ProgressBar(stream, width=4)
    bar(_train(1, compile_s=0.0))
    long_len = len(stream.snapshot()[-1])
    bar(Progress(2, 3, 2, 1.0, 1.0, 1.0, 1.0, 0.0))  # fewer digits: a shorter line
    assert len(stream.snapshot()[-1]) >= long_len


def test_lines_mode_prints_compiling_once_and_never_ticks() -> None:
    stream = FakeStream(tty=False)
    bar = ProgressBar(stream)
    assert bar.mode == "lines"
    bar(COMPILE)
    time.sleep(0.7)
    assert stream.getvalue() == "compiling ...\n" and not _tickers()
    bar(_train(1, ret=math.nan))
    bar(_train(2))
    out = stream.getvalue().splitlines()
    assert len(out) == 3 and "\r" not in stream.getvalue()
    assert "train return n/a (sampled)" in out[1] and "compiled in 4.1 s" in out[1]
    assert "train return     12.50 (sampled)" in out[2] and "compiled in" not in out[2]
    assert bar.lines == out


def test_close_and_garbage_collection_stop_the_ticker() -> None:
    stream = FakeStream(tty=True)
    bar = ProgressBar(stream, tick_s=0.05)
    bar(COMPILE)
    time.sleep(0.2)
    bar.close()
    assert not _tickers() and stream.getvalue().endswith("\n")
    n = len(stream.snapshot())
    time.sleep(0.2)
    assert len(stream.snapshot()) == n

    with ProgressBar(FakeStream(tty=True), tick_s=0.05) as other:
        other(COMPILE)
        assert _tickers()
    assert not _tickers()

    forgotten = ProgressBar(FakeStream(tty=True), tick_s=0.05)
    forgotten(COMPILE)
    (thread,) = _tickers()
    del forgotten
    gc.collect()
    thread.join(timeout=60.0)
    assert not thread.is_alive()


class FakeHandle:
    def __init__(self, obj: Any):
        self.shown = [repr(obj)]

    def update(self, obj: Any) -> None:
        self.shown.append(repr(obj))


class FakeDisplay:
    def __init__(self) -> None:
        self.handles: list[FakeHandle] = []

    def __call__(self, obj: Any, display_id: bool = False) -> FakeHandle:
        assert display_id is True
        self.handles.append(FakeHandle(obj))
        return self.handles[-1]


def test_notebook_mode_updates_one_display_in_place() -> None:
    display = FakeDisplay()
    stream = FakeStream(tty=False)
    bar = ProgressBar(stream, mode="notebook", display_fn=display, tick_s=0.1)
    bar(COMPILE)
    _wait_for(lambda: sum("compiling" in s for h in display.handles for s in h.shown) >= 3)
    for it in (1, 2, 3):
        bar(_train(it))
    assert len(display.handles) == 1  # one display, updated: not one output per update
    shown = display.handles[0].shown
    assert shown[0].startswith("compiling ... ")
    assert sum("compiling" in s for s in shown) >= 3  # ticked in the notebook too
    assert "1/3 it" in shown[-3] and "compiled in 4.1 s" in shown[-3]
    assert "3/3 it" in shown[-1] and "steps/s" in shown[-1]
    assert stream.getvalue() == "" and not _tickers()
    bar(COMPILE)  # a second run through the same bar gets its own display
    bar(_train(1))
    assert len(display.handles) == 2 and len(display.handles[1].shown) == 2


def test_notebook_mode_falls_back_to_lines_outside_a_kernel() -> None:
    stream = FakeStream(tty=False)
    bar = ProgressBar(stream, mode="notebook", display_fn=lambda obj, display_id: None)
    bar(_train(1))
    assert bar.mode == "lines" and "1/3 it" in stream.getvalue()


def test_auto_mode_detects_a_jupyter_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    class ZMQInteractiveShell:
        pass

    class ColabShell(ZMQInteractiveShell):
        pass

    fake = types.ModuleType("IPython")
    shell: list[object | None] = [None]
    fake.get_ipython = lambda: shell[0]  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "IPython", fake)
    display = FakeDisplay()
    assert ProgressBar(display_fn=display).mode in ("tty", "lines")  # IPython, no kernel
    shell[0] = ZMQInteractiveShell()
    assert ProgressBar(display_fn=display).mode == "notebook"
    shell[0] = ColabShell()
    assert ProgressBar(display_fn=display).mode == "notebook"
    # an explicit stream means: write there
    assert ProgressBar(FakeStream(tty=False), display_fn=display).mode == "lines"
    monkeypatch.delitem(sys.modules, "IPython")
    assert not callbacks.in_notebook()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"mode": "fancy"}, "mode='fancy' is not one of ['auto', 'tty', 'lines', 'notebook']"),
        ({"tick_s": 0}, "tick_s=0 must be"),
        ({"width": -1}, "width=-1 must be"),
    ],
)
def test_progress_bar_bad_settings(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        ProgressBar(**kwargs)


# --------------------------------------------------------------------------- JSON


@dataclasses.dataclass(frozen=True)
class Inner:
    gamma: float
    steps: np.int64


@struct.dataclass
class Hparams:
    learning_rate: jnp.ndarray
    clip: float


class Pair(NamedTuple):
    a: int
    b: float


def test_json_safe_round_trips_with_null_for_nan_and_inf(tmp_path: Path) -> None:
    obj = {
        "nan": math.nan, "inf": math.inf, "neg_inf": -np.inf,
        "f32": np.float32(0.5), "i64": np.int64(7), "flag": np.bool_(True),
        "array": jnp.array([1.0, jnp.nan, 3.0]), "scalar": jnp.float32(2.0),
        "bf16": jnp.array([1.5], jnp.bfloat16), "ints": np.arange(3),
        "nested": Inner(gamma=math.inf, steps=np.int64(9)),
        "hparams": Hparams(learning_rate=jnp.array(1e-3), clip=math.nan),
        "pair": Pair(1, math.nan), "tuple": (1, (2.0, math.nan)), 3: Path("a/b"),
    }
    safe = json_safe(obj)
    text = json.dumps(safe, allow_nan=False)  # raises on any NaN or inf left
    back = json.loads(text)
    assert back["nan"] is None and back["inf"] is None and back["neg_inf"] is None
    assert back["f32"] == 0.5 and back["i64"] == 7 and back["flag"] is True
    assert back["array"] == [1.0, None, 3.0] and back["scalar"] == 2.0
    assert back["bf16"] == [1.5] and back["ints"] == [0, 1, 2]
    assert back["nested"] == {"gamma": None, "steps": 9}
    assert back["hparams"] == {"learning_rate": pytest.approx(1e-3), "clip": None}
    assert back["pair"] == {"a": 1, "b": None} and back["tuple"] == [1, [2.0, None]]
    assert back["3"] == "a/b"

    path = tmp_path / "summary.json"
    write_json(path, {"eval_mean": np.float64("nan"), "cfg": Inner(math.inf, np.int64(1))})
    raw = path.read_text()
    assert "NaN" not in raw and "Infinity" not in raw and '"inf"' not in raw
    assert json.loads(raw) == {"eval_mean": None, "cfg": {"gamma": None, "steps": 1}}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]  # no temp left


# --------------------------------------------------------------------------- rows and files


def test_metrics_rows_one_and_many_runs() -> None:
    rows = metrics_rows({"r": np.array([1.0, np.nan]), "n": np.array([3, 4])}, 10)
    assert rows == [
        {"run": 0, "iteration": 1, "step_slots": 10, "r": 1.0, "n": 3.0},
        {"run": 0, "iteration": 2, "step_slots": 20, "r": None, "n": 4.0},
    ]
    rows = metrics_rows({"r": jnp.arange(6.0).reshape(2, 3)}, 5)
    assert [(r["run"], r["iteration"], r["r"]) for r in rows] == [
        (0, 1, 0.0), (0, 2, 1.0), (0, 3, 2.0), (1, 1, 3.0), (1, 2, 4.0), (1, 3, 5.0)]
    assert metrics_rows({}, 5) == []
    with pytest.raises(ValueError, match=r"metrics\['b'\] has shape \(3,\)"):
        metrics_rows({"a": np.zeros((2, 3)), "b": np.zeros(3)}, 1)


class ExplodingRows(Sequence[dict[str, Any]]):
    """Two good rows, then a failure while the file is being written."""

    def __len__(self) -> int:
        return 3

    def __getitem__(self, i: Any) -> Any:
        if i >= 2:
            raise ValueError("broken row")
        return {"run": 0, "x": float(i)}


@pytest.mark.parametrize("write", [write_jsonl, write_csv])
def test_failed_write_keeps_the_old_file_and_names_it(tmp_path: Path, write: Any) -> None:
    path = tmp_path / "metrics.out"
    path.write_text("old contents\n")
    with pytest.raises(ValueError, match=re.escape(str(path))):
        write(path, ExplodingRows())
    assert path.read_text() == "old contents\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.out"]
    missing = tmp_path / "no-such-folder" / "metrics.out"
    with pytest.raises(OSError, match=re.escape(str(missing))):
        write(missing, [{"a": 1}])


def test_write_jsonl_and_csv_contents(tmp_path: Path) -> None:
    rows: list[dict[str, Any]] = [{"run": 0, "r": 1.5, "s": None},
                                  {"run": 1, "r": math.inf, "extra": "x"}]
    write_jsonl(tmp_path / "m.jsonl", rows)
    lines = (tmp_path / "m.jsonl").read_text().splitlines()
    assert [json.loads(line) for line in lines] == [
        {"run": 0, "r": 1.5, "s": None}, {"run": 1, "r": None, "extra": "x"}]
    write_csv(tmp_path / "m.csv", rows)
    with open(tmp_path / "m.csv", newline="") as f:
        table = list(csv.reader(f))
    assert table == [["run", "r", "s", "extra"], ["0", "1.5", "", ""], ["1", "inf", "", "x"]]


def test_unique_run_dir_never_reuses_a_folder(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    a = unique_run_dir(tmp_path / "runs", "CartPole-v1-ppo")
    b = unique_run_dir(tmp_path / "runs", "CartPole-v1-ppo")
    assert a != b and a.is_dir() and b.is_dir() and a.parent == tmp_path / "runs"
    assert re.fullmatch(r"CartPole-v1-ppo-\d{8}-\d{6}-\d{6}(-\d+)?", a.name)
    frozen = datetime.datetime(2024, 5, 6, 7, 8, 9, 123)
    monkeypatch.setattr(runs, "_clock", lambda: frozen)
    first = unique_run_dir(tmp_path, "run")
    (first / "metrics.jsonl").write_text("{}\n")
    second = unique_run_dir(tmp_path, "run")
    third = unique_run_dir(tmp_path, "run")
    assert first.name == "run-20240506-070809-000123"
    assert second.name == "run-20240506-070809-000123-2"
    assert third.name == "run-20240506-070809-000123-3"
    assert (first / "metrics.jsonl").read_text() == "{}\n"  # the old run is untouched
    assert not any(second.iterdir())
    for bad in ("", "a/b", ".."):
        with pytest.raises(ValueError, match=re.escape(f"stem={bad!r}")):
            unique_run_dir(tmp_path, bad)


# --------------------------------------------------------------------------- curves


def test_fill_gaps_carries_the_last_value_forward() -> None:
    nan = np.nan
    y = np.array([[nan, 1.0, nan, nan, 3.0, nan], [2.0, nan, nan, nan, nan, nan]])
    before = y.copy()
    np.testing.assert_array_equal(
        fill_gaps(y), [[nan, 1.0, 1.0, 1.0, 3.0, 3.0], [2.0, 2.0, 2.0, 2.0, 2.0, 2.0]])
    np.testing.assert_array_equal(y, before)  # input untouched
    np.testing.assert_array_equal(fill_gaps(np.array([nan, nan, 5.0, nan])),
                                  [nan, nan, 5.0, 5.0])
    np.testing.assert_array_equal(fill_gaps(np.array([1, 2])), [1.0, 2.0])
    with pytest.raises(ValueError, match="fill_gaps needs an array"):
        fill_gaps(np.array(1.0))


def test_quantile_band_stays_inside_the_runs() -> None:
    rng = np.random.default_rng(0)
    y = np.minimum(rng.normal(480.0, 60.0, size=(10, 50)), 500.0)  # capped like CartPole
    y[:, 0] = 500.0
    y[3, 5] = np.nan
    _, _, std_high = curve_stats(y, "std")
    assert np.any(std_high > 500.0)  # what users saw: mean + std above the best run
    mid, low, high = curve_stats(y, "quantile")
    assert np.all(high <= np.nanmax(y, axis=0)) and np.all(low >= np.nanmin(y, axis=0))
    np.testing.assert_allclose(mid, np.nanmedian(y, axis=0))
    np.testing.assert_allclose(high[1], np.quantile(y[:, 1], 0.9))
    with pytest.raises(ValueError, match=re.escape("band='iqr' is not one of")):
        curve_stats(y, "iqr")


def test_quantile_band_equals_numpys_nanquantile_bitwise() -> None:
    # curve_stats computes the quantiles in whole-array operations (numpy's nanquantile
    # goes column by column once a NaN is present); they are numpy's, bit for bit.
    rng = np.random.default_rng(1)
    for _ in range(50):
        runs, n = int(rng.integers(1, 9)), int(rng.integers(1, 40))
        y = rng.normal(size=(runs, n)) * 1e3
        y[rng.random((runs, n)) < 0.4] = np.nan  # some columns have no value at all
        for q in (0.0, 0.1, 0.5, 0.9, 1.0):
            _, low, high = curve_stats(y, "quantile", quantiles=(q, q))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # the all-NaN columns
                want = np.nanquantile(y, q, axis=0)
            np.testing.assert_array_equal(low, want)
            np.testing.assert_array_equal(high, want)


@pytest.fixture
def saved_figures(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """The matplotlib Figures the plot functions save, to inspect what was drawn."""
    from matplotlib.figure import Figure

    figures: list[Any] = []
    original = Figure.savefig

    def savefig(self: Any, *args: Any, **kwargs: Any) -> Any:
        figures.append(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return figures


def _band_limits(ax: Any) -> tuple[float, float]:
    """The lowest and highest y of the filled bands (not the error bars' lines)."""
    from matplotlib.collections import PolyCollection

    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert bands
    verts = np.concatenate([p.vertices for c in bands for p in c.get_paths()])
    return float(verts[:, 1].min()), float(verts[:, 1].max())


def test_plot_curves_options(tmp_path: Path, saved_figures: list[Any]) -> None:
    x = np.arange(4.0)
    y = np.array([[1.0, np.nan, 3.0, np.nan], [2.0, np.nan, 4.0, 4.0]])
    # the old positional call still works
    plot_curves(tmp_path / "old.png", {"a": (x, y)}, "steps", "return", "t", (3.0, "ref"),
                "sem")
    assert (tmp_path / "old.png").stat().st_size > 1000
    data = plot_curves(tmp_path / "new.png", {"a": (x, y)}, "steps", "return",
                       band="quantile", fill="carry",
                       points={"greedy": (3.0, 4.0, 3.5, 4.5), "a": (2.0, 1.0, 0.5, 1.5)})
    (curve,) = data.curves
    np.testing.assert_allclose(curve.center, [1.5, 1.5, 3.5, 3.5])  # median, gaps carried
    assert curve.high is not None and np.all(curve.high <= [2.0, 2.0, 4.0, 4.0])
    ax = saved_figures[-1].axes[0]
    assert len(ax.containers) == 2  # two error-bar markers
    assert ax.containers[1].lines[0].get_color() == ax.lines[0].get_color()  # "a": same colour
    assert _band_limits(ax)[1] <= 4.0
    bad: list[tuple[dict[str, Any], str]] = [
        ({"band": "iqr"}, "band='iqr'"), ({"fill": "zero"}, "fill='zero'"),
        ({"center": "mode"}, "center='mode'"), ({"xscale": "symlog"}, "xscale='symlog'"),
    ]
    for kwargs, message in bad:
        with pytest.raises(ValueError, match=re.escape(message) + ".*is not one of"):
            plot_curves(tmp_path / "bad.png", {"a": (x, y)}, "s", "r", **kwargs)
    with pytest.raises(ValueError, match=r"curves\['a'\] has x of shape \(3,\)"):
        plot_curves(tmp_path / "bad.png", {"a": (x[:3], y)}, "s", "r")
    assert not (tmp_path / "bad.png").exists()


def test_plot_training_run_two_configs_three_seeds(tmp_path: Path,
                                                   saved_figures: list[Any]) -> None:
    rng = np.random.default_rng(1)
    x = np.arange(1, 21) * 1000.0
    returns = np.minimum(rng.normal(100.0, 40.0, size=(6, 20)).cumsum(axis=1) / 10, 500.0)
    returns[returns < 0] = np.nan  # iterations where no episode ended
    returns[:, 0] = 1.0
    evals = np.array([10.0, 20.0, 30.0, 100.0, np.nan, 300.0])
    path = tmp_path / "curve.png"
    data = plot_training_run(path, x, returns, ["lr=0.1", "lr=0.01"], 3, eval_returns=evals,
                             title="ppo on CartPole-v1")
    assert path.stat().st_size > 1000
    assert [c.label for c in data.curves] == ["lr=0.1", "lr=0.01"]
    filled = fill_gaps(returns)
    for c, curve in enumerate(data.curves):
        seeds = filled[3 * c:3 * c + 3]
        np.testing.assert_allclose(curve.center, np.nanmedian(seeds, axis=0))
        assert curve.high is not None and curve.low is not None
        assert np.all(curve.high <= np.nanmax(seeds, axis=0) + 1e-9)
        assert np.all(curve.low >= np.nanmin(seeds, axis=0) - 1e-9)
    (p0, p1) = data.points
    assert (p0.center, p0.low, p0.high) == (20.0, 10.0, 30.0)
    assert (p1.center, p1.low, p1.high) == (200.0, 100.0, 300.0)  # the NaN run left out
    assert abs(p0.x - x[-1]) < 0.02 * np.ptp(x) and p0.x != p1.x
    assert "carried forward" in data.ylabel and "training return" in data.ylabel
    (fig,) = saved_figures
    ax = fig.axes[0]
    assert [line.get_label() for line in ax.lines if not line.get_label().startswith("_")] == [
        "lr=0.1", "lr=0.01"]
    from matplotlib.collections import PolyCollection

    assert sum(isinstance(c, PolyCollection) for c in ax.collections) == 2  # a band per config
    assert _band_limits(ax)[1] <= np.nanmax(filled) + 1e-9
    assert len(ax.containers) == 2
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("greedy evaluation" in t for t in legend)
    assert "carried forward" in ax.get_ylabel()

    one = plot_training_run(tmp_path / "one.png", x, returns[:1], ["ppo"], 1)
    assert one.curves[0].high is None and one.points == ()
    with pytest.raises(ValueError, match=re.escape("returns has shape (6, 20)")):
        plot_training_run(tmp_path / "bad.png", x, returns, ["a", "b", "c"], 3)
    with pytest.raises(ValueError, match=re.escape("eval_returns has shape (5,)")):
        plot_training_run(tmp_path / "bad.png", x, returns, ["a", "b"], 3,
                          eval_returns=evals[:5])
