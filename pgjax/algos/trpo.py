"""Natural policy gradient and TRPO: Fisher-vector products by autodiff, conjugate gradient.

The Fisher matrix of the policy is the Hessian of the mean KL divergence from the old
policy at the old parameters, so ``F v`` is a forward-over-reverse product
(``jax.jvp`` of ``jax.grad`` of the KL), never a matrix. Conjugate gradient solves
``F x = g``; the step ``beta x`` with ``beta = sqrt(2 delta / x.F x)`` has KL about
``delta``. TRPO then backtracks (halving) until the real KL is within ``delta`` and the
surrogate improves; NPG takes the step as is. The critic is fitted by Adam regression.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from pgjax.algos.common import (
    NetworkSettings,
    check_minibatches,
    learner_env_action,
    policy_network,
    sgd_epochs,
    value_network,
)
from pgjax.distributions import kl_divergence, sample_action
from pgjax.envs.core import EnvSpec
from pgjax.returns import batch_advantages_and_targets, explained_variance, normalize_advantages
from pgjax.settings import check_fields, setting
from pgjax.types import Array, Learner, Metrics, PRNGKey, RunShape, Transition


def conjugate_gradient(
    matvec: Callable[[Array], Array], b: Array, num_iterations: int = 10, tol: float = 1e-10
) -> Array:
    """Solve ``A x = b`` for symmetric positive definite ``A`` given by ``matvec``.

    Args:
        matvec: ``v -> A v`` on flat vectors ``[D]``.
        b: ``[D]``.
        num_iterations: at most this many iterations (static).
        tol: stop once the squared residual is below this.

    Returns:
        ``x[D]``.
    """

    def body(_: int, c: tuple[Array, Array, Array, Array]) -> tuple[Array, Array, Array, Array]:
        x, r, p, rr = c
        active = rr > tol
        ap = matvec(p)
        alpha = rr / jnp.maximum(p @ ap, 1e-30)
        x_new = x + alpha * p
        r_new = r - alpha * ap
        rr_new = r_new @ r_new
        p_new = r_new + (rr_new / jnp.maximum(rr, 1e-30)) * p
        pick = lambda a, b_: jnp.where(active, a, b_)  # noqa: E731
        return pick(x_new, x), pick(r_new, r), pick(p_new, p), pick(rr_new, rr)

    x0 = jnp.zeros_like(b)
    x, *_ = jax.lax.fori_loop(0, num_iterations, body, (x0, b, b, b @ b))
    return x


def fisher_vector_product(kl_fn: Callable[[Array], Array], theta: Array, v: Array,
                          damping: float | Array = 0.0) -> Array:
    """``(F + damping I) v`` where ``F`` is the Hessian of ``kl_fn`` at ``theta`` (flat)."""
    return jax.jvp(jax.grad(kl_fn), (theta,), (v,))[1] + damping * v


@dataclass(frozen=True)
class TRPOConfig(NetworkSettings):
    """Static settings of TRPO / NPG (``pgjax algos trpo`` lists them)."""

    method: str = setting("trpo", "trpo (line search on the KL constraint) or npg (no "
                          "search)", choices=("trpo", "npg"))
    cg_iterations: int = setting(10, "conjugate-gradient iterations", low=1)
    line_search_steps: int = setting(10, "backtracking halvings tried by TRPO", low=1)
    value_epochs: int = setting(5, "critic regression epochs per batch", low=1)
    value_minibatches: int = setting(4, "critic minibatches per epoch (must divide the "
                                     "batch)", low=1)

    def __post_init__(self) -> None:
        check_fields(self)


@struct.dataclass
class TRPOHParams:
    """Numeric hyperparameters of TRPO / NPG (a pytree: vmap can sweep them)."""

    max_kl: float | Array = setting(0.01, "trust-region size delta", low=0.0, low_open=True)
    damping: float | Array = setting(0.1, "added to the Fisher matrix", low=0.0)
    value_learning_rate: float | Array = setting(1e-3, "Adam step of the critic", low=0.0,
                                                 low_open=True)
    gamma: float | Array = setting(0.99, "discount", low=0.0, high=1.0)
    gae_lambda: float | Array = setting(0.97, "GAE trace parameter", low=0.0, high=1.0)

    def __post_init__(self) -> None:
        check_fields(self)


class TRPOState(NamedTuple):
    policy_params: Any
    value_params: Any
    value_opt_state: Any


def natural_step(surrogate: Callable[[Array], Array], mean_kl: Callable[[Array], Array],
                 theta0: Array, g: Array, base: Array, hparams: TRPOHParams,
                 cfg: TRPOConfig) -> tuple[Array, Array]:
    """The natural-gradient step from ``theta0[D]``: ``x = F^-1 g`` by conjugate gradient,
    scaled to the KL radius ``max_kl``; TRPO backtracks (halving) to the first fraction
    within 1.5 ``max_kl`` that improves the surrogate (else keeps ``theta0``), NPG takes
    the whole step. Returns ``(theta[D], fraction taken)``."""
    x = conjugate_gradient(
        lambda v: fisher_vector_product(mean_kl, theta0, v, hparams.damping), g,
        cfg.cg_iterations,
    )
    xfx = x @ fisher_vector_product(mean_kl, theta0, x, hparams.damping)
    beta = jnp.sqrt(2.0 * hparams.max_kl / jnp.maximum(xfx, 1e-12))
    full = beta * x
    if cfg.method == "npg":
        return theta0 + full, jnp.asarray(1.0)
    fracs = 0.5 ** jnp.arange(cfg.line_search_steps, dtype=jnp.float32)
    cands = theta0[None] + fracs[:, None] * full[None]
    kls = jax.vmap(mean_kl)(cands)
    gains = jax.vmap(surrogate)(cands) - base
    ok = (kls <= hparams.max_kl * 1.5) & (gains > 0)
    first = jnp.argmax(ok)
    found = jnp.any(ok)
    return jnp.where(found, cands[first], theta0), jnp.where(found, fracs[first], 0.0)


def make_trpo(spec: EnvSpec, config: TRPOConfig, shape: RunShape) -> Learner:
    """Build TRPO or the natural policy gradient (``method="npg"``), streaming rollouts.

    Raises:
        ValueError: if ``value_minibatches`` does not divide the run's batch.
    """
    cfg = config
    check_minibatches(cfg.value_minibatches, shape, "value_minibatches")
    policy = policy_network(cfg, spec)
    value = value_network(cfg, spec)
    dummy = spec.observation_space.dummy()

    def value_tx(h: TRPOHParams) -> optax.GradientTransformation:
        return optax.adam(h.value_learning_rate)

    def init(key: PRNGKey, hparams: TRPOHParams) -> TRPOState:
        k_pi, k_v = jax.random.split(key)
        vp = value.init(k_v, dummy)
        return TRPOState(policy.init(k_pi, dummy), vp, value_tx(hparams).init(vp))

    def act(key: PRNGKey, state: TRPOState, obs: Any, deterministic: bool = False
            ) -> tuple[Array, Array]:
        return sample_action(policy.apply(state.policy_params, obs), key, deterministic)

    def update(state: TRPOState, batch: Transition, key: PRNGKey, hparams: TRPOHParams
               ) -> tuple[TRPOState, Metrics]:
        num_steps, num_envs = batch.reward.shape
        n = num_steps * num_envs
        values = value.apply(state.value_params, batch.obs)
        next_values = value.apply(state.value_params, batch.final_obs)
        adv, targets = batch_advantages_and_targets(
            batch.reward, values, next_values, batch.terminated, batch.truncated,
            hparams.gamma, hparams.gae_lambda)
        targets = targets.reshape(n)
        obs = batch.obs.reshape((n,) + batch.obs.shape[2:])
        actions = batch.action.reshape((n,) + batch.action.shape[2:])
        a = normalize_advantages(adv.reshape(n))
        theta0, unravel = ravel_pytree(state.policy_params)
        old = jax.lax.stop_gradient(policy.apply(state.policy_params, obs))
        old_logp = old.log_prob(actions)

        def surrogate(theta: Array) -> Array:
            logp = policy.apply(unravel(theta), obs).log_prob(actions)
            return jnp.mean(jnp.exp(logp - old_logp) * a)

        def mean_kl(theta: Array) -> Array:
            return jnp.mean(kl_divergence(old, policy.apply(unravel(theta), obs)))

        g = jax.grad(surrogate)(theta0)
        base = surrogate(theta0)
        theta, accepted = natural_step(surrogate, mean_kl, theta0, g, base, hparams, cfg)
        new_policy = unravel(theta)

        def v_loss(vp: Any, mb: tuple[Array, Array]) -> tuple[Array, Metrics]:
            o, t = mb
            return 0.5 * jnp.mean((value.apply(vp, o) - t) ** 2), {}

        vp, v_opt, v_metrics = sgd_epochs(v_loss, state.value_params, state.value_opt_state,
                                          value_tx(hparams), (obs, targets), key,
                                          cfg.value_epochs, cfg.value_minibatches)
        metrics = {
            "policy_gain": surrogate(theta) - base,
            "kl": mean_kl(theta),
            "step_fraction": accepted,
            "value_loss": v_metrics["loss"],
            "entropy": jnp.mean(old.entropy()),
            "grad_norm": jnp.linalg.norm(g),
            "explained_variance": explained_variance(values.reshape(n), targets),
        }
        return TRPOState(new_policy, vp, v_opt), metrics

    return Learner(init=init, act=act, update=update, rollout_mode="stream",
                   distribution=lambda s, o: policy.apply(s.policy_params, o),
                   value=lambda s, o: value.apply(s.value_params, o), spec=spec,
                   env_action=learner_env_action(cfg, spec))
