"""Declared settings: one type, range and meaning per setting, checked in one place.

Every learner config, hyperparameter class and the loop config declares its fields with
``setting(default, doc, ...)``. The declaration is the single source for

* validation (``check_fields``, called from each class's ``__post_init__``, so an object
  holding a bad value cannot be built, on any path: ``pgjax.train``, ``make_trainer``, a
  hand-built config, or ``hparams.replace(...)`` before ``jax.jit(trainer)``);
* parsing text by the declared type (``parse_text``: the CLI's ``--set`` and config files);
* listings (``describe``: ``pgjax algos NAME`` and ``pgjax train --help``).

Traced values (inside ``jit``/``vmap``) and the placeholder leaves JAX builds while
flattening are skipped: they were checked when the concrete object was built.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

_NO_DEFAULT = dataclasses.MISSING


@dataclass(frozen=True)
class Rule:
    """What a setting allows.

    Attributes:
        doc: one line of meaning.
        low, high: numeric bounds (``None``: unbounded on that side).
        low_open, high_open: exclude the bound itself.
        choices: the allowed values of a string setting.
        min_items: the fewest items of a tuple setting.
    """

    doc: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[Any, ...] | None = None
    min_items: int = 0

    def range_text(self) -> str:
        """``[0, 1]``, ``(0, inf)``, ``one of [...]`` or ``""``."""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.low is None and self.high is None:
            return ""
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        return f"{'(' if self.low_open or self.low is None else '['}{lo}, " \
               f"{hi}{')' if self.high_open or self.high is None else ']'}"


def setting(default: Any, doc: str, *, low: float | None = None, high: float | None = None,
            low_open: bool = False, high_open: bool = False,
            choices: tuple[Any, ...] | None = None, min_items: int = 0,
            pytree: bool | None = None) -> Any:
    """A dataclass field with its rule (see ``Rule``).

    Args:
        default: the default value.
        doc: one line of meaning, shown by ``pgjax algos NAME``.
        low, high, low_open, high_open: numeric range.
        choices: allowed values of a string setting.
        min_items: fewest items of a tuple setting.
        pytree: for ``flax.struct`` dataclasses, whether the field is a pytree leaf
            (``None``: leave the field to the plain ``dataclasses`` machinery).

    Returns:
        A ``dataclasses.field``.
    """
    meta: dict[str, Any] = {"rule": Rule(doc, low, high, low_open, high_open, choices,
                                          min_items)}
    if pytree is not None:
        meta["pytree_node"] = pytree
    return dataclasses.field(default=default, metadata=meta)


@dataclass(frozen=True)
class SettingInfo:
    """A declared setting: its name, owner class, type and rule."""

    name: str
    owner: str
    kind: str  # "bool", "int", "float", "str", "ints", "floats"
    optional: bool
    default: Any
    rule: Rule

    def type_text(self) -> str:
        text = {"ints": "integers a,b,...", "floats": "numbers a,b,..."}.get(self.kind,
                                                                             self.kind)
        return text + (" or none" if self.optional else "")


def _kind_of(annotation: Any) -> tuple[str, bool]:
    """``(kind, optional)`` from a field's annotation."""
    args = typing.get_args(annotation)
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        optional = type(None) in args
        rest = [a for a in args if a is not type(None)]
        kinds = [_kind_of(a)[0] for a in rest]
        for kind in ("bool", "ints", "floats", "int", "float", "str"):
            if kind in kinds:
                return kind, optional
        return kinds[0], optional
    if origin is tuple:
        inner = args[0] if args else int
        return ("ints" if inner is int else "floats"), False
    if annotation is bool:
        return "bool", False
    if annotation is int:
        return "int", False
    if annotation is float:
        return "float", False
    if annotation is str:
        return "str", False
    return "float", False  # Array: numeric hyperparameters


_INFO_CACHE: dict[type, tuple[SettingInfo, ...]] = {}


