"""``plan(spec)`` builds a run once; ``run(plan)`` executes it.

``plan`` resolves and checks everything a ``RunSpec`` describes before anything is
compiled or written: the environment, the method with the run's shape, the trainer, the
device layout, the batched program over the runs, their keys and hyperparameters, the
resolved ``run_batch`` and the memory check; ``Plan.describe()`` says what will run.
``run`` drives the plan's program (in a run folder when the spec has ``out`` or
``resume``) and returns a ``Result``. ``pgjax.train(...)`` is ``run(plan(RunSpec(...)))``
and the CLI is parse -> spec -> plan -> print -> run -> print.

Seeds: run ``c * num_seeds + i`` is configuration ``c`` of ``spec.combos()`` with
``jax.random.key(seed + i)``, so each run equals ``train(seed=seed + i)`` with that
configuration.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.algos import (
    AlgoSpec,
    apply_settings,
    env_defaults,
    get_algo,
    preset_settings,
    registered_algos,
    used_settings,
)
from pgjax.envs.core import Environment
from pgjax.envs.registry import make, registered_envs
from pgjax.export import export_policy
from pgjax.sharding import DeviceLayout, device_layout, place_carry
from pgjax.spec import RUN_KEYS, SEED_LIMIT, RunSpec, check_seed
from pgjax.startup import Phases, default_run_devices
from pgjax.trainer import (
    BatchedTrainer,
    Progress,
    SearchTrainConfig,
    Timing,
    Trainer,
    TrainOutput,
    drive,
    resolved_run_batch,
    run_shape,
    sweep_grid,
)
from pgjax.types import Array, Learner, PRNGKey, RunShape

if TYPE_CHECKING:
    from pgjax.runs import MetricLogger

EnvArg = str | tuple[Environment, Any]
MAX_ITERATIONS = 2**31 - 1  # the trainer's iteration counter is int32
AlgoArg = str | AlgoSpec


def _resolve_env(env: EnvArg, env_options: Mapping[str, Any] | None
                 ) -> tuple[Environment, Any, str | None]:
    if isinstance(env, str):
        built, params = make(env, **dict(env_options or {}))
        return built, params, env
    if (isinstance(env, tuple) and len(env) == 2 and isinstance(env[0], Environment)):
        if env_options:
            raise ValueError("env_options is not allowed with an (env, params) pair: give "
                             "the options to pgjax.make instead")
        name = env[0].name if env[0].name in registered_envs() else None
        return env[0], env[1], name
    raise ValueError(f"env={env!r} is not allowed: a registered name (see pgjax.envs) or "
                     "an (env, params) pair from pgjax.make")


def algo_name(algo: AlgoArg) -> str:
    """The registered name of ``algo`` (an ``AlgoSpec``'s base, or ``"custom"``)."""
    return _resolve_algo(algo)[1]


def _resolve_algo(algo: AlgoArg) -> tuple[AlgoSpec, str]:
    if isinstance(algo, str):
        return get_algo(algo), algo
    if isinstance(algo, AlgoSpec):
        names = [n for n in registered_algos() if get_algo(n) is algo]
        return algo, names[0] if names else (algo.base or "custom")
    raise ValueError(f"algo={algo!r} is not allowed: a registered name (see pgjax.algos) or "
                     "an AlgoSpec")


@dataclass(frozen=True)
class Built:
    """Everything ``make_trainer`` resolved: the trainer, its settings and their origin."""

    trainer: Trainer
    hparams: Any
    algo: AlgoSpec
    algo_name: str
    env_name: str | None
    env_options: dict[str, Any]
    settings: dict[str, Any]  # every declared setting's value


def build(env: EnvArg, algo: AlgoArg, env_options: Mapping[str, Any] | None = None,
          num_runs: int = 1, **settings: Any) -> Built:
    """Resolve and validate everything, build the learner with the run's shape and the
    trainer, and check it for ``num_runs`` batched runs; nothing is compiled.
    ``make_trainer`` and ``plan`` both start here."""
    env_obj, env_params, env_name = _resolve_env(env, env_options)
    spec, name = _resolve_algo(algo)
    preset = settings.pop("preset", None)
    defaults, presets = env_defaults(spec, env_name), preset_settings(spec, name, preset)
    merged = {**defaults, **presets, **settings}
    try:
        config, hparams, loop = apply_settings(spec, merged, name)
        if spec.rollout_mode == "candidates":
            learner, shape = _build_search(env_obj, spec, config, loop, name)
        else:
            shape = run_shape(loop, spec.rollout_mode == "episodes",
                              env_obj.max_episode_steps)
            _check_iterations(shape, settings.get("total_steps"))
            learner = spec.make(env_obj.spec, config, shape)
    except ValueError as err:
        origins = {**{k: f"{name}'s default on {env_name} (`pgjax algos {name} --env "
                       f"{env_name}` lists them)" for k in defaults},
                   **{k: f"the {preset} preset's" for k in presets}}
        noted = _with_origins(err, merged, settings, origins)
        if noted is err:
            raise
        raise noted from err
    if learner.rollout_mode != spec.rollout_mode:
        raise ValueError(f"{name}: the learner's rollout_mode {learner.rollout_mode!r} "
                         f"differs from its AlgoSpec's {spec.rollout_mode!r}")
    used = used_settings(config, hparams, loop)
    trainer = Trainer(env_obj, env_params, learner, loop, shape, used)
    trainer.check(hparams, num_runs)
    return Built(trainer, hparams, spec, name, env_name, dict(env_options or {}), used)


def _with_origins(err: ValueError, merged: Mapping[str, Any], given: Mapping[str, Any],
                  origins: Mapping[str, str]) -> ValueError:
    """``err`` with where each value it names (``name=``) came from, for the values the
    caller did not give (``origins``: the environment's defaults, the preset); ``err``
    itself where it names none."""
    notes = [f"{k}={merged[k]!r} is {where}" for k, where in origins.items()
             if k not in given and re.search(rf"\b{k}=", str(err))]
    if not notes:
        return err
    return ValueError(f"{err}; {'; '.join(notes)}: set it to change it")


def _check_iterations(shape: RunShape, total_steps: Any) -> None:
    if shape.num_iterations > MAX_ITERATIONS:
        per = max(1, shape.num_envs * shape.num_steps)
        raise ValueError(f"total_steps={total_steps!r} is not allowed: it makes "
                         f"{shape.num_iterations:,} iterations of {per:,} steps, and a run has "
                         f"at most {MAX_ITERATIONS:,} (its iteration counter is int32): at "
                         f"most {MAX_ITERATIONS * per:,} steps here")


def _build_search(env: Environment, spec: AlgoSpec, config: Any, loop: Any, name: str
                  ) -> tuple[Learner, RunShape]:
    """A gradient-free learner and its shape: ``P x E`` environments (known once the
    searcher knows the policy's size), episodes cut at ``max_steps``, ``num_generations``
    iterations."""
    if not isinstance(loop, SearchTrainConfig):
        raise ValueError(f"{name}: a 'candidates' algorithm needs a SearchTrainConfig, "
                         f"got {type(loop).__name__}")
    num_steps = loop.max_steps or env.max_episode_steps
    if num_steps is None:
        raise ValueError(f"max_steps=None is not allowed on {env.name}, which has no time "
                         "limit: give max_steps, the cut of the candidates' episodes")
    learner = spec.make(env.spec, config, RunShape(0, int(num_steps), loop.num_generations))
    if learner.loop is None or learner.loop.num_envs is None:
        raise ValueError(f"{name}: a 'candidates' learner needs its own loop, which fixes "
                         "its environments (a SearchLoop)")
    return learner, RunShape(int(learner.loop.num_envs), int(num_steps),
                             int(loop.num_generations))


def run_keys(seed: int, num_seeds: int, num_configs: int = 1) -> PRNGKey:
    """The keys of ``num_configs x num_seeds`` runs: run ``c * num_seeds + i`` uses
    ``jax.random.key(seed + i)``, ``[runs]``."""
    seeds = np.tile(np.arange(int(seed), int(seed) + int(num_seeds)), int(num_configs))
    return jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.uint32))


