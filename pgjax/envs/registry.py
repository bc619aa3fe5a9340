"""Environment registry: ``make(name, **kwargs) -> (env, params)``, ``register``, ``env_factory``.

Keyword arguments go to the environment's constructor, except those that name a field
of its params (for example ``slip_prob`` or ``gravity``), which override that field after
a type check, and ``max_steps``, which sets the time limit (``None`` removes it).
``env_factory(MyEnv, max_steps=200)`` builds such a factory for your own environment.
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.envs.bandit import Bandit, RockPaperScissors
from pgjax.envs.cartpole import CartPole
from pgjax.envs.classic import Acrobot, MountainCar, MountainCarContinuous, Pendulum
from pgjax.envs.core import Environment
from pgjax.envs.corridor import ShortCorridor
from pgjax.envs.gridworld import AliasedGridworld, Gridworld
from pgjax.envs.memory import TMaze
from pgjax.envs.probes import PROBES
from pgjax.envs.wrappers import TimeLimit

EnvFactory = Callable[..., tuple[Environment, Any]]
_REGISTRY: dict[str, EnvFactory] = {}
_DESCRIPTIONS: dict[str, str] = {}


def register(name: str, factory: EnvFactory, description: str = "", *,
             replace: bool = False) -> None:
    """Register ``factory(**kwargs) -> (env, params)`` under ``name``.

    Args:
        name: the name ``make`` takes.
        factory: builds the environment and its params.
        description: one line for ``pgjax envs`` (default: the factory's docstring).
        replace: replace an environment already registered under ``name`` (registering
            the same factory again is always allowed).

    Raises:
        ValueError: ``name`` is taken and ``replace`` is false.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"register: name={name!r} must be a non-empty string")
    if name in _REGISTRY and _REGISTRY[name] is not factory and not replace:
        raise ValueError(f"register: {name!r} is already registered "
                         f"({_DESCRIPTIONS.get(name) or 'another environment'}); pass "
                         "replace=True to replace it, or choose another name")
    _REGISTRY[name] = factory
    _DESCRIPTIONS[name] = description or (inspect.getdoc(factory) or "").split("\n")[0]


def registered_envs() -> dict[str, str]:
    """Registered names with a one-line description each."""
    return dict(sorted(_DESCRIPTIONS.items()))


def close_match(name: str, known: list[str]) -> str | None:
    """The name in ``known`` that ``name`` nearly is, or ``None``.

    A name that differs only in case, or a close spelling (``difflib`` ratio at least 0.8,
    compared case-insensitively), so "CartPol-v1" gives "CartPole-v1" while an unrelated
    name gives nothing.
    """
    lowered = {k.lower(): k for k in known}
    close = difflib.get_close_matches(name.lower(), list(lowered), n=1, cutoff=0.8)
    return lowered.get(name.lower()) or (lowered[close[0]] if close else None)


def unknown_name(kind: str, name: str, known: list[str]) -> ValueError:
    """The error for an unknown environment or algorithm name, with a hint only for a near
    miss (``close_match``)."""
    match = close_match(name, known)
    hint = f" Did you mean {match!r}?" if match else ""
    return ValueError(f"unknown {kind} name {name!r}; registered: {', '.join(known)}.{hint}")


def make(name: str, **kwargs: Any) -> tuple[Environment, Any]:
    """Build a registered environment and its params.

    Args:
        name: a registered name, for example ``"CartPole-v1"`` (see ``registered_envs``).
        **kwargs: constructor arguments, params-field overrides and ``max_steps``.

    Returns:
        ``(env, params)``.

    Raises:
        ValueError: for an unknown name (with a hint for a near miss), an unknown option or
            an option value of the wrong type.
    """
    if not isinstance(name, str):
        raise ValueError(f"make: name={name!r} must be a string, one of registered_envs()")
    if name not in _REGISTRY:
        raise unknown_name("environment", name, sorted(_REGISTRY))
    return _REGISTRY[name](**kwargs)


