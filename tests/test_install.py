"""The install: the checked-in lock against pyproject, the brax/mujoco version check, the
version string and the hints that name the distribution (pgjax-rl, not pgjax)."""

from __future__ import annotations

import functools
import importlib.util
import sys
import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

import pgjax
from pgjax.cli import main
from pgjax.envs.brax import BraxInstallError, install_problem
from pgjax.types import DependencyError

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "constraints.txt"
LOCK_COMMAND = ("uv pip compile pyproject.toml --universal --all-extras --fork-strategy fewest "
                "-o constraints.txt")


@functools.cache
def _tool() -> Any:
    """tools/check_latest.py, whose readers of pyproject and the lock the tests share."""
    spec = importlib.util.spec_from_file_location("check_latest", ROOT / "tools" /
                                                  "check_latest.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _requirements() -> list[Requirement]:
    """Every requirement pyproject names: the core dependencies and every extra's."""
    return _tool().requirements()


def _pins() -> dict[str, list[tuple[Version, str]]]:
    """The lock's pins: name -> [(version, marker text)] (several where it forks)."""
    return {name: [(Version(v), marker) for v, marker in found]
            for name, found in _tool().lock_pins(LOCK).items()}


def test_lock_pins_every_dependency_inside_pyproject_ranges() -> None:
    pins = _pins()
    requirements = _requirements()
    assert len(requirements) > 15
    for req in requirements:
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} (pyproject) is not pinned in constraints.txt"
        for pinned, _ in pins[name]:
            assert pinned in req.specifier, (
                f"constraints.txt pins {req.name}=={pinned}, outside pyproject's {req}")
    # brax's own dependencies are pinned too (a lock of every package, not only ours)
    for transitive in ("jaxlib", "mujoco-mjx", "scipy", "ml-collections", "etils"):
        assert transitive in pins, f"{transitive} (a dependency of a dependency) is not pinned"


def test_lock_reader_refuses_a_line_that_is_not_a_pin(tmp_path: Path) -> None:
    bad = tmp_path / "constraints.txt"
    bad.write_text("# header\njax==0.10.2\nflax>=0.10\n")
    with pytest.raises(ValueError, match="'flax>=0.10' is not a pin"):
        _tool().lock_pins(bad)
    bad.write_text("jax==0.10.2 ; python_version >= '3.11'\n")
    assert _tool().lock_pins(bad) == {"jax": [("0.10.2", "python_version >= '3.11'")]}


def test_lock_is_one_version_set_with_its_regenerating_command() -> None:
    pins = _pins()
    forks = {name: versions for name, versions in pins.items() if len(versions) > 1}
    assert not forks, f"the lock holds several versions of {sorted(forks)}: one tested set"
    head = LOCK.read_text().splitlines()[:3]
    assert any(LOCK_COMMAND in line for line in head), head
    assert LOCK_COMMAND in (ROOT / "README.md").read_text()


def test_lock_is_what_is_installed() -> None:
    """What the tests run against is the lock (the README commands and .ci/run install
    through it): every pinned direct dependency that applies here is installed at its pin."""
    env = default_environment()
    pins = _pins()
    for req in _requirements():
        if req.marker is not None and not req.marker.evaluate(env):
            continue
        try:
            installed = Version(version(req.name))
        except PackageNotFoundError:
            continue  # an extra this environment did not install (pgjax-rl[wandb] alone)
        allowed = [pinned for pinned, marker in pins[canonicalize_name(req.name)]
                   if not marker or Requirement(f"x; {marker}").marker.evaluate(env)]
        assert installed in allowed, (
            f"{req.name} {installed} is installed; constraints.txt pins {allowed}: install "
            "with -c constraints.txt (README)")


def test_lock_and_ranges_exclude_the_mujoco_break() -> None:
    for req in _requirements():
        if req.name in ("mujoco", "mujoco-mjx"):
            assert Version("4.1.0") not in req.specifier, req
    names = {canonicalize_name(r.name) for r in _requirements()}
    assert {"mujoco", "mujoco-mjx", "brax", "jax", "flax", "orbax-checkpoint"} <= names


