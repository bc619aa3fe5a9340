"""Pieces shared by learners: optimisers and the minibatch epochs of SGD."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import optax

from pgjax.distributions import env_action, sample_action
from pgjax.envs.core import EnvSpec
from pgjax.nets import (
    ACTIVATIONS,
    KERNEL_INITS,
    POLICY_STDS,
    TORSOS,
    ConvSpec,
    GaussianHead,
    Network,
    RecurrentNetwork,
    conv_spec,
    make_policy,
    make_value,
)
from pgjax.ops import global_norm, permutations
from pgjax.settings import setting
from pgjax.types import Array, Metrics, PRNGKey, RunShape

OPTIMIZERS = ("adam", "adamw", "sgd", "rmsprop", "adagrad", "lamb", "lion", "radam", "nadam")


def make_optimizer(
    name: str, learning_rate: float | Array, max_grad_norm: float | Array | None = None
) -> optax.GradientTransformation:
    """``optax.<name>(learning_rate)``, after global-norm gradient clipping if
    ``max_grad_norm`` is set (``None``: no clipping).

    The learning rate may be a traced value, so hyperparameters can be vmapped.
    """
    opt = getattr(optax, name)(learning_rate)
    if max_grad_norm is None:
        return opt  # type: ignore[no-any-return]
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), opt)


def linear_decay(update: Array, num_updates: int) -> Array:
    """The learning-rate factor of linear annealing: 1 at the first of ``num_updates``
    updates, 0 at the last, never below 0 (``[ ]`` float32)."""
    if num_updates <= 1:
        return jnp.ones((), jnp.float32)
    # the remaining count is an exact integer, so the last update's factor is exactly 0
    remaining = jnp.maximum(num_updates - 1 - update, 0).astype(jnp.float32)
    return jnp.minimum(remaining / float(num_updates - 1), 1.0)


LossFn = Callable[[Any, Any], tuple[Array, Metrics]]


def sgd_epochs(
    loss_fn: LossFn,
    params: Any,
    opt_state: Any,
    optimizer: optax.GradientTransformation,
    data: Any,
    key: PRNGKey,
    num_epochs: int,
    num_minibatches: int,
    stop_fn: Callable[[Metrics], Array] | None = None,
    refresh_fn: Callable[[Any, Any, Array], Any] | None = None,
) -> tuple[Any, Any, Metrics]:
    """Epochs of shuffled minibatch gradient steps on ``loss_fn``.

    Each epoch draws a permutation of the ``N`` samples (``pgjax.ops.permutations``, one
    per epoch from ``key``), cuts it into ``num_minibatches`` minibatches and takes one
    optimiser step per minibatch, in order.

    Args:
        loss_fn: ``loss_fn(params, minibatch) -> (loss, metrics)``; ``minibatch`` has the
            structure of ``data`` with leading ``[N / num_minibatches]``.
        params, opt_state: parameters (any pytree, for example one raveled vector) and
            the optimiser state.
        optimizer: the optax transformation.
        data: a pytree of arrays with leading ``[N]``.
        key: PRNG key of the shuffles.
        num_epochs, num_minibatches: static; ``num_minibatches`` must divide ``N``.
        stop_fn: optional ``stop_fn(epoch_metrics) -> bool``; once true after an epoch,
            the later epochs leave the parameters unchanged (target-KL early stop).
        refresh_fn: optional ``refresh_fn(params, data, epoch) -> data`` applied at the
            start of every epoch (its index ``[]`` int32), before the shuffle (advantages
            recomputed with the current critic, noise drawn for each epoch).

    Returns:
        ``(params, opt_state, metrics)``: the metrics of ``loss_fn`` plus ``loss`` and
        ``grad_norm``, averaged over the minibatches of the epochs that ran, and
        ``epochs_run``.
    """
    n = jax.tree.leaves(data)[0].shape[0]
    if n % num_minibatches:
        raise ValueError(f"num_minibatches={num_minibatches} does not divide the {n} samples")

    def minibatch_step(carry: tuple[Any, Any, Array], mb: Any
                       ) -> tuple[tuple[Any, Any, Array], Metrics]:
        p, s, active = carry
        (loss, info), grads = jax.value_and_grad(loss_fn, has_aux=True)(p, mb)
        updates, new_s = optimizer.update(grads, s, p)
        new_p = optax.apply_updates(p, updates)
        if stop_fn is None:  # every epoch runs: no need to mask the update
            p, s = new_p, new_s
        else:
            p, s = jax.tree.map(lambda a, b: jnp.where(active, a, b), (new_p, new_s), (p, s))
        info = dict(info, loss=loss, grad_norm=global_norm(grads))
        return (p, s, active), info

    def epoch(carry: tuple[Any, Any, Array], xs: tuple[Array, Array]
              ) -> tuple[tuple[Any, Any, Array], Metrics]:
        p, s, active = carry
        perm, index = xs
        fresh = data if refresh_fn is None else refresh_fn(p, data, index)
        mbs = jax.tree.map(lambda x: x[perm].reshape((num_minibatches, -1) + x.shape[1:]),
                           fresh)
        (p, s, _), info = jax.lax.scan(minibatch_step, (p, s, active), mbs)
        info = jax.tree.map(jnp.mean, info)
        info["epochs_run"] = active.astype(jnp.float32)
        if stop_fn is not None:
            active = active & ~stop_fn(info)
        return (p, s, active), info

    (params, opt_state, _), infos = jax.lax.scan(
        epoch, (params, opt_state, jnp.asarray(True)),
        (permutations(key, num_epochs, n), jnp.arange(num_epochs, dtype=jnp.int32))
    )
    ran = infos.pop("epochs_run")
    metrics = jax.tree.map(lambda x: jnp.sum(x * ran) / jnp.maximum(jnp.sum(ran), 1.0), infos)
    metrics["epochs_run"] = jnp.sum(ran)
    return params, opt_state, metrics


def check_minibatches(num_minibatches: int, shape: RunShape, setting_name: str) -> None:
    """Raise ``ValueError`` unless ``num_minibatches`` divides the run's batch."""
    batch = shape.num_envs * shape.num_steps
    if batch % int(num_minibatches):
        raise ValueError(
            f"{setting_name}={num_minibatches} does not divide the batch of num_envs x "
            f"num_steps = {shape.num_envs} x {shape.num_steps} = {batch}; choose a divisor"
        )


