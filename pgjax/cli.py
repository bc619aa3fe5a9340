"""pgjax: train policy-gradient and policy-search methods on JAX environments.

The command line is argument parsing and output on top of pgjax.train and
pgjax.make_trainer.

pgjax train [--config FILE] [--env NAME] [--algo NAME] [--seeds N] [--steps N] [--set KEY=VALUE ...]
[--env-set KEY=VALUE ...] [--sweep KEY=V1,V2 ...] [--import MODULE] [--out DIR] [--overwrite]
[--resume DIR] [--checkpoint-every K] [--keep-checkpoints N] [--tensorboard] [--wandb];
pgjax eval RUN_DIR [--episodes N] [--env NAME | --gymnasium ID] [--render OUT.gif];
pgjax plot RUN_DIR [RUN_DIR ...] --out FIG.png [--x env_steps|time] [--metric NAME];
pgjax envs; pgjax algos [NAME] [--env NAME];
pgjax render [--env NAME] [--env-set KEY=VALUE ...] [--steps N] [--seed S] [--out PATH.gif]
[--overwrite] (one episode of a random policy as a GIF).
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import importlib
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pgjax.spec import DEFAULT_ALGO, DEFAULT_ENV
from pgjax.startup import threefry_choice
from pgjax.types import DependencyError

if TYPE_CHECKING:
    from pgjax.envs.spaces import Box, Discrete

PLUGIN_GROUP = "pgjax.envs"


def _split_item(item: str, flag: str) -> tuple[str, str]:
    key, sep, value = item.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"{flag} {item!r} must have the form key=value")
    return key.strip(), value


def parse_settings(items: Sequence[str], algo: Any, algo_name: str = "this algorithm"
                   ) -> dict[str, Any]:
    """``--set`` items parsed by each setting's declared type.

    Booleans from true/false/yes/no/1/0, integers refuse fractions (``1e5`` is an
    integer), tuples from ``64,64``, ``none`` for optional settings.

    Raises:
        ValueError: naming the setting, the value and what is allowed; unknown names list
            the allowed ones.
    """
    from pgjax.algos import unknown_settings
    from pgjax.settings import parse_text

    declared = algo.settings()
    out: dict[str, Any] = {}
    unknown = []
    for item in items:
        key, text = _split_item(item, "--set")
        if key not in declared:
            unknown.append(key)
            continue
        out[key] = parse_text(declared[key], text)
    if unknown:
        raise unknown_settings(algo_name, algo, unknown)
    return out


def parse_literal(text: str) -> Any:
    """An ``--env-set`` value: true/false, none, a number, a tuple ``a,b`` or a string."""
    low = text.strip().lower()
    if low in ("true", "yes", "false", "no"):
        return low in ("true", "yes")
    if low in ("none", "null"):
        return None
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text
    return value if isinstance(value, int | float | tuple | list) else text


def parse_env_options(items: Sequence[str]) -> dict[str, Any]:
    """``--env-set slip_prob=0.1 max_steps=200`` to ``{"slip_prob": 0.1, "max_steps": 200}``;
    the environment's factory checks each option."""
    out: dict[str, Any] = {}
    for item in items:
        key, text = _split_item(item, "--env-set")
        out[key] = parse_literal(text)
    return out


def parse_sweeps(items: Sequence[str]) -> dict[str, list[float]]:
    """``["lr=1e-4,3e-4"]`` to ``{"lr": [1e-4, 3e-4]}``; ``ValueError`` when malformed."""
    out: dict[str, list[float]] = {}
    for item in items:
        key, _, text = item.partition("=")
        try:
            vals = [float(v) for v in text.split(",") if v.strip()]
        except ValueError:
            vals = []
        if not key.strip() or not vals:
            raise ValueError(f"--sweep {item!r} must have the form key=v1,v2,... with numbers")
        out[key.strip()] = vals
    return out