@dataclass(frozen=True)
class Plan:
    """A run built once, ready to ``run``; nothing is compiled or written yet.

    Attributes:
        spec: the run as given.
        built: the trainer and the settings it resolved.
        program: the trainer on its devices (a ``BatchedTrainer`` for several runs).
        key: the run key, or ``[runs]`` keys.
        hparams: the hyperparameters (``[runs]`` leaves under a sweep).
        combos: the configurations (``[{}]`` without a sweep).
        config: the ``config.json`` of the run (``Result.config``).
        batched: whether the outputs have a leading run axis.
    """

    spec: RunSpec
    built: Built
    program: Trainer | BatchedTrainer
    key: PRNGKey
    hparams: Any
    combos: list[dict[str, float]]
    config: dict[str, Any]
    batched: bool

    @property
    def num_runs(self) -> int:
        return self.spec.num_runs

    @property
    def layout(self) -> DeviceLayout | None:
        return self.program.layout

    def writing_to(self, out: str | Path) -> Plan:
        """This plan writing its run folder to ``out`` (nothing is built again)."""
        return dataclasses.replace(self, spec=self.spec.replace(out=Path(out)))

    def describe(self) -> str:
        """What will run: ``"ppo on CartPole-v1, 1 configuration(s) x 1 seed(s), 977
        iterations of 4 envs x 128 steps = 500,224 steps per run"``."""
        trainer = self.built.trainer
        shape = trainer.loop.describe(trainer)
        layout = self.layout
        where = "" if layout is None else (
            f", on {layout.runs * layout.envs} devices" + (
                " (one per core; PGJAX_HOST_DEVICES=off for one)"
                if self.spec.devices is None else ""))
        return (f"{self.config['algo']} on {self.config['env']}, {len(self.combos)} "
                f"configuration(s) x {self.spec.num_seeds} seed(s), {shape}{where}")