def check_count(name: str, value: Any, least: int = 1) -> int:
    """``value`` as an ``int`` if it is an integer (not a bool) of at least ``least``.

    Raises:
        ValueError: ``"{name}={value!r} is not allowed: a positive integer"`` (or "a
            non-negative integer", or "an integer of at least N").
    """
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer) \
            or value < least:
        allowed = ("a positive integer" if least == 1 else "a non-negative integer"
                   if least == 0 else f"an integer of at least {least}")
        raise ValueError(f"{name}={value!r} is not allowed: {allowed}")
    return int(value)


def settings_of(cls: type) -> tuple[SettingInfo, ...]:
    """The declared settings of a dataclass type (fields made by ``setting``)."""
    if cls in _INFO_CACHE:
        return _INFO_CACHE[cls]
    if not dataclasses.is_dataclass(cls):
        return ()
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        rule = f.metadata.get("rule")
        if rule is None:
            continue
        kind, optional = _kind_of(hints[f.name])
        default = f.default if f.default is not _NO_DEFAULT else None
        out.append(SettingInfo(f.name, cls.__name__, kind, optional, default, rule))
    _INFO_CACHE[cls] = tuple(out)
    return _INFO_CACHE[cls]


class _SkipError(Exception):
    """A leaf that is not a concrete value (a tracer or JAX's flattening placeholder)."""


def _concrete_numbers(value: Any) -> np.ndarray:
    if isinstance(value, jax.core.Tracer):
        raise _SkipError
    if isinstance(value, bool | int | float | np.number | np.bool_):
        return np.asarray(value)
    if isinstance(value, np.ndarray | jax.Array):
        return np.asarray(value)
    if isinstance(value, list | str):  # a string is refused below (not a number)
        return np.asarray(value)
    raise _SkipError


def _fail(info: SettingInfo, value: Any, allowed: str) -> ValueError:
    shown = value
    if isinstance(value, np.ndarray | jax.Array) and np.issubdtype(value.dtype, np.floating):
        # float32 sweep values shown as typed (0.1, not 0.10000000149011612)
        shown = np.vectorize(lambda v: float(f"{v:.7g}"), otypes=[float])(
            np.asarray(value)).tolist()
    elif hasattr(value, "tolist"):
        shown = value.tolist()
    return ValueError(f"{info.name}={shown!r} is not allowed: {allowed}")


def check_value(info: SettingInfo, value: Any) -> Any:
    """Check ``value`` against the declared setting; return it normalised.

    Integers refuse fractions (an integral float such as ``1e5`` is taken as an integer),
    booleans must be booleans, tuples come from lists, tuples or one number, and numbers
    must lie in the declared range. Numeric hyperparameters may be arrays of sweep values.

    Raises:
        ValueError: naming the setting, the value and what is allowed.
    """
    rule = info.rule
    if value is None:
        if info.optional:
            return None
        raise _fail(info, value, f"a {info.kind} is required")
    kind = info.kind
    if kind == "str":
        if not isinstance(value, str):
            raise _fail(info, value, "a string " + rule.range_text())
        if rule.choices is not None and value not in rule.choices:
            raise _fail(info, value, rule.range_text())
        return value
    if kind == "bool":
        if isinstance(value, bool | np.bool_):
            return bool(value)
        raise _fail(info, value, "true or false")
    if kind in ("ints", "floats"):
        items = (value,) if isinstance(value, int | float) and not isinstance(value, bool) \
            else value
        if not isinstance(items, tuple | list):
            raise _fail(info, value, f"a tuple of {kind[:-1]}s such as (64, 64)")
        one = SettingInfo(info.name, info.owner, kind[:-1], False, None,
                          dataclasses.replace(rule, choices=None))
        try:
            out = tuple(check_value(one, v) for v in items)
        except ValueError:
            raise _fail(info, value, f"a tuple of {kind[:-1]}s "
                        + (f"in {rule.range_text()}" if rule.range_text() else "")) from None
        if len(out) < rule.min_items:
            raise _fail(info, value, f"at least {rule.min_items} item(s)")
        return out
    try:
        arr = _concrete_numbers(value)
    except _SkipError:
        return value
    if isinstance(value, int) and not isinstance(value, bool) and arr.dtype == object:
        if kind == "int":
            raise _fail(info, value, f"an integer{_in(rule)} below 2**63 (this one has "
                        f"{len(str(abs(value)))} digits)")
        arr = np.asarray(float(value))
    if not np.issubdtype(arr.dtype, np.number):  # booleans, strings, objects
        raise _fail(info, value, f"a number{_in(rule)}")
    if kind == "int":
        if arr.ndim != 0:
            raise _fail(info, value, f"one integer{_in(rule)}")
        x = float(arr)
        if not math.isfinite(x) or x != math.floor(x):
            raise _fail(info, value, f"an integer{_in(rule)} (no fractions)")
        value = int(x)
        arr = np.asarray(value)
    if np.any(np.isnan(arr.astype(np.float64))):
        raise _fail(info, value, f"a number{_in(rule)}, not NaN")
    a = arr.astype(np.float64)
    # An open end of a range, "(0, inf)", excludes infinity itself (a bound given as
    # inf, "[0, inf]", would allow it).
    if (rule.high is None and np.any(a == np.inf)) or (rule.low is None and np.any(a == -np.inf)):
        raise _fail(info, value, f"a finite number{_in(rule)}")
    ok = True
    if rule.low is not None:
        ok &= bool(np.all(a > rule.low) if rule.low_open else np.all(a >= rule.low))
    if rule.high is not None:
        ok &= bool(np.all(a < rule.high) if rule.high_open else np.all(a <= rule.high))
    if not ok:
        raise _fail(info, value, f"the allowed range is {rule.range_text()}")
    if kind == "float" and isinstance(value, int):
        return float(value)
    return value


