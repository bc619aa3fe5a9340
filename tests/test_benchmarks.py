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


def test_brax_fresh_reset_wrap_restarts_from_a_fresh_draw() -> None:
    """brax_ppo's experiment wrapper (``--brax-fresh-resets``): an episode cut by the time
    limit goes on from a reset drawn from the key the state carries (split at every step),
    not from the first state that environment drew, as brax's ``AutoResetWrapper`` does."""
    envs = pytest.importorskip("brax.envs")
    import jax
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, str(BENCH))
    import brax_ppo

    env = envs.get_environment("inverted_pendulum", backend="spring")
    wrapped = brax_ppo.fresh_reset_wrap(env, episode_length=2)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    reset = jax.jit(wrapped.reset)  # brax's own vmapped reset (the wrappers keep its obs)
    state = reset(keys)
    first_obs = state.obs
    step = jax.jit(wrapped.step)
    action = jnp.zeros((3, env.action_size))
    state = step(state, action)
    assert not bool(state.done.any())
    state = step(state, action)  # the second step reaches the limit: every episode ends
    assert bool(state.done.all())
    k1 = jax.vmap(jax.random.split)(keys)[:, 0]
    drawn = reset(jax.vmap(jax.random.split)(k1)[:, 1])  # the same program: no compile
    np.testing.assert_allclose(state.obs, drawn.obs, rtol=1e-5, atol=1e-6)
    assert float(jnp.max(jnp.abs(state.obs - first_obs))) > 1e-4
    state = step(state, action)  # the new episodes go on: the step count restarted
    assert not bool(state.done.any())


def test_brax_ppo_pooled_counts_each_seed_once_per_system(tmp_path: Path) -> None:
    """``brax_ppo --pool``: seeds come from each row's ``first_seed``; a seed stored twice
    counts once, a ``--pgjax-set`` experiment and other tasks not at all, and the means
    and Welch's test are those of the pooled seeds."""
    import numpy as np
    from scipy import stats

    sys.path.insert(0, str(BENCH))
    import brax_ppo

    def row(system: str, first: int, finals: list[float], task: str = "brax/hopper") -> dict:
        cfg = {"first_seed": first} if first else {}
        return {"system": system, "task": task, "config": cfg,
                "curves": [[[1.0, 10, f / 2], [2.0, 20, f]] for f in finals]}

    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps([row("pgjax 0.2", 0, [1.0, 2.0]), row("brax.training 0.14", 0,
                                                                 [5.0, 6.0])]))
    b.write_text(json.dumps([row("pgjax 0.2", 1, [99.0, 3.0]),  # seed 1 again, then seed 2
                             row("pgjax 0.2 with {'x': 1}", 5, [50.0]),
                             row("brax.training 0.14 with fresh resets", 0, [7.0]),
                             row("pgjax 0.2", 0, [40.0], task="brax/ant")]))
    out = brax_ppo.pooled([a, b], "hopper")
    assert out["seeds"] == {"pgjax": [0, 1, 2], "brax": [0, 1], "brax_fresh": [0]}
    assert out["eval_steps"] == [10, 20]
    np.testing.assert_allclose(out["pgjax"]["mean"], [1.0, 2.0])
    np.testing.assert_allclose(out["pgjax"]["final_per_seed"], [1.0, 2.0, 3.0])
    want = stats.ttest_ind([1.0, 2.0, 3.0], [5.0, 6.0], equal_var=False).pvalue
    np.testing.assert_allclose(out["vs_brax"]["welch_p"][-1], want)
    np.testing.assert_allclose(out["vs_brax_and_fresh"]["difference"][-1], 2.0 - 6.0)
    # pgjax rows of another configuration (their pgjax_settings differ) are not pooled
    c = tmp_path / "c.json"
    c.write_text(json.dumps([{**row("pgjax 0.2", 3, [8.0]), "pgjax_settings": {"y": 2}}]))
    with pytest.raises(ValueError, match=r"different settings .*pgjax_settings"):
        brax_ppo.pooled([a, c], "hopper")


def test_brax_ppo_parity_checks_the_late_points_and_tests_them() -> None:
    """``parity_vs_brax``: from 40% of the budget on, pgjax's mean at least brax's less the
    larger seed std, the end at least equal, and Welch's p at those points."""
    import numpy as np
    from scipy import stats

    sys.path.insert(0, str(BENCH))
    import brax_ppo

    def row(finals: list[list[float]]) -> dict:  # [seeds][points at steps 10..50]
        return {"curves": [[[0.0, 10 * (i + 1), r] for i, r in enumerate(c)] for c in finals]}

    ours = row([[0, 1, 10, 18, 30], [0, 2, 12, 22, 32]])
    peer = row([[0, 1, 20, 19, 29], [0, 3, 22, 21, 30]])
    got = brax_ppo.parity(ours, peer)
    # from 20 steps (40% of 50) on: 1.5 vs 2 is within the std 1; 11 vs 21 is 10 below
    # a std of 1: fails; 20 vs 20 and 31 vs 29.5 hold
    assert got["points_from"] == 20 and got["within_a_std"] == [True, False, True, True]
    assert got["end_at_least_equal"]
    want = stats.ttest_ind([30, 32], [29, 30], equal_var=False).pvalue
    np.testing.assert_allclose(got["welch_p"][-1], want)
    assert len(got["welch_p"]) == 4