def compile_cache_dir() -> Path:
    """Where the CLI keeps JAX's persistent compilation cache: ``$PGJAX_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/pgjax/jax`` (``~/.cache/pgjax/jax``)."""
    if os.environ.get("PGJAX_CACHE_DIR"):
        return Path(os.environ["PGJAX_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pgjax" / "jax"


def enable_compile_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache for this process, so a second ``pgjax
    train`` of the same shapes loads its compiled programs instead of compiling them
    (programs that compile in under 0.1 s are not stored). A cache folder already chosen
    through JAX's own ``JAX_COMPILATION_CACHE_DIR`` is kept. Returns the folder, or
    ``None`` (and the run goes on uncached) when it cannot be created."""
    import jax

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    path = compile_cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"pgjax: compilation cache off ({path}: {exc})", file=sys.stderr)
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def load_plugins() -> list[str]:
    """Import the modules of the ``pgjax.envs`` entry-point group (packages that register
    their environments when imported); returns their names."""
    from importlib.metadata import entry_points

    loaded = []
    for ep in entry_points(group=PLUGIN_GROUP):
        try:
            ep.load()
        except Exception as exc:  # a broken plugin must not break the command line
            print(f"pgjax: warning: entry point {ep.name!r} ({ep.value}) failed to load: "
                  f"{type(exc).__name__}: {exc}", file=sys.stderr)
            continue
        loaded.append(ep.name)
    return loaded


def import_modules(names: Sequence[str]) -> None:
    """``--import`` modules (the current folder first on the path), so that environments
    and algorithms they register can be named."""
    if names and os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())
    for name in names:
        try:
            importlib.import_module(name)
        except Exception as exc:
            raise ValueError(f"--import {name!r} failed: {type(exc).__name__}: {exc}") from exc


def _count_or_all(flag: str, text: str | None) -> int | str | None:
    """``--devices`` / ``--run-batch``: ``all`` or a positive integer (``None``: not given;
    the value is checked against the run later)."""
    if text is None or text == "all":
        return text
    if not text.isdigit() or int(text) < 1:
        raise ValueError(f"{flag}={text!r} is not allowed: a positive integer or 'all'")
    return int(text)


def _flag_checks(args: argparse.Namespace) -> None:
    """What argparse cannot say of the flags (the spec checks the values again)."""
    if args.resume:
        changes = [flag for flag, value in (
            ("--config", args.config), ("--set", args.set), ("--sweep", args.sweep),
            ("--env-set", args.env_set), ("--steps", args.steps), ("--out", args.out))
            if value]
        if changes:
            raise ValueError(f"--resume {args.resume!r} continues a run with its own "
                             f"settings; {', '.join(changes)} cannot be given with it")
    for flag, value, least in (("--seeds", args.seeds, 1), ("--seed", args.seed, 0),
                               ("--checkpoint-every", args.checkpoint_every, 1),
                               ("--keep-checkpoints", args.keep_checkpoints, 1)):
        if value is not None and value < least:
            raise ValueError(f"{flag}={value} must be at least {least}")


def run_spec(args: argparse.Namespace) -> Any:
    """The ``RunSpec`` of ``pgjax train``'s flags: a ``--config`` file (or the run a
    ``--resume`` continues) with the flags over it."""
    import pgjax
    from pgjax.planner import resumed_spec
    from pgjax.spec import RunSpec, read_spec_file

    _flag_checks(args)
    options = dict(
        devices=_count_or_all("--devices", args.devices), env_devices=args.env_devices,
        run_batch=_count_or_all("--run-batch", args.run_batch),
        checkpoint_every=args.checkpoint_every, keep_checkpoints=args.keep_checkpoints or 3,
        loggers=tuple(name for name in ("tensorboard", "wandb") if getattr(args, name)),
        wandb_project=args.wandb_project)
    if args.resume:
        given = {"env": args.env, "algo": args.algo, "seed": args.seed,
                 "num_seeds": args.seeds}
        return resumed_spec(args.resume, given, **options)
    base = read_spec_file(args.config) if args.config else RunSpec()
    algo_name = args.algo or base.algo
    algo = pgjax.get_algo(algo_name)
    settings = {**base.settings, **parse_settings(args.set or [], algo, algo_name)}
    if args.steps is not None:
        from pgjax.settings import parse_text

        if "total_steps" not in algo.settings():
            raise ValueError(f"--steps={args.steps} is not allowed for {algo_name}, a "
                             "gradient-free method: its budget is --set num_generations=N")
        settings["total_steps"] = parse_text(algo.settings()["total_steps"], args.steps)
    return base.replace(
        env=args.env or base.env, algo=algo_name, settings=settings,
        env_options={**base.env_options, **parse_env_options(args.env_set or [])},
        seed=base.seed if args.seed is None else args.seed,
        num_seeds=base.num_seeds if args.seeds is None else args.seeds,
        sweep={**base.sweep, **parse_sweeps(args.sweep or [])},
        out=args.out, overwrite=args.overwrite,
        **{**options, "run_batch": options["run_batch"] or base.run_batch})


def _start_processes(args: argparse.Namespace) -> None:
    """Join several processes (``--coordinator`` or ``PGJAX_COORDINATOR``), if asked."""
    from pgjax import distributed

    request = distributed.request_from_environment()
    if args.coordinator is not None or args.num_processes is not None \
            or args.process_id is not None:
        request = distributed.check_request(args.coordinator, args.num_processes,
                                            args.process_id)
    if request is not None:
        if not (args.out or args.resume):
            raise ValueError("several processes need one run folder: give --out (or "
                             "--resume) on every process")
        distributed.initialize(*request)


def _print_result(result: Any, spec: Any) -> None:
    """The lines ``pgjax train`` ends with: each configuration's evaluation, the times."""
    summary = result.summary
    assert summary is not None
    headline = summary["eval_mode"]
    other = "greedy" if headline == "stochastic" else "stochastic"
    eval_n = summary["eval_episodes"]
    best = summary["best_config"]
    for c in summary["configs"]:
        mark = " <- best" if best is not None and c["label"] == best["label"] else ""
        if eval_n == 0:
            print(f"{c['label']}: no evaluation (eval_episodes=0)")
            continue
        print(f"{c['label']}: {headline} return {c['eval_mean']:.1f} +- "
              f"{c['eval_std'] or 0.0:.1f} over {spec.num_seeds} seed(s) (per seed "
              f"{np.round(c['eval_per_seed'], 1).tolist()}); {other} return "
              f"{c[f'{other}_eval_mean']:.1f}{mark}")


def _plot_run(result: Any, out: Path) -> None:
    """``out/learning_curve.png``: the training returns and the final evaluation."""
    from pgjax.writers import plot_training_run

    summary = result.summary
    assert summary is not None
    configs = summary["configs"]
    per_run = (np.array([x for c in configs for x in c["eval_per_seed"]])
               if summary["eval_episodes"] else None)
    labels = [c["label"] for c in configs]
    x = np.atleast_2d(result.metrics["env_steps"]).mean(axis=0)
    curves = np.atleast_2d(result.metrics["episode_return"])
    plot_training_run(out / "learning_curve.png", x, curves, labels,
                      result.config["num_seeds"], eval_returns=per_run,
                      eval_label=f"{summary['eval_mode']} evaluation",
                      title=f"{result.config['algo']} on {result.config['env']}")


def _preload() -> None:
    """Import what the run's first checkpoint writes with (orbax, about 0.2 s) and what
    ``plot_training_run`` draws with (matplotlib, about 0.5 s), and load the plot's fonts,
    off the main thread while it compiles; whatever fails here fails again, and is
    reported, where it is used."""
    with contextlib.suppress(Exception):
        import orbax.checkpoint  # noqa: F401
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        figure = Figure(figsize=(1, 1))
        figure.add_subplot().set_title("pgjax")
        FigureCanvasAgg(figure).draw()
    except Exception:  # noqa: S110
        pass


def folder_name(text: str) -> str:
    """``text`` as one folder name: characters other than letters, digits, ``.``, ``_``
    and ``-`` (the ``/`` of ``brax/ant``) become ``_``."""
    import re

    return re.sub(r"[^A-Za-z0-9._-]", "_", text).strip(".") or "run"


def cmd_train(args: argparse.Namespace) -> int:
    """``pgjax train``: the flags as a RunSpec, its plan printed, run, and the result printed."""
    from pgjax import distributed
    from pgjax.callbacks import ProgressBar
    from pgjax.planner import plan, run
    from pgjax.runs import AlreadyCompleteError, TrainingInterrupted, unique_run_dir
    from pgjax.startup import Phases, process_age_s
    from pgjax.trainer import NonFiniteError

    phases, started = Phases(), time.perf_counter()
    phases.add("start and import", process_age_s() or 0.0)

    # Everything is parsed and checked before anything is compiled or written.
    _start_processes(args)
    primary = distributed.is_primary()
    preload = threading.Thread(target=_preload, daemon=True)
    if primary:  # orbax and matplotlib (for the learning curve) load while it compiles
        preload.start()
    if args.no_cache:
        import jax

        jax.config.update("jax_enable_compilation_cache", False)
    else:
        enable_compile_cache()
    import_modules(args.imports or [])
    try:
        with phases("plan"):
            planned = plan(run_spec(args))
    except AlreadyCompleteError as exc:
        print(f"pgjax: {exc}", file=sys.stderr)
        return 0
    spec = planned.spec
    if spec.out is None and spec.resume is None:
        stem = f"{planned.config['env']}-{planned.config['algo']}-seed{spec.seed}"
        planned = planned.writing_to(unique_run_dir("runs", folder_name(stem)))
    out = planned.spec.resume or planned.spec.out
    assert out is not None
    verb = "resuming" if spec.resume else "output"
    print(f"pgjax: {planned.describe()}; {verb} {out}", file=sys.stderr)
    bar = None if args.quiet or not primary else ProgressBar()
    try:
        result = run(planned, bar, notify=lambda line: print(line, file=sys.stderr),
                     second_eval=True, phases=phases)
    except TrainingInterrupted as exc:
        print(f"pgjax: {exc}", file=sys.stderr)
        return 130
    except NonFiniteError as exc:
        print(f"pgjax: {exc}; the metrics up to it are in {out}/metrics.jsonl and "
              f"{out}/summary.json says where", file=sys.stderr)
        return 3
    if not primary:
        distributed.barrier("pgjax train done")
        return 0
    with phases("learning curve"):
        preload.join()  # matplotlib draws in one thread at a time
        _plot_run(result, out)
    _print_result(result, spec)
    distributed.barrier("pgjax train done")
    summary = result.summary or {}
    print(f"{summary['eval_mode']} evaluation over {summary['eval_episodes']} "
          f"episodes per run; compile {result.timing['compile_s']:.1f}s, run "
          f"{result.timing['run_s']:.1f}s, {result.timing['env_steps_per_s']:,.0f} env "
          f"steps/s; wrote {out}/")
    if args.verbose:
        total = phases.seconds["start and import"] + time.perf_counter() - started
        print(f"pgjax: {phases.line(total)}", file=sys.stderr)
    return 0


def add_plot_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]
                    ) -> argparse.ArgumentParser:
    """Add ``pgjax plot RUN_DIR [RUN_DIR ...] --out FILE [--x env_steps|time] [--metric NAME]
    [--band std|sem|quantile] [--fill carry|none]`` to the ``pgjax`` command's subparsers.

    Args:
        subparsers: what ``parser.add_subparsers()`` returned.

    Returns:
        The ``plot`` parser; its default ``fn`` is ``cmd_plot``.
    """
    from pgjax.plotting import X_AXES
    from pgjax.writers import BANDS, FILLS

    plot = subparsers.add_parser(
        "plot", help="plot the learning curves of run folders (mean and band over seeds)",
        description="Plot learning curves of run folders written by `pgjax train --out`: "
                    "one curve per folder and configuration, the mean (median for "
                    "--band quantile) over its seeds with a band.")
    plot.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run folders")
    plot.add_argument("--out", required=True, metavar="FILE",
                      help="the image to write (.png, .pdf, .svg); folders are created")
    plot.add_argument("--x", default="env_steps", choices=X_AXES,
                      help="x axis: environment steps or training wall time (default "
                           "env_steps)")
    plot.add_argument("--metric", default="episode_return",
                      help="the metric of metrics.jsonl to plot (default episode_return)")
    plot.add_argument("--band", default="std", choices=BANDS,
                      help="band over seeds: +-1 std, +-1 standard error, or 10-90%% "
                           "quantiles around the median (default std)")
    plot.add_argument("--fill", default="carry", choices=FILLS,
                      help="carry a seed's last value over its empty iterations (default) "
                           "or leave gaps")
    plot.set_defaults(fn=cmd_plot)
    return plot


