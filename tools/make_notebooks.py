"""Write the Colab-style notebooks from the cell sources below (run: python tools/make_notebooks.py)."""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

# A fresh kernel (Colab) installs this project, never PyPI's "pgjax" (an unrelated package):
# from the checkout the notebook sits in, else from the git URL in $PGJAX_REPO.
INSTALL = '''import importlib, importlib.util, os, subprocess, sys
from pathlib import Path
if importlib.util.find_spec("pgjax") is None:  # a fresh kernel: install pgjax-rl (import pgjax)
    pip = [sys.executable, "-m", "pip", "install", "-q"]
    here = Path.cwd().resolve()
    root = next((d for d in (here, *here.parents) if (d / "pyproject.toml").is_file()
                 and 'name = "pgjax-rl"' in (d / "pyproject.toml").read_text()), None)
    if root is not None:                      # this notebook sits in a checkout
        lock = root / "constraints.txt"        # the versions CI tested
        subprocess.run([*pip, *(["-c", str(lock)] if lock.is_file() else []), "-e", str(root)],
                       check=True)
        sys.path.insert(0, str(root))         # an editable install is seen only after a restart
    elif os.environ.get("PGJAX_REPO"):        # e.g. https://github.com/OWNER/REPO.git
        url = os.environ["PGJAX_REPO"].removeprefix("git+")
        subprocess.run([*pip, f"pgjax-rl @ git+{url}"], check=True)
    else:
        raise RuntimeError("pgjax is not installed. Clone the pgjax-rl repository and open this "
                           "notebook from inside the clone, or set PGJAX_REPO to its git URL "
                           "(os.environ['PGJAX_REPO'] = '...') and run this cell again.")
    importlib.invalidate_caches()'''

SETUP = INSTALL + '''

import os
import numpy as np
import jax, jax.numpy as jnp
import matplotlib.pyplot as plt
import pgjax
from pgjax import exact

# 1.0 gives the full budget; the test suite sets a small one.
BUDGET = float(os.environ.get("PGJAX_NOTEBOOK_BUDGET", "1.0"))
def scaled(n, least=1):
    return max(least, int(n * BUDGET))'''

