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

from pgjax.algos.common import check_choice, check_hparams, check_optimizer, make_optimizer
from pgjax.distributions import sample_action
from pgjax.envs.core import EnvSpec
from pgjax.nets import make_policy, make_value
from pgjax.types import Array, Learner, Metrics, PRNGKey, Transition


@dataclass(frozen=True)
class OnlineACConfig:
    """Static settings of the online actor-critic.

    Attributes:
        policy, value: ``"linear"`` or ``"mlp"``.
        hidden_sizes, activation: MLP settings.
        optimizer: optax optimiser name (``"sgd"`` is the book's update).
        discount_weights: keep the book's ``I = gamma^t`` factor on the actor.
        num_envs: parallel environments (one trace per environment).
    """

    policy: str = "mlp"
    value: str = "mlp"
    hidden_sizes: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    optimizer: str = "sgd"
    discount_weights: bool = True
    num_envs: int = 1

    def validate(self) -> None:
        check_choice("policy", self.policy, ("linear", "mlp"))
        check_choice("value", self.value, ("linear", "mlp"))
        check_optimizer("optimizer", self.optimizer)
        if int(self.num_envs) < 1:
            raise ValueError(f"num_envs={self.num_envs!r} must be at least 1")

    def check_rollout(self, num_envs: int, num_steps: int) -> None:
        if num_steps != 1:
            raise ValueError(f"num_steps={num_steps}: the online actor-critic updates every "
                             "step; use num_steps=1")
        if num_envs != self.num_envs:
            raise ValueError(f"num_envs={self.num_envs} in the learner config but the rollout "
                             f"has {num_envs}; build the learner with build_learner")


@struct.dataclass
class OnlineACHParams:
    """Step sizes, discount and trace decays (all > 0 / in [0, 1])."""

    learning_rate: float | Array = 1e-2
    value_learning_rate: float | Array = 1e-2
    gamma: float | Array = 0.99
    lambda_policy: float | Array = 0.0
    lambda_value: float | Array = 0.0
    entropy_coef: float | Array = 0.0

    def validate(self) -> None:
        inf = float("inf")
        check_hparams(self, {
            "learning_rate": (0.0, inf, False, False),
            "value_learning_rate": (0.0, inf, False, False),
            "gamma": (0.0, 1.0, True, True),
            "lambda_policy": (0.0, 1.0, True, True),
            "lambda_value": (0.0, 1.0, True, True),
            "entropy_coef": (0.0, inf, True, False),
        })


class OnlineACState(NamedTuple):
    policy_params: Any
    value_params: Any
    policy_opt_state: Any
    value_opt_state: Any
    policy_trace: Any
    value_trace: Any
    discount: Array


def make_online_actor_critic(spec: EnvSpec, config: OnlineACConfig | None = None) -> Learner:
    """Build the online one-step actor-critic (stream rollouts with ``num_steps=1``)."""
    cfg = config or OnlineACConfig()
    cfg.validate()
    policy = make_policy(spec.observation_space, spec.action_space, cfg.policy,
                         cfg.hidden_sizes, cfg.activation)
    value = make_value(spec.observation_space, cfg.value, cfg.hidden_sizes, cfg.activation)
    dummy = spec.observation_space.dummy()
    inf = float("inf")

    def txs(h: OnlineACHParams) -> tuple[optax.GradientTransformation,
                                         optax.GradientTransformation]:
        return (make_optimizer(cfg.optimizer, h.learning_rate, inf),
                make_optimizer(cfg.optimizer, h.value_learning_rate, inf))

    def zeros_per_env(tree: Any) -> Any:
        return jax.tree.map(lambda x: jnp.zeros((cfg.num_envs,) + x.shape, x.dtype), tree)

    def init(key: PRNGKey, hparams: OnlineACHParams) -> OnlineACState:
        k_pi, k_v = jax.random.split(key)
        pp, vp = policy.init(k_pi, dummy), value.init(k_v, dummy)
        tx_pi, tx_v = txs(hparams)
        return OnlineACState(pp, vp, tx_pi.init(pp), tx_v.init(vp), zeros_per_env(pp),
                             zeros_per_env(vp), jnp.ones((cfg.num_envs,)))

    def act(state: OnlineACState, obs: Any, key: PRNGKey, deterministic: bool = False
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

        def decay(z: Array, g: Array, lam: Array | float, scale: Array) -> Array:
            shape = (-1,) + (1,) * (g.ndim - 1)
            return (gamma * lam) * z + scale.reshape(shape) * g

        ones = jnp.ones_like(delta)
        z_v = jax.tree.map(lambda z, g: decay(z, g, hparams.lambda_value, ones),
                           state.value_trace, grad_v)
        z_pi = jax.tree.map(lambda z, g: decay(z, g, hparams.lambda_policy, factor),
                            state.policy_trace, grad_logp)

        def ascent(z: Array) -> Array:  # minus the mean of delta z: a descent direction
            return -jnp.mean(delta.reshape((-1,) + (1,) * (z.ndim - 1)) * z, axis=0)

        tx_pi, tx_v = txs(hparams)
        g_v = jax.tree.map(ascent, z_v)
        g_pi = jax.tree.map(ascent, z_pi)
        upd_v, v_opt = tx_v.update(g_v, state.value_opt_state, state.value_params)
        upd_pi, p_opt = tx_pi.update(g_pi, state.policy_opt_state, state.policy_params)
        done = step.terminated | step.truncated

        def restart(z: Array) -> Array:
            return jnp.where(done.reshape((-1,) + (1,) * (z.ndim - 1)), 0.0, z)

        new = OnlineACState(
            optax.apply_updates(state.policy_params, upd_pi),
            optax.apply_updates(state.value_params, upd_v),
            p_opt, v_opt,
            jax.tree.map(restart, z_pi), jax.tree.map(restart, z_v),
            jnp.where(done, 1.0, state.discount * gamma),
        )
        metrics = {"td_error": jnp.mean(delta), "value_loss": 0.5 * jnp.mean(delta**2),
                   "entropy": jnp.mean(policy.apply(state.policy_params, step.obs).entropy())}
        return new, metrics

    return Learner(init=init, act=act, update=update, rollout_mode="stream",
                   check_rollout=cfg.check_rollout,
                   distribution=lambda s, o: policy.apply(s.policy_params, o),
                   value=lambda s, o: value.apply(s.value_params, o))