def cmd_plot(args: argparse.Namespace) -> int:
    """Run ``pgjax plot``: write the figure and print what was drawn.

    Returns:
        0.

    Raises:
        ValueError: bad folders or options (see ``plot_runs``), or an unwritable ``--out``.
    """
    import contextlib

    from pgjax.plotting import plot_runs

    out = Path(args.out)
    made = [p for p in (out.parent, *out.parent.parents) if not p.exists()]  # deepest first
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        data = plot_runs(args.run_dirs, out, x=args.x, metric=args.metric, band=args.band,
                         fill=args.fill)
    except BaseException as exc:
        for folder in made:  # a refused plot leaves no empty folders behind
            with contextlib.suppress(OSError):
                folder.rmdir()
        if isinstance(exc, OSError):
            raise ValueError(f"--out {str(out)!r}: {exc}") from exc
        raise
    labels = "; ".join(c.label for c in data.curves)
    print(f"pgjax: wrote {data.path}: {args.metric} against {data.xlabel}, "
          f"{len(data.curves)} curve(s): {labels}", file=sys.stdout)
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    """``pgjax eval RUN_DIR``: mean, std, min and max return of the saved policy."""
    import pgjax
    from pgjax.policies import evaluate_in_gymnasium, evaluate_policy, load_policy
    from pgjax.writers import write_json

    import_modules(args.imports or [])
    for flag, value, least in (("--episodes", args.episodes, 1), ("--seed", args.seed, 0),
                               ("--run", args.run, 0), ("--max-steps", args.max_steps, 1)):
        if value is not None and value < least:
            raise ValueError(f"{flag}={value} must be at least {least}")
    from pgjax.spec import check_seed

    check_seed(args.seed, 1, "--seed")
    if args.env and args.gymnasium:
        raise ValueError("--env and --gymnasium cannot both be given")
    if args.render and not args.render.endswith(".gif"):
        raise ValueError(f"--render {args.render!r} must end in .gif")
    policy = load_policy(args.run_dir, run=args.run, greedy=not args.sample)
    run_dir = Path(args.run_dir)
    out = Path(args.out) if args.out else (run_dir if (run_dir / "config.json").is_file()
                                           else policy.path) / "eval.json"
    if args.gymnasium:
        where = f"gymnasium's {args.gymnasium}"
        returns = evaluate_in_gymnasium(policy, args.gymnasium, num_episodes=args.episodes,
                                        seed=args.seed, max_steps=args.max_steps)
        env = None
    else:
        name = args.env or policy.info.get("env")
        if not name:
            raise ValueError(f"{str(policy.path)!r} does not record its environment: give --env")
        options = {} if args.env else dict(policy.info.get("env_options") or {})
        env, params = pgjax.make(name, **options)
        where = name
        returns = evaluate_policy(policy, env, params, num_episodes=args.episodes,
                                  seed=args.seed, max_steps=args.max_steps)
    stats = {"env": where, "episodes": int(returns.size),
             "mode": "greedy" if policy.greedy else "sampled", "seed": args.seed,
             "mean": float(np.mean(returns)), "std": float(np.std(returns)),
             "min": float(np.min(returns)), "max": float(np.max(returns)),
             "returns": returns.tolist(), "policy": str(policy.path)}
    write_json(out, stats)
    print(f"pgjax: {stats['mode']} policy of {policy.path} on {where}: return "
          f"{stats['mean']:.2f} +- {stats['std']:.2f} (min {stats['min']:.2f}, max "
          f"{stats['max']:.2f}) over {stats['episodes']} episodes; wrote {out}")
    if args.render:
        from pgjax.render import render_episode

        if env is None:
            if not policy.info.get("env"):
                raise ValueError(f"--render: {str(policy.path)!r} does not record its "
                                 "environment")
            env, params = pgjax.make(policy.info["env"],
                                     **dict(policy.info.get("env_options") or {}))
        draw: Any = policy
        if not policy.greedy:  # a sampling policy draws each step with its own key
            import jax

            keys = iter(jax.random.split(jax.random.key(args.seed), 100_000))
            draw = lambda obs: policy(obs, next(keys))  # noqa: E731
        shown = render_episode(env, params, policy=draw, path=args.render, seed=args.seed,
                               max_steps=args.max_steps, overwrite=True)
        print(f"pgjax: one episode ({shown.num_steps} steps, return "
              f"{shown.episode_return:.2f}) drawn to {shown.path}")
    return 0