CELLS_01 = [
    ("md", "# Policy-gradient basics with pgjax\n\nWhy stochastic policies, the likelihood-ratio "
     "gradient checked against the exact gradient, the variance of three estimators, and a "
     "learning curve on Sutton & Barto's short corridor. Every number is computed here, in "
     "seconds, on a CPU."),
    ("code", SETUP),
    ("md", "## 1. Why stochastic policies\n\n**Rock-paper-scissors.** Against an opponent who "
     "best-responds, every deterministic policy loses 1 per round, while the uniform policy "
     "loses nothing. `pgjax.exact` gives the value of any policy from the game's model."),
    ("code", '''rps, rps_params = pgjax.make("RockPaperScissors-v0")
def worst_case(policy):  # the opponent picks the pure strategy that is worst for us
    values = []
    for b in range(3):
        model = rps.model(rps_params.replace(opponent=jnp.eye(3)[b]))
        values.append(float(exact.objective(model, jnp.tile(policy, (2, 1)))))
    return min(values)
for name, pi in [("always rock", jnp.array([1.0, 0, 0])), ("always paper", jnp.array([0, 1.0, 0])),
                 ("uniform", jnp.full(3, 1 / 3))]:
    print(f"{name:12s} worst-case value {worst_case(pi):+.2f}")
assert worst_case(jnp.full(3, 1 / 3)) > worst_case(jnp.array([1.0, 0, 0]))'''),
    ("md", "**The aliased gridworld.** The two grey cells look the same, so a policy over "
     "observations must act the same in both. Any deterministic choice there traps the agent "
     "on one side; moving E or W at random reaches the gold in 3.8 steps on average."),
    ("code", '''from pgjax.reproductions import best_deterministic_coverage
grid, grid_params = pgjax.make("AliasedGridworld-v0")
model = grid.model(grid_params)
covered, actions = best_deterministic_coverage()
print(f"best deterministic policy reaches the gold from {covered} of 5 start cells")
probs = np.zeros((8, 4)); probs[5:] = 0.25
probs[0, 1] = probs[2, 2] = probs[4, 3] = 1.0   # E from c0, S from c2, W from c4
probs[1, [1, 3]] = probs[3, [1, 3]] = 0.5       # E or W in the grey cells
print("stochastic policy: mean steps", float(exact.expected_length(model, jnp.asarray(probs))))'''),
    ("md", "## 2. The likelihood-ratio gradient against the exact gradient\n\nOn the short "
     "corridor (Example 13.1) the policy is a softmax over [right, left] preferences. "
     "`pgjax.estimate_gradient` runs N episodes in parallel and returns the Monte-Carlo "
     "REINFORCE gradient with its standard error; `pgjax.exact` differentiates the exact "
     "J(theta)."),
    ("code", '''corridor, cparams = pgjax.make("ShortCorridor-v0")
policy = pgjax.nets.make_linear_softmax((1,), 2)
N = scaled(20000, 500)
for theta in ([0.0, 0.0], [0.5, -0.5], [-1.0, 1.0]):
    params = {"w": jnp.array([theta])}
    g_exact = np.asarray(exact.exact_gradient(corridor, cparams, policy, params)["w"]).ravel()
    est = pgjax.estimate_gradient(jax.random.key(0), corridor, cparams, policy, params, N, 1000)
    g_mc, se = np.asarray(est.mean["w"]).ravel(), np.asarray(est.stderr["w"]).ravel()
    print(f"theta={theta}: exact {np.round(g_exact, 3)}  MC {np.round(g_mc, 3)} +- {np.round(se, 3)}")
    assert np.all(np.abs(g_mc - g_exact) < 5 * se)'''),
    ("md", "## 3. Variance of the estimators\n\nThe same expected gradient, three weightings: the "
     "whole return R(tau), the reward-to-go G_t, and G_t minus a baseline (here the exact "
     "value of the start state, the best constant for this aliased problem)."),
    ("code", '''params = {"w": jnp.zeros((1, 2))}
J0 = float(exact.make_objective(corridor, cparams, policy)(params))
rows = {}
for label, estimator, baseline in [("R(tau)", "return", None), ("reward-to-go", "reward_to_go", None),
                                   ("reward-to-go - b", "reward_to_go", lambda obs: jnp.full(obs.shape[:-1], J0))]:
    est = pgjax.estimate_gradient(jax.random.key(1), corridor, cparams, policy, params, N, 1000,
                                  estimator=estimator, baseline_fn=baseline)
    samples = np.asarray(est.per_episode["w"]).reshape(N, -1)
    rows[label] = samples.var(axis=0).sum()
    print(f"{label:18s} mean {np.round(samples.mean(0), 3)}  total variance {rows[label]:9.1f}")
plt.bar(list(rows), list(rows.values())); plt.ylabel("variance of one-episode gradient"); plt.show()
assert rows["reward-to-go"] < rows["R(tau)"]'''),
    ("md", "## 4. Learning on the corridor\n\nREINFORCE with a baseline, the book's settings "
     "(per-step SGD, alpha_theta = 2^-9, alpha_w = 2^-6), many runs in one compiled call."),
    ("code", '''from pgjax.reproductions import CORRIDOR_V_STAR, corridor_hparams, corridor_trainer
from pgjax.trainer import broadcast_hparams
episodes, runs = scaled(1000, 50), scaled(100, 8)
train_runs = jax.jit(jax.vmap(corridor_trainer(episodes, baseline=True), in_axes=(0, 0)))
out = train_runs(jax.random.split(jax.random.key(0), runs), broadcast_hparams(corridor_hparams(2.0**-9), runs))
curve = np.asarray(out.metrics["episode_return"]).mean(0)
plt.plot(curve, label="REINFORCE with baseline"); plt.axhline(CORRIDOR_V_STAR, ls="--", c="k", label="v*")
plt.xlabel("episode"); plt.ylabel("return"); plt.legend(); plt.show()
print("last 10% of episodes:", curve[-max(1, episodes // 10):].mean(), " v* =", CORRIDOR_V_STAR)'''),
]