def check_known_options(where: str, options: Any, allowed: Any) -> None:
    """Raise ``ValueError`` naming the ``options`` not in ``allowed`` (and ``max_steps``),
    with the closest allowed name; the adapters' (brax, gymnax) one check of options."""
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        shown = sorted({*allowed, "max_steps"})
        match = close_match(unknown[0], shown)
        hint = f" Did you mean {match!r}?" if match else ""
        raise ValueError(
            f"{where}: unknown setting(s) {unknown}; allowed: {', '.join(shown)}.{hint}"
        )


def _check_max_steps(value: Any, where: str) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(
            f"{where}: max_steps={value!r} is not allowed; max_steps must be a positive "
            "integer (the time limit) or None (no time limit)"
        )
    return int(value)


def _param_values(params: Any) -> dict[str, Any]:
    """The fields of a params pytree by name: a dataclass, a NamedTuple, a dict or ``None``."""
    if params is None:
        return {}
    if dataclasses.is_dataclass(params) and not isinstance(params, type):
        return {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}
    if isinstance(params, tuple) and hasattr(params, "_asdict"):  # a NamedTuple
        return dict(params._asdict())
    if isinstance(params, dict):
        return dict(params)
    return {}


def _replace_params(params: Any, overrides: dict[str, Any]) -> Any:
    if not overrides:
        return params
    if isinstance(params, dict):
        return {**params, **overrides}
    if isinstance(params, tuple) and hasattr(params, "_replace"):
        return params._replace(**overrides)
    return dataclasses.replace(params, **overrides)


_KIND_NAMES = {
    "bool": "a bool (True or False)",
    "int": "an integer (an int or a NumPy/JAX integer; fractions are refused)",
    "float": "a float (an int, a float or a NumPy/JAX number)",
}


def _kind_of(dtype: np.dtype) -> str | None:
    if dtype == np.bool_:
        return "bool"
    if np.issubdtype(dtype, np.integer):
        return "int"
    if np.issubdtype(dtype, np.floating):
        return "float"
    return None


def _expected(default: Any) -> tuple[str, tuple[int, ...]] | None:
    """``(kind, shape)`` a params field accepts, judged from its default value's type."""
    if isinstance(default, bool):
        return "bool", ()
    if isinstance(default, int):
        return "int", ()
    if isinstance(default, float):
        return "float", ()
    if isinstance(default, np.ndarray | np.generic | jax.Array):
        kind = _kind_of(np.dtype(default.dtype))
        return (kind, tuple(default.shape)) if kind else None
    return None


def _typename(x: Any) -> str:
    return f"{np.dtype(x.dtype).name}{list(x.shape)}"


def _short(value: Any, limit: int = 80) -> str:
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_option(env_name: str, name: str, value: Any, default: Any) -> Any:
    """Validate a params-field override against the field's default; return it normalised."""
    expected = _expected(default)
    if expected is None:
        if isinstance(default, str) and not isinstance(value, str):
            raise ValueError(
                f"{env_name}: option {name}={_short(value)} ({type(value).__name__}) is not "
                "allowed; expected a str"
            )
        return value
    kind, shape = expected
    if isinstance(value, jax.Array | np.ndarray | np.generic):
        got_kind, got_shape = _kind_of(np.dtype(value.dtype)), tuple(value.shape)
    elif isinstance(value, bool | int | float):
        got_kind, got_shape = _kind_of(np.asarray(value).dtype), ()
    elif isinstance(value, list | tuple) and shape:
        try:
            arr = np.asarray(value)
        except ValueError:
            arr = np.asarray(None)
        got_kind, got_shape = _kind_of(arr.dtype), arr.shape
    else:
        got_kind, got_shape = None, ()
    accepted = {"bool": ("bool",), "int": ("int",), "float": ("int", "float")}[kind]
    if got_kind not in accepted or got_shape != shape:
        what = _KIND_NAMES[kind] if not shape else f"an array of {kind}s with shape {shape}"
        got = type(value).__name__
        if got_kind is not None:
            got = f"{got} of {got_kind}s with shape {got_shape}" if got_shape else got
        like = f"{default!r}" if isinstance(default, bool | int | float) else _typename(default)
        raise ValueError(
            f"{env_name}: option {name}={_short(value)} ({got}) is not allowed; expected "
            f"{what}, like the default {name}={like}"
        )
    if isinstance(default, bool | int | float):
        if isinstance(value, bool | int | float):
            return type(default)(value)
        if kind == "float" and got_kind == "int":  # keep float math: no integer params leaf
            return float(value) if isinstance(value, np.generic) else jnp.asarray(value, float)
        return value
    if isinstance(default, jax.Array):
        return jnp.asarray(value, default.dtype)
    return np.asarray(value, default.dtype)