def cmd_envs(args: argparse.Namespace) -> int:
    import pgjax
    from pgjax.envs.brax import install_problem, table_spec
    from pgjax.envs.gymnax import PREFIX as GYMNAX
    from pgjax.envs.gymnax import listed_spec

    import_modules(args.imports or [])
    names = pgjax.registered_envs()
    problem = install_problem()
    if problem is not None:  # the rows are listed; making one of them would fail
        print(f"pgjax: warning: {problem}", file=sys.stderr)
    width = max(map(len, names), default=0)
    for name, desc in names.items():
        # brax's and gymnax's sizes come from tables: making one would import them
        spec = table_spec(name) or listed_spec(name)
        if spec is None and name.startswith(GYMNAX):  # one that needs a download to make
            print(f"{name:{width}s}  (spaces known once made)  {desc}")
            continue
        spec = spec or pgjax.make(name)[0].spec
        print(f"{name:{width}s}  obs {spec.observation_space.shape}  act "
              f"{space_text(spec.action_space)}  {desc}")
    return 0


def space_text(space: Discrete | Box) -> str:
    """``Discrete(4)``, or ``Box(8,) in [-1.0, 1.0]`` (bounds shown when scalar)."""
    if hasattr(space, "n"):
        return f"Discrete({space.n})"
    bounds = f" in [{space.low}, {space.high}]" if isinstance(space.low, float) else ""
    return f"Box{space.shape}{bounds}"