def build(cells: list[tuple[str, str]]) -> nbformat.NotebookNode:
    nb = new_notebook()
    nb.cells = [new_markdown_cell(src) if kind == "md" else new_code_cell(src)
                for kind, src in cells]
    for i, cell in enumerate(nb.cells):  # fixed ids: regenerating changes only what changed
        cell.id = f"cell-{i:02d}"
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def main() -> None:
    out = Path(__file__).resolve().parent.parent / "notebooks"
    out.mkdir(exist_ok=True)
    nbformat.write(build(CELLS_01), out / "01_policy_gradient_basics.ipynb")
    nbformat.write(build(CELLS_02), out / "02_cartpole_ppo.ipynb")
    nbformat.write(build(CELLS_03), out / "03_continuous_control.ipynb")
    nbformat.write(build(CELLS_04), out / "04_policy_search.ipynb")
    nbformat.write(build(CELLS_05), out / "05_memory_and_pixels.ipynb")



CELLS_02 = [
    ("md", "# PPO on CartPole with pgjax\n\nTrain PPO, run 16 seeds and a learning-rate sweep "
     "in one compiled call each, plot the curves with their spread, evaluate greedily, and "
     "see what bootstrapping at a time limit changes."),
    ("code", SETUP + '''
# PPO's defaults on CartPole-v1, spelled out; `pgjax algos ppo` lists every setting.
SETTINGS = dict(num_envs=4, num_steps=128, total_steps=scaled(500_000, 4096), eval_episodes=20)'''),
    ("md", "## 1. One run\n\n`pgjax.train` checks every setting, compiles the whole run once "
     "and reports progress between compiled chunks."),
    ("code", '''result = pgjax.train("CartPole-v1", "ppo", seed=0, callback=pgjax.callbacks.ProgressBar(),
                     **SETTINGS)
print("greedy return", float(result.eval_returns.mean()), "| compile",
      round(result.timing["compile_s"], 1), "s")'''),
    ("md", "## 2. Sixteen seeds in one call\n\n`num_seeds` runs the seeds under `vmap`; "
     "run i uses `jax.random.key(seed + i)`."),
    ("code", '''seeds = scaled(16, 2)
result16 = pgjax.train("CartPole-v1", "ppo", seed=1, num_seeds=seeds, **SETTINGS)
curves = result16.metrics["episode_return"]                     # [seeds, iterations]
steps = result16.metrics["env_steps"].mean(0)
mean, std = np.nanmean(curves, 0), np.nanstd(curves, 0)
plt.plot(steps, mean); plt.fill_between(steps, mean - std, mean + std, alpha=0.3)
plt.xlabel("environment steps"); plt.ylabel("episode return"); plt.title(f"PPO, {seeds} seeds"); plt.show()
print("greedy return per seed:", result16.eval_returns.mean(1).round(1))'''),
    ("md", "## 3. A learning-rate sweep, 3 rates x 2 seeds, one call"),
    ("code", '''sweep = pgjax.train("CartPole-v1", "ppo", seed=2, num_seeds=2,
                    sweep={"learning_rate": [1e-4, 2.5e-4, 1e-3]}, **SETTINGS)
combos = sweep.combos                                            # runs are configuration-major
per_run = sweep.eval_returns.mean(1).reshape(len(combos), 2)
for combo, r in zip(combos, per_run):
    print(f"lr={combo['learning_rate']:g}: greedy {r.mean():.1f} +- {r.std():.1f}")
print("best:", combos[int(per_run.mean(1).argmax())])'''),
    ("md", "## 4. Truncation: bootstrap at a time limit or not\n\nWith a 50-step limit, a "
     "cut episode is not a failure. Bootstrapping from V(final_obs) keeps the critic's "
     "target the value of the state; treating the cut as terminal teaches it that every "
     "state is worth only what is left before the cut, which the observation cannot tell. "
     "`pgjax.make_trainer` gives the pure training function to compile ourselves."),
    ("code", '''start = jnp.zeros((1, 4))
for boot in (True, False):
    trainer, hparams = pgjax.make_trainer(
        "CartPole-v1", "ppo", env_options={"max_steps": 50}, bootstrap_truncated=boot,
        num_envs=4, num_steps=128, total_steps=scaled(200_000, 4096), eval_episodes=0)
    res = jax.jit(trainer)(jax.random.key(3), hparams)
    v0 = float(trainer.learner.value(res.state, start)[0])
    print(f"bootstrap_truncated={boot}: V(upright start) = {v0:6.1f} "
          f"(1/(1-gamma) = {1 / (1 - 0.99):.0f}; 50-step discounted sum = {(1 - 0.99**50) / 0.01:.1f})")'''),
]

