"""Files a run writes: metric rows as JSONL and CSV, JSON documents, run folders and
learning-curve plots. Written between compiled chunks, never inside ``jit``.

Every file is written to a temporary file in the same folder and then moved into place
with ``os.replace``, so a failure while writing never leaves a truncated file behind.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import numbers
import os
import secrets
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np

BANDS = ("std", "sem", "quantile")
CENTERS = ("mean", "median")
FILLS = ("none", "carry")
XSCALES = ("linear", "log")
QUANTILES = (0.1, 0.9)



def _check_option(name: str, value: object, allowed: Sequence[str]) -> None:
    if value not in allowed:
        raise ValueError(f"{name}={value!r} is not one of {list(allowed)}")


# --------------------------------------------------------------------------- JSON


def scalar(value: Any) -> float | None:
    """``value`` as a float, or None when it is None, NaN or not a number (a string)."""
    if value is None or isinstance(value, str):
        return None
    if isinstance(value, numbers.Real):
        x = float(value)
    elif hasattr(value, "__array__") and np.ndim(value) == 0:  # a 0-d numpy or JAX array
        arr = np.asarray(value)
        if arr.dtype.kind not in "biuf":
            return None
        x = float(arr)
    else:
        return None
    return None if math.isnan(x) else x


def json_safe(x: Any) -> Any:
    """``x`` as plain JSON values: dicts, lists, str, int, float, bool and None.

    Dataclasses (``flax.struct`` ones too) and NamedTuples become dicts of their fields,
    tuples, lists and sets become lists, mapping keys become strings, numpy and JAX
    scalars and arrays become numbers and nested lists, and NaN and +-inf become None
    (JSON has no such numbers). Anything else (a Path, a dtype, a function) becomes
    ``str(x)``.

    Args:
        x: the object.

    Returns:
        A value ``json.dumps(..., allow_nan=False)`` accepts.
    """
    if x is None or isinstance(x, (bool, str)):
        return x
    if isinstance(x, (int, np.integer)) and not isinstance(x, np.bool_):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, (float, np.floating)):
        value = float(x)
        return value if math.isfinite(value) else None
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: json_safe(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, tuple) and hasattr(x, "_asdict"):  # a NamedTuple
        return {str(k): json_safe(v) for k, v in x._asdict().items()}
    if isinstance(x, Mapping):
        return {(k if isinstance(k, str) else str(k)): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, set, frozenset)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray) or (hasattr(x, "__array__") and hasattr(x, "dtype")):
        return _array_json(x)
    if isinstance(x, bytes):
        return x.decode("utf-8", errors="replace")
    return str(x)


def _array_json(x: Any) -> Any:
    try:
        arr = np.asarray(x)
    except Exception:  # a typed JAX PRNG key array: its raw key data
        try:
            import jax

            arr = np.asarray(jax.random.key_data(x))
        except Exception:
            return str(x)
    if arr.dtype.kind == "V":  # bfloat16 and the other ml_dtypes floats
        arr = arr.astype(np.float64)
    if arr.dtype.kind == "c":
        return str(arr.tolist())
    return json_safe(arr.tolist())


@contextlib.contextmanager
def atomic_open(path: str | Path, binary: bool = False, newline: str | None = None
                 ) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; move it onto ``path`` when the block ends.

    On failure the temporary file is removed, ``path`` is left as it was, and an OSError
    (or a ValueError for bad content) naming ``path`` is raised.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    try:
        # "x", not mkstemp: the file gets the usual permissions (umask), not 0600.
        f: IO[Any] = open(  # noqa: SIM115 (closed by `with f` below)
            tmp, "xb" if binary else "x", encoding=None if binary else "utf-8",
            newline=None if binary else newline,
        )
    except OSError as e:
        raise OSError(f"could not write {str(path)!r}: {e}") from e
    try:
        with f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError):
            raise OSError(f"could not write {str(path)!r}: {e}") from e
        if isinstance(e, (ValueError, TypeError)):
            raise ValueError(f"could not write {str(path)!r}: {e}") from e
        raise


def write_json(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as an indented JSON document (through ``json_safe``: NaN -> null).

    Args:
        path: the file, replaced atomically.
        obj: anything ``json_safe`` accepts.

    Raises:
        OSError: naming the file, when it cannot be written.
    """
    try:
        text = json.dumps(json_safe(obj), indent=2, allow_nan=False)
    except (ValueError, TypeError) as e:
        raise ValueError(f"could not write {str(path)!r}: {e}") from e
    with atomic_open(path) as f:
        f.write(text + "\n")


