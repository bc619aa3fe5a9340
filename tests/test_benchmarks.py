"""Every benchmark script runs with --quick and writes rows in the shared format."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"
SCRIPTS = sorted(p for p in BENCH.glob("*.py") if not p.name.startswith("_"))
REQUIRED = {"system", "task", "config", "compile_s", "wall_s", "env_steps_per_s"}


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_benchmark_quick_run(script: Path, tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, str(script), "--quick", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = json.loads((tmp_path / f"{script.stem}.json").read_text())
    assert rows and all(set(row) >= REQUIRED for row in rows)
    ran = [row for row in rows if "status" not in row]  # peers may be absent or skipped
    assert ran and all(row["compile_s"] >= 0 and row["wall_s"] > 0 for row in ran)
    assert all(row["env_steps_per_s"] > 0 for row in ran)
    assert any(k.startswith("final_") for k in rows[0])
    assert (tmp_path / f"{script.stem}.png").stat().st_size > 1000
