"""``RunSpec``: one run, described once.

A ``RunSpec`` is the frozen, validated description of a run: the environment (a name and
its options, or an ``(env, params)`` pair), the method (a name or an ``AlgoSpec``) and its
settings, the seeds, the sweep, the device layout, ``run_batch`` and the run folder's
options. ``pgjax.train``'s keywords, the CLI's flags, a ``--config`` file and a run's
``config.json`` all become one, checked here and nowhere else; ``pgjax.planner.plan`` builds
it and ``pgjax.planner.run`` runs it.

``config.json`` (and a ``--config`` file) holds the run keys (``RUN_KEYS``) and the
method's settings at the top level::

    {"env": "CartPole-v1", "algo": "ppo", "seed": 0, "num_seeds": 4,
     "sweep": {"learning_rate": [0.001, 0.0003]}, "env_options": null, "run_batch": 8,
     "num_envs": 4, ...}

``RunSpec.from_config`` reads that form, ``RunSpec.to_config`` writes it, and
``RunSpec.combos`` is the only sweep grid: run ``c * num_seeds + i`` is configuration ``c``
with seed ``seed + i``.
"""

from __future__ import annotations

import dataclasses
import itertools
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pgjax.settings import check_count

DEFAULT_ENV = "CartPole-v1"
DEFAULT_ALGO = "ppo"
# The keys of config.json that are not a method's settings.
RUN_KEYS = ("env", "algo", "seed", "num_seeds", "sweep", "env_options", "run_batch")
LOGGERS = ("tensorboard", "wandb")


def grid(sweep: Mapping[str, Sequence[float]]) -> list[dict[str, float]]:
    """Every configuration of a sweep, in ``itertools.product`` order of its names as
    given: ``{"a": [1, 2], "b": [3]}`` is ``[{"a": 1.0, "b": 3.0}, {"a": 2.0, "b": 3.0}]``;
    ``[{}]`` without a sweep."""
    names = list(sweep)
    return [{n: float(v) for n, v in zip(names, combo, strict=True)}
            for combo in itertools.product(*(sweep[n] for n in names))]


def configurations(config: Mapping[str, Any]) -> list[dict[str, float]]:
    """The configurations of a run's ``config.json``: the grid of its ``sweep``.

    Args:
        config: a run's settings; ``config["sweep"]`` is None or ``{name: [values]}``.

    Returns:
        ``[{name: value}]`` in ``itertools.product`` order (run ``r`` belongs to
        configuration ``r // config["num_seeds"]``); ``[{}]`` without a sweep.

    Raises:
        ValueError: ``sweep`` is not a mapping of non-empty lists of numbers.
    """
    return grid(check_sweep(config.get("sweep")))


def num_seeds_of(config: Mapping[str, Any]) -> int:
    """``config["num_seeds"]`` (1 when missing); ``ValueError`` unless a positive integer."""
    return check_count("num_seeds", config.get("num_seeds", 1))


def config_label(combo: Mapping[str, float]) -> str:
    """``"learning_rate=0.001, gamma=0.99"`` (``""`` for no sweep), as ``pgjax train``
    labels its configurations."""
    return ", ".join(f"{k}={v:g}" for k, v in combo.items())


def _number(x: Any) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def check_sweep(sweep: Any) -> dict[str, tuple[float, ...]]:
    """``sweep`` as ``{name: (values, ...)}`` floats; ``ValueError`` unless it is a mapping
    of names to non-empty lists of numbers (``None``: no sweep)."""
    if sweep is None:
        return {}
    if not isinstance(sweep, Mapping) or not all(
            isinstance(k, str) and isinstance(v, Sequence) and not isinstance(v, str) and v
            and all(_number(x) for x in v) for k, v in sweep.items()):
        raise ValueError(f"sweep={sweep!r} is not allowed: null or a table of "
                         "setting = [numbers]")
    return {k: tuple(float(x) for x in v) for k, v in sweep.items()}


SEED_LIMIT = 2**32  # run keys are jax.random.key of a uint32: seeds below it are exact