def plan(spec: RunSpec) -> Plan:
    """Build everything ``spec`` describes, once, and check it; nothing is compiled.

    Raises:
        ValueError: for any bad setting, device layout or ``run_batch``.
    """
    num_runs = spec.num_runs
    devices = spec.devices
    if devices is None and spec.env_devices == 1:  # before anything starts JAX's backend
        devices = default_run_devices(num_runs, spec.run_batch)
    built = build(spec.env, spec.algo, spec.env_options, num_runs, **spec.settings)
    layout = device_layout(devices, spec.env_devices, num_runs=num_runs,
                           num_envs=built.trainer.num_envs if built.trainer.loop.splits_envs
                           else None)
    trainer = built.trainer.on_devices(layout)
    hparams = built.hparams
    combos: list[dict[str, float]] = [{}]
    if spec.sweep:
        hparams, combos = sweep_grid(hparams, {k: list(v) for k, v in spec.sweep.items()},
                                     spec.num_seeds)
    batched = num_runs > 1 or bool(spec.sweep)
    if batched:
        program: Trainer | BatchedTrainer = BatchedTrainer(
            trainer, num_runs, 0 if spec.sweep else None, spec.run_batch)
        key: PRNGKey = run_keys(spec.seed, spec.num_seeds, len(combos))
    else:
        resolved_run_batch(spec.run_batch, 1, layout)  # checked alike; one run is unbatched
        program, key = trainer, jax.random.key(spec.seed)
    if layout is not None:
        key, hparams = place_inputs(layout, key, hparams, batched, bool(spec.sweep))
    resolved = spec.replace(
        env=built.env_name or built.trainer.env.name, algo=built.algo_name,
        settings=built.settings,
        run_batch=program.run_batch if isinstance(program, BatchedTrainer) else None)
    return Plan(spec, built, program, key, hparams, combos, resolved.to_config(), batched)


