"""Adapter from a raw ``brax.envs`` environment to a pgjax ``Environment``.

``BraxEnv(brax_env)`` wraps any brax environment (an ``Env`` as
``brax.envs.get_environment`` builds it, without brax's training wrappers); the registry
names ``brax/<name>`` build brax's own environments, each in pgjax's ``TimeLimit``::

    env, params = pgjax.make("brax/ant", backend="spring", ctrl_cost_weight=0.5)

Time limits come from pgjax's ``TimeLimit`` (``truncated``, never ``terminated``) and
resets from pgjax's ``AutoReset`` (a fresh draw each time): brax's ``EpisodeWrapper`` and
``AutoResetWrapper`` are never used, and ``BraxEnv`` refuses an environment wrapped in
them. brax's ``done`` (a fall, an unhealthy state) is ``terminated``.

brax is imported only here, and only when a brax environment is made: ``import pgjax``
and ``pgjax envs`` (which lists sizes from ``BRAX_ENVS``) do not import it.
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import sys
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from pgjax.envs.core import Environment, EnvSpec, make_timestep
from pgjax.envs.registry import _check_max_steps, check_known_options, register
from pgjax.envs.spaces import Box
from pgjax.envs.wrappers import TimeLimit
from pgjax.types import Array, DependencyError, PRNGKey, TimeStep

BACKENDS = ("generalized", "positional", "spring", "mjx")
"""brax's physics pipelines (``PipelineEnv``'s ``backend`` argument)."""

DEFAULT_BACKEND = "generalized"  # the default of every environment brax ships
DEFAULT_MAX_STEPS = 1000  # the episode length of brax's (and gymnasium's MuJoCo) tasks


class BraxEnvInfo(NamedTuple):
    """What pgjax knows about one of brax's environments without importing brax.

    Attributes:
        module: the module under ``brax.envs`` that defines the class.
        cls: the class name.
        obs_size: observation size with the default options (some options change it,
            for example ``exclude_current_positions_from_observation=False``).
        action_size: action size.
        backends: the backends its constructor accepts.
    """

    module: str
    cls: str
    obs_size: int
    action_size: int
    backends: tuple[str, ...] = BACKENDS


# Checked against brax itself by tests/test_brax.py (constructed, not compiled).
BRAX_ENVS: dict[str, BraxEnvInfo] = {
    "ant": BraxEnvInfo("ant", "Ant", 27, 8),
    "halfcheetah": BraxEnvInfo("half_cheetah", "Halfcheetah", 17, 6),
    "hopper": BraxEnvInfo("hopper", "Hopper", 11, 3),
    "humanoid": BraxEnvInfo("humanoid", "Humanoid", 244, 17),
    "humanoidstandup": BraxEnvInfo("humanoidstandup", "HumanoidStandup", 244, 17),
    "inverted_pendulum": BraxEnvInfo("inverted_pendulum", "InvertedPendulum", 4, 1),
    "inverted_double_pendulum": BraxEnvInfo(
        "inverted_double_pendulum", "InvertedDoublePendulum", 8, 1
    ),
    "pusher": BraxEnvInfo("pusher", "Pusher", 23, 7),
    "reacher": BraxEnvInfo("reacher", "Reacher", 11, 2),
    # brax 0.14.2's swimmer steps through brax/fluid.py, which calls jnp.clip(a_min=...):
    # jax 0.10 has no a_min, so making it raises ValueError (BraxEnv traces a step).
    "swimmer": BraxEnvInfo("swimmer", "Swimmer", 8, 2, ("generalized",)),
    "walker2d": BraxEnvInfo("walker2d", "Walker2d", 17, 6),
}

PREFIX = "brax/"

INSTALL_PACKAGES = ("brax", "mujoco", "mujoco-mjx")
"""The distributions whose versions decide whether brax can build its environments."""

KNOWN_BREAKS: dict[str, str] = {
    "mujoco": "brax 0.14 reads MjModel.geom_solmix, which mujoco 4.1 no longer has",
    "mujoco-mjx": "mujoco-mjx 4.1 needs mujoco 4.1, which brax 0.14 cannot load",
}
"""Why a version outside pgjax's range breaks, per distribution (shown in the message)."""