def check_seed(seed: int, num_seeds: int = 1, name: str = "seed") -> int:
    """``seed`` when every run's seed ``seed .. seed + num_seeds - 1`` is below ``2**32``
    (the keys are ``jax.random.key`` of a uint32, so a larger seed would wrap onto a
    smaller one and two distinct seeds would give the same run).

    Raises:
        ValueError: naming the seed and the largest allowed.
    """
    if not 0 <= int(seed) <= SEED_LIMIT - int(num_seeds):
        top = SEED_LIMIT - int(num_seeds)
        raise ValueError(f"{name}={seed} is not allowed: an integer in [0, {top}] "
                         + (f"(with {num_seeds} seeds the last is seed + {num_seeds - 1}; "
                            if num_seeds > 1 else "(")
                         + "each run's key is jax.random.key of a uint32)")
    return int(seed)


def check_count_or_all(name: str, value: Any) -> int | str | None:
    """``devices`` / ``run_batch``: ``None``, ``"all"`` or a positive integer."""
    if value is None or value == "all":
        return value  # type: ignore[no-any-return]
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{name}={value!r} is not allowed: a positive integer or "
                         "'all'")
    return int(value)


@dataclass(frozen=True)
class RunSpec:
    """A run, described once (see the module's docstring).

    Attributes:
        env: a registered environment name or an ``(env, params)`` pair.
        algo: a registered algorithm name or an ``AlgoSpec``.
        settings: the method's settings by name (``pgjax algos NAME``), checked against
            their declarations when the run is planned.
        env_options: options for ``pgjax.make`` with a registered name.
        seed, num_seeds: run ``i`` of a configuration uses ``jax.random.key(seed + i)``.
        sweep: ``{hyperparameter: (values, ...)}``, the grid ``combos()``.
        devices, env_devices, run_batch: the device layout (``pgjax.train``).
        out, overwrite, resume: the run folder to write, whether to replace a run there,
            or the folder of a run to continue.
        checkpoint_every, keep_checkpoints, num_chunks, stop_on_nonfinite: the driver's and
            the folder's options (``pgjax.train``).
        loggers: logger names (``"tensorboard"``, ``"wandb"``) the run folder feeds.
        wandb_project: the W&B project of ``"wandb"``.

    Raises:
        ValueError: naming the field, the value and what is allowed.
    """

    env: Any = DEFAULT_ENV
    algo: Any = DEFAULT_ALGO
    settings: Mapping[str, Any] = field(default_factory=dict)
    env_options: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 0
    num_seeds: int = 1
    sweep: Mapping[str, Sequence[float]] = field(default_factory=dict)
    devices: int | str | None = None
    env_devices: int = 1
    run_batch: int | str | None = None
    out: Path | None = None
    overwrite: bool = False
    resume: Path | None = None
    checkpoint_every: int | None = None
    keep_checkpoints: int = 3
    num_chunks: int = 20
    stop_on_nonfinite: bool = True
    loggers: tuple[str, ...] = ()
    wandb_project: str | None = None

    def __post_init__(self) -> None:
        fix = object.__setattr__
        check_count("num_seeds", self.num_seeds)
        check_count("seed", self.seed, 0)
        for name in ("keep_checkpoints", "checkpoint_every", "num_chunks"):
            if getattr(self, name) is not None:
                check_count(name, getattr(self, name))
        check_count("env_devices", self.env_devices)
        fix(self, "seed", int(self.seed))
        fix(self, "num_seeds", int(self.num_seeds))
        check_seed(self.seed, self.num_seeds)
        fix(self, "sweep", check_sweep(self.sweep or None))
        fix(self, "devices", check_count_or_all("devices", self.devices))
        fix(self, "run_batch", check_count_or_all("run_batch", self.run_batch))
        if not isinstance(self.settings, Mapping):
            raise ValueError(f"settings={self.settings!r} is not allowed: a mapping of "
                             "setting names to values")
        fix(self, "settings", dict(self.settings))
        if self.env_options is not None and not isinstance(self.env_options, Mapping):
            raise ValueError(f"env_options={self.env_options!r} is not allowed: a table of "
                             "environment options")
        fix(self, "env_options", dict(self.env_options or {}))
        unknown = [name for name in self.loggers if name not in LOGGERS]
        if unknown:
            raise ValueError(f"loggers={list(self.loggers)!r} is not allowed: names among "
                             f"{', '.join(LOGGERS)}")
        fix(self, "loggers", tuple(self.loggers))
        for name in ("out", "resume"):
            if getattr(self, name) is not None:
                fix(self, name, Path(getattr(self, name)))
        if self.resume is not None and self.out is not None \
                and self.out.resolve() != self.resume.resolve():
            raise ValueError(f"out={str(self.out)!r} and resume={str(self.resume)!r} differ: "
                             "a resumed run writes into its own folder")

    @property
    def num_runs(self) -> int:
        """Configurations x seeds."""
        return len(self.combos()) * self.num_seeds

    def combos(self) -> list[dict[str, float]]:
        """The swept configurations (``grid(sweep)``; ``[{}]`` without a sweep)."""
        return grid(self.sweep)

    def replace(self, **changes: Any) -> RunSpec:
        """A copy with ``changes`` (checked again)."""
        return dataclasses.replace(self, **changes)

    def to_config(self) -> dict[str, Any]:
        """The ``config.json`` form: ``RUN_KEYS`` and the settings, at the top level."""
        env = self.env if isinstance(self.env, str) else getattr(self.env[0], "name", None)
        algo = self.algo if isinstance(self.algo, str) else getattr(self.algo, "name", None)
        sweep = {k: list(v) for k, v in self.sweep.items()}
        return {"env": env, "algo": algo, "seed": self.seed, "num_seeds": self.num_seeds,
                "sweep": sweep or None, "env_options": dict(self.env_options) or None,
                "run_batch": self.run_batch, **self.settings}

    @classmethod
    def from_config(cls, data: Any, where: str = "", **options: Any) -> RunSpec:
        """The run a ``config.json`` (or ``--config`` file) describes, with ``options``
        (the folder's and devices' fields) added (a ``run_batch`` among them replaces the
        file's).

        Args:
            data: the parsed file: a mapping of ``RUN_KEYS`` and settings.
            where: the prefix of error messages (``"--config 'run.toml': "``).

        Raises:
            ValueError: ``data`` is not a mapping, or a run key has the wrong type.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}must hold a table of settings, not "
                             f"{type(data).__name__}")
        for key in ("env", "algo"):
            value = data.get(key)
            if value is not None and not isinstance(value, str):
                raise ValueError(f"{where}{key}={value!r} is not allowed: a name")
        run_batch = options.pop("run_batch", data.get("run_batch"))
        try:
            return cls(env=data.get("env") or DEFAULT_ENV,
                       algo=data.get("algo") or DEFAULT_ALGO,
                       settings={k: v for k, v in data.items() if k not in RUN_KEYS},
                       env_options=data.get("env_options") or {},
                       seed=data.get("seed", 0), num_seeds=data.get("num_seeds", 1),
                       sweep=data.get("sweep") or {}, run_batch=run_batch, **options)
        except ValueError as exc:
            if where and not str(exc).startswith(where):
                raise ValueError(f"{where}{exc}") from exc
            raise


def read_spec_file(path: str | Path, flag: str = "--config") -> RunSpec:
    """The run of a TOML (``.toml``) or JSON file of run settings (the keys of
    ``pgjax.train`` and the method's settings at the top level, as ``config.json``).

    Raises:
        ValueError: a missing or unreadable file, or a run key of the wrong type (the
            settings are checked against the method when the run is planned).
    """
    source = Path(path)
    where = f"{flag} {str(path)!r}: "
    if not source.is_file():
        raise ValueError(f"{flag} {str(path)!r}: no such file")
    try:
        if source.suffix.lower() == ".toml":
            import tomllib

            data = tomllib.loads(source.read_text())
        else:
            import json

            data = json.loads(source.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{flag} {str(path)!r} cannot be read: {exc}") from exc
    return RunSpec.from_config(data, where)


__all__ = ["DEFAULT_ALGO", "DEFAULT_ENV", "RUN_KEYS", "RunSpec", "config_label", "configurations",
           "grid", "num_seeds_of", "read_spec_file"]