CELLS_03 = [
    ("md", "# Continuous control with pgjax\n\nPPO with a Gaussian policy on Pendulum-v1 "
     "(pure JAX, gymnasium's dynamics) for several seeds in one call, then a Brax task "
     "through pgjax's adapter, its learning curve, and an animated GIF of the trained "
     "policy."),
    ("code", SETUP),
    ("md", "## 1. Pendulum-v1, four seeds in one compiled call\n\nPendulum's PPO defaults "
     "(`pgjax algos ppo --env Pendulum-v1`): 16 envs x 128 steps, 10 epochs, learning rate "
     "1e-3, gamma 0.95, normalised observations and scaled rewards. Torques are clipped to "
     "[-2, 2] only at the environment; the learner keeps its own Gaussian sample."),
    ("code", '''seeds = 4
pend = pgjax.train("Pendulum-v1", "ppo", num_seeds=seeds, total_steps=scaled(150_000, 4096),
                   eval_episodes=20)
curves = pend.metrics["episode_return"]                         # [seeds, iterations]
steps = pend.metrics["env_steps"].mean(0)
mean, std = np.nanmean(curves, 0), np.nanstd(curves, 0)
plt.plot(steps, mean); plt.fill_between(steps, mean - std, mean + std, alpha=0.3)
plt.xlabel("environment steps"); plt.ylabel("episode return")
plt.title(f"PPO on Pendulum-v1, {seeds} seeds"); plt.show()
print("greedy return per seed:", pend.eval_returns.mean(1).round(1), "| a random policy: about -1240")'''),
    ("md", "## 2. A Brax task\n\n`pgjax.make(\"brax/inverted_pendulum\")` wraps brax's "
     "environment in pgjax's `TimeLimit` (1000 steps: a timeout is `truncated`, with the "
     "real last observation) and `AutoReset` (every episode starts from a fresh reset). "
     "The same PPO trains it, on its defaults for brax's tasks (brax's networks and loss "
     "numbers: `pgjax algos ppo --env brax/inverted_pendulum` lists them) under the smaller "
     "batch set here; brax's physics takes a while to compile on a CPU."),
    ("code", '''brax_run = pgjax.train("brax/inverted_pendulum", "ppo", env_options={"backend": "generalized"},
                       num_envs=128, num_steps=40, total_steps=scaled(131_072, 8192),
                       num_epochs=4, num_minibatches=8, learning_rate=1e-3, anneal_lr=False,
                       gamma=0.97, normalize_observations=True, entropy_coef=1e-3,
                       eval_episodes=16)
plt.plot(brax_run.metrics["env_steps"], brax_run.metrics["episode_return"])
plt.xlabel("environment steps"); plt.ylabel("episode return")
plt.title("PPO on brax/inverted_pendulum"); plt.show()
print("evaluation return:", float(brax_run.eval_returns.mean()), "(the maximum is 1000)")'''),
    ("md", "## 3. Watch it\n\n`pgjax.render_episode` writes one episode of a policy to an "
     "animated GIF (and, for Brax, brax's HTML viewer beside it)."),
    ("code", '''from IPython.display import Image, display
shown = pgjax.render_episode("brax/inverted_pendulum", policy=brax_run, path="inverted_pendulum.gif",
                             max_steps=scaled(200, 20), overwrite=True)
print(shown.num_frames, "frames, return", shown.episode_return, "| renderer:", shown.renderer)
display(Image(filename=str(shown.path)))'''),
]


