"""The entry points: ``pgjax.train`` (one call) and ``pgjax.make_trainer`` (composable).

``pgjax.train(env, algo, **settings)`` validates every setting, builds the learner with the
run's shape, compiles once and runs, and returns a ``Result``; ``pgjax.make_trainer(env,
algo, **settings)`` returns the pure function underneath with its hyperparameters, for
users who compose ``jax.jit`` and ``jax.vmap`` themselves. The CLI is argument parsing and
output on top of these two.

Seeds: ``train(seed=s, num_seeds=n)`` runs the seeds ``s, s + 1, ..., s + n - 1``, run ``i``
with ``jax.random.key(s + i)``, so each run equals ``train(seed=s + i)`` and
``jax.jit(trainer)(jax.random.key(s + i), hparams)``. A sweep runs those seeds for every
configuration (the same seeds across configurations).
"""

from __future__ import annotations

import math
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
    registered_algos,
    used_settings,
)
from pgjax.envs.core import Environment
from pgjax.envs.registry import make, registered_envs
from pgjax.export import export_policy
from pgjax.settings import check_count
from pgjax.sharding import DeviceLayout, device_layout, place_carry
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

DEFAULT_ENV = "CartPole-v1"
DEFAULT_ALGO = "ppo"

EnvArg = str | tuple[Environment, Any]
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
    ``make_trainer`` and ``train`` both start here."""
    env_obj, env_params, env_name = _resolve_env(env, env_options)
    spec, algo_name = _resolve_algo(algo)
    merged = {**env_defaults(spec, env_name), **settings}
    config, hparams, loop = apply_settings(spec, merged, algo_name)
    if spec.rollout_mode == "candidates":
        learner, shape = _build_search(env_obj, spec, config, loop, algo_name)
    else:
        shape = run_shape(loop, spec.rollout_mode == "episodes", env_obj.max_episode_steps)
        learner = spec.make(env_obj.spec, config, shape)
    if learner.rollout_mode != spec.rollout_mode:
        raise ValueError(f"{algo_name}: the learner's rollout_mode {learner.rollout_mode!r} "
                         f"differs from its AlgoSpec's {spec.rollout_mode!r}")
    used = used_settings(config, hparams, loop)
    trainer = Trainer(env_obj, env_params, learner, loop, shape, used)
    trainer.check(hparams, num_runs)
    return Built(trainer, hparams, spec, algo_name, env_name, dict(env_options or {}), used)


def _build_search(env: Environment, spec: AlgoSpec, config: Any, loop: Any, algo_name: str
                  ) -> tuple[Learner, RunShape]:
    """A gradient-free learner and its shape: ``P x E`` environments (known once the
    searcher knows the policy's size), episodes cut at ``max_steps``, ``num_generations``
    iterations."""
    if not isinstance(loop, SearchTrainConfig):
        raise ValueError(f"{algo_name}: a 'candidates' algorithm needs a SearchTrainConfig, "
                         f"got {type(loop).__name__}")
    num_steps = loop.max_steps or env.max_episode_steps
    if num_steps is None:
        raise ValueError(f"max_steps=None is not allowed on {env.name}, which has no time "
                         "limit: give max_steps, the cut of the candidates' episodes")
    learner = spec.make(env.spec, config, RunShape(0, int(num_steps), loop.num_generations))
    pop = learner.population
    if pop is None:
        raise ValueError(f"{algo_name}: a 'candidates' learner needs a population")
    num_envs = int(pop.num_candidates) * int(pop.episodes_per_candidate)
    return learner, RunShape(num_envs, int(num_steps), int(loop.num_generations))


def make_trainer(env: EnvArg, algo: AlgoArg, env_options: Mapping[str, Any] | None = None,
                 *, num_runs: int = 1, **settings: Any) -> tuple[Trainer, Any]:
    """The pure training function of ``algo`` on ``env`` and its hyperparameters.

    Args:
        env: a registered environment name or an ``(env, params)`` pair.
        algo: a registered algorithm name or an ``AlgoSpec``.
        env_options: options for ``pgjax.make`` (constructor options, params fields,
            ``max_steps``), with a registered name.
        num_runs: how many runs you will batch with ``jax.vmap`` (the memory check).
        **settings: learner, hyperparameter and loop settings by name (``pgjax algos
            NAME`` lists them); each is checked against its declared type and range.

    Returns:
        ``(trainer, hparams)``: ``trainer(key, hparams) -> TrainOutput`` is one pure
        function of the whole run (``jax.jit`` it, ``jax.vmap`` it over keys and
        hyperparameters).

    Raises:
        ValueError: for any bad setting, before anything is traced or compiled.
    """
    built = build(env, algo, env_options, num_runs, **settings)
    return built.trainer, built.hparams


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
        """The policy of run ``run`` (see ``policy``)."""
        return export_policy(self.trainer.learner, self._state_of(run), greedy)

    @property
    def policy(self) -> Callable[..., Any]:
        """The trained greedy policy (of the first run): ``policy(obs) -> action`` for one
        observation ``[*obs_shape]`` or a batch ``[B, *obs_shape]``, the learner's
        observation normalisation applied; numpy in, numpy out (JAX in, JAX out)."""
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


def run_keys(seed: int, num_seeds: int, num_configs: int = 1) -> PRNGKey:
    """The keys of ``num_configs x num_seeds`` runs: run ``c * num_seeds + i`` uses
    ``jax.random.key(seed + i)``, ``[runs]``."""
    seeds = np.tile(np.arange(int(seed), int(seed) + int(num_seeds)), int(num_configs))
    return jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.uint32))


def train(env: EnvArg | None = None, algo: AlgoArg | None = None, *, seed: int | None = None,
          num_seeds: int | None = None, sweep: Mapping[str, list[float]] | None = None,
          callback: Callable[[Progress], None] | None = None,
          env_options: Mapping[str, Any] | None = None, num_chunks: int = 20,
          out: str | Path | None = None, overwrite: bool = False,
          resume: str | Path | None = None, checkpoint_every: int | None = None,
          keep_checkpoints: int = 3, loggers: Sequence[MetricLogger] = (),
          stop_on_nonfinite: bool = True, devices: int | str | None = None,
          env_devices: int = 1, run_batch: int | str | None = None,
          **settings: Any) -> Result:
    """Train ``algo`` on ``env``: validate, compile once, run, evaluate.

    Args:
        env: a registered environment name or an ``(env, params)`` pair (default
            ``"CartPole-v1"``).
        algo: a registered algorithm name or an ``AlgoSpec`` (default ``"ppo"``).
        seed: the first seed (default 0); run ``i`` uses ``jax.random.key(seed + i)``.
        num_seeds: seeds run in one compiled call (per configuration; default 1), see
            ``run_batch``.
        sweep: ``{hyperparameter: [values]}``: a grid of numeric hyperparameters, every
            configuration with ``num_seeds`` seeds, all in one compiled call.
        callback: called with ``Progress`` before compiling and between compiled chunks
            (``pgjax.callbacks.ProgressBar()`` shows a bar); with neither a callback nor a
            run folder the run is one chunk.
        env_options: options for ``pgjax.make`` with a registered name.
        num_chunks: about how many chunks to report progress (and checkpoint) after.
        out: a run folder to write (``config.json``, metrics appended after every chunk,
            checkpoints, the final policies, ``summary.json``; see ``pgjax.runs``).
        overwrite: replace a run already in ``out`` (moved aside first, removed once this
            run completes).
        resume: a run folder to continue from its last checkpoint, with its own settings;
            the metrics and parameters equal those of the run had it never stopped.
            Arguments given besides must equal the run's.
        checkpoint_every: iterations between checkpoints (at chunk boundaries; default a
            quarter of the run); the end and a Ctrl-C always write one.
        keep_checkpoints: how many checkpoints a run folder keeps.
        loggers: where the metric rows go besides the files (``pgjax.loggers``).
        stop_on_nonfinite: stop with ``NonFiniteError`` (naming the iteration, the metric
            and the last good checkpoint) when a learner metric or parameter becomes NaN
            or infinite.
        devices: run over this many devices (``"all"``: every device; default one), a
            mesh of ``runs x envs`` (see ``pgjax.sharding``): the runs (seeds x
            configurations) split over ``devices / env_devices``, results bitwise those
            of one device for the same ``run_batch`` (see ``pgjax.sharding``).
        env_devices: devices that share one run's environments (gradients and normaliser
            statistics reduced across them; equal to one device up to reduction order).
        run_batch: how many runs a device computes side by side (vmapped); its runs go
            ``run_batch`` at a time. A positive integer dividing the runs of a device,
            ``"all"``, or ``None``: a group size that every device count of the machine
            can use (all the runs on a machine of one device;
            ``pgjax.trainer.run_batch_size``). For a given ``run_batch`` the results do
            not depend on the number of devices of the runs axis, to the bit (within a
            process that sees the same devices: XLA's code also depends on how many the
            process has); with 1, every run of a sweep is bitwise the same run made alone.
            Recorded (resolved) in the run's ``config``; a resume uses the recorded value
            unless given another (then it continues in other groups: equal up to
            floating-point rounding, not bitwise).
        **settings: learner, hyperparameter and loop settings by name (``pgjax algos
            NAME``); ``total_steps`` is the budget of environment steps.

    Returns:
        A ``Result``.

    Raises:
        ValueError: for any bad setting, folder or resume, before anything is compiled.
        NonFiniteError: the run went non-finite (``stop_on_nonfinite``).
        TrainingInterrupted: Ctrl-C stopped a run with a folder at a chunk boundary, after
            writing a checkpoint (a ``KeyboardInterrupt``).
    """
    if resume is not None:
        if out is not None and Path(out).resolve() != Path(resume).resolve():
            raise ValueError(f"out={str(out)!r} and resume={str(resume)!r} differ: a resumed "
                             "run writes into its own folder")
        recorded = resume_settings(resume, env, algo, seed, num_seeds, sweep, env_options,
                                   settings)
        # the objects given (an (env, params) pair, an AlgoSpec) are kept once their names
        # match the run's; otherwise the run's names are made again
        env = recorded["env"] if env is None else env
        algo = recorded["algo"] if algo is None else algo
        seed, num_seeds = recorded["seed"], recorded["num_seeds"]
        sweep, env_options = recorded["sweep"], recorded["env_options"]
        if run_batch is None:  # (runs folders from before run_batch vmapped all runs)
            run_batch = recorded.get("run_batch", "all")
        settings = {k: v for k, v in recorded.items() if k not in RUN_KEYS}
    env = DEFAULT_ENV if env is None else env
    algo = DEFAULT_ALGO if algo is None else algo
    seed = 0 if seed is None else seed
    num_seeds = 1 if num_seeds is None else num_seeds
    check_count("num_seeds", num_seeds)
    check_count("seed", seed, 0)
    for name, value in (("keep_checkpoints", keep_checkpoints),
                        ("checkpoint_every", checkpoint_every), ("num_chunks", num_chunks)):
        if value is not None:
            check_count(name, value)
    sweep_values = {k: [float(v) for v in vals] for k, vals in dict(sweep or {}).items()}
    num_runs = math.prod(len(v) for v in sweep_values.values()) * int(num_seeds)
    built = build(env, algo, env_options, num_runs, **settings)
    layout = device_layout(devices, env_devices, num_runs=num_runs,
                           num_envs=None if built.trainer.population is not None
                           else built.trainer.num_envs)
    trainer = built.trainer.on_devices(layout)
    hparams = built.hparams
    combos: list[dict[str, float]] = [{}]
    if sweep_values:
        hparams, combos = sweep_grid(hparams, sweep_values, num_seeds)
    batched = num_runs > 1 or bool(sweep_values)
    if batched:
        program: Trainer | BatchedTrainer = BatchedTrainer(
            trainer, num_runs, 0 if sweep_values else None, run_batch)
        key: PRNGKey = run_keys(seed, num_seeds, len(combos))
    else:
        resolved_run_batch(run_batch, 1, layout)  # checked alike; one run is unbatched
        program, key = trainer, jax.random.key(int(seed))
    if layout is not None:
        key, hparams = place_inputs(layout, key, hparams, batched, bool(sweep_values))
    config = run_config(built.env_name or built.trainer.env.name, built.algo_name, seed,
                        num_seeds, sweep_values, built.env_options, built.settings,
                        program.run_batch if isinstance(program, BatchedTrainer) else None)
    if out is None and resume is None:
        result_out, timing = drive(program, key, hparams, callback, num_chunks,
                                   stop_on_nonfinite=stop_on_nonfinite)
        return Result(result_out, timing, built, hparams, config, combos, num_runs, batched)
    return _train_in_folder(program, key, hparams, built, config, combos, num_runs, batched,
                            callback, num_chunks, out, overwrite, resume, checkpoint_every,
                            keep_checkpoints, loggers, stop_on_nonfinite)


def place_inputs(layout: DeviceLayout, key: PRNGKey, hparams: Any, batched: bool,
                 swept: bool) -> tuple[PRNGKey, Any]:
    """The run keys split over the mesh's ``runs`` axis (replicated for one run), the
    hyperparameters too when they are swept (one configuration per run)."""
    from pgjax.distributed import to_mesh

    split = layout.runs_sharding() if batched and layout.runs > 1 else layout.replicated()
    return to_mesh(key, split), to_mesh(hparams, split if swept else layout.replicated())


def _train_in_folder(program: Trainer | BatchedTrainer, key: PRNGKey, hparams: Any,
                     built: Built, config: dict[str, Any], combos: list[dict[str, float]],
                     num_runs: int, batched: bool,
                     callback: Callable[[Progress], None] | None, num_chunks: int,
                     out: str | Path | None, overwrite: bool, resume: str | Path | None,
                     checkpoint_every: int | None, keep_checkpoints: int,
                     loggers: Sequence[MetricLogger], stop_on_nonfinite: bool) -> Result:
    """``train`` with a run folder: files after every chunk, checkpoints, resume."""
    from pgjax.distributed import barrier, is_primary, multiprocess
    from pgjax.runs import (
        InterruptFlag,
        RunFolder,
        check_run_dir,
        discard_replaced,
        finished_summary,
        load_checkpoint,
        prepare_run_dir,
    )
    from pgjax.trainer import Resume, chunk_length
    from pgjax.writers import write_json

    trainer = built.trainer
    iterations = program.num_iterations
    point: Resume | None = None
    last = None
    if resume is not None:
        path = Path(resume)
        abstract = jax.eval_shape(program.init, key, hparams)
        carry, metrics, meta, step = load_checkpoint(path / "checkpoints", abstract)
        if is_primary() and read_run_config(path).get("run_batch", "all") \
                != config["run_batch"]:  # resumed in other groups (or recorded before it)
            write_json(path / "config.json", config)
        if is_primary():  # unreadable newer checkpoints would block saving those steps again
            for skipped in meta.get("skipped_steps", []):
                shutil.rmtree(path / "checkpoints" / str(skipped), ignore_errors=True)
        if int(meta.get("num_iterations", -1)) != iterations:
            raise ValueError(f"the checkpoint of {str(path)!r} is of a run of "
                             f"{meta.get('num_iterations')} iterations, not {iterations}")
        chunk = int(meta["chunk"])
        carry = place_carry(program.layout, carry, batched)
        point = Resume(carry, step, metrics, chunk, float(meta.get("elapsed_s", 0.0)))
        last = path / "checkpoints" / str(step)
    else:
        assert out is not None
        if multiprocess():  # every process refuses a taken folder alike, before any writes
            check_run_dir(out, overwrite)
            barrier("pgjax train folder checked")
        if is_primary():  # the other processes compute with it and write nothing
            path, _ = prepare_run_dir(out, overwrite)
            write_json(path / "config.json", config)
        else:
            path = Path(out)
        chunk = chunk_length(iterations, num_chunks)
    every = checkpoint_every or max(chunk, iterations // 4)
    meta = {"num_iterations": iterations, "chunk": chunk, "num_runs": num_runs,
            "env": config["env"], "algo": config["algo"]}
    interrupt = InterruptFlag()
    folder = RunFolder(path, program, trainer.steps_per_iteration, every, keep_checkpoints,
                       meta, loggers, interrupt)
    folder.start(point, last)
    try:
        with interrupt.installed():
            result_out, timing = drive(program, key, hparams, callback, num_chunks,
                                       chunk=chunk, resume=point, hooks=folder,
                                       stop_on_nonfinite=stop_on_nonfinite)
    finally:
        folder.close()
    result = Result(result_out, timing, built, hparams, config, combos, num_runs, batched)
    result.run_dir = path
    if is_primary():
        save_run_policies(path, result)
        folder.write_summary(finished_summary(result_out, num_runs, result.timing, iterations))
        discard_replaced(path)
    return result


def save_run_policies(path: Path, result: Result) -> None:
    """Each run's final policy into ``path/policy/run-<i>`` (``pgjax.load_policy``)."""
    from pgjax.policies import save_policy

    description = {key: result.config.get(key) for key in ("env", "algo", "env_options")}
    description["settings"] = {k: v for k, v in result.config.items() if k not in RUN_KEYS}
    seeds = max(1, result.num_runs // max(1, len(result.combos)))
    for run in range(result.num_runs):
        save_policy(path / "policy" / f"run-{run}", result.trainer.learner,
                    result._state_of(run), {**description, "run": run,
                                            "hparams": result.combos[run // seeds]})


RUN_KEYS = ("env", "algo", "seed", "num_seeds", "sweep", "env_options", "run_batch")


def read_run_config(path: str | Path) -> dict[str, Any]:
    """The ``config.json`` of a run folder.

    Raises:
        ValueError: ``path`` is not a run folder (no folder, no or a broken config.json,
            no checkpoint).
    """
    import json

    folder = Path(path)
    if not folder.is_dir():
        raise ValueError(f"resume={str(path)!r} is not a run folder: no such folder")
    file = folder / "config.json"
    if not file.is_file():
        raise ValueError(f"resume={str(path)!r} is not a run folder: it has no config.json")
    try:
        config = json.loads(file.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"resume={str(path)!r}: config.json cannot be read: {exc}") from exc
    if not isinstance(config, dict) or not all(k in config for k in ("env", "algo")):
        raise ValueError(f"resume={str(path)!r}: config.json is not a run's configuration")
    if not (folder / "checkpoints").is_dir():
        raise ValueError(f"resume={str(path)!r} has no checkpoints/ folder: it was not "
                         "written by pgjax.train(out=...) or pgjax train")
    return config


def resume_settings(path: str | Path, env: Any, algo: Any, seed: int | None,
                    num_seeds: int | None, sweep: Mapping[str, Any] | None,
                    env_options: Mapping[str, Any] | None, settings: Mapping[str, Any]
                    ) -> dict[str, Any]:
    """The recorded configuration of the run folder ``path``, after checking that whatever
    was also given (``None``: not given) equals it.

    Raises:
        ValueError: not a run folder, or a given value differs from the run's (naming it).
    """
    from pgjax.writers import json_safe

    config = read_run_config(path)
    where = f"resume={str(path)!r} is a run of {config['algo']} on {config['env']}"
    if env is not None:
        name = env if isinstance(env, str) else getattr(env[0], "name", env)
        if name != config["env"]:
            raise ValueError(f"{where}, not on {name!r}: resume it without env, or train "
                             "a new run")
    if algo is not None:
        name = algo if isinstance(algo, str) else _resolve_algo(algo)[1]
        if name != config["algo"]:
            raise ValueError(f"{where}, not of {name!r}: resume it without algo, or train a "
                             "new run")
    given = {"seed": seed, "num_seeds": num_seeds, "sweep": sweep or None,
             "env_options": env_options or None, **settings}
    for key, value in given.items():
        if value is None and key in RUN_KEYS:
            continue
        if key not in config:
            raise ValueError(f"{where}, which has no setting {key!r}")
        if json_safe(value) != json_safe(config[key]):
            raise ValueError(f"{where} with {key}={config[key]!r}, not {value!r}: a resumed "
                             "run continues with its own settings")
    return config


def run_config(env: str, algo: str, seed: int, num_seeds: int,
               sweep: Mapping[str, list[float]] | None, env_options: Mapping[str, Any] | None,
               settings: Mapping[str, Any], run_batch: int | None = None) -> dict[str, Any]:
    """The keyword arguments of ``pgjax.train`` that reproduce a run (``Result.config``);
    ``run_batch`` as resolved (``BatchedTrainer.run_batch``; ``None`` for one run, which is
    computed unbatched, so that the configuration with more seeds gets the default)."""
    return {"env": env, "algo": algo, "seed": int(seed), "num_seeds": int(num_seeds),
            "sweep": dict(sweep) if sweep else None,
            "env_options": dict(env_options) if env_options else None,
            "run_batch": None if run_batch is None else int(run_batch), **settings}


__all__ = ["Result", "make_trainer", "read_run_config", "run_config", "run_keys", "train"]

