"""Pieces shared by learners: optimisers, validation helpers, masked means."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import optax

from pgjax.types import Array


def make_optimizer(
    name: str, learning_rate: float | Array, max_grad_norm: float | Array
) -> optax.GradientTransformation:
    """``optax.<name>(learning_rate)`` after global-norm gradient clipping.

    The learning rate may be a traced value, so hyperparameters can be vmapped.
    """
    return optax.chain(
        optax.clip_by_global_norm(max_grad_norm), getattr(optax, name)(learning_rate)
    )


def check_optimizer(setting: str, name: str) -> None:
    """Raise ``ValueError`` unless ``name`` is an optax optimiser taking a learning rate."""
    fn = getattr(optax, name, None) if isinstance(name, str) else None
    known = ("adam", "adamw", "sgd", "rmsprop", "adagrad", "lamb", "lion", "radam", "nadam")
    if fn is None or not callable(fn) or name.startswith("_"):
        raise ValueError(f"{setting}={name!r} is not an optax optimiser; for example {known}")


def check_choice(setting: str, value: Any, allowed: tuple[Any, ...]) -> None:
    """Raise ``ValueError`` unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ValueError(f"{setting}={value!r} is not allowed; choose one of {list(allowed)}")


def check_hparams(hparams: Any, rules: dict[str, tuple[float, float, bool, bool]]) -> None:
    """Check concrete hyperparameters (scalars or arrays of sweep values) against ranges.

    ``rules[name] = (low, high, low_inclusive, high_inclusive)``. Traced values are skipped.
    """
    for field in dataclasses.fields(hparams):
        if field.name not in rules:
            continue
        value = getattr(hparams, field.name)
        try:
            arr = np.asarray(value, dtype=np.float64)
        except Exception:  # a tracer: checked before tracing, by the caller
            continue
        low, high, low_inc, high_inc = rules[field.name]
        ok_low = np.all(arr >= low) if low_inc else np.all(arr > low)
        ok_high = np.all(arr <= high) if high_inc else np.all(arr < high)
        if not (ok_low and ok_high) or np.any(np.isnan(arr)):
            lo = "[" if low_inc else "("
            hi = "]" if high_inc else ")"
            raise ValueError(
                f"{field.name}={arr.tolist()!r} is outside the allowed range {lo}{low}, {high}{hi}"
            )
