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

CHECK = Path(__file__).with_name("devices_check.py")


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    work = tmp_path_factory.mktemp("devices")
    out = work / "results.json"
    done = subprocess.run([sys.executable, str(CHECK), str(out), str(work)],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-4000:]
    return json.loads(out.read_text())  # type: ignore[no-any-return]


def test_four_devices_are_forced(results: dict[str, Any]) -> None:
    assert results["devices"] == 4


def test_runs_axis_over_4_devices_is_bitwise_the_unsharded_8_seeds(results: dict[str, Any]
                                                                   ) -> None:
    assert results["runs_sharded"] == 4  # the state really lives on four devices
    assert results["runs_state_equal"] and results["runs_eval_equal"]
    assert results["runs_metrics_differ"] == []
    assert results["sweep_state_equal"] and results["sweep_metrics_differ"] == []
    # with one run per device the per-device program is a batch of one, which XLA compiles
    # otherwise: equal up to float32 rounding (measured 6e-8 after 8 iterations)
    assert results["one_per_device_param_gap"] < 1e-5


def test_envs_axis_over_2_devices_agrees_with_one_device(results: dict[str, Any]) -> None:
    # 8 PPO iterations: the parameters differ only by reduction order (float32 sums of
    # 128-step batches; measured 0.0 here, where the two partial sums round alike)
    assert results["envs_param_gap"] < 1e-4
    assert results["envs_return_gap"] < 1e-3
    # a whole default run (500k steps): the same greedy return
    assert results["envs_full_eval"][0] == results["envs_full_eval"][1] == 500.0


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