def algo_listing(name: str, env: str | None = None) -> list[str]:
    """Lines listing every setting of algorithm ``name`` with its default (on ``env``, with
    the per-environment defaults applied) and its meaning."""
    import pgjax
    from pgjax.algos import PRESETS, apply_settings, env_defaults
    from pgjax.settings import describe

    spec = pgjax.get_algo(name)
    extra = env_defaults(spec, env)
    config, hparams, loop = apply_settings(spec, extra, name)
    where = f" on {env}" if env else ""
    lines = [f"{name}: {spec.description}", f"settings{where} (name, default, type, allowed, "
             "meaning); set them with --set name=value or pgjax.train(..., name=value):"]
    lines += describe({"learner": config, "hyperparameters (sweepable)": hparams,
                       "loop": loop})
    if extra:
        lines.append(f"defaults for {env}: " + ", ".join(f"{k}={v}" for k, v in extra.items()))
    known = spec.settings()
    for preset, table in PRESETS.items():
        if all(k in known for k in table):
            lines.append(f"preset {preset!r} (--set preset={preset} or pgjax.train(..., "
                         f"preset={preset!r})): " + ", ".join(f"{k}={v}" for k, v in
                                                            table.items()))
    return lines


def cmd_algos(args: argparse.Namespace) -> int:
    import pgjax
    from pgjax.algos import env_defaults

    import_modules(args.imports or [])
    if args.env is not None:
        pgjax.make(args.env)  # an unknown name fails here, with close matches
    if args.name:
        print("\n".join(algo_listing(args.name, args.env)))
        return 0
    for name, desc in pgjax.registered_algos().items():
        print(f"{name:22s} {desc}")
        if args.env is not None:
            extra = env_defaults(pgjax.get_algo(name), args.env)
            shown = ", ".join(f"{k}={v}" for k, v in extra.items()) or "the algorithm's own"
            print(f"{'':22s}   defaults on {args.env}: {shown}")
    if args.env is None:
        print("\npgjax algos NAME lists the settings of one algorithm; --env NAME shows the "
              "defaults that depend on the environment.")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from pgjax.render import render_episode

    import_modules(args.imports or [])
    if args.seed < 0:
        raise ValueError(f"--seed={args.seed} must be a non-negative integer")
    if args.steps is not None and args.steps < 1:
        raise ValueError(f"--steps={args.steps} must be at least 1")
    out = args.out or f"{args.env.replace('/', '-')}-random-seed{args.seed}.gif"
    result = render_episode(args.env, policy=None, path=out, seed=args.seed,
                            max_steps=args.steps, frame_ms=args.frame_ms,
                            overwrite=args.overwrite, renderer=args.renderer,
                            env_options=parse_env_options(args.env_set or []) or None)
    how = "terminated" if result.terminated else "cut at the step limit"
    also = f" and {result.html_path}" if result.html_path is not None else ""
    print(f"pgjax: {args.env}, random policy, seed {args.seed}: {result.num_steps} steps "
          f"({how}), return {result.episode_return:.2f}; {result.num_frames} frames drawn "
          f"with {result.renderer}; wrote {result.path}{also}")
    return 0


