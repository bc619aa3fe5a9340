"""Helpers for tests that drive a real ``pgjax train`` process and signal it mid-run."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

# A module for ``--import``: a pause after each chunk, so a signal surely comes mid-run.
SLOW_CHUNKS = ("import time, pgjax.runs as r\nchunk = r.RunFolder.chunk\n"
               "def slow(self, c):\n    chunk(self, c)\n    time.sleep(1.0)\n"
               "r.RunFolder.chunk = slow\n")


def first_chunk_written(folder: Path) -> bool:
    """Whether the run in ``folder`` has appended its first ``progress.jsonl`` row."""
    progress = folder / "progress.jsonl"
    return progress.exists() and progress.read_text().count("\n") >= 1


def signal_after_first_chunk(proc: subprocess.Popen[str], folder: Path, signum: int,
                             timeout: float = 1200) -> str:
    """Send ``signum`` to ``proc`` once its run in ``folder`` wrote its first chunk; return
    its stderr when it has ended (it is killed if it outlives ``timeout``)."""
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and proc.poll() is None \
                and not first_chunk_written(folder):
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before it could be signalled"
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=600)
    finally:
        proc.kill()
    return str(err)