@dataclass(frozen=True)
class NetworkSettings:
    """The network settings every gradient learner's config shares (its first fields).

    Brax's PPO networks are ``hidden_sizes=(32, 32, 32, 32)``,
    ``value_hidden_sizes=(256,) * 5``, ``activation="swish"``,
    ``kernel_init="lecun_uniform"``, ``policy_std="state"``, ``squash=True``.
    """

    hidden_sizes: tuple[int, ...] = setting((64, 64), "hidden layer sizes of the policy "
                                            "(and of the value network unless "
                                            "value_hidden_sizes is set)", low=1)
    value_hidden_sizes: tuple[int, ...] | None = setting(None, "hidden layer sizes of the "
                                                         "value network (none: "
                                                         "hidden_sizes)", low=1)
    activation: str = setting("tanh", "hidden activation", choices=tuple(ACTIVATIONS))
    kernel_init: str = setting("orthogonal", "weight init: orthogonal (gain sqrt 2, policy "
                               "output 0.01, value output 1) or lecun_uniform (Brax's)",
                               choices=KERNEL_INITS)
    policy_std: str = setting("param", "Gaussian std (Box actions): param (a learned "
                              "state-free log-std) or state (a network output, softplus + "
                              "min_std, as Brax)", choices=POLICY_STDS)
    init_log_std: float = setting(0.0, "initial log-std (policy_std=param)")
    min_std: float = setting(1e-3, "the std's floor (policy_std=state)", low=0.0,
                             low_open=True)
    squash: bool = setting(False, "tanh-squash Gaussian actions into the action space's "
                           "bounds (a bounded Box); without it actions are clipped to the "
                           "bounds at the environment")
    torso: str = setting("mlp", "what reads the observation before the hidden layers: mlp "
                         "(flattened), cnn (one 3x3 conv of 16, MinAtar's baseline) or "
                         "nature_cnn (Mnih et al.'s three convs) for frames [H, W, C]",
                         choices=TORSOS)
    conv_channels: tuple[int, ...] | None = setting(None, "channels of each convolution "
                                                    "(none: the torso's preset)", low=1)
    conv_kernels: tuple[int, ...] | None = setting(None, "kernel size of each convolution "
                                                   "(none: the torso's preset)", low=1)
    conv_strides: tuple[int, ...] | None = setting(None, "stride of each convolution "
                                                   "(none: the torso's preset)", low=1)

    def conv(self) -> ConvSpec | None:
        """The convolutional torso these settings describe (``None`` for ``"mlp"``)."""
        if self.torso == "mlp":
            for name in ("conv_channels", "conv_kernels", "conv_strides"):
                if getattr(self, name) is not None:
                    raise ValueError(f"{name}={list(getattr(self, name))} is allowed only "
                                     "with torso='cnn' or 'nature_cnn'")
            return None
        return conv_spec(self.torso, self.conv_channels, self.conv_kernels,
                         self.conv_strides)

    def gaussian_head(self) -> GaussianHead:
        """The Gaussian head these settings describe (``action_dim`` 0: the network
        factories fill in the action space's)."""
        return GaussianHead(0, self.policy_std, self.init_log_std, self.min_std, self.squash)


