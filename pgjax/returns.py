"""Returns and advantages on one trajectory; ``jax.vmap`` over the batch axis.

Time-index convention: step ``t`` holds ``reward[t]`` for the transition from ``obs[t]``
after ``action[t]``; ``terminated[t]`` / ``truncated[t]`` say that transition ended the
episode; ``final_value[t]`` is ``V(final_obs[t])``, the value of the state really reached,
used only where ``truncated[t]``. A terminated step never bootstraps; a truncated one
bootstraps from ``final_value[t]`` and cuts the trace. ``last_value`` bootstraps the
step after the end of the segment when it did not end an episode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pgjax.types import Array


def _next_values(
    terminated: Array, truncated: Array, final_value: Array, following: Array
) -> Array:
    """What each step bootstraps from: 0, ``V(final_obs)``, or the following estimate."""
    return jnp.where(terminated, 0.0, jnp.where(truncated, final_value, following))


def reward_to_go(
    rewards: Array,
    terminated: Array,
    truncated: Array,
    gamma: float | Array,
    final_value: Array | None = None,
    last_value: Array | float = 0.0,
) -> Array:
    """Discounted reward-to-go ``G_t = r_t + gamma * next`` with terminal/truncation handling.

    Args:
        rewards: ``[T]``.
        terminated: ``[T]`` bool.
        truncated: ``[T]`` bool.
        gamma: discount.
        final_value: ``[T]`` ``V(final_obs)`` (zeros if ``None``: no bootstrap at cuts).
        last_value: bootstrap after step ``T - 1`` if it did not end an episode.

    Returns:
        ``[T]`` returns.
    """
    if final_value is None:
        final_value = jnp.zeros_like(rewards)

    def body(following: Array, xs: tuple[Array, Array, Array, Array]) -> tuple[Array, Array]:
        r, term, trunc, fv = xs
        g = r + gamma * _next_values(term, trunc, fv, following)
        return g, g

    _, out = jax.lax.scan(
        body,
        jnp.asarray(last_value, rewards.dtype),
        (rewards, terminated, truncated, final_value),
        reverse=True,
    )
    return out


def gae(
    rewards: Array,
    values: Array,
    terminated: Array,
    truncated: Array,
    final_value: Array,
    last_value: Array | float,
    gamma: float | Array,
    lam: float | Array,
) -> Array:
    """Generalised advantage estimates ``A_t`` (Schulman et al. 2016), reverse scan.

    ``delta_t = r_t + gamma * next_t - V(s_t)`` with ``next_t`` 0 if terminated,
    ``V(final_obs_t)`` if truncated, else ``V(s_{t+1})`` (``last_value`` after the end);
    ``A_t = delta_t + gamma * lam * A_{t+1}``, the trace cut at every episode end.

    Args:
        rewards, values, terminated, truncated, final_value: ``[T]``.
        last_value: ``V`` of the observation after step ``T - 1``.
        gamma, lam: discount and trace parameter.

    Returns:
        ``[T]`` advantages (add ``values`` to get the lambda-returns).
    """
    last = jnp.asarray(last_value, values.dtype)
    following = jnp.concatenate([values[1:], last[None]])
    next_v = _next_values(terminated, truncated, final_value, following)
    deltas = rewards + gamma * next_v - values
    done = terminated | truncated

    def body(acc: Array, xs: tuple[Array, Array]) -> tuple[Array, Array]:
        delta, d = xs
        a = delta + gamma * lam * jnp.where(d, 0.0, acc)
        return a, a

    _, adv = jax.lax.scan(body, jnp.zeros((), values.dtype), (deltas, done), reverse=True)
    return adv


def episode_start_index(terminated: Array, truncated: Array) -> Array:
    """For each step, the index of the first step of its episode in the segment, ``[T]``."""
    done = terminated | truncated
    t = jnp.arange(done.shape[0])
    starts = jnp.concatenate([jnp.ones((1,), bool), done[:-1]])
    return jax.lax.cummax(jnp.where(starts, t, 0), axis=0)


def episode_return(
    rewards: Array, terminated: Array, truncated: Array, gamma: float | Array,
    final_value: Array | None = None,
) -> Array:
    """Each step's whole-episode return ``R(tau) = G_0`` of its episode, ``[T]``.

    Meaningful for episodes that start inside the segment (episode-mode rollouts).
    """
    g = reward_to_go(rewards, terminated, truncated, gamma, final_value)
    return g[episode_start_index(terminated, truncated)]


def nstep_returns(
    rewards: Array,
    terminated: Array,
    truncated: Array,
    next_value: Array,
    gamma: float | Array,
    n: int,
) -> Array:
    """n-step returns ``G_t = r_t + ... + gamma^(k-1) r_(t+k-1) + gamma^k V(s_(t+k))``.

    The sum stops early at an episode end: a terminated step adds nothing after it, a
    truncated step bootstraps from ``V(final_obs)``; the last step of the segment
    bootstraps from ``next_value[T - 1]``.

    Args:
        rewards, terminated, truncated: ``[T]``.
        next_value: ``[T]`` ``V(final_obs_t)``, the value of the state each step reached.
        gamma: discount.
        n: number of steps (static, >= 1).

    Returns:
        ``[T]`` returns.
    """
    if int(n) < 1:
        raise ValueError(f"n={n!r} must be at least 1 step")
    cut = truncated.at[-1].set(True)  # the segment end acts as a cut for bootstrapping
    g = rewards + gamma * jnp.where(terminated, 0.0, next_value)
    for _ in range(int(n) - 1):
        following = jnp.concatenate([g[1:], g[-1:]])
        bootstrap = jnp.where(cut, next_value, following)
        g = rewards + gamma * jnp.where(terminated, 0.0, bootstrap)
    return g


def advantages_and_targets(
    rewards: Array,
    values: Array,
    next_values: Array,
    terminated: Array,
    truncated: Array,
    gamma: float | Array,
    lam: float | Array,
    method: str = "gae",
    n_step: int = 5,
) -> tuple[Array, Array]:
    """Advantages and value targets of one trajectory segment.

    ``method="gae"``: GAE advantages, targets ``A + V`` (the lambda-returns);
    ``method="vtrace"``: the same targets ``v_t``, advantages ``r_t + gamma v_{t+1} - V(s_t)``
    (V-trace's on-policy policy-gradient advantage, Espeholt et al. 2018, and
    brax.training's PPO: the first step's trace is not discounted by lambda);
    ``method="nstep"``: n-step return targets, advantages ``G - V``. All bootstrap a
    truncated step from ``next_values`` (``V(final_obs)``) and never a terminated one;
    the step after the segment bootstraps from ``next_values[T - 1]``.

    Args:
        rewards, values, next_values, terminated, truncated: ``[T]``; ``values[t]`` is
            ``V(obs[t])`` and ``next_values[t]`` is ``V(final_obs[t])``.
        gamma, lam: discount and GAE trace parameter.
        method: ``"gae"``, ``"vtrace"`` or ``"nstep"``.
        n_step: steps of the n-step return.

    Returns:
        ``(advantages[T], targets[T])``.
    """
    if method in ("gae", "vtrace"):
        adv = gae(rewards, values, terminated, truncated, next_values, next_values[-1],
                  gamma, lam)
        targets = adv + values
        if method == "gae":
            return adv, targets
        # r_t + gamma v_{t+1} - V(s_t), v_{t+1} the following step's lambda-return (its
        # own bootstrap where the episode or the segment ends)
        following = jnp.concatenate([targets[1:], next_values[-1:]])
        next_v = _next_values(terminated, truncated, next_values, following)
        return rewards + gamma * next_v - values, targets
    targets = nstep_returns(rewards, terminated, truncated, next_values, gamma, n_step)
    return targets - values, targets


def batch_advantages_and_targets(
    rewards: Array,
    values: Array,
    next_values: Array,
    terminated: Array,
    truncated: Array,
    gamma: float | Array,
    lam: float | Array,
    method: str = "gae",
    n_step: int = 5,
    segment: int | None = None,
) -> tuple[Array, Array]:
    """``advantages_and_targets`` vmapped over the environments of ``[T, B]`` arrays.

    With ``segment`` ``W`` (a divisor of ``T``) each environment's rollout is cut into
    ``T / W`` segments of ``W`` steps, each a trajectory of its own: the last step of a
    segment bootstraps from ``next_values`` there (``V`` of the observation it reached)
    and no trace crosses a segment's end (brax.training's ``unroll_length`` windows).
    """
    def per_env(r: Array, v: Array, nv: Array, te: Array, tr: Array) -> tuple[Array, Array]:
        return advantages_and_targets(r, v, nv, te, tr, gamma, lam, method, n_step)

    arrays = (rewards, values, next_values, terminated, truncated)
    if segment is None or segment == rewards.shape[0]:
        return jax.vmap(per_env, in_axes=1, out_axes=1)(*arrays)  # type: ignore[no-any-return]
    t, b = rewards.shape
    if t % segment:
        raise ValueError(f"segment={segment} does not divide the rollout of {t} steps")
    # [T, B] -> [W, T / W x B]: segment-major columns, each a trajectory
    cut = [x.reshape(t // segment, segment, b).swapaxes(0, 1).reshape(segment, -1)
           for x in arrays]
    adv, targets = jax.vmap(per_env, in_axes=1, out_axes=1)(*cut)

    def back(x: Array) -> Array:
        return x.reshape(segment, t // segment, b).swapaxes(0, 1).reshape(t, b)

    return back(adv), back(targets)


def normalize_advantages(advantage: Array) -> Array:
    """Standardise advantages over the (mini)batch: zero mean, unit std, ``[N]``."""
    return (advantage - advantage.mean()) / (advantage.std() + 1e-8)


def explained_variance(prediction: Array, target: Array) -> Array:
    """``1 - Var[target - prediction] / Var[target]`` over ``[N]`` (NaN for a constant target).

    The inputs pass an optimisation barrier: otherwise XLA fuses these reductions into the
    computation of the values differently for different numbers of batched runs, and a run
    sharded over devices would differ in the last bit from the unsharded run.
    """
    prediction, target = jax.lax.optimization_barrier((prediction, target))
    var = jnp.var(target)
    return jnp.where(var > 0, 1.0 - jnp.var(target - prediction) / var, jnp.nan)