def place_inputs(layout: DeviceLayout, key: PRNGKey, hparams: Any, batched: bool,
                 swept: bool) -> tuple[PRNGKey, Any]:
    """The run keys split over the mesh's ``runs`` axis (replicated for one run), the
    hyperparameters too when they are swept (one configuration per run)."""
    from pgjax.distributed import to_mesh

    split = layout.runs_sharding() if batched and layout.runs > 1 else layout.replicated()
    return to_mesh(key, split), to_mesh(hparams, split if swept else layout.replicated())


def resumed_spec(path: str | Path, given: Mapping[str, Any], **options: Any) -> RunSpec:
    """The run recorded in the run folder ``path``, after checking that whatever was also
    given equals it; ``options`` (devices, callbacks' folder options) are added.

    Args:
        path: the run folder.
        given: ``env``, ``algo``, ``seed``, ``num_seeds``, ``sweep``, ``env_options`` and
            settings that were given besides (``None``: not given). An ``(env, params)``
            pair or an ``AlgoSpec`` is kept once its name matches the run's.

    Raises:
        ValueError: not a run folder, or a given value differs from the run's (naming it).
    """
    from pgjax.runs import check_not_complete, read_run_config
    from pgjax.writers import json_safe

    config = read_run_config(path)
    where = f"resume={str(path)!r} is a run of {config['algo']} on {config['env']}"
    env, algo = given.get("env"), given.get("algo")
    if env is not None:
        name = env if isinstance(env, str) else getattr(env[0], "name", env)
        if name != config["env"]:
            raise ValueError(f"{where}, not on {name!r}: resume it without env, or train "
                             "a new run")
    if algo is not None:
        name = algo if isinstance(algo, str) else algo_name(algo)
        if name != config["algo"]:
            raise ValueError(f"{where}, not of {name!r}: resume it without algo, or train a "
                             "new run")
    for key, value in given.items():
        if key in ("env", "algo") or (value is None and key in RUN_KEYS):
            continue
        if key not in config:
            raise ValueError(f"{where}, which has no setting {key!r}")
        if json_safe(value) != json_safe(config[key]):
            raise ValueError(f"{where} with {key}={config[key]!r}, not {value!r}: a resumed "
                             "run continues with its own settings")
    check_not_complete(Path(path))
    if options.get("run_batch") is None:  # (runs folders from before run_batch vmapped all)
        options["run_batch"] = config.get("run_batch", "all")
    recorded = RunSpec.from_config(config, f"resume={str(path)!r}: ", resume=Path(path),
                                   **options)
    return recorded.replace(env=config["env"] if env is None else env,
                            algo=config["algo"] if algo is None else algo)