def _train_epilog(argv: Sequence[str]) -> str:
    """The settings of the algorithm named on the command line (or the default one)."""
    algo = DEFAULT_ALGO
    env = None
    for i, word in enumerate(argv):
        if word == "--algo" and i + 1 < len(argv):
            algo = argv[i + 1]
        elif word.startswith("--algo="):
            algo = word.split("=", 1)[1]
        elif word == "--env" and i + 1 < len(argv):
            env = argv[i + 1]
    try:
        return "\n".join(algo_listing(algo, env))
    except ValueError as exc:
        return f"(settings unavailable: {exc})"


def _add_train_parser(sub: Any, argv: Sequence[str]) -> argparse.ArgumentParser:
    """``pgjax train``'s flags (its help lists the named algorithm's settings)."""
    wants_help = "train" in argv and ("-h" in argv or "--help" in argv)
    train = sub.add_parser(
        "train", help="train an algorithm on an environment",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_train_epilog(argv) if wants_help else None)
    train.add_argument("--config", default=None, metavar="FILE",
                       help="run settings from a TOML or JSON file (a run's config.json as "
                            "is); the flags below override it")
    train.add_argument("--env", default=None, help=f"environment (default {DEFAULT_ENV})")
    train.add_argument("--algo", default=None, help=f"algorithm (default {DEFAULT_ALGO})")
    train.add_argument("--seeds", type=int, default=None,
                       help="seeds trained at once with vmap (default 1)")
    train.add_argument("--seed", type=int, default=None,
                       help="first seed; run i uses seed + i (default 0)")
    train.add_argument("--steps", default=None,
                       help="budget of environment steps (total_steps; 1e5 is allowed)")
    train.add_argument("--sweep", action="extend", nargs="+", metavar="KEY=V1,V2,...",
                       help="vmap a grid over numeric hyperparameters")
    train.add_argument("--set", action="extend", nargs="+", metavar="KEY=VALUE",
                       help="learner, hyperparameter or loop settings (listed below)")
    train.add_argument("--env-set", action="extend", nargs="+", metavar="KEY=VALUE",
                       dest="env_set",
                       help="environment options: constructor options, params fields, "
                            "max_steps (e.g. --env-set slip_prob=0.1 max_steps=200)")
    train.add_argument("--out", default=None,
                       help="output folder (default a new runs/<env>-<algo>-seed<seed>-<time>)")
    train.add_argument("--overwrite", action="store_true",
                       help="replace the run in --out (moved aside first, removed when this "
                            "run completes)")
    train.add_argument("--resume", default=None, metavar="RUN_DIR",
                       help="continue a run folder from its last checkpoint, with its own "
                            "settings (bitwise as if it had not stopped)")
    train.add_argument("--checkpoint-every", type=int, default=None, dest="checkpoint_every",
                       metavar="K", help="iterations between checkpoints (default a quarter "
                                         "of the run; the end and Ctrl-C always write one)")
    train.add_argument("--keep-checkpoints", type=int, default=None, dest="keep_checkpoints",
                       metavar="N", help="checkpoints kept (default 3)")
    train.add_argument("--tensorboard", action="store_true",
                       help="write TensorBoard event files to <out>/tensorboard")
    train.add_argument("--wandb", action="store_true",
                       help="log to Weights & Biases (pip install \"pgjax-rl[wandb]\"; "
                            "WANDB_MODE=offline for no network)")
    train.add_argument("--devices", default=None, metavar="N|all",
                       help="run over N devices (all: every device); a mesh of runs x envs "
                            "(default one device)")
    train.add_argument("--env-devices", type=int, default=1, dest="env_devices", metavar="M",
                       help="devices that share one run's environments (default 1: the "
                            "devices split the runs)")
    train.add_argument("--run-batch", default=None, dest="run_batch", metavar="K|all",
                       help="runs one device computes side by side (vmapped); its runs go K "
                            "at a time (default: a group size every device count of this "
                            "machine can use, so they agree to the bit; 1: each run bitwise "
                            "as if trained alone). With --resume: continue in other groups "
                            "(then not bitwise)")
    train.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                       help="join several processes with jax.distributed (also "
                            "PGJAX_COORDINATOR); process 0 writes the run folder")
    train.add_argument("--num-processes", type=int, default=None, dest="num_processes",
                       help="how many processes join (also PGJAX_NUM_PROCESSES)")
    train.add_argument("--process-id", type=int, default=None, dest="process_id",
                       help="this process, 0 .. num-processes - 1 (also PGJAX_PROCESS_ID)")
    train.add_argument("--wandb-project", default=None, dest="wandb_project",
                       help="the W&B project (default wandb's)")
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.add_argument("--verbose", action="store_true",
                       help="at the end, where the wall time went: start and import, plan, "
                            "compile, run, evaluation, policy export, ... (summary.json's "
                            "phases_s has them too)")
    train.add_argument("--no-cache", action="store_true", dest="no_cache",
                       help="do not use JAX's persistent compilation cache (default: on, in "
                            "$PGJAX_CACHE_DIR or the user cache folder)")
    train.set_defaults(fn=cmd_train)
    return train