KNOWN_BAD = {"brax": "0.14.2", "mujoco": "4.1.0", "mujoco-mjx": "4.1.0"}
RANGES = {"brax": ">=0.12,<0.15", "mujoco": ">=3.2,<4.1", "mujoco-mjx": ">=3.2,<4.1"}


def test_brax_install_problem_names_both_versions_and_the_fix() -> None:
    line = install_problem(KNOWN_BAD, RANGES)
    assert line is not None and "\n" not in line
    assert "brax 0.14.2" in line and "mujoco 4.1.0" in line and "geom_solmix" in line
    fix = line.split("fix: ", 1)[1]
    assert fix.startswith("pip install ") and '"mujoco' in fix and "<4.1" in fix
    good = {"brax": "0.14.2", "mujoco": "4.0.1", "mujoco-mjx": "3.17.0"}
    assert install_problem(good, RANGES) is None
    only_mjx = install_problem({**good, "mujoco-mjx": "4.1.0"}, RANGES)
    assert only_mjx is not None and "mujoco-mjx 4.1.0" in only_mjx
    assert "mujoco-mjx" in only_mjx.split("fix: ", 1)[1]
    assert '"mujoco>' not in only_mjx.split("fix: ", 1)[1]  # only what is outside
    # the ranges checked by default are pgjax-rl's own, as installed
    assert install_problem() is None


def _bad_install(monkeypatch: pytest.MonkeyPatch) -> None:
    import pgjax.envs.brax as brax_adapter

    def bad(name: str) -> str | None:
        return KNOWN_BAD.get(name)

    monkeypatch.setattr(brax_adapter, "_installed", bad)
    for name in list(sys.modules):  # nothing of brax may be imported or traced
        if name == "brax" or name.startswith("brax."):
            monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "brax", None)


def test_make_brax_with_a_bad_pair_fails_before_importing_brax(
        monkeypatch: pytest.MonkeyPatch) -> None:
    _bad_install(monkeypatch)
    with pytest.raises(BraxInstallError, match=r"brax 0\.14\.2, mujoco 4\.1\.0") as info:
        pgjax.make("brax/inverted_pendulum")
    assert isinstance(info.value, DependencyError) and "fix: pip install" in str(info.value)


def test_cli_reports_a_bad_brax_install_in_one_line(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        tmp_path: Path) -> None:
    monkeypatch.chdir(tmp_path)
    _bad_install(monkeypatch)
    assert main(["envs"]) == 0  # every row is still listed
    out, err = capsys.readouterr()
    assert "brax/inverted_pendulum" in out and "CartPole-v1" in out
    warning = [line for line in err.splitlines() if "brax" in line]
    assert len(warning) == 1 and warning[0].startswith("pgjax: warning: ")
    assert "mujoco 4.1.0" in warning[0]
    assert main(["train", "--env", "brax/inverted_pendulum", "--steps", "1000", "--quiet",
                 "--out", "unused"]) == 2
    assert not (tmp_path / "unused").exists()
    err = capsys.readouterr().err
    assert err.startswith("pgjax: error: brax environments cannot be built"), err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_version_is_the_installed_distribution(capsys: pytest.CaptureFixture[str]) -> None:
    assert pgjax.__version__ == version("pgjax-rl")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert pgjax.__version__ == project["version"]
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.strip() == f"pgjax {version('pgjax-rl')}"


def test_missing_evosax_names_the_distribution(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        tmp_path: Path) -> None:
    from pgjax.search.evosax import from_evosax

    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "evosax", None)  # import fails
    monkeypatch.setitem(sys.modules, "evosax.algorithms", None)
    with pytest.raises(DependencyError, match=r"pip install 'pgjax-rl\[evosax\]'"):
        from_evosax("Open_ES")
    assert main(["train", "--algo", "evosax", "--set", "num_generations=2", "--quiet",
                 "--out", "unused"]) == 2
    assert not (tmp_path / "unused").exists()
    err = capsys.readouterr().err
    assert err.startswith("pgjax: error: ") and "pgjax-rl[evosax]" in err, err
    assert "Traceback" not in err
    assert "pgjax-rl[evosax]" in pgjax.get_algo("evosax").description