def memory_size_setting() -> Any:
    """The ``memory_size`` setting of a learner with recurrent policies."""
    return setting(128, "features of the recurrent cell (policy gru or lstm)", low=1)


def head_sizes_setting() -> Any:
    """The ``head_sizes`` setting of a learner with recurrent policies."""
    return setting((), "hidden layers after the recurrent cell, in each head (policy gru "
                   "or lstm)", low=1)


def recurrent_act(net: RecurrentNetwork, params: Any, key: PRNGKey, obs: Any,
                  deterministic: bool, memory: Any, kind: str) -> tuple[Array, Array, Any]:
    """One step of a policy with memory: ``(action[B, ...], log_prob[B], memory)`` after
    seeing ``obs[B, *obs_shape]`` with ``memory`` (leaves ``[B, ...]``).

    Raises:
        ValueError: without ``memory`` (``Learner.initial_memory`` gives it).
    """
    if memory is None:
        raise ValueError(f"policy={kind!r} has memory: act needs memory= "
                         "(Learner.initial_memory gives the state at an episode start)")
    memory, dist, _ = net.apply(params, memory, obs)
    action, log_prob = sample_action(dist, key, deterministic)
    return action, log_prob, memory


def policy_network(cfg: NetworkSettings, spec: EnvSpec, kind: str = "mlp",
                   min_prob: float = 0.0, init_weights: Any = None) -> Network:
    """The policy network that ``cfg`` describes for ``spec`` (``make_policy``)."""
    return make_policy(spec.observation_space, spec.action_space, kind, cfg.hidden_sizes,
                       cfg.activation, min_prob, init_weights, cfg.kernel_init,
                       cfg.gaussian_head(), cfg.conv())


def value_network(cfg: NetworkSettings, spec: EnvSpec, kind: str = "mlp") -> Network:
    """The value network that ``cfg`` describes (``value_hidden_sizes`` or
    ``hidden_sizes``)."""
    sizes = cfg.value_hidden_sizes if cfg.value_hidden_sizes is not None else cfg.hidden_sizes
    return make_value(spec.observation_space, kind, sizes, cfg.activation, cfg.kernel_init,
                      cfg.conv() if kind == "mlp" else None)


def learner_env_action(cfg: NetworkSettings, spec: EnvSpec) -> Callable[[Array], Array] | None:
    """The learner-to-environment action map of ``cfg``'s policy (``env_action``)."""
    return env_action(spec.action_space, cfg.squash)