class BraxInstallError(DependencyError):
    """The installed brax and mujoco do not work together (raised before brax is imported)."""


def _installed(name: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return None


def _required_ranges() -> dict[str, str]:
    """pgjax-rl's own version ranges for ``INSTALL_PACKAGES``, from its install's metadata
    (``{}`` for a source tree that is not installed)."""
    from importlib.metadata import PackageNotFoundError, requires

    from packaging.requirements import Requirement

    try:
        lines = requires("pgjax-rl") or []
    except PackageNotFoundError:
        return {}
    ranges = {}
    for line in lines:
        req = Requirement(line)
        if req.name in INSTALL_PACKAGES and req.marker is None:
            ranges[req.name] = str(req.specifier)
    return ranges


def install_problem(
    versions: dict[str, str | None] | None = None, ranges: dict[str, str] | None = None
) -> str | None:
    """One line saying why the installed brax cannot build environments, or ``None``.

    Reads distribution metadata only: nothing is imported and nothing is traced.

    Args:
        versions: installed versions of ``INSTALL_PACKAGES`` (``None`` for one that is
            missing); by default those of this Python environment.
        ranges: the allowed ranges (``{"mujoco": ">=3.2,<4.1"}``); by default pgjax-rl's own
            requirements as installed.

    Returns:
        ``None`` when every installed version is inside its range, else a message naming
        brax's and mujoco's versions, what breaks and the command that fixes it.
    """
    from packaging.specifiers import SpecifierSet
    from packaging.version import InvalidVersion, Version

    versions = {n: _installed(n) for n in INSTALL_PACKAGES} if versions is None else versions
    ranges = _required_ranges() if ranges is None else ranges
    if versions.get("brax") is None:
        return ("brax is not installed; brax/ environments need it: "
                'pip install "pgjax-rl"  (brax is one of its dependencies)')
    outside = []
    for name, allowed in ranges.items():
        found = versions.get(name)
        if found is None:
            continue
        try:
            inside = Version(found) in SpecifierSet(allowed)
        except InvalidVersion:
            inside = False
        if not inside:
            outside.append(name)
    if not outside:
        return None
    why = "; ".join(KNOWN_BREAKS.get(n, f"{n} {versions[n]} is untested") for n in outside)
    needed = [f"{n}{ranges[n]}" for n in outside]
    fix = " ".join(f'"{r}"' for r in needed)
    installed = ", ".join(f"{n} {versions[n]}" for n in INSTALL_PACKAGES if versions.get(n))
    return (f"brax environments cannot be built with {installed} "
            f"(pgjax needs {', '.join(needed)}: {why}); fix: pip install {fix}")


def check_install() -> None:
    """Raise ``BraxInstallError`` with ``install_problem()``'s line when there is one."""
    problem = install_problem()
    if problem is not None:
        raise BraxInstallError(problem)


def _spaces(obs_size: int, action_size: int) -> tuple[Box, Box]:
    """``(observation_space, action_space)``: unbounded observations, actions in [-1, 1]."""
    return Box(-jnp.inf, jnp.inf, (obs_size,)), Box(-1.0, 1.0, (action_size,))


def table_spec(name: str) -> EnvSpec | None:
    """The spaces of registered name ``name`` (``"brax/ant"``) with the default options,
    from ``BRAX_ENVS`` without importing brax; ``None`` for a name that is not brax's."""
    info = BRAX_ENVS.get(name[len(PREFIX):]) if name.startswith(PREFIX) else None
    return None if info is None else EnvSpec(*_spaces(info.obs_size, info.action_size))


def _strong(x: Any, dtype: Any = None) -> Array:
    """``x`` as an array of ``dtype`` (its own by default) that is not weakly typed."""
    x = jnp.asarray(x)
    return jax.lax.convert_element_type(x, x.dtype if dtype is None else dtype)


class BraxEnv(Environment):
    """A brax environment as a pgjax ``Environment`` (no params, no time limit).

    The state is brax's ``State`` with every leaf a strongly typed array of the dtype
    ``reset`` gave it: brax's steps return some leaves weakly typed or of another dtype
    (``reward = 1.0``, ``done = 1.0 - is_healthy``), which would make a jitted step fed its
    own output compile again; ``step`` casts them back. ``TimeStep.info`` is empty (brax's
    ``metrics`` stay in the state). Observations are float32 vectors, unbounded; actions
    float32 vectors in ``[-1, 1]`` (brax's convention; a traced action outside is clipped,
    a concrete one is refused). brax's step is deterministic: the step key is unused.

    Args:
        env: a ``brax.envs.Env`` (for example ``brax.envs.get_environment("ant")``), not
            wrapped by ``brax.envs.wrappers.training`` (``EpisodeWrapper``,
            ``AutoResetWrapper``, ``VmapWrapper``, ...): pgjax's wrappers do their work.
        name: the name shown in messages (default ``"brax/<class name>"``).

    Raises:
        ValueError: for a wrapped environment, one whose observation is not a vector, or
            one whose step cannot be traced (brax 0.14.2's swimmer with jax 0.10).
    """

    def __init__(self, env: Any, name: str | None = None):
        layer = env
        while layer is not layer.unwrapped:
            if type(layer).__module__.startswith("brax.envs.wrappers"):
                raise ValueError(
                    f"BraxEnv: env is wrapped by brax's {type(layer).__name__}; pass the raw "
                    "environment (brax.envs.get_environment, not brax.envs.create): pgjax's "
                    "TimeLimit and AutoReset handle time limits and resets"
                )
            layer = layer.env
        self.env = env
        self.name = name or f"{PREFIX}{type(env.unwrapped).__name__}"
        # Abstract evaluation only (tracing is cheap, compiling is not): the spaces, and a
        # step that cannot be traced fails here rather than inside a training run.
        key = jax.random.key(0)
        obs = jax.eval_shape(env.reset, key).obs
        if not hasattr(obs, "shape") or len(obs.shape) != 1:
            raise ValueError(
                f"{self.name}: observations must be vectors; brax's reset gives {obs!r:.200}"
            )
        self._spaces = _spaces(int(obs.shape[0]), int(env.action_size))
        try:
            state, _ = jax.eval_shape(self.reset_env, key, None)
            jax.eval_shape(self.step_env, key, state, self.action_space.dummy(), None)
        except Exception as exc:  # brax's own failure, reported with the environment's name
            raise ValueError(
                f"{self.name}: brax's step cannot be traced with the installed brax and jax "
                f"({type(exc).__name__}: {exc})"
            ) from exc

    @property
    def default_params(self) -> None:
        return None

    @property
    def observation_space(self) -> Box:
        """``Box(-inf, inf, (obs_size,))``."""
        return self._spaces[0]

    @property
    def action_space(self) -> Box:
        """``Box(-1, 1, (action_size,))``."""
        return self._spaces[1]

    def reset_env(self, key: PRNGKey, params: Any) -> tuple[Any, TimeStep]:
        """brax's reset from ``key``; observation ``[obs_size]`` float32."""
        state = jax.tree.map(_strong, self.env.reset(key))
        return state, make_timestep(_strong(state.obs, jnp.float32), 0.0, False)

    def step_env(
        self, key: PRNGKey, state: Any, action: Array, params: Any
    ) -> tuple[Any, TimeStep]:
        """One brax step with ``action`` ``[action_size]``; ``terminated`` is brax's ``done``.

        Raises:
            ValueError: for an action of another shape (checked while tracing too).
        """
        shape = self.action_space.shape
        if jnp.shape(action) != shape:
            raise ValueError(
                f"{self.name}: action of shape {jnp.shape(action)} is not allowed; the action "
                f"space is {self.action_space} (one unbatched action of shape {shape})"
            )
        action = jnp.clip(_strong(action, jnp.float32), -1.0, 1.0)
        # brax's steps update state.metrics in place: they get copies, so step stays pure.
        given = state.replace(metrics=dict(state.metrics), info=dict(state.info))
        out = self.env.step(given, action)
        leaves, tree = jax.tree.flatten(state)
        out_leaves, out_tree = jax.tree.flatten(out)
        if out_tree != tree:  # type: ignore[operator]  # PyTreeDef compares fine
            raise ValueError(
                f"{self.name}: brax's step returned a state of another structure than the "
                f"one it was given ({out_tree} != {tree}); a scan needs one structure"
            )
        out = jax.tree.unflatten(
            tree, [_strong(new, old.dtype) for new, old in zip(out_leaves, leaves, strict=True)]
        )
        ts = make_timestep(_strong(out.obs, jnp.float32), out.reward, out.done != 0)
        return out, ts

    def __repr__(self) -> str:
        backend = getattr(self.env, "backend", None)
        return f"BraxEnv({self.name!r}, backend={backend!r})"


def _brax_class(info: BraxEnvInfo) -> Any:
    # Importing brax imports mujoco.mjx, which prints "Failed to import warp" on stdout
    # where the optional warp package is missing: keep stdout for pgjax's own output.
    with contextlib.redirect_stdout(sys.stderr):
        module = importlib.import_module(f"brax.envs.{info.module}")
    return getattr(module, info.cls)


def constructor_options(cls: type) -> list[str]:
    """The keyword options of a brax environment class: its ``__init__`` arguments and,
    through ``**kwargs``, those of its bases (``n_frames``, ``debug`` of ``PipelineEnv``),
    less ``sys`` (the class builds its own system)."""
    names: set[str] = set()
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        params = list(inspect.signature(init).parameters.values())[1:]
        names |= {p.name for p in params if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            break
    return sorted(names - {"sys"})


def make_brax(
    env_name: str, backend: str = DEFAULT_BACKEND, max_steps: int | None = DEFAULT_MAX_STEPS,
    **options: Any,
) -> tuple[Environment, None]:
    """Build brax's environment ``env_name`` as a pgjax environment (``pgjax.make("brax/...")``).

    Everything is checked before brax traces anything; nothing is compiled.

    Args:
        env_name: a key of ``BRAX_ENVS``, for example ``"ant"``.
        backend: brax's physics pipeline, one of the environment's ``BRAX_ENVS`` backends.
        max_steps: the time limit (a ``TimeLimit`` wrapper), or ``None`` for none.
        **options: options of the brax class's constructor (``ctrl_cost_weight=0.5``).

    Returns:
        ``(env, None)``: brax environments have no params pytree.

    Raises:
        ValueError: for an unknown environment, backend or option, or a bad ``max_steps``.
        BraxInstallError: when the installed brax and mujoco do not work together (before
            brax is imported).
    """
    where = f"{PREFIX}{env_name}"
    if env_name not in BRAX_ENVS:
        raise ValueError(
            f"unknown brax environment {env_name!r}; brax ships: {', '.join(BRAX_ENVS)}"
        )
    info = BRAX_ENVS[env_name]
    if backend not in info.backends:
        raise ValueError(
            f"{where}: backend={backend!r} is not allowed; allowed: {', '.join(info.backends)}"
        )
    limit = _check_max_steps(max_steps, where)
    check_install()
    cls = _brax_class(info)
    allowed = constructor_options(cls)
    check_known_options(where, options, allowed)
    env: Environment = BraxEnv(cls(backend=backend, **options), where)
    if limit is not None:
        env = TimeLimit(env, limit)
    return env, None


def _factory(env_name: str) -> Any:
    def factory(**options: Any) -> tuple[Environment, None]:
        return make_brax(env_name, **options)

    return factory


def register_brax_envs() -> None:
    """Register ``brax/<name>`` for every environment in ``BRAX_ENVS`` (without importing
    brax); ``pgjax.make("brax/ant", backend=..., max_steps=..., **brax_options)``."""
    for env_name, info in BRAX_ENVS.items():
        register(
            f"{PREFIX}{env_name}",
            _factory(env_name),
            f"brax's {info.cls}; backend {' | '.join(info.backends)} (default "
            f"{DEFAULT_BACKEND}); {DEFAULT_MAX_STEPS}-step limit; brax's constructor options",
        )
