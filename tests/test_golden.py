"""Every user-visible output of a fixed set of runs equals the recorded one, to the bit
(``tests/golden_cases.py``): metrics, final parameters, evaluation returns, run-folder files
and saved policies' actions. The resume case resumes a folder written by the recording
commit, so old run folders keep resuming.

The bits are those of the machine and JAX release that recorded them; elsewhere the names,
shapes and dtypes are checked and the values skipped (with the reason). All cases:
``python -m pytest -n 2 -m "slow or not slow" tests/test_golden.py``.
"""

from __future__ import annotations

import json

import golden_cases as g
import numpy as np
import pytest

CASES = [name if name in g.DEFAULT_SET else pytest.param(name, marks=pytest.mark.slow)
         for name in g.CASES]


def _library_summary_kept(got: np.ndarray, want: np.ndarray) -> bool:
    """The library's ``summary.json`` of a folder is now the CLI's (one schema): every value
    the old one had is there, equal."""
    new, old = (json.loads(bytes(x).decode()) for x in (got, want))
    per_run = [x for c in new["configs"] for x in c["eval_per_seed"]]
    return (new["status"], new["iterations"], new["eval_mean_return"], per_run) == (
        old["status"], old["iterations"], old["eval_mean_return"], old["eval_per_run"])


# Settings added after the recording (issue 22's recurrent policies, issue 23's advantage
# settings and reset pool), with their defaults.
NEW_SETTINGS = {"policy": "mlp", "memory_size": 128, "head_sizes": [],
                "sequence_length": None, "torso": "mlp", "conv_channels": None,
                "conv_kernels": None, "conv_strides": None, "advantage_segment": None,
                "advantage_recompute": "once", "obs_stats_first": False, "noise_per_epoch": False,
                "reset_pool": 0}


def _grew(new: object, old: object) -> bool:
    """``new`` is ``old`` with only ``NEW_SETTINGS`` added (at their defaults)."""
    if isinstance(old, dict) and isinstance(new, dict):
        extra = set(new) - set(old)
        return (set(old) <= set(new)
                and all(k in NEW_SETTINGS and new[k] == NEW_SETTINGS[k] for k in extra)
                and all(_grew(new[k], old[k]) for k in old))
    if isinstance(old, list) and isinstance(new, list):
        return len(old) == len(new) and all(_grew(a, b) for a, b in zip(new, old, strict=True))
    return new == old


def _config_grew(got: np.ndarray, want: np.ndarray) -> bool:
    """A PPO ``config.json`` gained the recurrent policies' settings at their defaults;
    every value it had is there, equal."""
    new, old = (json.loads(bytes(x).decode()) for x in (got, want))
    return _grew(new, old)


# Outputs that changed on purpose, with the check that replaces bitwise equality.
CHANGED = {("ppo_sweep", "file/summary.json"): _library_summary_kept,
           ("resume", "file/summary.json"): _library_summary_kept,
           **{(case, "file/config.json"): _config_grew
              for case in ("cli_default", "cli_small", "ppo_sweep", "resume")}}


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(
        a, b, equal_nan=a.dtype.kind in "fc")


@pytest.mark.parametrize("name", CASES)
def test_golden(name: str) -> None:
    with np.load(g.GOLDEN / f"{name}.npz") as data:
        want = dict(data)
    got = g.run_case(name)
    assert sorted(got) == sorted(want), "the outputs' names changed"
    for key in want:
        if (name, key) not in CHANGED:
            assert (got[key].dtype, got[key].shape) == (want[key].dtype, want[key].shape), key
    recorded = json.loads((g.GOLDEN / "fingerprint.json").read_text())
    if recorded != g.fingerprint():
        pytest.skip(f"golden bits were recorded on {recorded}, this is {g.fingerprint()}: "
                    "names, shapes and dtypes checked")
    differ = [key for key in want if not CHANGED.get((name, key), _same)(got[key], want[key])]
    assert not differ, f"{name}: {len(differ)} output(s) differ from the recording: {differ}"