# --------------------------------------------------------------------------- metric rows


def metrics_rows(metrics: Mapping[str, Any], steps_per_iteration: int,
                 first_iteration: int = 0) -> list[dict[str, Any]]:
    """Rows ``{"run", "iteration", "step_slots", name: value}`` from stacked metrics.

    Args:
        metrics: name -> array ``[runs, I]``, or ``[I]`` for one run; all the same shape.
        steps_per_iteration: environment steps per iteration of one run (``step_slots`` is
            ``iteration * steps_per_iteration``).
        first_iteration: iterations before these (a chunk's start).

    Returns:
        ``runs * I`` rows, run-major, iterations counted from ``first_iteration + 1``;
        values are floats, NaN becomes None.

    Raises:
        ValueError: a metric is not 1-D or 2-D, or the shapes differ.
    """
    arrays = {k: np.asarray(v) for k, v in metrics.items()}
    if not arrays:
        return []
    first_name, first = next(iter(arrays.items()))
    for k, v in arrays.items():
        if v.ndim not in (1, 2) or v.shape != first.shape:
            raise ValueError(
                f"metrics[{k!r}] has shape {v.shape}; every metric must have the shape "
                f"[runs, iterations] or [iterations] of metrics[{first_name!r}], {first.shape}"
            )
    if first.ndim == 1:
        arrays = {k: v[None] for k, v in arrays.items()}
    values = {k: v.astype(np.float64).tolist() for k, v in arrays.items()}
    num_runs, num_iterations = next(iter(arrays.values())).shape
    rows = []
    for run in range(num_runs):
        for it in range(num_iterations):
            n = first_iteration + it + 1
            row: dict[str, Any] = {"run": run, "iteration": n,
                                   "step_slots": n * steps_per_iteration}
            for k, v in values.items():
                x = v[run][it]
                row[k] = None if x != x else x  # x != x: NaN
            rows.append(row)
    return rows


