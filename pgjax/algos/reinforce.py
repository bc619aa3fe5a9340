"""The REINFORCE family: likelihood-ratio policy gradients as one Learner.

Estimators (``ReinforceConfig.estimator``):

* ``"return"``: each step weighted by the whole return ``R(tau)`` (Williams 1992).
* ``"reward_to_go"``: each step weighted by ``G_t``.

Baselines (``ReinforceConfig.baseline``): ``"none"``, ``"learned"`` (a linear or MLP
``b(s)`` fitted to the weights by regression: the "vanilla policy gradient"), or
``"average"`` (the running mean of the weights, as in the gradient bandit of Sutton &
Barto section 2.8). With a learned baseline, a truncated episode bootstraps its returns
from ``b(final_obs)``; a terminated one never does.

Updates are either one per batch of episodes (``per_step_updates=False``) with the
unbiased estimator ``(1/N) sum_episodes sum_t w_t grad log pi(a_t | s_t)``, or, as in the
book's pseudocode, one per time step inside each episode (``per_step_updates=True``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from pgjax.algos.common import (
    check_choice,
    check_hparams,
    check_optimizer,
    make_optimizer,
)
from pgjax.distributions import sample_action
from pgjax.envs.core import Environment, EnvSpec
from pgjax.nets import Network, make_policy, make_value
from pgjax.ops import block_length, global_norm, masked_mean
from pgjax.returns import episode_return, episode_start_index, reward_to_go
from pgjax.rollout import reset_batch, rollout, training_env
from pgjax.types import Array, Learner, Metrics, PRNGKey, Transition

ESTIMATORS = ("return", "reward_to_go")
BASELINES = ("none", "learned", "average")


@dataclass(frozen=True)
class ReinforceConfig:
    """Static settings (shapes, branches) of the REINFORCE learner.

    Attributes:
        estimator: ``"return"`` or ``"reward_to_go"``.
        baseline: ``"none"``, ``"learned"`` or ``"average"``.
        policy: ``"linear"`` (linear softmax / Gaussian) or ``"mlp"``.
        baseline_net: ``"linear"`` or ``"mlp"`` for the learned baseline.
        hidden_sizes: MLP hidden layer sizes.
        activation: MLP activation.
        optimizer: optax optimiser name for the policy (``"sgd"`` reproduces the book).
        baseline_optimizer: optax optimiser name for the baseline.
        per_step_updates: one update per time step (the book) instead of one per batch.
        discount_weights: multiply step ``t``'s weight by ``gamma^t`` (the book's factor).
        normalize_advantages: standardise the weights over the batch (batch updates).
        baseline_epochs: regression steps on the baseline per batch.
        min_prob: floor on action probabilities (discrete actions), 0 to disable.
        policy_init: initial weights of a linear policy, flattened (zeros if ``None``).
        bootstrap_truncated: bootstrap truncated episodes from the learned baseline.
    """

    estimator: str = "reward_to_go"
    baseline: str = "learned"
    policy: str = "mlp"
    baseline_net: str = "mlp"
    hidden_sizes: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    optimizer: str = "adam"
    baseline_optimizer: str = "adam"
    per_step_updates: bool = False
    discount_weights: bool = False
    normalize_advantages: bool = False
    baseline_epochs: int = 1
    min_prob: float = 0.0
    policy_init: tuple[float, ...] | None = None
    bootstrap_truncated: bool = True

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad setting."""
        check_choice("estimator", self.estimator, ESTIMATORS)
        check_choice("baseline", self.baseline, BASELINES)
        check_choice("policy", self.policy, ("linear", "mlp"))
        check_choice("baseline_net", self.baseline_net, ("linear", "mlp"))
        check_optimizer("optimizer", self.optimizer)
        check_optimizer("baseline_optimizer", self.baseline_optimizer)
        if int(self.baseline_epochs) < 1:
            raise ValueError(f"baseline_epochs={self.baseline_epochs!r} must be at least 1")
        if any(int(h) < 1 for h in self.hidden_sizes):
            raise ValueError(f"hidden_sizes={self.hidden_sizes!r} must be positive integers")


