"""One-step actor-critic (Sutton & Barto 2018, section 13.5), online, with eligibility traces.

Each iteration is one step of ``B`` parallel environments. With
``delta = r + gamma V(s') - V(s)`` (no bootstrap after a terminal step; after a truncated
one ``s'`` is the real last observation), the traces and parameters move as

    z_w     <- gamma lambda_w z_w + grad V(s)
    z_theta <- gamma lambda_theta z_theta + I grad log pi(a | s)
    w       <- w + alpha_w delta z_w,   theta <- theta + alpha_theta delta z_theta
    I       <- gamma I

averaged over the environments; traces and ``I`` restart with each episode. With
``lambda = 0`` this is the book's one-step actor-critic; the optimiser defaults to SGD.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from pgjax.algos.common import (
    OPTIMIZERS,
    NetworkSettings,
    learner_env_action,
    make_optimizer,
    policy_network,
    value_network,
)
from pgjax.distributions import sample_action
from pgjax.envs.core import EnvSpec
from pgjax.settings import check_fields, setting
from pgjax.types import Array, Learner, Metrics, PRNGKey, RunShape, Transition


@dataclass(frozen=True)
class OnlineACConfig(NetworkSettings):
    """Static settings of the online actor-critic (``pgjax algos actor_critic``)."""

    policy: str = setting("mlp", "policy network", choices=("linear", "mlp"))
    value: str = setting("mlp", "value network", choices=("linear", "mlp"))
    optimizer: str = setting("sgd", "optax optimiser (sgd is the book's update)",
                             choices=OPTIMIZERS)
    discount_weights: bool = setting(True, "keep the book's I = gamma^t factor on the actor")

    def __post_init__(self) -> None:
        check_fields(self)


@struct.dataclass
class OnlineACHParams:
    """Step sizes, discount and trace decays (a pytree: vmap can sweep them)."""

    learning_rate: float | Array = setting(1e-2, "policy step size", low=0.0, low_open=True)
    value_learning_rate: float | Array = setting(1e-2, "value step size", low=0.0,
                                                 low_open=True)
    gamma: float | Array = setting(0.99, "discount", low=0.0, high=1.0)
    lambda_policy: float | Array = setting(0.0, "policy trace decay", low=0.0, high=1.0)
    lambda_value: float | Array = setting(0.0, "value trace decay", low=0.0, high=1.0)
    entropy_coef: float | Array = setting(0.0, "entropy bonus weight", low=0.0)

    def __post_init__(self) -> None:
        check_fields(self)


class OnlineACState(NamedTuple):
    policy_params: Any
    value_params: Any
    policy_opt_state: Any
    value_opt_state: Any
    policy_trace: Any
    value_trace: Any
    discount: Array


def decay_trace(z: Array, g: Array, gamma: Array | float, lam: Array | float, scale: Array
                ) -> Array:
    """An accumulating eligibility trace ``[B, ...]``: ``gamma lambda z + scale g`` (one
    ``scale[B]`` per environment: ``gamma^t`` for the policy's, S&B 13.5)."""
    shape = (-1,) + (1,) * (g.ndim - 1)
    return (gamma * lam) * z + scale.reshape(shape) * g


def trace_direction(z: Array, delta: Array) -> Array:
    """Minus the mean over environments of ``delta z``: a descent direction for optax."""
    return -jnp.mean(delta.reshape((-1,) + (1,) * (z.ndim - 1)) * z, axis=0)


def restart_trace(z: Array, done: Array) -> Array:
    """The trace ``[B, ...]`` zeroed where an episode ended."""
    return jnp.where(done.reshape((-1,) + (1,) * (z.ndim - 1)), 0.0, z)


def make_online_actor_critic(spec: EnvSpec, config: OnlineACConfig, shape: RunShape
                             ) -> Learner:
    """Build the online one-step actor-critic (stream rollouts with ``num_steps=1``).

    The run's ``num_envs`` sets the number of traces (one per environment).

    Raises:
        ValueError: if the run's rollout is longer than one step.
    """
    cfg = config
    if shape.num_steps != 1:
        raise ValueError(f"num_steps={shape.num_steps} is not allowed: the online "
                         "actor-critic updates every step; use num_steps=1")
    num_envs = int(shape.num_envs)
    policy = policy_network(cfg, spec, cfg.policy)
    value = value_network(cfg, spec, cfg.value)
    dummy = spec.observation_space.dummy()

    def txs(h: OnlineACHParams) -> tuple[optax.GradientTransformation,
                                         optax.GradientTransformation]:
        return (make_optimizer(cfg.optimizer, h.learning_rate),
                make_optimizer(cfg.optimizer, h.value_learning_rate))

    def zeros_per_env(tree: Any) -> Any:
        return jax.tree.map(lambda x: jnp.zeros((num_envs,) + x.shape, x.dtype), tree)

    def init(key: PRNGKey, hparams: OnlineACHParams) -> OnlineACState:
        k_pi, k_v = jax.random.split(key)
        pp, vp = policy.init(k_pi, dummy), value.init(k_v, dummy)
        tx_pi, tx_v = txs(hparams)
        return OnlineACState(pp, vp, tx_pi.init(pp), tx_v.init(vp), zeros_per_env(pp),
                             zeros_per_env(vp), jnp.ones((num_envs,)))

    def act(key: PRNGKey, state: OnlineACState, obs: Any, deterministic: bool = False
            ) -> tuple[Array, Array]:
        return sample_action(policy.apply(state.policy_params, obs), key, deterministic)

    def update(state: OnlineACState, batch: Transition, key: PRNGKey,
               hparams: OnlineACHParams) -> tuple[OnlineACState, Metrics]:
        step = jax.tree.map(lambda x: x[0], batch)  # num_steps == 1
        gamma = hparams.gamma
        v_next = value.apply(state.value_params, step.final_obs)
        v_grad_fn = jax.vmap(jax.value_and_grad(lambda vp, o: value.apply(vp, o)),
                             in_axes=(None, 0))
        v, grad_v = v_grad_fn(state.value_params, step.obs)
        delta = step.reward + gamma * jnp.where(step.terminated, 0.0, v_next) - v

        def logp_and_ent(pp: Any, o: Array, a: Array) -> Array:
            dist = policy.apply(pp, o)
            return dist.log_prob(a) + hparams.entropy_coef * dist.entropy()

        grad_logp = jax.vmap(jax.grad(logp_and_ent), in_axes=(None, 0, 0))(
            state.policy_params, step.obs, step.action)
        factor = state.discount if cfg.discount_weights else jnp.ones_like(state.discount)

        ones = jnp.ones_like(delta)
        z_v = jax.tree.map(lambda z, g: decay_trace(z, g, gamma, hparams.lambda_value, ones),
                           state.value_trace, grad_v)
        z_pi = jax.tree.map(
            lambda z, g: decay_trace(z, g, gamma, hparams.lambda_policy, factor),
            state.policy_trace, grad_logp)
        tx_pi, tx_v = txs(hparams)
        g_v = jax.tree.map(lambda z: trace_direction(z, delta), z_v)
        g_pi = jax.tree.map(lambda z: trace_direction(z, delta), z_pi)
        upd_v, v_opt = tx_v.update(g_v, state.value_opt_state, state.value_params)
        upd_pi, p_opt = tx_pi.update(g_pi, state.policy_opt_state, state.policy_params)
        done = step.terminated | step.truncated
        new = OnlineACState(
            optax.apply_updates(state.policy_params, upd_pi),
            optax.apply_updates(state.value_params, upd_v),
            p_opt, v_opt,
            jax.tree.map(lambda z: restart_trace(z, done), z_pi),
            jax.tree.map(lambda z: restart_trace(z, done), z_v),
            jnp.where(done, 1.0, state.discount * gamma),
        )
        metrics = {"td_error": jnp.mean(delta), "value_loss": 0.5 * jnp.mean(delta**2),
                   "entropy": jnp.mean(policy.apply(state.policy_params, step.obs).entropy())}
        return new, metrics

    return Learner(init=init, act=act, update=update, rollout_mode="stream",
                   distribution=lambda s, o: policy.apply(s.policy_params, o),
                   value=lambda s, o: value.apply(s.value_params, o), spec=spec,
                   env_action=learner_env_action(cfg, spec))
