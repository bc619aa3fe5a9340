"""Each notebook runs top to bottom on a small budget (PGJAX_NOTEBOOK_BUDGET), plots
inline, and starts with an install cell that installs this project, never PyPI's pgjax."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PGJAX_NOTEBOOK_BUDGET", "0.05")
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend, as in Colab
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=1800, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any(o.get("output_type") == "stream" for o in outputs)
    assert any("image/png" in o.get("data", {}) for o in outputs), "no inline plot"


def test_there_is_a_notebook() -> None:
    assert any(p.name == "01_policy_gradient_basics.ipynb" for p in NOTEBOOKS)
    assert os.path.getsize(NOTEBOOKS[0]) > 1000


def _install_cell() -> str:
    path = ROOT / "tools" / "make_notebooks.py"
    spec = importlib.util.spec_from_file_location("make_notebooks", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.INSTALL


# Runs the install logic in a fresh interpreter where pgjax cannot be imported and
# subprocess.run only records its command: no network, the venv untouched.
_RUN_INSTALL = """
import json, subprocess, sys
sys.modules["pgjax"] = None
calls = []
subprocess.run = lambda cmd, **kw: calls.append(list(cmd))
try:
    exec(sys.stdin.read())
except RuntimeError as e:
    calls.append(str(e))
print(json.dumps(calls))
"""


def _run_install(cwd: Path, repo: str | None) -> list:
    env = {k: v for k, v in os.environ.items() if k != "PGJAX_REPO"}
    if repo is not None:
        env["PGJAX_REPO"] = repo
    done = subprocess.run([sys.executable, "-c", _RUN_INSTALL], input=_install_cell(), cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=300, check=True)
    return json.loads(done.stdout)


def test_every_notebook_starts_with_the_install_cell() -> None:
    install = _install_cell()
    for path in NOTEBOOKS:
        code = [c for c in nbformat.read(path, as_version=4).cells if c.cell_type == "code"]
        assert code[0].source.startswith(install), path.name


def test_install_cell_never_installs_pypi_pgjax(tmp_path: Path) -> None:
    # inside the checkout (from a notebook's folder): an editable install of the checkout,
    # even when PGJAX_REPO is set
    for repo in (None, "https://example.invalid/pgjax-rl.git"):
        [cmd] = _run_install(ROOT / "notebooks", repo)
        assert cmd[:4] == [sys.executable, "-m", "pip", "install"]
        assert cmd[-2:] == ["-e", str(ROOT)] and "pgjax" not in cmd
        assert cmd[-4:-2] == ["-c", str(ROOT / "constraints.txt")]  # the tested versions
    # outside a checkout, with PGJAX_REPO (with or without its git+ prefix)
    for repo in ("https://example.invalid/pgjax-rl.git", "git+https://example.invalid/pgjax-rl.git"):
        [cmd] = _run_install(tmp_path, repo)
        assert cmd[-1] == "pgjax-rl @ git+https://example.invalid/pgjax-rl.git"
        assert "pgjax" not in cmd and "-e" not in cmd
    # neither: a clear error, nothing installed
    [message] = _run_install(tmp_path, None)
    assert isinstance(message, str) and "Clone" in message and "PGJAX_REPO" in message


def test_distribution_name_is_not_pypi_pgjax() -> None:
    import tomllib
    name = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["name"]
    assert name == "pgjax-rl" != "pgjax"