@struct.dataclass
class ReinforceHParams:
    """Numeric hyperparameters (a pytree: ``jax.vmap`` can sweep any of them).

    Attributes:
        learning_rate: policy step size (> 0).
        baseline_learning_rate: baseline step size (> 0).
        gamma: discount in [0, 1].
        entropy_coef: entropy bonus weight (>= 0).
        max_grad_norm: global-norm clip of the gradients (> 0; ``inf`` disables).
    """

    learning_rate: float | Array = 1e-2
    baseline_learning_rate: float | Array = 1e-2
    gamma: float | Array = 0.99
    entropy_coef: float | Array = 0.0
    max_grad_norm: float | Array = float("inf")

    def validate(self) -> None:
        """Raise ``ValueError`` for a value outside its range (concrete values only)."""
        inf = float("inf")
        check_hparams(
            self,
            {
                "learning_rate": (0.0, inf, False, False),
                "baseline_learning_rate": (0.0, inf, False, False),
                "gamma": (0.0, 1.0, True, True),
                "entropy_coef": (0.0, inf, True, False),
                "max_grad_norm": (0.0, inf, False, True),
            },
        )


class ReinforceState(NamedTuple):
    """Learner state: policy and baseline parameters with their optimiser states."""

    policy_params: Any
    policy_opt_state: Any
    baseline_params: Any
    baseline_opt_state: Any
    mean_weight: Array
    num_weights: Array


def _batched(fn: Any) -> Any:
    """vmap a one-trajectory function over the batch axis 1 of ``[T, B]`` arrays."""
    return jax.vmap(fn, in_axes=1, out_axes=1)


def step_weights(
    batch: Transition,
    gamma: Array | float,
    estimator: str,
    final_value: Array | None = None,
    discount_weights: bool = False,
) -> tuple[Array, Array]:
    """Per-step weights of the likelihood-ratio estimator, before any baseline.

    Args:
        batch: ``Transition[T, B]`` from an episode-mode rollout.
        gamma: discount.
        estimator: ``"return"`` (``R(tau)`` on every step) or ``"reward_to_go"`` (``G_t``).
        final_value: ``[T, B]`` ``V(final_obs)`` for bootstrapping truncated steps.
        discount_weights: also return the book's ``gamma^t`` factors (else ones).

    Returns:
        ``(weights[T, B], discounts[T, B])``.
    """
    fv = jnp.zeros_like(batch.reward) if final_value is None else final_value
    if estimator == "return":
        w = _batched(lambda r, te, tr, v: episode_return(r, te, tr, gamma, v))(
            batch.reward, batch.terminated, batch.truncated, fv
        )
    else:
        w = _batched(lambda r, te, tr, v: reward_to_go(r, te, tr, gamma, v))(
            batch.reward, batch.terminated, batch.truncated, fv
        )
    if discount_weights:
        start = _batched(episode_start_index)(batch.terminated, batch.truncated)
        t = jnp.arange(batch.reward.shape[0])[:, None]
        disc = jnp.asarray(gamma, jnp.float32) ** (t - start).astype(jnp.float32)
    else:
        disc = jnp.ones_like(w)
    return w, disc


def surrogate(policy: Network, params: Any, batch: Transition, advantages: Array) -> Array:
    """Per-episode surrogate ``sum_t valid * A_t * log pi(a_t | s_t)``, ``[B]``.

    Its gradient, averaged over episodes, is the Monte-Carlo policy gradient.
    """
    logp = policy.apply(params, batch.obs).log_prob(batch.action)
    return jnp.sum(jnp.where(batch.valid, jax.lax.stop_gradient(advantages) * logp, 0.0), axis=0)


class GradientEstimate(NamedTuple):
    """A Monte-Carlo gradient: the mean, the per-episode samples and the standard error."""

    mean: Any
    per_episode: Any
    stderr: Any