def _in(rule: Rule) -> str:
    text = rule.range_text()
    return f" in {text}" if text else ""


def check_fields(obj: Any) -> None:
    """Check and normalise every declared field of a dataclass instance (in place).

    Called from ``__post_init__``: frozen and ``flax.struct`` dataclasses alike.
    """
    for info in settings_of(type(obj)):
        value = getattr(obj, info.name)
        new = check_value(info, value)
        if new is not value:
            object.__setattr__(obj, info.name, new)


_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


def parse_text(info: SettingInfo, text: str) -> Any:
    """Parse a setting's text (``--set name=text``) by its declared type, then check it.

    Booleans from true/false/yes/no/on/off/1/0; integers from ``128`` or ``1e5`` (no
    fractions); tuples from ``64,64``; ``none`` for optional settings.

    Raises:
        ValueError: naming the setting, the text and what is allowed.
    """
    raw = text.strip()
    low = raw.lower()
    if info.optional and low in ("none", "null", ""):
        return None
    kind = info.kind
    try:
        if kind == "str":
            value: Any = raw
        elif kind == "bool":
            if low not in _TRUE + _FALSE:
                raise ValueError
            value = low in _TRUE
        elif kind in ("int", "float"):
            value = float(raw)
            if kind == "int" and math.isfinite(value) and value == math.floor(value):
                value = int(value)
        else:
            parts = [p for p in raw.strip("()[] ").split(",") if p.strip()]
            value = tuple(float(p) for p in parts)
            if kind == "ints":
                value = tuple(int(v) if v == math.floor(v) else v for v in value)
    except ValueError:
        allowed = {"bool": "true or false (also yes/no, on/off, 1/0)",
                   "int": "an integer", "float": "a number",
                   "ints": "integers separated by commas, such as 64,64",
                   "floats": "numbers separated by commas"}[kind]
        raise ValueError(f"{info.name}={raw!r} is not allowed: {allowed}") from None
    return check_value(info, value)


def describe(objs: Mapping[str, Any]) -> list[str]:
    """Lines ``name  type  default  range  meaning`` for the settings of each object.

    Args:
        objs: a heading for each config object (for example ``{"learner": cfg, ...}``).
    """
    lines = []
    for heading, obj in objs.items():
        lines.append(f"{heading}:")
        for info in settings_of(type(obj)):
            value = getattr(obj, info.name)
            shown = _show(value)
            rng = info.rule.range_text()
            lines.append(f"  {info.name:24s} {shown:>12s}  {info.type_text():16s} "
                         f"{rng + '; ' if rng else ''}{info.rule.doc}")
    return lines


def _show(value: Any) -> str:
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value) or "()"
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)