class Result:
    """What ``pgjax.train`` returns.

    Attributes:
        metrics: ``name -> [iterations]`` numpy arrays, ``[runs, iterations]`` when there
            are several runs (seeds x configurations, configuration-major).
        state: the final learner state (leading run axis when there are several runs).
        eval_returns: the final evaluation's returns, ``[episodes]`` or
            ``[runs, episodes]``.
        timing: ``compile_s``, ``run_s``, ``env_steps`` and ``env_steps_per_s``.
        config: every setting used, JSON-serialisable; ``pgjax.train(**config)``
            reproduces the run.
        trainer, hparams: the trainer and the hyperparameters of the run(s).
        combos: the swept configurations (``[{}]`` without a sweep).
        num_runs: runs in the result.
        run_dir: the run folder (``None`` without one).
    """

    def __init__(self, out: TrainOutput, timing: Timing, built: Built, hparams: Any,
                 config: dict[str, Any], combos: list[dict[str, float]], num_runs: int,
                 batched: bool):
        self.metrics: dict[str, np.ndarray] = {k: np.asarray(v) for k, v in
                                               out.metrics.items()}
        self.state = out.state
        self.eval_returns = np.asarray(out.eval_returns)
        self.timing = timing._asdict()
        self.config = config
        self.trainer = built.trainer
        self.hparams = hparams
        self.combos = combos
        self.num_runs = num_runs
        self.batched = batched
        self.run_dir: Path | None = None  # the run folder, with train(out=...)
        self.summary: dict[str, Any] | None = None  # the folder's summary.json
        self._policies: dict[tuple[int, bool], Callable[..., Any]] = {}

    def _state_of(self, run: int) -> Any:
        if not self.batched:
            if run != 0:
                raise ValueError(f"run={run} is not allowed: this result holds one run")
            return self.state
        if not 0 <= run < self.num_runs:
            raise ValueError(f"run={run} is not allowed: this result holds runs 0 .. "
                             f"{self.num_runs - 1}")
        return jax.tree.map(lambda x: x[run], self.state)

    def policy_for(self, run: int = 0, greedy: bool = True) -> Callable[..., Any]:
        """The policy of run ``run`` (see ``policy``), built once per run and mode (each
        build is a new compiled function)."""
        key = (int(run), bool(greedy))
        if key not in self._policies:
            self._policies[key] = export_policy(self.trainer.learner, self._state_of(run),
                                                greedy)
        return self._policies[key]

    @property
    def policy(self) -> Callable[..., Any]:
        """The trained greedy policy (of the first run): ``policy(obs) -> action`` for one
        observation ``[*obs_shape]`` or a batch ``[B, *obs_shape]``, the learner's
        observation normalisation applied; numpy in, numpy out (JAX in, JAX out). A policy
        with memory is ``policy(obs, memory=None) -> (action, memory)`` (``MemoryPolicy``;
        ``None``: an episode's start)."""
        return self.policy_for(0)

    def evaluate(self, num_episodes: int = 100, greedy: bool = True, seed: int = 0
                 ) -> np.ndarray:
        """Returns of fresh evaluation episodes of the trained policy (or policies).

        Args:
            num_episodes: episodes per run.
            greedy: act with the distribution's mode; false samples actions.
            seed: PRNG seed of the episodes.

        Returns:
            ``[num_episodes]``, or ``[runs, num_episodes]`` for several runs.
        """
        if int(num_episodes) < 1:
            raise ValueError(f"num_episodes={num_episodes!r} is not allowed: at least 1")
        check_seed(seed)
        trainer = self.trainer

        def one(key: PRNGKey, state: Any) -> Array:
            return trainer.evaluate(key, state, None, int(num_episodes), greedy)

        key = jax.random.key(seed)
        if not self.batched:
            return np.asarray(jax.jit(one)(key, self.state))
        keys = jax.random.split(key, self.num_runs)
        return np.asarray(jax.jit(jax.vmap(one))(keys, self.state))

    def __repr__(self) -> str:
        ret = self.eval_returns
        mean = float(np.mean(ret)) if ret.size else math.nan
        return (f"Result({self.config.get('algo')} on {self.config.get('env')}, "
                f"{self.num_runs} run(s), eval return {mean:.2f}, "
                f"{self.timing['env_steps_per_s']:,.0f} env steps/s)")


def run(p: Plan, callback: Callable[[Progress], None] | None = None,
        loggers: Sequence[MetricLogger] = (), notify: Callable[[str], None] | None = None,
        second_eval: bool = False, phases: Phases | None = None) -> Result:
    """Execute a plan: compile once, run, evaluate; in its run folder when the spec has
    ``out`` or ``resume``.

    Args:
        p: the plan.
        callback: called with ``Progress`` before compiling and between compiled chunks.
        loggers: loggers fed besides those the spec names.
        notify: told (one line) when an old run is moved aside for this one.
        second_eval: also evaluate the other mode (sampled after greedy, or the reverse)
            for the folder's ``summary.json`` (``pgjax train`` does).
        phases: told the wall time of each phase (``pgjax train --verbose``); with a run
            folder, ``summary.json``'s ``phases_s`` has them.

    Returns:
        A ``Result``.

    Raises:
        NonFiniteError, TrainingInterrupted: as ``pgjax.train``.
    """
    spec = p.spec
    if spec.out is None and spec.resume is None:
        out, timing = drive(p.program, p.key, p.hparams, callback, spec.num_chunks,
                            stop_on_nonfinite=spec.stop_on_nonfinite)
        if phases is not None:
            _timed(phases, timing)
        return Result(out, timing, p.built, p.hparams, p.config, p.combos, p.num_runs,
                      p.batched)
    return _run_in_folder(p, callback, loggers, notify, second_eval, phases or Phases())


