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

**Every core for many runs.** One XLA CPU device keeps about one core busy. When a call
has several runs (seeds x configurations), nobody chose the devices (``devices=``,
``--devices``, ``XLA_FLAGS=--xla_force_host_platform_device_count``) and JAX's backend has not
started yet, ``plan`` asks XLA for one host device per usable core
(``host_device_request``) and spreads the runs over them (``default_run_devices``): the
largest count that divides the runs. Each device computes the groups of runs that
``devices=1`` computes in the same process (``run_batch``); CartPole PPO's results are
bitwise those of ``devices=1`` (tested), other runs can differ in the last bits where XLA
compiles one group otherwise than a loop over groups (a small REINFORCE run does).
``PGJAX_HOST_DEVICES=off`` (or ``1``) keeps one device, ``PGJAX_HOST_DEVICES=N`` asks for
N; a backend already started (by JAX code run before the first plan) is reported once and
used as it is. Several processes (``jax.distributed``) are left alone. A single run never
changes anything.
"""

from __future__ import annotations

import contextlib
import os
import time
import warnings
from collections.abc import Iterator

THREEFRY_ENV = "PGJAX_THREEFRY"
THREEFRY_CHOICES = ("unrolled", "rolled")

HOST_DEVICES_ENV = "PGJAX_HOST_DEVICES"
HOST_FLAG = "--xla_force_host_platform_device_count"

_state = {"threefry": "rolled", "host_devices": "", "told": ""}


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


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask, else ``os.cpu_count``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def host_device_request(environ: dict[str, str], num_runs: int, started: bool,
                        cores: int) -> tuple[int | None, str | None]:
    """What ``plan`` asks of XLA for ``num_runs`` runs: ``(host devices to ask for, or
    None; a line to tell the user, or None)``; a pure function of its arguments.

    Nothing is asked for one run, when ``$PGJAX_HOST_DEVICES`` is ``off`` or ``1``, when
    ``$XLA_FLAGS`` already sets the host device count, or on a one-core machine; a
    backend that has started cannot change (the line says so).

    Raises:
        ValueError: ``$PGJAX_HOST_DEVICES`` is not ``auto``, ``off`` or a positive integer.
    """
    value = environ.get(HOST_DEVICES_ENV, "auto").strip().lower() or "auto"
    if value not in ("auto", "off") and not (value.isdigit() and int(value) >= 1):
        raise ValueError(f"{HOST_DEVICES_ENV}={environ.get(HOST_DEVICES_ENV)!r} is not "
                         "allowed: auto, off or a positive integer")
    want = cores if value == "auto" else 1 if value == "off" else int(value)
    if num_runs <= 1 or want <= 1 or HOST_FLAG.lstrip("-") in environ.get("XLA_FLAGS", ""):
        return None, None
    if started:
        return None, (f"pgjax: JAX's backend started before pgjax could ask for {want} CPU "
                      f"devices, so these {num_runs} runs use the devices it has; plan (or "
                      f"pgjax.train) first, or set XLA_FLAGS={HOST_FLAG}={want}, to use every "
                      "core")
    return want, None


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):
        return True  # unknown: ask nothing of XLA


def default_run_devices(num_runs: int, run_batch: int | str | None = None) -> int | None:
    """The devices ``plan`` spreads ``num_runs`` runs over when none were chosen: on the
    CPU, the largest count of this process's devices that divides the runs, after asking
    XLA for one host device per core when its backend has not started (see the module's
    docstring); ``None`` (one device) for one run, several processes or another platform.
    A ``run_batch`` given as a number must divide each device's runs, so it limits the
    count.

    Raises:
        ValueError: a bad ``$PGJAX_HOST_DEVICES``.
    """
    from pgjax.distributed import joined

    if num_runs <= 1 or joined():
        return None
    want, line = host_device_request(dict(os.environ), num_runs, _backend_started(),
                                     usable_cores())
    if want is not None:
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = f"{flags} {HOST_FLAG}={want}".strip()
        _state["host_devices"] = str(want)
    elif line is not None and not _state["told"]:
        _state["told"] = line
        warnings.warn(line, stacklevel=3)
    if not _state["host_devices"]:  # only the devices pgjax asked for: a count the user
        return None  # forced with XLA_FLAGS is used when they ask for it (devices=)
    import jax

    if jax.default_backend() != "cpu":
        return None
    count = len(jax.devices())
    group = run_batch if isinstance(run_batch, int) and not isinstance(run_batch, bool) else 1
    best = max(d for d in range(1, count + 1)
               if num_runs % d == 0 and (num_runs // d) % max(1, group) == 0)
    return best if best > 1 else None


def process_age_s() -> float | None:
    """Seconds since this process started (Linux's ``/proc``; ``None`` elsewhere): the
    interpreter's start, the imports and the command line, before pgjax's first line runs."""
    try:
        with open("/proc/self/stat", encoding="ascii") as f:
            started = int(f.read().rsplit(")", 1)[1].split()[19]) / os.sysconf("SC_CLK_TCK")
        with open("/proc/uptime", encoding="ascii") as f:
            return max(0.0, float(f.read().split()[0]) - started)
    except (OSError, ValueError, IndexError, AttributeError):
        return None


class Phases:
    """Wall seconds of the phases of one command, in the order each was first entered.

    ``with phases("plan"): ...`` adds the block's time to ``"plan"``; ``phases.add(name,
    seconds)`` adds a time measured elsewhere (``Timing``'s compile and run). A name
    ``"run: files"`` is a part of phase ``"run"``, not a phase of its own.
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def add(self, name: str, seconds: float) -> None:
        """Add ``seconds`` to phase ``name``."""
        self.seconds[name] = self.seconds.get(name, 0.0) + float(seconds)

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - start)

    def line(self, total_s: float) -> str:
        """One line: the total, each phase (its parts in brackets) and the time no phase
        covers (``other``)."""
        parts = []
        for name, s in self.seconds.items():
            if ": " in name:
                continue
            inner = [f"{k.split(': ', 1)[1]} {v:.2f}" for k, v in self.seconds.items()
                     if k.startswith(name + ": ")]
            parts.append(f"{name} {s:.2f}" + (f" ({', '.join(inner)})" if inner else ""))
        other = total_s - sum(s for name, s in self.seconds.items() if ": " not in name)
        return f"{total_s:.2f} s wall: " + ", ".join([*parts, f"other {max(0.0, other):.2f}"])
