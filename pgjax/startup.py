"""Process-wide JAX settings that ``import pgjax`` makes once, before anything is traced.

**Threefry on the CPU.** JAX lowers ``jax.random``'s threefry2x32 hash on the CPU as a rolled
loop (an XLA ``while`` of 5 x 4 rounds) and everywhere else as straight-line code. With the
XLA of jax 0.10 the loop is the slow choice on both counts: each random draw of a new shape
adds about 0.4-0.8 s of XLA compile time (a CartPole PPO run has dozens: parameter init,
action sampling, minibatch permutations, resets) and runs about 3x slower than the
straight-line code (1M draws: 55 ms against 15 ms on a 2-core EPYC). pgjax registers JAX's own
straight-line lowering for the CPU too. The two compute the same hash, so every random
number is bitwise what it was (tested draw by draw); a whole program can still round
differently in its last bits, because XLA optimises the code around the draws otherwise
(measured: the first update of run 0 of a 3-seed vmapped Pendulum PPO run changed, and
there it now equals the same run made alone; single-seed CartPole PPO is bitwise
unchanged). It applies to the whole process (the user's own jitted code too), and only to
programs lowered after the import.

Opt out with ``PGJAX_THREEFRY=rolled`` in the environment (``unrolled``, the default, keeps
it); if a JAX release moves the pieces this uses, nothing is changed and ``threefry_lowering``
says ``"rolled"``.
"""

from __future__ import annotations

import os
import warnings

THREEFRY_ENV = "PGJAX_THREEFRY"
THREEFRY_CHOICES = ("unrolled", "rolled")

_state = {"threefry": "rolled"}


def threefry_choice(environ: dict[str, str] | None = None) -> str:
    """The threefry lowering asked for by ``$PGJAX_THREEFRY`` (default ``"unrolled"``).

    Raises:
        ValueError: the variable holds anything else, naming it and the choices.
    """
    env = os.environ if environ is None else environ
    value = env.get(THREEFRY_ENV, "unrolled").strip().lower() or "unrolled"
    if value not in THREEFRY_CHOICES:
        raise ValueError(f"{THREEFRY_ENV}={env.get(THREEFRY_ENV)!r} is not allowed: "
                         f"one of {', '.join(THREEFRY_CHOICES)}")
    return value


def use_unrolled_threefry() -> bool:
    """Register JAX's straight-line threefry2x32 lowering for the CPU; ``True`` if it now
    applies (idempotent; ``False`` when this JAX has no such pieces)."""
    try:
        from jax._src.interpreters import mlir
        from jax._src.random import threefry2x32 as threefry
        rule = threefry._threefry2x32_lowering_rule
        primitive = threefry.threefry2x32_p
    except (ImportError, AttributeError):
        return False
    mlir.register_lowering(primitive, rule, inline=False, platform="cpu")
    _state["threefry"] = "unrolled"
    return True


def threefry_lowering() -> str:
    """``"unrolled"`` when pgjax's CPU lowering is registered in this process, else
    ``"rolled"`` (JAX's own)."""
    return _state["threefry"]


def configure() -> None:
    """What ``import pgjax`` runs: the threefry lowering as ``$PGJAX_THREEFRY`` asks. A bad
    value warns and keeps JAX's own lowering (an import does not fail on it; the CLI
    refuses it as an error)."""
    try:
        choice = threefry_choice()
    except ValueError as exc:
        warnings.warn(f"{exc}; JAX's own lowering is kept", stacklevel=2)
        return
    if choice == "unrolled":
        use_unrolled_threefry()