def _timed(phases: Phases, timing: Timing) -> None:
    """The driver's phases: compile, run (its hooks' files and checkpoints a part of it)
    and the final evaluation."""
    phases.add("compile", timing.compile_s)
    phases.add("run", timing.run_s)
    phases.add("run: files and checkpoints", timing.hooks_s)
    phases.add("evaluation", timing.eval_s)


def make_loggers(spec: RunSpec, out: Path, config: dict[str, Any], num_runs: int
                 ) -> list[MetricLogger]:
    """The loggers ``spec.loggers`` names: ``"tensorboard"`` (event files in
    ``out/tensorboard/run-<i>``) and ``"wandb"`` (one W&B run per seed)."""
    from pgjax.loggers import TensorBoardLogger, WandbLogger

    made: list[MetricLogger] = []
    if "tensorboard" in spec.loggers:
        made.append(TensorBoardLogger(out / "tensorboard", num_runs))
    if "wandb" in spec.loggers:
        made.append(WandbLogger(project=spec.wandb_project, run_name=out.name, config=config,
                                dir=out, num_runs=num_runs))
    return made


def _resume_point(p: Plan, path: Path, notify: Callable[[str], None] | None
                  ) -> tuple[Any, Path]:
    """The ``Resume`` of the newest checkpoint of ``path`` that verifies, and that
    checkpoint's folder; newer ones that do not verify are moved to
    ``damaged-checkpoints/`` (they would block writing those steps again) and ``notify``
    is told in one line."""
    import datetime

    from pgjax.distributed import is_primary
    from pgjax.runs import (
        check_checkpoint_settings,
        is_marked_run,
        load_checkpoint,
        read_run_config,
    )
    from pgjax.trainer import Resume
    from pgjax.writers import write_json

    program = p.program
    abstract = jax.eval_shape(program.init, p.key, p.hparams)
    carry, metrics, meta, step = load_checkpoint(path / "checkpoints", abstract,
                                                 require_manifest=is_marked_run(path))
    config = read_run_config(path)
    check_checkpoint_settings(meta, config, f"resume={str(path)!r}")
    if int(meta.get("num_iterations", -1)) != program.num_iterations:
        raise ValueError(f"the checkpoint of {str(path)!r} is of a run of "
                         f"{meta.get('num_iterations')} iterations, not "
                         f"{program.num_iterations}")
    # Nothing was written before this point.
    skipped = meta.get("skipped_steps", [])
    if skipped and notify is not None:
        notify(f"pgjax: {meta['skipped_why'][0]}; resuming from checkpoint {step}, the "
               "newest that verifies" + (f" ({len(skipped)} newer ones skipped)"
                                         if len(skipped) > 1 else ""))
    if is_primary():
        if config.get("run_batch", "all") != p.config["run_batch"]:
            write_json(path / "config.json", p.config)  # resumed in other groups (or
            # recorded before run_batch existed)
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        for bad in skipped:
            aside = path / "damaged-checkpoints" / f"{bad}-{stamp}"
            aside.parent.mkdir(exist_ok=True)
            (path / "checkpoints" / str(bad)).rename(aside)
    carry = place_carry(program.layout, carry, p.batched)
    point = Resume(carry, step, metrics, int(meta["chunk"]), float(meta.get("elapsed_s", 0.0)))
    return point, path / "checkpoints" / str(step)