CELLS_04 = [
    ("md", "# Policy search without gradients\n\nThe first family of policy search works "
     "for arbitrary policies, even ones that are not differentiable: perturb the "
     "parameters, run episodes, keep what scores better. pgjax runs these methods in the "
     "same compiled loop as its gradient learners: every candidate's episodes are rolled "
     "out with `vmap`, and the update (`tell`) and the next candidates (`ask`) are in the "
     "same `jit`. Here the same linear CartPole policy (8 weights, no bias, zeros at the "
     "start) is learned by finite differences, SPSA, random search, CEM, CMA-ES and "
     "REINFORCE, and the finite-difference estimate is compared with the exact gradient "
     "of the short corridor."),
    ("code", SETUP),
    ("md", "## 1. One linear policy, six methods\n\nThree seeds per method in one call "
     "(`num_seeds`). For the search methods the curve is the greedy return of the current "
     "solution after each generation (`center_return`), against the training episodes "
     "used so far; for REINFORCE it is the return of its (sampled) training episodes."),
    ("code", '''methods = {"fdsa": {}, "spsa": {}, "ars_v1t": {}, "cem": {}, "cmaes": {}}
seeds, gens = 3, scaled(40, 3)
curves = {}
for name, settings in methods.items():
    r = pgjax.train("CartPole-v1", name, num_seeds=seeds, num_generations=gens,
                    center_episodes=5, eval_episodes=10, **settings)
    per_gen = r.trainer.num_envs                      # candidates x episodes per candidate
    episodes = per_gen * np.arange(1, gens + 1)
    curves[name] = (episodes, r.metrics["center_return"])
    print(f"{name:8s} {per_gen:3d} episodes per generation, greedy return per seed "
          f"{r.eval_returns.mean(1).round(1)}")
rf = pgjax.train("CartPole-v1", "reinforce_baseline", policy="linear", baseline_net="linear",
                 learning_rate=0.05, num_seeds=seeds, total_steps=scaled(400_000, 16_000),
                 eval_episodes=10)
curves["reinforce"] = (np.cumsum(rf.metrics["num_episodes"], axis=1).mean(0),
                       rf.metrics["episode_return"])
print(f"reinforce greedy return per seed {rf.eval_returns.mean(1).round(1)}")
for name, (x, y) in curves.items():
    mean = np.nanmean(y, 0)
    plt.plot(x, mean, label=name)
    plt.fill_between(x, np.nanmin(y, 0), np.nanmax(y, 0), alpha=0.15)
plt.xscale("log"); plt.xlabel("training episodes"); plt.ylabel("return")
plt.title("a linear policy on CartPole-v1 (3 seeds: mean, min-max)"); plt.legend(); plt.show()'''),
    ("md", "## 2. Finite differences against the exact gradient\n\nOn the short corridor "
     "with switched actions (Sutton & Barto, example 13.1) `pgjax.exact` gives J(theta) "
     "and its gradient by a linear solve. At theta = 0 (both actions equally likely) the "
     "gradient is [2, -2]. Central differences on the exact J are accurate to O(c^2); on "
     "Monte-Carlo returns each estimate is noisy (unbiased up to that O(c^2): 200 "
     "repetitions give 1.95 +- 0.09), and common random numbers (the same episodes' "
     "randomness for every candidate) make it less so. With them the two coordinates' "
     "estimates are exact opposites: raising the right logit and lowering the left one "
     "give the same softmax policy, so they see the same episodes."),
    ("code", '''from pgjax.search import fdsa_candidates, fdsa_gradient, spsa_gradient
from pgjax.search.learner import candidate_returns, flat_params, search_policy
env, params = pgjax.make("ShortCorridor-v0")
policy = search_policy(env.spec, pgjax.get_algo("fdsa").config)   # linear softmax, 2 weights
flat = flat_params(policy, jnp.zeros((1, 1)))
J = lambda x: exact.make_objective(env, params, policy)(flat.unravel(x))
theta, c = jnp.zeros(2), 0.2
print("exact gradient:", np.asarray(jax.grad(J)(theta)).round(4))
cands = fdsa_candidates(theta, jnp.asarray(c), True)                # theta +- c e_j, [4, 2]
print("FDSA on the exact J:", np.asarray(fdsa_gradient(jax.vmap(J)(cands), c, True)).round(4))
reps, episodes = scaled(20, 4), scaled(500, 50)
mc = jax.jit(lambda k, crn: candidate_returns(k, env, params, policy, cands, episodes, 1000,
                                              common_random_numbers=crn).mean(1),
             static_argnums=1)
for crn in (True, False):
    est = np.stack([np.asarray(fdsa_gradient(mc(jax.random.key(i), crn), c, True))
                    for i in range(reps)])
    print(f"FDSA on {episodes} Monte-Carlo episodes per candidate, common random numbers "
          f"{crn}: {est.mean(0).round(2)} +- {(est.std(0, ddof=1) / np.sqrt(reps)).round(2)}"
          f" (std of one estimate {est.std(0, ddof=1).round(2)})")
q = scaled(4000, 100)
delta = jax.random.rademacher(jax.random.key(0), (q, 2), jnp.float32)
sp = np.asarray(spsa_gradient(delta, jax.vmap(J)(theta + c * delta), jax.vmap(J)(theta - c * delta), c))
print(f"SPSA on the exact J, {q} perturbations: {sp.mean(0).round(3)} +- "
      f"{(sp.std(0, ddof=1) / np.sqrt(q)).round(3)}: unbiased, but each estimate carries the "
      "other coordinate's slope")'''),
]


