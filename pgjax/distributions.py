"""Action distributions: ``Categorical`` and ``DiagGaussian`` (optionally tanh-squashed).

Both are pytrees (``Categorical`` a NamedTuple, ``DiagGaussian`` a ``flax.struct`` dataclass
whose ``squash`` flag is static) with ``sample(key)``, ``log_prob(x)``, ``entropy()`` and
``mode()``; batch dimensions are leading and broadcast through every method.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from pgjax.types import Array, PRNGKey

_LOG_2PI = math.log(2.0 * math.pi)


class Categorical(NamedTuple):
    """A categorical distribution over ``A`` actions from logits ``[..., A]``."""

    logits: Array

    @property
    def log_probs(self) -> Array:
        """Normalised log-probabilities ``[..., A]``."""
        return jax.nn.log_softmax(self.logits, axis=-1)

    @property
    def probs(self) -> Array:
        """Probabilities ``[..., A]``."""
        return jax.nn.softmax(self.logits, axis=-1)

    def sample(self, key: PRNGKey) -> Array:
        """Sample actions, int32 ``[...]``."""
        return jax.random.categorical(key, self.logits, axis=-1).astype(jnp.int32)

    def log_prob(self, x: Array) -> Array:
        """Log-probability of integer actions ``[...]``."""
        x = jnp.asarray(x, jnp.int32)
        # A masked sum, not take_along_axis: its gradient is elementwise, where a gather's
        # is a scatter (slow on CPU); the value is the same to the bit.
        logp = self.log_probs
        hit = x[..., None] == jnp.arange(logp.shape[-1], dtype=jnp.int32)
        return jnp.sum(jnp.where(hit, logp, 0.0), axis=-1)

    def entropy(self) -> Array:
        """Entropy ``-sum p log p``, ``[...]``."""
        logp = self.log_probs
        return -jnp.sum(jnp.exp(logp) * logp, axis=-1)

    def mode(self) -> Array:
        """The most probable action, int32 ``[...]``."""
        return jnp.argmax(self.logits, axis=-1).astype(jnp.int32)


def floor_probabilities(logits: Array, min_prob: float) -> Array:
    """Logits whose softmax keeps every action at least ``min_prob`` likely.

    Where a probability falls below ``min_prob`` it is raised to ``min_prob`` and the others
    are scaled down to fill the rest (with two actions: ``[1 - eps, eps]``, as in the
    companion code of Sutton & Barto's Figure 13.1). The returned logits have the floored
    log-probabilities as values while their gradient is that of ``logits``, so the score
    function is ``grad logits[a] - sum_b pmf_b grad logits[b]`` under the floored ``pmf``.

    Args:
        logits: ``[..., A]``.
        min_prob: the floor, ``0 <= min_prob < 1 / A``.

    Returns:
        ``[..., A]`` logits.
    """
    probs = jax.nn.softmax(logits, axis=-1)
    low = probs < min_prob
    num_low = jnp.sum(low, axis=-1, keepdims=True)
    high_mass = jnp.sum(jnp.where(low, 0.0, probs), axis=-1, keepdims=True)
    scaled = probs * (1.0 - min_prob * num_low) / jnp.maximum(high_mass, 1e-30)
    floored = jnp.where(low, min_prob, scaled)
    target = jnp.log(floored)
    return logits + jax.lax.stop_gradient(target - jax.nn.log_softmax(logits, axis=-1))


@struct.dataclass
class DiagGaussian:
    """A diagonal Gaussian over ``[..., D]`` actions, optionally squashed by ``tanh``.

    With ``squash`` true, samples are ``tanh(u)`` with ``u ~ N(mean, std)``; ``log_prob``
    includes the change-of-variables term and ``entropy`` returns the entropy of ``u``
    (the squashed entropy has no closed form and is at most this value).
    """

    mean: Array
    log_std: Array
    squash: bool = struct.field(pytree_node=False, default=False)

    def _std(self) -> Array:
        return jnp.exp(jnp.broadcast_to(self.log_std, self.mean.shape))

    def sample(self, key: PRNGKey) -> Array:
        """Sample ``[..., D]``."""
        u = self.mean + self._std() * jax.random.normal(key, self.mean.shape, self.mean.dtype)
        return jnp.tanh(u) if self.squash else u

    def log_prob(self, x: Array) -> Array:
        """Log-density ``[...]`` of actions ``[..., D]``."""
        log_std = jnp.broadcast_to(self.log_std, self.mean.shape)
        if self.squash:
            x = jnp.clip(x, -1.0 + 1e-6, 1.0 - 1e-6)
            u = jnp.arctanh(x)
            correction = jnp.sum(jnp.log1p(-(x**2)), axis=-1)
        else:
            u = x
            correction = jnp.zeros(())
        z = (u - self.mean) / jnp.exp(log_std)
        logp = -0.5 * jnp.sum(z**2 + 2.0 * log_std + _LOG_2PI, axis=-1)
        return logp - correction

    def entropy(self) -> Array:
        """Entropy of the unsquashed Gaussian ``[...]``."""
        log_std = jnp.broadcast_to(self.log_std, self.mean.shape)
        return jnp.sum(log_std + 0.5 * (1.0 + _LOG_2PI), axis=-1)

    def mode(self) -> Array:
        """The mean (squashed where ``squash``), ``[..., D]``."""
        return jnp.tanh(self.mean) if self.squash else self.mean


Distribution = Categorical | DiagGaussian


def kl_divergence(p: Categorical | DiagGaussian, q: Categorical | DiagGaussian) -> Array:
    """``KL(p || q)`` in closed form for two distributions of the same kind, ``[...]``.

    For squashed Gaussians this is the KL of the underlying Gaussians (tanh is a
    bijection, so the two agree).
    """
    if isinstance(p, Categorical) and isinstance(q, Categorical):
        lp, lq = p.log_probs, q.log_probs
        return jnp.sum(jnp.exp(lp) * (lp - lq), axis=-1)
    if isinstance(p, DiagGaussian) and isinstance(q, DiagGaussian):
        ls_p = jnp.broadcast_to(p.log_std, p.mean.shape)
        ls_q = jnp.broadcast_to(q.log_std, q.mean.shape)
        var_p, var_q = jnp.exp(2 * ls_p), jnp.exp(2 * ls_q)
        terms = ls_q - ls_p + (var_p + (p.mean - q.mean) ** 2) / (2 * var_q) - 0.5
        return jnp.sum(terms, axis=-1)
    raise TypeError(f"kl_divergence needs two distributions of one kind, got {type(p)}, "
                    f"{type(q)}")


def sample_action(
    dist: Categorical | DiagGaussian, key: PRNGKey, deterministic: bool = False
) -> tuple[Array, Array]:
    """An action (the mode if ``deterministic``, else a sample) and its log-probability."""
    a = dist.mode() if deterministic else dist.sample(key)
    return a, dist.log_prob(a)
