"""Set-ups that reproduce textbook results, shared by benchmarks, tests and notebooks.

Each function returns plain pgjax objects (a trainer and hyperparameters), so a
reproduction is the ordinary training loop with the book's settings:

* ``corridor_trainer``: Sutton & Barto (2018) Figures 13.1 and 13.2 (short corridor).
* ``bandit_trainer``: Figure 2.5 (gradient bandit on the 10-armed testbed, q* ~ N(4, 1)).
* ``aliased_trainer``: the aliased gridworld of Silver's lecture.

Corridor details follow the book's companion code: the policy starts at
``theta = [-1.47, 1.47]`` over ``[right, left]`` (``p(right) = 0.05``), probabilities are
floored at 0.05 (``floor_probabilities``), updates are per step with plain SGD, gamma 1,
and the baseline is a single weight on the constant feature.
"""

from __future__ import annotations

import itertools
import math

import jax.numpy as jnp
import numpy as np

from pgjax.algos.reinforce import ReinforceHParams
from pgjax.api import make_trainer
from pgjax.envs.gridworld import Gridworld
from pgjax.envs.registry import make
from pgjax.trainer import Trainer

CORRIDOR_V_STAR = -(6.0 + 4.0 * math.sqrt(2.0))
CORRIDOR_P_STAR = 2.0 - math.sqrt(2.0)
CORRIDOR_THETA0 = (-1.47, 1.47)
ALIASED_OPTIMAL_LENGTH = 3.8


def corridor_trainer(
    num_episodes: int = 1000, baseline: bool = False, max_steps: int = 1000
) -> Trainer:
    """REINFORCE (optionally with a learned constant baseline) on the short corridor.

    One episode per iteration, per-step SGD updates as in the book's pseudocode.
    ``max_steps`` cuts pathological episodes (cut as truncation, never as a terminal).
    """
    trainer, _ = make_trainer(
        "ShortCorridor-v0", "reinforce",
        estimator="reward_to_go",
        baseline="learned" if baseline else "none",
        policy="linear",
        baseline_net="linear",
        optimizer="sgd",
        baseline_optimizer="sgd",
        per_step_updates=True,
        discount_weights=True,
        min_prob=0.05,
        policy_init=CORRIDOR_THETA0,
        num_envs=1, num_steps=max_steps, total_steps=max_steps * num_episodes,
        eval_episodes=0,
    )
    return trainer


def corridor_hparams(alpha: float | np.ndarray, alpha_w: float | np.ndarray = 2.0**-6
                     ) -> ReinforceHParams:
    """The book's corridor hyperparameters (gamma 1, no clipping, no entropy)."""
    return ReinforceHParams(
        learning_rate=jnp.asarray(alpha, jnp.float32),
        baseline_learning_rate=jnp.asarray(alpha_w, jnp.float32),
        gamma=1.0,
        entropy_coef=0.0,
        max_grad_norm=None,
    )


def bandit_trainer(num_steps: int = 1000, baseline: bool = True) -> Trainer:
    """The gradient bandit algorithm (Sutton & Barto section 2.8) as per-step REINFORCE.

    Preferences are the weights of a linear softmax on the constant observation; the
    baseline is the running average of the rewards (updated before each step's use, as in
    the book's companion code). Each run's testbed comes from
    ``env.sample_params(key)`` passed as the trainer's ``env_params``.
    """
    trainer, _ = make_trainer(
        "TenArmedTestbed-v0", "reinforce",
        estimator="reward_to_go",
        baseline="average" if baseline else "none",
        policy="linear",
        optimizer="sgd",
        per_step_updates=True,
        num_envs=1, num_steps=1, total_steps=num_steps, eval_episodes=0,
    )
    return trainer


def aliased_trainer(num_iterations: int = 300, num_envs: int = 32) -> Trainer:
    """Batch REINFORCE with a learned baseline and a linear softmax over wall patterns."""
    steps = 100  # the environment's time limit
    trainer, _ = make_trainer(
        "AliasedGridworld-v0", "reinforce",
        estimator="reward_to_go",
        baseline="learned",
        policy="linear",
        baseline_net="linear",
        optimizer="adam",
        num_envs=num_envs, num_steps=steps, total_steps=steps * num_envs * num_iterations,
        eval_episodes=200, eval_deterministic=False,
    )
    return trainer


def aliased_hparams() -> ReinforceHParams:
    """Adam step sizes for ``aliased_trainer`` (gamma 1)."""
    return ReinforceHParams(learning_rate=0.1, baseline_learning_rate=0.1, gamma=1.0)


def best_deterministic_coverage(max_steps: int = 100) -> tuple[int, tuple[int, ...]]:
    """Over all deterministic policies on the aliased gridworld's observations, the most
    start cells from which the gold is reached, and one policy achieving it.

    Returns:
        ``(num_start_cells, actions per distinct observation)``.
    """
    env, params = make("AliasedGridworld-v0")
    grid = env.unwrapped
    assert isinstance(grid, Gridworld)
    model = grid.model(params)
    obs = np.asarray(model.obs)
    distinct, obs_id = np.unique(obs, axis=0, return_inverse=True)
    nxt = grid.next_state_table
    goal = grid.goal_mask
    terminal = grid.terminal_mask
    starts = np.flatnonzero(np.asarray(model.start) > 0)
    best: tuple[int, tuple[int, ...]] = (-1, ())
    for actions in itertools.product(range(4), repeat=len(distinct)):
        reached = 0
        for s0 in starts:
            s = int(s0)
            for _ in range(max_steps):
                s = int(nxt[s, actions[obs_id[s]]])
                if terminal[s]:
                    break
            reached += int(goal[s])
        if reached > best[0]:
            best = (reached, tuple(int(a) for a in actions))
    return best