CELLS_05 = [
    ("md", "# Policies with memory and eyes\n\nTwo tasks that no memoryless policy can "
     "solve, with the exact best a memoryless policy can do and the exact best with memory "
     "(both computed from the task's model by `pgjax.exact`), a recurrent policy "
     "(`policy=\"gru\"`) beside a memoryless one; then a MinAtar game (gymnax's "
     "Breakout) learned from its 10x10 frames with a convolutional torso (`torso=\"cnn\"`), "
     "and a GIF of the trained policy."),
    ("code", SETUP + '''

def compare(env, runs, bounds, title, env_options=None):
    """Training return of each run (mean over seeds, a band of one std) and the bounds."""
    for label, r in runs.items():
        curve = r.metrics["episode_return"]                     # [seeds, iterations]
        steps = r.metrics["env_steps"].mean(0)
        mean, std = np.nanmean(curve, 0), np.nanstd(curve, 0)
        plt.plot(steps, mean, label=label); plt.fill_between(steps, mean - std, mean + std, alpha=0.2)
    for (value, label), style in zip(bounds, ("--", ":")):
        plt.axhline(value, color="k", ls=style, lw=1, label=label)
    plt.xlabel("environment steps"); plt.ylabel("training episode return"); plt.title(title)
    plt.legend(); plt.show()
    for label, r in runs.items():
        print(f"{label}: greedy return per seed {r.eval_returns.mean(1).round(2)}")'''),
    ("md", "## 1. The T-maze (Bakker 2002)\n\nA corridor of 5 steps to a junction; the goal "
     "(north or south) is shown only at the first step. Turning the right way pays +4, the "
     "wrong way -0.1. At the junction a memoryless policy sees the same thing whatever the "
     "cue was, so its best is a coin flip: (4 - 0.1) / 2 = 1.95. A GRU remembers the cue."),
    ("code", '''tmaze, tmaze_params = pgjax.make("TMaze-v0", length=5)
model = tmaze.unwrapped.model(tmaze_params)
memoryless = exact.best_memoryless(model).value
with_memory = exact.best_with_memory(model, 100)
print(f"best memoryless return {memoryless:.3f}, best with memory {with_memory:.3f}")
settings = dict(env_options={"length": 5}, num_seeds=2, num_envs=16, num_steps=32,
                total_steps=scaled(60_000, 4096), learning_rate=3e-3, eval_episodes=50)
runs = {"PPO, MLP (no memory)": pgjax.train("TMaze-v0", "ppo", **settings),
        "PPO, GRU": pgjax.train("TMaze-v0", "ppo", policy="gru", memory_size=16,
                                hidden_sizes=(16,), **settings)}
compare(tmaze, runs, [(memoryless, "best memoryless 1.95"), (with_memory, "best with memory 4")],
        "T-maze, corridor of 5")'''),
    ("md", "## 2. The aliased gridworld\n\nThe two grey cells look the same. Without memory "
     "the best policy moves at random there (3.8 steps to the gold on average); with memory "
     "a policy can tell them apart once it has moved (2.6 steps: only a start in a grey cell "
     "is a gamble). Reward -1 per step, so the returns are minus the steps."),
    ("code", '''grid, grid_params = pgjax.make("AliasedGridworld-v0")
model = grid.unwrapped.model(grid_params)
memoryless = exact.best_memoryless(model).value
with_memory = exact.best_with_memory(model, 100)
print(f"best memoryless return {memoryless:.3f}, best with memory {with_memory:.3f}")
settings = dict(num_seeds=2, num_envs=16, num_steps=32, total_steps=scaled(100_000, 4096),
                learning_rate=3e-3, eval_episodes=100, gamma=1.0)
runs = {"PPO, MLP (no memory)": pgjax.train("AliasedGridworld-v0", "ppo", **settings),
        "PPO, GRU": pgjax.train("AliasedGridworld-v0", "ppo", policy="gru", memory_size=16,
                                hidden_sizes=(16,), **settings)}
compare(grid, runs, [(memoryless, "best memoryless -3.8"), (with_memory, "best with memory -2.6")],
        "Aliased gridworld")'''),
    ("md", "## 3. MinAtar Breakout from pixels\n\ngymnax's environments load as "
     "`gymnax/<name>` (the `pgjax-rl[gymnax]` extra; the next cell installs gymnax if it is "
     "missing). MinAtar's frames are 10x10 with one channel per kind of object; "
     "`torso=\"cnn\"` is Young & Tian's baseline network (one 3x3 convolution of 16 "
     "channels, then a dense layer of 128), here shared by the policy and the value."),
    ("code", '''import importlib.util, subprocess, sys
if importlib.util.find_spec("gymnax") is None:        # pgjax-rl[gymnax]: what this section needs
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "gymnax>=1.0.1,<1.1", "six>=1.16"],
                   check=True)
    importlib.invalidate_caches()
steps = scaled(1_000_000) if BUDGET >= 0.5 else 8192   # the test suite's budget: one iteration
breakout = pgjax.train("gymnax/Breakout-MinAtar", "ppo", torso="cnn", hidden_sizes=(128,),
                       activation="relu", shared_network=True, num_envs=64, num_steps=128,
                       num_minibatches=8, learning_rate=5e-4, total_steps=steps,
                       eval_episodes=16, callback=pgjax.callbacks.ProgressBar())
plt.plot(breakout.metrics["env_steps"], breakout.metrics["episode_return"])
plt.xlabel("environment steps"); plt.ylabel("training episode return")
plt.title("PPO with a CNN on gymnax/Breakout-MinAtar"); plt.show()
print("greedy return", float(breakout.eval_returns.mean()), "| steps/s",
      round(breakout.timing["env_steps_per_s"]))'''),
    ("code", '''from IPython.display import Image, display
shown = pgjax.render_episode("gymnax/Breakout-MinAtar", policy=breakout, path="breakout.gif",
                             max_steps=scaled(300, 20), width=240, height=240, overwrite=True)
print(shown.num_frames, "frames, return", shown.episode_return)
display(Image(filename=str(shown.path)))'''),
]


if __name__ == "__main__":
    main()