def write_jsonl(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Write one JSON object per line (through ``json_safe``: NaN and +-inf -> null).

    Args:
        path: the file, replaced atomically.
        rows: the objects.

    Raises:
        OSError: naming the file, when it cannot be written.
        ValueError: naming the file, when a row cannot be written.
    """
    with atomic_open(path) as f:
        f.write(jsonl_text(rows))


def jsonl_text(rows: Sequence[Mapping[str, Any]]) -> str:
    """The JSONL lines of ``rows`` (through ``json_safe``), as ``write_jsonl`` writes them
    and a run folder appends them."""
    return "".join(json.dumps(json_safe(row), allow_nan=False) + "\n" for row in rows)


def csv_text(rows: Sequence[Mapping[str, Any]], keys: Sequence[str], header: bool) -> str:
    """The CSV lines of ``rows`` over the columns ``keys`` (empty cells for missing values
    and None), with the header line first when ``header``: as ``write_csv`` writes them and
    a run folder appends them."""
    import csv
    import io

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(keys))
    if header:
        writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in keys})
    return buf.getvalue()


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """The objects of a JSONL file; a broken last line (a killed writer) is left out.

    Raises:
        ValueError: the file cannot be read, or a line before the last is not a JSON
            object.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise ValueError(f"cannot read {str(path)!r}: {exc}") from exc
    out = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except ValueError as exc:
            if n == len(lines):
                break
            raise ValueError(f"{str(path)!r} line {n} is not JSON: {exc}") from exc
        if not isinstance(obj, dict):
            raise ValueError(f"{str(path)!r} line {n} is not a JSON object")
        out.append(obj)
    return out


def write_csv(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Write rows as CSV with a header of all keys (empty cells for missing values and None).

    Args:
        path: the file, replaced atomically.
        rows: the rows; the header lists their keys in order of first appearance.

    Raises:
        OSError: naming the file, when it cannot be written.
        ValueError: naming the file, when a row cannot be written.
    """
    with atomic_open(path, newline="") as f:  # inside: a bad row names the file too
        keys: list[str] = []
        seen: set[str] = set()
        for row in rows:
            for k in row:
                if k not in seen:
                    seen.add(k)
                    keys.append(k)
        f.write(csv_text(rows, keys, header=True))


# --------------------------------------------------------------------------- run folders


# --------------------------------------------------------------------------- curves


def fill_gaps(y: np.ndarray) -> np.ndarray:
    """Carry the last non-NaN value forward along the last axis.

    A learning curve is NaN at the iterations where no episode ended; carried forward it
    shows the return of the last finished episode instead. Leading NaNs stay NaN.

    Args:
        y: ``[..., N]`` values, e.g. ``[runs, N]`` or ``[N]``.

    Returns:
        A new float array of the same shape; ``y`` is not changed.

    Raises:
        ValueError: ``y`` is a scalar.
    """
    y = np.asarray(y)
    if y.ndim == 0:
        raise ValueError(f"y has shape {y.shape}; fill_gaps needs an array [..., N]")
    if not np.issubdtype(y.dtype, np.floating):
        y = y.astype(np.float64)
    known = ~np.isnan(y)
    index = np.where(known, np.arange(y.shape[-1]), -1)
    index = np.maximum.accumulate(index, axis=-1)
    out = np.take_along_axis(y, np.maximum(index, 0), axis=-1)
    out[index < 0] = np.nan
    return out


def curve_stats(
    y: np.ndarray, band: str = "std", center: str | None = None,
    quantiles: tuple[float, float] = QUANTILES,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A centre line and a band over runs, ignoring NaNs.

    Args:
        y: ``[runs, N]`` (or ``[N]``, one run).
        band: ``"std"`` (centre +-1 standard deviation of the runs), ``"sem"`` (+-1
            standard error of the mean) or ``"quantile"`` (the ``quantiles`` of the runs,
            10th to 90th percentile by default: never outside the runs' range).
        center: ``"mean"`` or ``"median"``; ``None`` is the median for ``"quantile"``,
            else the mean.
        quantiles: ``(low, high)`` for ``band="quantile"``, in [0, 1].

    Returns:
        ``(center[N], low[N], high[N])``; NaN where no run has a value.
    """
    _check_option("band", band, BANDS)
    if center is None:
        center = "median" if band == "quantile" else "mean"
    _check_option("center", center, CENTERS)
    q_low, q_high = quantiles
    if not 0.0 <= q_low <= q_high <= 1.0:
        raise ValueError(f"quantiles={quantiles!r} must satisfy 0 <= low <= high <= 1")
    y = np.atleast_2d(np.asarray(y, np.float64))
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # columns where every run is NaN
        mid = np.nanmean(y, axis=0) if center == "mean" else np.nanmedian(y, axis=0)
        if band == "quantile":
            low, high = _nanquantile(y, q_low), _nanquantile(y, q_high)
        else:
            spread = np.nanstd(y, axis=0)
            if band == "sem":
                spread = spread / np.sqrt(np.maximum(np.sum(np.isfinite(y), axis=0), 1))
            low, high = mid - spread, mid + spread
    return mid, low, high


def _nanquantile(y: np.ndarray, q: float) -> np.ndarray:
    """``np.nanquantile(y, q, axis=0)`` (its default linear method) for ``y[runs, N]``, in
    whole-array operations: numpy's own goes column by column once a NaN is present (0.2 s
    for a 1,000-point learning curve)."""
    ordered = np.sort(y, axis=0)  # NaNs last
    n = np.sum(~np.isnan(y), axis=0)
    h = (np.maximum(n, 1) - 1) * q
    lo = np.floor(h).astype(np.int64)
    hi = np.minimum(lo + 1, np.maximum(n - 1, 0))
    a = np.take_along_axis(ordered, lo[None], axis=0)[0]
    b = np.take_along_axis(ordered, hi[None], axis=0)[0]
    t = h - lo
    out = np.where(t >= 0.5, b - (b - a) * (1 - t), a + (b - a) * t)  # numpy's lerp
    return np.where(n > 0, out, np.nan)


class Curve(NamedTuple):
    """One drawn curve: its centre line ``center[N]`` at ``x[N]`` and its band
    ``low[N]``..``high[N]`` (``None`` when no band was drawn: one run)."""

    label: str
    x: np.ndarray
    center: np.ndarray
    low: np.ndarray | None
    high: np.ndarray | None


class Point(NamedTuple):
    """One drawn marker at ``(x, center)`` with an error bar from ``low`` to ``high``."""

    label: str
    x: float
    center: float
    low: float
    high: float


class PlotData(NamedTuple):
    """What a plot function drew, for tests and for anyone re-plotting it."""

    path: Path
    curves: tuple[Curve, ...]
    points: tuple[Point, ...]
    xlabel: str
    ylabel: str


def plot_curves(
    path: str | Path,
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    xlabel: str,
    ylabel: str,
    title: str = "",
    hline: tuple[float, str] | None = None,
    band: str = "std",
    xscale: str = "linear",
    *,
    center: str | None = None,
    fill: str = "none",
    points: Mapping[str, tuple[float, float, float, float]] | None = None,
) -> PlotData:
    """Plot a centre line per curve with a band over its runs, and optional markers.

    Args:
        path: the image; its suffix picks the format (``.png``), replaced atomically.
        curves: label -> ``(x[N], y[runs, N])`` (or ``y[N]``); NaNs are ignored. No band
            is drawn for one run.
        xlabel, ylabel, title: labels.
        hline: optional ``(y, label)`` dashed reference line.
        band: ``"std"`` (+-1 standard deviation of the runs), ``"sem"`` (+-1 standard error
            of the mean) or ``"quantile"`` (10th to 90th percentile of the runs, which
            never goes beyond the best or the worst run, unlike mean + std).
        xscale: ``"linear"`` or ``"log"`` (for curves whose lengths differ tenfold).
        center: ``"mean"`` or ``"median"``; ``None``: the median for ``"quantile"``,
            else the mean.
        fill: ``"none"`` or ``"carry"`` (NaN gaps of each run carried forward first, see
            ``fill_gaps``).
        points: label -> ``(x, mean, low, high)``, drawn as markers with error bars from
            low to high (a greedy evaluation at the end of training, say); a point
            labelled as a curve takes its colour.

    Returns:
        The ``PlotData`` drawn.

    Raises:
        ValueError: an unknown option, or ``x`` and ``y`` of a curve do not match.
    """
    _check_option("band", band, BANDS)
    if center is not None:
        _check_option("center", center, CENTERS)
    _check_option("fill", fill, FILLS)
    _check_option("xscale", xscale, XSCALES)
    drawn = []
    for label, (x, y) in curves.items():
        x = np.asarray(x, np.float64)
        y = np.atleast_2d(np.asarray(y, np.float64))
        if x.ndim != 1 or y.ndim != 2 or y.shape[1] != x.shape[0]:
            raise ValueError(
                f"curves[{label!r}] has x of shape {x.shape} and y of shape {y.shape}; "
                "expected x[N] and y[runs, N] (or y[N])"
            )
        if fill == "carry":
            y = fill_gaps(y)
        mid, low, high = curve_stats(y, band, center)
        banded = y.shape[0] > 1
        drawn.append(Curve(label, x, mid, low if banded else None, high if banded else None))
    marks = [Point(label, *(float(v) for v in p)) for label, p in (points or {}).items()]
    return _render(path, drawn, marks, xlabel, ylabel, title, hline, xscale)


def _checked_evals(eval_returns: Any, num_runs: int) -> np.ndarray | None:
    """``eval_returns`` as ``[num_runs]`` floats (``None`` stays ``None``)."""
    if eval_returns is None:
        return None
    evals = np.asarray(eval_returns, np.float64).reshape(-1)
    if evals.shape != (num_runs,):
        raise ValueError(f"eval_returns has shape {np.shape(eval_returns)}; expected "
                         f"[{num_runs}] (one mean greedy return per run)")
    return evals


def plot_training_run(
    path: str | Path,
    x: np.ndarray,
    returns: np.ndarray,
    configs: Sequence[str],
    seeds_per_config: int,
    eval_returns: np.ndarray | None = None,
    eval_label: str = "greedy evaluation",
    title: str = "",
    ylabel: str = "training return",
    xlabel: str = "environment steps",
) -> PlotData:
    """Plot the training returns of a run of one or more configurations x seeds.

    One curve per configuration: the median over its seeds, with the 10th-90th percentile
    band of its seeds when it has more than one; iterations where a seed finished no
    episode carry its last finished episode's return forward. The greedy evaluation at the
    end of training is drawn per configuration at the last ``x`` as a marker at the mean
    over seeds with an error bar from the worst to the best seed (markers of several
    configurations are set slightly apart so they do not hide each other).

    Args:
        path: the image (``.png``), replaced atomically.
        x: ``[N]`` environment steps.
        returns: ``[runs, N]`` training returns (sampled actions; NaN where no episode
            ended), ``runs = len(configs) * seeds_per_config``, configuration-major: run
            ``r`` belongs to ``configs[r // seeds_per_config]``.
        configs: a label per configuration, e.g. ``["learning_rate=0.001", ...]`` or
            ``["ppo"]``.
        seeds_per_config: seeds of each configuration.
        eval_returns: ``[runs]`` mean greedy return of each run, or ``None``; NaN runs
            (no evaluation episodes) are left out.
        eval_label: the legend entry of the evaluation markers.
        title: the title.
        ylabel: what the returns are; the plot adds that gaps are carried forward.
        xlabel: the x-axis label.

    Returns:
        The ``PlotData`` drawn.

    Raises:
        ValueError: the shapes do not match ``configs`` and ``seeds_per_config``.
    """
    configs = list(configs)
    if not configs:
        raise ValueError("configs=[] must name at least one configuration")
    if not isinstance(seeds_per_config, (int, np.integer)) or seeds_per_config < 1:
        raise ValueError(f"seeds_per_config={seeds_per_config!r} must be an integer >= 1")
    spc = int(seeds_per_config)
    num_runs = len(configs) * spc
    x = np.asarray(x, np.float64)
    y = np.asarray(returns, np.float64)
    if y.ndim == 1 and num_runs == 1:
        y = y[None]
    if x.ndim != 1 or y.shape != (num_runs, x.shape[0]):
        raise ValueError(
            f"returns has shape {y.shape} and x {x.shape}; expected returns "
            f"[{num_runs}, N] (len(configs)={len(configs)} x seeds_per_config={spc}) "
            "and x [N]"
        )
    evals = _checked_evals(eval_returns, num_runs)
    y = fill_gaps(y)
    drawn, marks = [], []
    finite_x = x[np.isfinite(x)]
    span = float(np.ptp(finite_x)) if finite_x.size else 0.0
    for c, label in enumerate(configs):
        runs = slice(c * spc, (c + 1) * spc)
        mid, low, high = curve_stats(y[runs], "quantile", "median")
        banded = spc > 1
        drawn.append(Curve(label, x, mid, low if banded else None, high if banded else None))
        if evals is not None and x.size:
            seeds = evals[runs][np.isfinite(evals[runs])]
            if seeds.size:
                dodge = (c - (len(configs) - 1) / 2) * 0.012 * span
                marks.append(Point(label, float(x[-1] + dodge), float(seeds.mean()),
                                   float(seeds.min()), float(seeds.max())))
    legend_title = (f"median of {spc} seeds, 10-90% band" if spc > 1 else "")
    return _render(
        path, drawn, marks, xlabel, f"{ylabel}\n(sampled; last finished episode carried forward)",
        title, None, "linear", legend_title=legend_title,
        points_label=f"{eval_label} (mean, min-max over seeds)" if spc > 1 else eval_label,
    )


def _render(
    path: str | Path, curves: Sequence[Curve], points: Sequence[Point], xlabel: str,
    ylabel: str, title: str, hline: tuple[float, str] | None, xscale: str,
    legend_title: str = "", points_label: str | None = None,
) -> PlotData:
    """Draw and save. ``points_label``: one legend entry for all points, each point coloured
    as the curve of its label; ``None``: each point is its own legend entry."""
    # A Figure without pyplot: no global backend switch (a notebook keeps its inline
    # backend) and nothing to close.
    from matplotlib import rcParams
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    colors = rcParams["axes.prop_cycle"].by_key().get("color", ["C0"])
    color_of = {c.label: colors[i % len(colors)] for i, c in enumerate(curves)}
    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    for curve in curves:
        color = color_of[curve.label]
        ax.plot(curve.x, curve.center, label=curve.label, color=color)
        if curve.low is not None and curve.high is not None:
            ax.fill_between(curve.x, curve.low, curve.high, alpha=0.2, color=color, lw=0)
    extra = len(curves)
    for point in points:
        if point.label not in color_of:
            color_of[point.label] = colors[extra % len(colors)]
            extra += 1
        yerr = [[max(point.center - point.low, 0.0)], [max(point.high - point.center, 0.0)]]
        ax.errorbar([point.x], [point.center], yerr=yerr, fmt="o", capsize=4, ms=6,
                    color=color_of[point.label], mec="k", mew=0.6,
                    label=point.label if points_label is None else None)
    if hline is not None:
        ax.axhline(hline[0], ls="--", color="k", lw=1, label=hline[1])
    handles, labels = ax.get_legend_handles_labels()
    if points and points_label is not None:
        # One legend entry for markers coloured per curve; the proxy is not drawn.
        shades = {color_of[p.label] for p in points}
        shade = shades.pop() if len(shades) == 1 else "0.5"
        handles.append(Line2D([], [], marker="o", ls="none", color=shade, mec="k", mew=0.6))
        labels.append(points_label)
    ax.set_xscale(xscale)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.legend(handles, labels, loc="best", fontsize=8, title=legend_title or None,
              title_fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fmt = path.suffix[1:].lower() or "png"
    with atomic_open(path, binary=True) as f:
        fig.savefig(f, format=fmt, dpi=110)
    return PlotData(path, tuple(curves), tuple(points), xlabel, ylabel)