def env_factory(
    cls: Callable[..., Environment], max_steps: int | None = None, **fixed: Any
) -> EnvFactory:
    """Build the factory that ``register`` stores for an environment class.

    The factory, ``factory(**options) -> (env, params)``, sorts its keyword options (merged
    over ``fixed``) three ways: names of ``cls``'s constructor arguments build the
    environment; names of fields of its ``default_params`` (a dataclass, a NamedTuple or a
    dict) override those fields, each checked against the type of the field's default value
    (a float field takes ints, floats and NumPy/JAX numbers of the default's shape, an int
    field refuses fractions, a bool field needs a bool); ``max_steps`` sets the time limit
    (a ``TimeLimit`` wrapper; ``None`` removes it). Any other name raises ``ValueError``
    listing the allowed options.

    Args:
        cls: the environment class (or any callable returning an ``Environment``).
        max_steps: the default time limit, a positive integer, or ``None`` for none.
        **fixed: default options of this registration (constructor arguments or
            params fields); callers may override them.

    Returns:
        The factory, to pass to ``register(name, factory)``.

    Raises:
        ValueError: if ``max_steps`` is not a positive integer or ``None``.
    """
    cls_name = str(getattr(cls, "name", getattr(cls, "__name__", repr(cls))))
    default_limit = _check_max_steps(max_steps, f"env_factory({cls_name})")
    ctor_names = {
        p.name
        for p in inspect.signature(cls).parameters.values()
        if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    }

    def factory(**kwargs: Any) -> tuple[Environment, Any]:
        options = {**fixed, **kwargs}
        limit = _check_max_steps(options.pop("max_steps", default_limit), cls_name)
        env = cls(**{k: v for k, v in options.items() if k in ctor_names})
        params = env.default_params
        values = _param_values(params)
        overrides = {k: v for k, v in options.items() if k not in ctor_names}
        unknown = sorted(set(overrides) - set(values))
        if unknown:
            allowed = sorted(ctor_names | set(values) | {"max_steps"})
            raise ValueError(
                f"{env.name}: unknown setting(s) {unknown}; allowed: {', '.join(allowed)}"
            )
        checked = {k: _check_option(env.name, k, v, values[k]) for k, v in overrides.items()}
        params = _replace_params(params, checked)
        if limit is not None:
            env = TimeLimit(env, limit)
        return env, params

    factory.__doc__ = inspect.getdoc(cls)
    return factory


register("ShortCorridor-v0", env_factory(ShortCorridor, None))
register("AliasedGridworld-v0", env_factory(AliasedGridworld, 100))
register("Gridworld-v0", env_factory(Gridworld, 100))
register("Bandit-v0", env_factory(Bandit, None))
register(
    "TenArmedTestbed-v0",
    env_factory(Bandit, None, num_arms=10, q_mean=4.0),
    "Sutton & Barto's 10-armed testbed of Figure 2.5: q* ~ N(4, 1), unit reward noise.",
)
register("RockPaperScissors-v0", env_factory(RockPaperScissors, None))
register("CartPole-v1", env_factory(CartPole, 500))
register("Pendulum-v1", env_factory(Pendulum, 200))
register("MountainCarContinuous-v0", env_factory(MountainCarContinuous, 999))
register("MountainCar-v0", env_factory(MountainCar, 200))
register("Acrobot-v1", env_factory(Acrobot, 500))
register("TMaze-v0", env_factory(TMaze, 100))
for _probe in PROBES:
    register(_probe.name, env_factory(_probe, None))
