"""The trainer over several (forced host) devices: the runs axis bitwise, the envs axis up
to reduction order, a sharded checkpoint resumed on one device, errors before compiling.

The checks run once, in a subprocess with four forced CPU devices (tests/devices_check.py),
because the device count is fixed when JAX starts.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

# its module-scoped fixtures are made once: every test here on one xdist worker
pytestmark = pytest.mark.xdist_group("devices")

CHECK = Path(__file__).with_name("devices_check.py")


def _check(work: Path, *args: str) -> dict[str, Any]:
    out = work / "results.json"
    # 560 s on a 2-core EPYC machine beside the other test worker: a wide margin for
    # machines three times slower
    done = subprocess.run([sys.executable, str(CHECK), str(out), str(work), *args],
                          capture_output=True, text=True, timeout=3600)
    assert done.returncode == 0, done.stderr[-4000:]
    return json.loads(out.read_text())  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return _check(tmp_path_factory.mktemp("devices"))


@pytest.fixture(scope="module")
def more(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The slow set's further layouts (devices_check.more_checks)."""
    return _check(tmp_path_factory.mktemp("devices_more"), "--more")


def test_four_devices_are_forced(results: dict[str, Any]) -> None:
    assert results["devices"] == 4


def test_runs_axis_over_4_devices_is_bitwise_the_unsharded_8_runs(results: dict[str, Any]
                                                                   ) -> None:
    assert results["runs_sharded"] == 4  # the state really lives on four devices
    assert results["runs_state_equal"] and results["runs_eval_equal"]
    assert results["runs_metrics_differ"] == []
    # 16 envs x 128 steps, where a vmap over all of a device's runs differed by 1.5e-8:
    # the sweep of 2 learning rates x 4 seeds above


@pytest.mark.slow  # six more compiled runs; the default set checks 4 devices against one
def test_more_layouts_are_bitwise_the_runs_on_one_device(more: dict[str, Any]) -> None:
    assert more["devices"] == 4
    # the sweep on 2 devices is bitwise the 8 runs on one, and so are the runs one at a
    # time on 1 and 4 devices
    assert more["wide2_equal"] and more["wide_alone_equal"]
    # run_batch=4 on one device is the same program as 4 runs on each of 2 devices
    assert more["quads_equal"]
    assert more["quads_recorded"] == [4, 4]
    # resumed in other groups: refused unless asked, then equal up to float32 rounding
    assert "a resumed run can be given another run_batch" in more["err_regroup"]
    assert more["regroup_param_gap"] < 1e-4
    assert more["regroup_recorded"] == 2  # the folder records the groups it continued in


def test_the_default_run_batch_is_recorded(results: dict[str, Any]) -> None:
    # the default on a machine of 4 devices: 8 runs in groups of 2, recorded in the config
    assert results["run_batch_recorded"] == 2


@pytest.mark.slow  # four more compiled runs (the slow set's more_checks)
def test_each_run_of_a_sweep_is_bitwise_the_run_alone(more: dict[str, Any]) -> None:
    assert more["alone_equal"]  # run_batch=1 on 4 devices


@pytest.mark.slow  # (more_checks)
def test_a_runs_by_envs_mesh_agrees_with_one_device(more: dict[str, Any]) -> None:
    # 2 x 2: the envs axis is only equal up to reduction order (as below)
    assert more["mesh_param_gap"] < 1e-4


def test_envs_axis_over_2_devices_agrees_with_one_device(results: dict[str, Any]) -> None:
    # 8 PPO iterations: the parameters differ only by reduction order (float32 sums of
    # 128-step batches; measured 0.0 here, where the two partial sums round alike)
    assert results["envs_param_gap"] < 1e-4
    assert results["envs_return_gap"] < 1e-3


@pytest.mark.slow  # two whole default runs (500k steps); the default set: 8 iterations above
def test_a_whole_default_run_over_2_env_devices_solves_cartpole_as_on_one(
        tmp_path: Path) -> None:
    full = _check(tmp_path, "--full")
    assert full["devices"] == 4
    assert full["envs_full_eval"][0] == full["envs_full_eval"][1] == 500.0


def test_a_sharded_checkpoint_resumes_on_one_device_as_on_four(results: dict[str, Any]
                                                               ) -> None:
    assert results["resume_cut4_equal"]
    assert results["resume_cut1_equal"]


def test_bad_device_requests_are_refused_before_compiling(results: dict[str, Any]) -> None:
    assert "devices=8 is not allowed: this machine has 4 cpu device(s)" in \
        results["err_too_many"]
    assert "num_envs=6 does not divide by it" in results["err_envs"]
    assert "runs axis has 4 devices" in results["err_runs"] and "3 run(s)" in \
        results["err_runs"]
    assert "env_devices=3 does not divide devices=4" in results["err_divide"]
    assert "run_batch=3 is not allowed: it must divide the 4 run(s) of each device" in \
        results["err_run_batch"]


def test_run_batch_defaults_to_groups_every_device_count_can_use() -> None:
    from pgjax.trainer import run_batch_size

    # runs / the lcm of the device counts that split them on this machine
    assert run_batch_size(None, 8, 1, 1) == 8  # one device: all runs side by side
    assert run_batch_size(None, 8, 1, 4) == 2  # 4 devices: the same groups on 1, 2 and 4
    assert run_batch_size(None, 8, 2, 4) == 2 and run_batch_size(None, 8, 4, 4) == 2
    assert run_batch_size(None, 8, 1, 6) == 2  # 6 devices: 8 runs split over 1, 2 or 4
    assert run_batch_size(None, 6, 1, 4) == 1 and run_batch_size(None, 6, 3, 4) == 1
    assert run_batch_size(None, 12, 1, 4) == 1 and run_batch_size(None, 16, 1, 4) == 4
    assert run_batch_size("all", 8, 2) == 4 and run_batch_size(4, 8, 2) == 4
    for bad, message in ((0, "run_batch=0 is not allowed: a positive integer"),
                         (True, "run_batch=True is not allowed"),
                         ("some", "run_batch='some' is not allowed"),
                         (3, "run_batch=3 is not allowed: it must divide the 4 run(s)")):
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
            run_batch_size(bad, 8, 2)