def estimate_gradient(
    key: PRNGKey,
    env: Environment,
    env_params: Any,
    policy: Network,
    params: Any,
    num_episodes: int,
    max_steps: int,
    gamma: float = 1.0,
    estimator: str = "return",
    baseline_fn: Any = None,
) -> GradientEstimate:
    """The REINFORCE gradient estimate of ``J`` at ``params`` from ``num_episodes`` episodes.

    Args:
        key: PRNG key.
        env, env_params: the environment (unwrapped episodes run up to ``max_steps``).
        policy, params: the policy network and its parameters.
        num_episodes: ``N`` independent episodes, run in parallel.
        max_steps: the longest episode simulated (cut as truncation).
        gamma: discount.
        estimator: ``"return"`` or ``"reward_to_go"``.
        baseline_fn: optional ``b(obs[..., *obs_shape]) -> [...]`` subtracted from weights.

    Returns:
        ``GradientEstimate`` with leaves ``[...]`` (mean, stderr) and ``[N, ...]`` samples.
    """
    check_choice("estimator", estimator, ESTIMATORS)
    wrapped = training_env(env, episode_mode=True)
    k_reset, k_run = jax.random.split(key)

    def act_fn(k: PRNGKey, obs: Any) -> tuple[Array, Array]:
        return sample_action(policy.apply(params, obs), k)

    carry = reset_batch(k_reset, wrapped, env_params, num_episodes)
    _, batch = rollout(k_run, wrapped, env_params, act_fn, carry, max_steps, episode_mode=True)
    w, _ = step_weights(batch, gamma, estimator)
    if baseline_fn is not None:
        w = w - baseline_fn(batch.obs)

    def one_episode(episode: Transition, weights: Array) -> Any:
        # Restore a batch axis of one, then differentiate that episode's surrogate alone.
        one = jax.tree.map(lambda x: x[:, None], episode)
        return jax.grad(lambda p: surrogate(policy, p, one, weights[:, None])[0])(params)

    per_episode = jax.vmap(one_episode, in_axes=(1, 1))(batch, w)
    mean = jax.tree.map(lambda g: g.mean(0), per_episode)
    stderr = jax.tree.map(lambda g: g.std(0, ddof=1) / jnp.sqrt(g.shape[0]), per_episode)
    return GradientEstimate(mean, per_episode, stderr)


