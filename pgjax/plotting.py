"""Learning curves of run folders: ``plot_runs`` (the ``pgjax plot`` command).

One curve per folder and configuration: the mean (median for ``band="quantile"``) over the
configuration's seeds with a band, against environment steps or training wall time. The
folders are read by ``pgjax.runs.read_run_record``; the figure is drawn by
``pgjax.writers.plot_curves``.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pgjax.runs import RunRecord, read_run_record
from pgjax.spec import config_label, configurations, num_seeds_of
from pgjax.writers import BANDS, FILLS, PlotData, fill_gaps, plot_curves, read_jsonl, scalar

X_AXES = ("env_steps", "time")


def _elapsed(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(iterations[K], elapsed_s[K])`` knots of a run's clock, starting at ``(0, 0)``."""
    file = path / "progress.jsonl"
    if not file.is_file():
        raise ValueError(f"{str(path)!r} has no progress.jsonl, so no wall times; plot it "
                         "with x='env_steps'")
    knots: dict[float, float] = {0.0: 0.0}
    for row in read_jsonl(file):
        it, t = scalar(row.get("iteration")), scalar(row.get("elapsed_s"))
        if it is not None and t is not None:
            knots[it] = t  # a repeated iteration (a resume): the last wins
    its = np.array(sorted(knots), np.float64)
    times = np.maximum.accumulate(np.array([knots[i] for i in sorted(knots)], np.float64))
    return its, times


def _folder_curves(run: RunRecord, label: str, x: str, metric: str, fill: str
                   ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """label -> ``(x[N], y[seeds, N])`` for each configuration of one run folder."""
    combos = configurations(run.config)
    num_seeds = num_seeds_of(run.config)
    for r in run.runs:
        if not 0 <= r < len(combos) * num_seeds:
            raise ValueError(
                f"{str(run.path / 'metrics.jsonl')!r} has run {r}, but config.json describes "
                f"{len(combos)} configuration(s) x {num_seeds} seed(s)")
    knots = _elapsed(run.path) if x == "time" else None
    out = {}
    for c, combo in enumerate(combos):
        members = [r for r in run.runs if r // num_seeds == c]
        if not members:
            continue
        iterations = sorted({row["iteration"] for r in members for row in run.runs[r]})
        column = {it: j for j, it in enumerate(iterations)}
        y = np.full((len(members), len(iterations)), np.nan)
        steps = np.full_like(y, np.nan)
        for m, r in enumerate(members):
            rows = run.runs[r]
            cols = [column[row["iteration"]] for row in rows]
            values = np.array([scalar(row.get(metric)) for row in rows], np.float64)
            # Carried forward over the run's own rows only, never past its last row.
            y[m, cols] = fill_gaps(values) if fill == "carry" else values
            steps[m, cols] = np.array([scalar(row.get("env_steps")) for row in rows],
                                      np.float64)
        if knots is not None:
            its = np.asarray(iterations, np.float64)
            xs = np.interp(its, *knots)
            xs[its > knots[0][-1]] = np.nan  # after the last chunk on record: no time known
        else:
            if np.isnan(steps).all():
                raise ValueError(f"{str(run.path / 'metrics.jsonl')!r} has no env_steps "
                                 "metric; plot it with x='time'")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column
                xs = np.nanmean(steps, axis=0)
        keep = np.isfinite(xs)
        name = f"{label}: {config_label(combo)}" if combo else label
        out[name] = (xs[keep], y[:, keep])
    return out


def plot_runs(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    x: str = "env_steps",
    metric: str = "episode_return",
    band: str = "std",
    *,
    fill: str = "carry",
    title: str | None = None,
) -> PlotData:
    """Learning curves of run folders: per configuration, the mean over its seeds and a band.

    Each folder (what ``pgjax train --out`` writes: ``config.json``, ``metrics.jsonl``
    and, for ``x="time"``, ``progress.jsonl``) gives one curve per configuration of its
    sweep (one without a sweep), labelled with the folder's name plus, when swept, the
    configuration's values (``"runA: learning_rate=0.001"``). A curve is drawn over the
    iterations of its seeds: at each iteration the centre and band over the seeds (see
    ``pgjax.writers.curve_stats``) at

    * ``x="env_steps"``: the mean over the seeds of their ``env_steps`` at that iteration;
    * ``x="time"``: the training wall time of that iteration, interpolated linearly
      between the chunk rows of ``progress.jsonl`` (``iteration`` -> ``elapsed_s``, from
      ``(0, 0)``); iterations after the last chunk row are left out.

    Args:
        run_dirs: the run folders, one or more.
        out: the image (its suffix picks the format, ``.png``), replaced atomically.
        x: ``"env_steps"`` or ``"time"``.
        metric: the metric of ``metrics.jsonl`` drawn (``"episode_return"``, ``"loss"``,
            ...).
        band: ``"std"`` (mean +-1 standard deviation of the seeds), ``"sem"`` (mean +-1
            standard error) or ``"quantile"`` (median, 10th-90th percentile).
        fill: ``"carry"`` (a seed's None values, e.g. iterations where no episode ended,
            take its last value; never past its last row) or ``"none"`` (gaps stay).
        title: the title; None: ``"<algo> on <env>"`` of the folders.

    Returns:
        The ``pgjax.writers.PlotData`` drawn; ``curves[k].x`` is ``[N]``, ``center``,
        ``low`` and ``high`` are ``[N]`` (no band for one seed).

    Raises:
        ValueError: no folders; a folder is not a run (no ``config.json`` or
            ``metrics.jsonl``); ``metric`` is not in a folder's metrics (the available
            ones are listed); an unknown ``x``, ``band`` or ``fill``; ``x="time"`` without
            ``progress.jsonl``.
    """
    if x not in X_AXES:
        raise ValueError(f"x={x!r} is not one of {list(X_AXES)}")
    if band not in BANDS:
        raise ValueError(f"band={band!r} is not one of {list(BANDS)}")
    if fill not in FILLS:
        raise ValueError(f"fill={fill!r} is not one of {list(FILLS)}")
    if isinstance(run_dirs, (str, Path)):
        run_dirs = [run_dirs]
    if not run_dirs:
        raise ValueError("run_dirs is empty: name at least one run folder")
    folders = [read_run_record(d) for d in run_dirs]
    for folder in folders:
        if metric not in folder.metrics:
            raise ValueError(f"metric={metric!r} is not in {str(folder.path / 'metrics.jsonl')!r}"
                             f"; available: {', '.join(sorted(folder.metrics)) or 'none'}")
    names = [f.path.resolve().name or str(f.path) for f in folders]
    curves: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for folder, name in zip(folders, names, strict=True):
        label = name if names.count(name) == 1 else str(folder.path)
        for key, curve in _folder_curves(folder, label, x, metric, fill).items():
            while key in curves:  # the same folder named twice
                key += " (again)"
            curves[key] = curve
    if title is None:
        seen = dict.fromkeys(f"{f.config['algo']} on {f.config['env']}" for f in folders
                             if f.config.get("algo") and f.config.get("env"))
        title = "; ".join(seen)
    spread = {"std": "mean +- 1 std", "sem": "mean +- 1 s.e.m.",
              "quantile": "median, 10-90% quantiles"}[band]
    ylabel = f"{metric}\n({spread} over seeds" + \
        ("; gaps carried forward)" if fill == "carry" else ")")
    xlabel = "environment steps" if x == "env_steps" else "training wall time (s)"
    return plot_curves(out, curves, xlabel, ylabel, title=title, band=band)


__all__ = ["X_AXES", "plot_runs"]
