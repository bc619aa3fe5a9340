"""Environment registry: ``make(name, **kwargs) -> (env, params)`` and ``register``.

Keyword arguments go to the environment's constructor, except those that name a field
of its params dataclass (for example ``slip_prob`` or ``gravity``), which override that
field, and ``max_steps``, which sets the time limit (``None`` removes it).
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
from collections.abc import Callable
from typing import Any

from pgjax.envs.bandit import Bandit, RockPaperScissors
from pgjax.envs.cartpole import CartPole
from pgjax.envs.core import Environment
from pgjax.envs.corridor import ShortCorridor
from pgjax.envs.gridworld import AliasedGridworld, Gridworld
from pgjax.envs.probes import PROBES
from pgjax.envs.wrappers import TimeLimit

EnvFactory = Callable[..., tuple[Environment, Any]]
_REGISTRY: dict[str, EnvFactory] = {}
_DESCRIPTIONS: dict[str, str] = {}


def register(name: str, factory: EnvFactory, description: str = "") -> None:
    """Register ``factory(**kwargs) -> (env, params)`` under ``name`` (replacing any)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"register: name={name!r} must be a non-empty string")
    _REGISTRY[name] = factory
    _DESCRIPTIONS[name] = description or (inspect.getdoc(factory) or "").split("\n")[0]


def registered_envs() -> dict[str, str]:
    """Registered names with a one-line description each."""
    return dict(sorted(_DESCRIPTIONS.items()))


def _unknown(kind: str, name: str, known: list[str]) -> ValueError:
    close = difflib.get_close_matches(name, known, n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    return ValueError(f"unknown {kind} name {name!r}; registered: {', '.join(known)}.{hint}")


def make(name: str, **kwargs: Any) -> tuple[Environment, Any]:
    """Build a registered environment and its params.

    Args:
        name: a registered name, for example ``"CartPole-v1"`` (see ``registered_envs``).
        **kwargs: constructor arguments, params-field overrides and ``max_steps``.

    Returns:
        ``(env, params)``.
    """
    if name not in _REGISTRY:
        raise _unknown("environment", name, sorted(_REGISTRY))
    return _REGISTRY[name](**kwargs)


def _builder(
    cls: Callable[..., Environment], max_steps: int | None, **fixed: Any
) -> EnvFactory:
    def factory(**kwargs: Any) -> tuple[Environment, Any]:
        limit = kwargs.pop("max_steps", max_steps)
        ctor_names = set(inspect.signature(cls).parameters)
        ctor = {k: v for k, v in kwargs.items() if k in ctor_names}
        env = cls(**{**fixed, **ctor})
        params = env.default_params
        fields = {f.name for f in dataclasses.fields(params)}
        overrides = {k: v for k, v in kwargs.items() if k not in ctor_names}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            allowed = sorted(ctor_names | fields | {"max_steps"})
            raise ValueError(
                f"{env.name}: unknown setting(s) {unknown}; allowed: {', '.join(allowed)}"
            )
        params = params.replace(**overrides) if overrides else params
        if limit is not None:
            env = TimeLimit(env, int(limit))
        return env, params

    factory.__doc__ = inspect.getdoc(cls)
    return factory


register("ShortCorridor-v0", _builder(ShortCorridor, None))
register("AliasedGridworld-v0", _builder(AliasedGridworld, 100))
register("Gridworld-v0", _builder(Gridworld, 100))
register("Bandit-v0", _builder(Bandit, None))
register(
    "TenArmedTestbed-v0",
    _builder(Bandit, None, num_arms=10, q_mean=4.0),
    "Sutton & Barto's 10-armed testbed of Figure 2.5: q* ~ N(4, 1), unit reward noise.",
)
register("RockPaperScissors-v0", _builder(RockPaperScissors, None))
register("CartPole-v1", _builder(CartPole, 500))
for _probe in PROBES:
    register(_probe.name, _builder(_probe, None))