def _add_render_parser(sub: Any) -> argparse.ArgumentParser:
    """``pgjax render``'s flags."""
    from pgjax.render import RENDERERS

    render = sub.add_parser("render", help="write one episode of a random policy as a GIF")
    render.add_argument("--env", default=DEFAULT_ENV, help=f"environment (default {DEFAULT_ENV})")
    render.add_argument("--env-set", action="extend", nargs="+", metavar="KEY=VALUE",
                        dest="env_set", help="environment options, as for train")
    render.add_argument("--steps", type=int, default=None,
                        help="at most this many steps (default the time limit, else 1000)")
    render.add_argument("--seed", type=int, default=0, help="seed of the episode (default 0)")
    render.add_argument("--out", default=None,
                        help="the GIF (default <env>-random-seed<seed>.gif here); for brax "
                             "the HTML viewer is written beside it")
    render.add_argument("--overwrite", action="store_true", help="replace existing files")
    render.add_argument("--frame-ms", type=int, default=50, dest="frame_ms",
                        help="milliseconds per frame (default 50)")
    render.add_argument("--renderer", default="auto", choices=RENDERERS,
                        help="how brax is drawn: MuJoCo's OpenGL renderer, pgjax's projection "
                             "of the geoms, or the first that works (default auto)")
    render.set_defaults(fn=cmd_render)
    return render