def _new_folder(p: Plan, notify: Callable[[str], None] | None
                ) -> tuple[Path, Any, Path | None]:
    """The run folder of a new run, taken (locked, an old run moved aside) and its
    ``config.json`` written, by process 0 only; its lock and where the old run went
    (``None`` elsewhere)."""
    from pgjax.distributed import barrier, multiprocess
    from pgjax.runs import check_run_dir, take_run_dir
    from pgjax.writers import write_json

    out = p.spec.out
    assert out is not None
    if multiprocess():  # every process refuses a taken folder alike, before any writes
        check_run_dir(out, p.spec.overwrite)
        barrier("pgjax train folder checked")
    def take() -> Any:
        taken = take_run_dir(out, p.spec.overwrite)
        try:
            write_json(taken.path / "config.json", p.config)
        except BaseException:
            taken.lock.release()
            raise
        return taken

    taken = _on_primary(take)  # the other processes compute with it and write nothing
    if taken is None:
        return Path(out), None, None
    if taken.moved is not None and notify is not None:
        notify(f"pgjax: the run that was in {taken.path} is moved to {taken.moved} (removed "
               "when this run completes)")
    return taken.path, taken.lock, taken.moved


def _on_primary(fn: Callable[[], Any]) -> Any:
    """``fn()`` on process 0 only (``None`` elsewhere); with several processes each learns
    whether it succeeded, so a refusal stops all of them alike instead of leaving the
    others waiting in a collective."""
    from pgjax.distributed import is_primary, multiprocess

    if not multiprocess():
        return fn()
    from jax.experimental import multihost_utils

    out, failure = None, None
    if is_primary():
        try:
            out = fn()
        except Exception as exc:  # noqa: BLE001 (re-raised below, after telling the others)
            failure = exc
    ok = multihost_utils.process_allgather(np.int32(failure is None))
    if failure is not None:
        raise failure
    if not bool(np.all(ok)):
        raise ValueError("process 0 could not take the run folder (its message says why); "
                         "this process stops with it")
    return out


def _check_room(p: Plan, out: Path) -> None:
    """Refuse a run whose folder's disk has no room for two checkpoints (the carry and
    the metrics of every iteration), before anything is written."""
    carry = jax.eval_shape(p.program.init, p.key, p.hparams)
    need = sum(int(np.prod(x.shape)) * (8 if jnp.issubdtype(x.dtype, jax.dtypes.prng_key)
                                        else np.dtype(x.dtype).itemsize)
               for x in jax.tree.leaves(carry))
    need += p.program.num_iterations * p.num_runs * 4 * 64  # up to 64 float metrics
    need = 2 * need + (1 << 20)
    existing = next(q for q in (Path(os.path.abspath(out)), *Path(os.path.abspath(out)).parents)
                    if q.exists())
    free = shutil.disk_usage(existing).free
    if free < need:
        raise ValueError(f"out={str(out)!r}: its disk has {free / 2**20:.1f} MiB free; the run "
                         f"needs about {need / 2**20:.1f} MiB for its checkpoints: free some "
                         "space or choose another disk")


def _run_in_folder(p: Plan, callback: Callable[[Progress], None] | None,
                   loggers: Sequence[MetricLogger], notify: Callable[[str], None] | None,
                   second_eval: bool, phases: Phases) -> Result:
    """``run`` with a run folder: locked for the whole run, files after every chunk,
    checkpoints, resume."""
    from pgjax.distributed import is_primary
    from pgjax.integrity import FolderLock
    from pgjax.runs import discard_replaced
    from pgjax.writers import write_json

    spec = p.spec
    if spec.resume is not None:
        path = spec.resume

        def lock_resumed() -> FolderLock:
            from pgjax.runs import check_not_complete

            held = FolderLock(path, f"resume={str(path)!r}")
            try:
                check_not_complete(path)  # again under the lock: it may have just ended
            except BaseException:
                held.release()
                raise
            return held

        with phases("folder"):
            lock, moved = _on_primary(lock_resumed), None
    else:
        from pgjax.runs import check_run_dir

        with phases("folder"):
            check_run_dir(Path(spec.out or "."), spec.overwrite)  # before asking its disk
            _check_room(p, Path(spec.out or "."))
            path, lock, moved = _new_folder(p, notify)
    try:
        result = _drive_folder(p, path, callback, loggers, notify, phases)
        if is_primary():
            with phases("policy export"):
                save_run_policies(path, result)
            with phases("summary"):  # the second evaluation, when asked for
                result.summary = folder_summary(result, spec, second_eval)
            result.summary["phases_s"] = dict(phases.seconds)
            write_json(path / "summary.json", result.summary)
            left = discard_replaced(path, moved)
            if left is not None and notify is not None:
                notify(left)
        return result
    finally:
        if lock is not None:
            lock.release()