def make_reinforce(spec: EnvSpec, config: ReinforceConfig | None = None) -> Learner:
    """Build the REINFORCE learner for an environment spec.

    Args:
        spec: observation and action spaces.
        config: static settings (defaults: reward-to-go with a learned MLP baseline).

    Returns:
        A ``Learner`` (episode-mode rollouts).
    """
    cfg = config or ReinforceConfig()
    cfg.validate()
    policy = reinforce_policy(spec, cfg)
    learned = cfg.baseline == "learned"
    value = make_value(spec.observation_space, cfg.baseline_net, cfg.hidden_sizes, cfg.activation)
    dummy_obs = spec.observation_space.dummy()

    def policy_tx(h: ReinforceHParams) -> optax.GradientTransformation:
        return make_optimizer(cfg.optimizer, h.learning_rate, h.max_grad_norm)

    def value_tx(h: ReinforceHParams) -> optax.GradientTransformation:
        return make_optimizer(cfg.baseline_optimizer, h.baseline_learning_rate, h.max_grad_norm)

    def init(key: PRNGKey, hparams: ReinforceHParams) -> ReinforceState:
        k_pi, k_v = jax.random.split(key)
        pp = policy.init(k_pi, dummy_obs)
        vp = value.init(k_v, dummy_obs) if learned else None
        return ReinforceState(
            policy_params=pp,
            policy_opt_state=policy_tx(hparams).init(pp),
            baseline_params=vp,
            baseline_opt_state=value_tx(hparams).init(vp) if learned else None,
            mean_weight=jnp.zeros((), jnp.float32),
            num_weights=jnp.zeros((), jnp.float32),
        )

    def act(
        state: ReinforceState, obs: Any, key: PRNGKey, deterministic: bool = False
    ) -> tuple[Array, Array]:
        return sample_action(policy.apply(state.policy_params, obs), key, deterministic)

    def value_loss(vp: Any, obs: Any, targets: Array, mask: Array) -> Array:
        return 0.5 * masked_mean((value.apply(vp, obs) - targets) ** 2, mask)

    def weights(
        state: ReinforceState, batch: Transition, hparams: ReinforceHParams
    ) -> tuple[Array, Array]:
        """Step weights and gamma^t factors; truncated steps bootstrap from the baseline."""
        fv = None
        if learned and cfg.bootstrap_truncated:
            fv = jax.lax.stop_gradient(value.apply(state.baseline_params, batch.final_obs))
        return step_weights(batch, hparams.gamma, cfg.estimator, fv, cfg.discount_weights)

    def batch_update(
        state: ReinforceState, batch: Transition, hparams: ReinforceHParams
    ) -> tuple[ReinforceState, Metrics]:
        num_episodes = batch.reward.shape[1]
        w, disc = weights(state, batch, hparams)
        if learned:
            b = value.apply(state.baseline_params, batch.obs)
        elif cfg.baseline == "average":
            b = jnp.broadcast_to(state.mean_weight, w.shape)
        else:
            b = jnp.zeros_like(w)
        adv = disc * (w - b)
        if cfg.normalize_advantages:
            mu = masked_mean(adv, batch.valid)
            sd = jnp.sqrt(masked_mean((adv - mu) ** 2, batch.valid))
            adv = (adv - mu) / (sd + 1e-8)

        def loss_fn(pp: Any) -> tuple[Array, tuple[Array, Array]]:
            pg = -jnp.sum(surrogate(policy, pp, batch, adv)) / num_episodes
            ent = masked_mean(policy.apply(pp, batch.obs).entropy(), batch.valid)
            return pg - hparams.entropy_coef * ent, (pg, ent)

        (_, (pg_loss, ent)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state.policy_params
        )
        updates, p_opt = policy_tx(hparams).update(grads, state.policy_opt_state,
                                                   state.policy_params)
        pp = optax.apply_updates(state.policy_params, updates)
        vp, v_opt, v_loss = state.baseline_params, state.baseline_opt_state, jnp.zeros(())
        if learned:

            def fit(carry: tuple[Any, Any], _: None) -> tuple[tuple[Any, Any], Array]:
                params, opt = carry
                loss, g = jax.value_and_grad(value_loss)(params, batch.obs, w, batch.valid)
                upd, opt = value_tx(hparams).update(g, opt, params)
                return (optax.apply_updates(params, upd), opt), loss

            (vp, v_opt), losses = jax.lax.scan(fit, (vp, v_opt), None, cfg.baseline_epochs)
            v_loss = losses[0]
        mean_w, count = state.mean_weight, state.num_weights
        if cfg.baseline == "average":
            n = jnp.sum(batch.valid)
            count = count + n
            mean_w = mean_w + jnp.sum(jnp.where(batch.valid, w - mean_w, 0.0)) / jnp.maximum(
                count, 1.0
            )
        new = ReinforceState(pp, p_opt, vp, v_opt, mean_w, count)
        metrics = {
            "policy_loss": pg_loss,
            "baseline_loss": v_loss,
            "entropy": ent,
            "grad_norm": global_norm(grads),
        }
        return new, metrics

    def per_step_update(
        state: ReinforceState, batch: Transition, hparams: ReinforceHParams
    ) -> tuple[ReinforceState, Metrics]:
        num_episodes = batch.reward.shape[1]
        w, disc = weights(state, batch, hparams)

        def body(s: ReinforceState, xs: tuple[Any, ...]) -> tuple[ReinforceState, Array]:
            # Returns per-step sums [grad norm, policy loss, entropy, baseline loss].
            obs, action, w_t, disc_t, valid = xs
            any_valid = jnp.any(valid)
            mean_w, count = s.mean_weight, s.num_weights
            vp, v_opt = s.baseline_params, s.baseline_opt_state
            v_loss = jnp.zeros(())
            if learned:
                b = value.apply(vp, obs)
                v_loss, g = jax.value_and_grad(value_loss)(vp, obs, w_t, valid)
                upd, v_opt_new = value_tx(hparams).update(g, v_opt, vp)
                vp_new = optax.apply_updates(vp, upd)
                vp, v_opt = jax.tree.map(
                    lambda a, c: jnp.where(any_valid, a, c), (vp_new, v_opt_new), (vp, v_opt)
                )
            elif cfg.baseline == "average":
                n = jnp.sum(valid)
                count = count + n
                mean_w = mean_w + jnp.sum(jnp.where(valid, w_t - mean_w, 0.0)) / jnp.maximum(
                    count, 1.0
                )
                b = jnp.broadcast_to(mean_w, w_t.shape)
            else:
                b = jnp.zeros_like(w_t)
            adv = jax.lax.stop_gradient(disc_t * (w_t - b))

            def loss_fn(pp: Any) -> tuple[Array, tuple[Array, Array]]:
                dist = policy.apply(pp, obs)
                pg = -jnp.sum(jnp.where(valid, adv * dist.log_prob(action), 0.0))
                ent = jnp.sum(jnp.where(valid, dist.entropy(), 0.0))
                return (pg - hparams.entropy_coef * ent) / num_episodes, (pg, ent)

            grads, (pg, ent) = jax.grad(loss_fn, has_aux=True)(s.policy_params)
            upd, p_opt_new = policy_tx(hparams).update(grads, s.policy_opt_state,
                                                       s.policy_params)
            pp_new = optax.apply_updates(s.policy_params, upd)
            pp, p_opt = jax.tree.map(
                lambda a, c: jnp.where(any_valid, a, c),
                (pp_new, p_opt_new),
                (s.policy_params, s.policy_opt_state),
            )
            sums = jnp.stack([global_norm(grads), pg, ent, v_loss * jnp.any(valid)])
            return ReinforceState(pp, p_opt, vp, v_opt, mean_w, count), sums

        xs = (batch.obs, batch.action, w, disc, batch.valid)
        num_steps = batch.reward.shape[0]

        # Valid steps form a prefix in episode mode: stop at the first block that starts
        # with padding only (masked steps inside a block leave the state unchanged).
        block = block_length(num_steps)

        def cond(c: tuple[Array, ReinforceState, Array]) -> Array:
            i = c[0]
            first = jnp.minimum(i * block, num_steps - 1)
            return (i < num_steps // block) & jnp.any(batch.valid[first])

        def loop(c: tuple[Array, ReinforceState, Array]) -> tuple[Array, ReinforceState, Array]:
            i, s, acc = c
            chunk = jax.tree.map(
                lambda x: jax.lax.dynamic_slice_in_dim(x, i * block, block, axis=0), xs
            )
            s, sums = jax.lax.scan(body, s, chunk)
            acc = jnp.concatenate([jnp.maximum(acc[:1], sums[:, 0].max()), acc[1:] + sums[:, 1:]
                                   .sum(0)])
            return i + 1, s, acc

        # Metrics are summed inside the loop: evaluating the policy on the whole padded
        # batch afterwards would cost more than the updates themselves.
        _, new, acc = jax.lax.while_loop(
            cond, loop, (jnp.zeros((), jnp.int32), state, jnp.zeros((4,), jnp.float32))
        )
        num_valid = jnp.maximum(jnp.sum(batch.valid), 1).astype(jnp.float32)
        num_updates = jnp.maximum(jnp.sum(jnp.any(batch.valid, axis=1)), 1).astype(jnp.float32)
        metrics = {
            "policy_loss": acc[1] / num_episodes,
            "baseline_loss": acc[3] / num_updates,
            "entropy": acc[2] / num_valid,
            "grad_norm": acc[0],
        }
        return new, metrics

    def update(
        state: ReinforceState, batch: Transition, key: PRNGKey, hparams: ReinforceHParams
    ) -> tuple[ReinforceState, Metrics]:
        if cfg.per_step_updates:
            return per_step_update(state, batch, hparams)
        return batch_update(state, batch, hparams)

    def value_fn(state: ReinforceState, obs: Any) -> Array:
        return value.apply(state.baseline_params, obs)

    return Learner(init=init, act=act, update=update, rollout_mode="episodes",
                   distribution=lambda s, o: policy.apply(s.policy_params, o),
                   value=value_fn if learned else None)


def reinforce_policy(spec: EnvSpec, config: ReinforceConfig | None = None) -> Network:
    """The policy network ``make_reinforce`` builds for ``spec`` and ``config``."""
    cfg = config or ReinforceConfig()
    return make_policy(spec.observation_space, spec.action_space, cfg.policy, cfg.hidden_sizes,
                       cfg.activation, cfg.min_prob, cfg.policy_init)