def _add_eval_parser(sub: Any) -> argparse.ArgumentParser:
    """``pgjax eval``'s flags."""
    evaluate = sub.add_parser("eval", help="evaluate a run's saved policy")
    evaluate.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (or a policy folder)")
    evaluate.add_argument("--episodes", type=int, default=100, help="episodes (default 100)")
    evaluate.add_argument("--env", default=None,
                          help="a pgjax environment (default the run's, with its options)")
    evaluate.add_argument("--gymnasium", default=None, metavar="ID",
                          help="run the policy in gymnasium's own environment ID instead")
    evaluate.add_argument("--run", type=int, default=0,
                          help="which run of a several-run folder (default 0)")
    evaluate.add_argument("--sample", action="store_true",
                          help="sample actions (default: greedy, the distribution's mode)")
    evaluate.add_argument("--seed", type=int, default=0, help="seed of the episodes (default 0)")
    evaluate.add_argument("--max-steps", type=int, default=None, dest="max_steps",
                          help="cut of each episode (default the time limit)")
    evaluate.add_argument("--out", default=None,
                          help="the JSON of returns (default RUN_DIR/eval.json)")
    evaluate.add_argument("--render", default=None, metavar="OUT.gif",
                          help="also write one episode as a GIF")
    evaluate.set_defaults(fn=cmd_eval)
    return evaluate


def build_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The ``pgjax`` command's parser: train, envs, algos, render, plot and eval."""
    from pgjax import __version__

    parser = argparse.ArgumentParser(prog="pgjax", description=__doc__.split("\n")[0])
    parser.add_argument("--version", action="version", version=f"pgjax {__version__}")
    sub = parser.add_subparsers(dest="command")
    train = _add_train_parser(sub, argv)
    envs = sub.add_parser("envs", help="list environments")
    envs.set_defaults(fn=cmd_envs)
    algos = sub.add_parser("algos", help="list algorithms, or one algorithm's settings")
    algos.add_argument("name", nargs="?", default=None, help="an algorithm: list its settings")
    algos.add_argument("--env", default=None,
                       help="show the defaults that depend on this environment")
    algos.set_defaults(fn=cmd_algos)
    render = _add_render_parser(sub)
    add_plot_parser(sub)
    evaluate = _add_eval_parser(sub)
    for command in (train, envs, algos, render, evaluate):
        command.add_argument("--import", action="append", dest="imports", metavar="MODULE",
                             help="import a module that registers environments or algorithms")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pgjax`` command."""
    words = list(sys.argv[1:] if argv is None else argv)
    load_plugins()
    parser = build_parser(words)
    args = parser.parse_args(words)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        threefry_choice()  # import pgjax only warned about a bad value
        return int(args.fn(args))
    except (ValueError, DependencyError, OSError) as exc:  # OSError: a disk, a folder
        print(f"pgjax: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