def _drive_folder(p: Plan, path: Path, callback: Callable[[Progress], None] | None,
                  loggers: Sequence[MetricLogger], notify: Callable[[str], None] | None,
                  phases: Phases) -> Result:
    """Drive the plan's program with the run folder's hooks (a checkpoint at the end)."""
    from pgjax.distributed import is_primary
    from pgjax.runs import InterruptFlag, RunFolder
    from pgjax.trainer import chunk_length

    program, spec = p.program, p.spec
    iterations = program.num_iterations
    if spec.resume is not None:
        with phases("resume point"):
            point, last = _resume_point(p, path, notify)
        chunk = point.chunk
    else:
        point, last = None, None
        chunk = chunk_length(iterations, spec.num_chunks)
    every = spec.checkpoint_every or max(chunk, iterations // 4)
    meta = {"num_iterations": iterations, "chunk": chunk, "num_runs": p.num_runs,
            "env": p.config["env"], "algo": p.config["algo"], "config": p.config}
    interrupt = InterruptFlag()
    named = make_loggers(spec, path, p.config, p.num_runs) if is_primary() else []
    folder = RunFolder(path, program, p.built.trainer.steps_per_iteration, every,
                       spec.keep_checkpoints, meta, [*loggers, *named], interrupt)
    with phases("folder"):
        folder.start(point, last)
    try:
        with interrupt.installed():
            out, timing = drive(program, p.key, p.hparams, callback, spec.num_chunks,
                                chunk=chunk, resume=point, hooks=folder,
                                stop_on_nonfinite=spec.stop_on_nonfinite)
    except OSError as exc:  # a full disk, a folder removed under the run
        raise OSError(f"{exc}; every metric row and checkpoint written before it is kept: "
                      f"fix the cause and resume with pgjax train --resume {path} "
                      f"(pgjax.train(resume={str(path)!r}))") from exc
    finally:
        with phases("folder"):
            folder.close()
    _timed(phases, timing)
    result = Result(out, timing, p.built, p.hparams, p.config, p.combos, p.num_runs,
                    p.batched)
    result.run_dir = path
    return result


def folder_summary(result: Result, spec: RunSpec, second_eval: bool) -> dict[str, Any]:
    """The run folder's ``summary.json`` (``pgjax.runs.complete_summary``), with the other
    evaluation mode when ``second_eval`` (seeded ``spec.seed + 1``)."""
    from pgjax.runs import complete_summary

    trainer = result.trainer
    greedy_first = bool(trainer.config.eval_deterministic)
    eval_n = int(trainer.config.eval_episodes)
    other = None
    if second_eval and eval_n > 0:
        other = result.evaluate(eval_n, greedy=not greedy_first,
                                seed=(spec.seed + 1) % SEED_LIMIT)
    steps = trainer.num_iterations * trainer.steps_per_iteration
    return complete_summary(result.eval_returns, other, greedy_first, result.combos,
                            spec.num_seeds, result.config["algo"],
                            result.metrics["episode_return"], trainer.num_iterations,
                            steps, result.timing)


def save_run_policies(path: Path, result: Result) -> None:
    """Each run's final policy into ``path/policy/run-<i>`` (``pgjax.load_policy``)."""
    from pgjax.policies import save_policy


    description = {key: result.config.get(key) for key in ("env", "algo", "env_options")}
    description["settings"] = {k: v for k, v in result.config.items() if k not in RUN_KEYS}
    seeds = max(1, result.num_runs // max(1, len(result.combos)))
    for run_index in range(result.num_runs):
        save_policy(path / "policy" / f"run-{run_index}", result.trainer.learner,
                    result._state_of(run_index), {**description, "run": run_index,
                                                  "hparams": result.combos[run_index // seeds]})


__all__ = ["Plan", "Result", "RunSpec", "build", "plan", "resumed_spec", "run", "run_keys"]
