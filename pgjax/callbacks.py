"""Progress callbacks fed between compiled chunks (never inside ``jit``)."""

from __future__ import annotations

import math
import sys
import threading
import time
import weakref
from collections.abc import Callable
from typing import Any, NamedTuple, TextIO

from pgjax.trainer import Progress

PROGRESS_MODES = ("auto", "tty", "lines", "notebook")
_TICKER_NAME = "pgjax-progress-ticker"


def _fmt_time(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    minutes, s = divmod(seconds, 60)
    hours, m = divmod(minutes, 60)
    return f"{hours}:{m:02d}:{s:02d}" if hours else f"{m:02d}:{s:02d}"


def in_notebook() -> bool:
    """Whether this process is a Jupyter kernel (an IPython ``ZMQInteractiveShell``).

    IPython is only looked at when it is already imported (a kernel always imports it),
    so scripts neither need IPython nor pay for importing it.
    """
    if "IPython" not in sys.modules:
        return False
    try:
        from IPython import get_ipython
    except Exception:  # a broken or partial IPython install: not a notebook
        return False
    shell = get_ipython()
    # Colab's shell is a subclass of ZMQInteractiveShell with another name.
    return shell is not None and any(
        cls.__name__ == "ZMQInteractiveShell" for cls in type(shell).__mro__
    )


class _Text:
    """Plain text that IPython displays as it is (no quotes, no escapes)."""

    def __init__(self, text: str):
        self.text = text

    def __repr__(self) -> str:
        return self.text

    def _repr_pretty_(self, printer: Any, cycle: bool) -> None:
        printer.text(self.text)


class _Ticker(NamedTuple):
    thread: threading.Thread
    stop: threading.Event


def _tick_loop(bar_ref: weakref.ref[ProgressBar], stop: threading.Event, interval: float,
               start: float) -> None:
    # Holds the bar only weakly, so a forgotten bar is collected and its ticker ends.
    while not stop.wait(interval):
        bar = bar_ref()
        if bar is None or not bar._tick(stop, time.perf_counter() - start):
            return
        del bar


class ProgressBar:
    """A one-line progress bar: iterations, env steps, training return, steps/s, time left.

    It is called with each ``pgjax.trainer.Progress``. The ``"compile"`` Progress shows
    ``compiling ...``; on a terminal or in a notebook a daemon thread redraws it with the
    elapsed time about twice a second until the next Progress arrives, whose line then says
    how long compiling took. The return shown is the mean training return (sampled actions)
    of the episodes that ended in the last chunk.

    Modes:
        ``"tty"``: one line redrawn in place (``\\r``).
        ``"lines"``: one line printed per update and nothing while compiling ticks
        (short logs when the stream is a file or a pipe).
        ``"notebook"``: one IPython display updated in place.
        ``"auto"``: ``"notebook"`` in a Jupyter kernel when no stream is given, else
        ``"tty"`` when the stream is a terminal, else ``"lines"``.

    Use it as a context manager or call ``close()`` if training may stop before its last
    iteration (an exception while compiling), so the ticker stops at once; it also stops on
    every later call, on the last iteration and when the bar is garbage collected.

    Args:
        stream: where to write (``sys.stderr`` when ``None``).
        width: characters of the bar itself.
        mode: one of ``"auto"``, ``"tty"``, ``"lines"``, ``"notebook"``.
        display_fn: IPython's ``display`` or a stand-in, called as
            ``display_fn(obj, display_id=True)`` and returning a handle with ``update(obj)``;
            ``IPython.display.display`` when ``None`` (notebook mode only).
        tick_s: seconds between redraws while compiling.

    Attributes:
        lines: every formatted line so far, one per call (``"compiling ..."`` for the
            compile Progress).
        mode: the mode in use (``"auto"`` resolved).
    """

    def __init__(
        self,
        stream: TextIO | None = None,
        width: int = 24,
        mode: str = "auto",
        display_fn: Callable[..., Any] | None = None,
        tick_s: float = 0.5,
    ):
        if mode not in PROGRESS_MODES:
            raise ValueError(f"mode={mode!r} is not one of {list(PROGRESS_MODES)}")
        if not isinstance(width, int) or width < 0:
            raise ValueError(f"width={width!r} must be an integer of at least 0")
        if not (isinstance(tick_s, (int, float)) and tick_s > 0):
            raise ValueError(f"tick_s={tick_s!r} must be a number of seconds above 0")
        self.stream: TextIO = stream if stream is not None else sys.stderr
        self.width = width
        self.tick_s = float(tick_s)
        self.lines: list[str] = []
        if mode == "auto":
            if stream is None and in_notebook():
                mode = "notebook"
            else:
                mode = "tty" if getattr(self.stream, "isatty", lambda: False)() else "lines"
        if mode == "notebook" and display_fn is None:
            try:
                from IPython.display import display
            except ImportError as e:
                raise ImportError("ProgressBar(mode='notebook') needs IPython "
                                  "(pip install ipython) or a display_fn") from e
            display_fn = display
        self.mode = mode
        self._display_fn = display_fn
        self._handle: Any = None
        self._lock = threading.Lock()
        self._ticker: _Ticker | None = None
        self._compile_start: float | None = None
        self._open_len = 0  # characters of the tty line drawn and not yet ended; 0: none

    def format(self, p: Progress) -> str:
        """The line for one Progress (``"compiling ..."`` for the compile phase)."""
        if p.phase == "compile":
            return "compiling ..."
        frac = p.iteration / max(p.num_iterations, 1)
        filled = int(round(min(max(frac, 0.0), 1.0) * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        ret = "n/a" if math.isnan(p.recent_return) else f"{p.recent_return:9.2f}"
        return (
            f"[{bar}] {p.iteration}/{p.num_iterations} it | {p.env_steps:,} steps | "
            f"train return {ret} (sampled) | {p.steps_per_s:,.0f} steps/s | "
            f"elapsed {_fmt_time(p.elapsed_s)} | left {_fmt_time(p.eta_s)}"
        )

    def __call__(self, p: Progress) -> None:
        self._stop_ticker()
        with self._lock:
            line = self.format(p)
            if p.phase == "compile":
                self.lines.append(line)
                self._compile_start = time.perf_counter()
                self._handle = None  # a new run gets its own display
                if self.mode == "lines":
                    self._write_line(line)
                else:
                    self._draw(f"{line} 0.0 s")
                    self._start_ticker(self._compile_start)
                return
            if self._compile_start is not None:
                took = p.compile_s
                if not (math.isfinite(took) and took > 0):
                    took = time.perf_counter() - self._compile_start
                line += f" | compiled in {took:.1f} s"
                self._compile_start = None
            self.lines.append(line)
            last = p.iteration >= p.num_iterations
            if self.mode == "lines":
                self._write_line(line)
            else:
                self._draw(line)
                if last:
                    self._end_line()

    def close(self) -> None:
        """Stop the compile ticker and end a line left open on a terminal."""
        self._stop_ticker()
        with self._lock:
            self._end_line()

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        ticker = getattr(self, "_ticker", None)
        if ticker is not None:
            ticker.stop.set()

    # Everything below runs with self._lock held, except _stop_ticker and _start_ticker's thread.

    def _write_line(self, text: str) -> None:
        self.stream.write(text + "\n")
        self.stream.flush()

    def _draw(self, text: str) -> None:
        if self.mode == "notebook":
            self._show(text)
            return
        pad = " " * max(self._open_len - len(text), 0)  # clear what a longer line left
        self.stream.write("\r" + text + pad)
        self.stream.flush()
        self._open_len = len(text)

    def _end_line(self) -> None:
        if self.mode == "tty" and self._open_len:
            self.stream.write("\n")
            self.stream.flush()
        self._open_len = 0

    def _show(self, text: str) -> None:
        obj = _Text(text)
        if self._handle is not None:
            self._handle.update(obj)
            return
        assert self._display_fn is not None
        self._handle = self._display_fn(obj, display_id=True)
        if self._handle is None:  # not in a running IPython shell: print lines instead
            self.mode = "lines"
            self._write_line(text)

    def _tick(self, stop: threading.Event, elapsed: float) -> bool:
        """Redraw the compiling line; False when the ticker should end."""
        with self._lock:
            if stop.is_set() or self._compile_start is None:
                return False
            try:
                self._draw(f"compiling ... {elapsed:.1f} s")
            except Exception:  # a closed stream or a display gone: stop ticking quietly
                return False
            return self.mode != "lines"

    def _start_ticker(self, start: float) -> None:
        stop = threading.Event()
        thread = threading.Thread(
            target=_tick_loop, args=(weakref.ref(self), stop, self.tick_s, start),
            name=_TICKER_NAME, daemon=True,
        )
        self._ticker = _Ticker(thread, stop)
        thread.start()

    def _stop_ticker(self) -> None:
        # Not under the lock: the ticker takes the lock to draw, and joining it while
        # holding the lock would wait for ever. It checks `stop` under the lock, so once
        # `stop` is set nothing more is drawn even if the join times out.
        ticker, self._ticker = self._ticker, None
        if ticker is None:
            return
        ticker.stop.set()
        if ticker.thread is not threading.current_thread():
            ticker.thread.join(timeout=2.0)
