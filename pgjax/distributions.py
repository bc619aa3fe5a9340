"""Action distributions: ``Categorical`` and ``DiagGaussian`` (optionally tanh-squashed).

Both are pytrees (``Categorical`` a NamedTuple, ``DiagGaussian`` a ``flax.struct`` dataclass
whose ``squash`` flag is static) with ``sample(key)``, ``log_prob(x)``, ``entropy()`` and
``mode()``; batch dimensions are leading and broadcast through every method.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from pgjax.envs.spaces import Box, Discrete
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


LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0


def log1m_tanh_sq(u: Array) -> Array:
    """``log(1 - tanh(u)^2)`` without cancellation: ``2 (log 2 - u - softplus(-2u))``.

    Finite for every finite ``u`` (the naive form is ``log(0) = -inf`` once ``tanh(u)``
    rounds to 1, from ``|u|`` of about 9 in float32).
    """
    return 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))


@struct.dataclass
class DiagGaussian:
    """A diagonal Gaussian over ``[..., D]`` actions, optionally squashed by ``tanh``.

    Without ``squash`` it is ``N(mean, exp(log_std)^2)`` and its methods take and return
    actions. With ``squash`` it is the law of ``a = tanh(u)``, ``u ~ N(mean, std)``, and,
    as Brax's ``NormalTanhDistribution``, its methods work in the pre-squash coordinates
    ``u`` (the "raw" action, what a learner stores): ``sample`` returns ``u``,
    ``log_prob(u)`` is the log-density of ``a = tanh(u)`` at that ``a`` (the Gaussian's
    minus ``log |da/du|``, computed from ``u`` so it stays exact where ``tanh`` rounds to
    1), ``mode`` returns ``mean`` and ``squash_action(u)`` gives ``a``. ``entropy`` is that
    of ``u`` (the squashed entropy has no closed form and is at most this value).

    ``log_std`` is clipped to ``[LOG_STD_MIN, LOG_STD_MAX]`` wherever it is used, so no
    parameter value gives an infinite or zero std (and a NaN through a gradient step).
    """

    mean: Array
    log_std: Array
    squash: bool = struct.field(pytree_node=False, default=False)

    def _log_std(self) -> Array:
        return jnp.clip(jnp.broadcast_to(self.log_std, self.mean.shape), LOG_STD_MIN,
                        LOG_STD_MAX)

    def sample(self, key: PRNGKey) -> Array:
        """Sample ``[..., D]`` (pre-squash ``u`` where ``squash``)."""
        noise = jax.random.normal(key, self.mean.shape, self.mean.dtype)
        return self.mean + jnp.exp(self._log_std()) * noise

    def log_prob(self, x: Array) -> Array:
        """Log-density ``[...]`` of actions ``[..., D]`` (of ``tanh(x)`` where ``squash``)."""
        log_std = self._log_std()
        z = (x - self.mean) * jnp.exp(-log_std)
        logp = -0.5 * jnp.sum(z**2 + 2.0 * log_std + _LOG_2PI, axis=-1)
        if self.squash:
            logp = logp - jnp.sum(log1m_tanh_sq(x), axis=-1)
        return logp

    def log_prob_squashed(self, a: Array) -> Array:
        """Log-density ``[...]`` at squashed actions ``a`` in ``(-1, 1)^D`` (``squash``
        only); ``log_prob(u)`` with ``u = arctanh(a)``, ``a`` kept inside by 1e-6."""
        if not self.squash:
            raise ValueError("log_prob_squashed needs a squashed DiagGaussian (squash=True)")
        return self.log_prob(jnp.arctanh(jnp.clip(a, -1.0 + 1e-6, 1.0 - 1e-6)))

    def squash_action(self, x: Array) -> Array:
        """The action in the distribution's support: ``tanh(x)`` where ``squash``, else
        ``x``; ``[..., D]``."""
        return jnp.tanh(x) if self.squash else x

    def entropy(self, noise: Array | None = None) -> Array:
        """Entropy ``[...]``: of the Gaussian, or, for a squashed one given ``noise``
        (standard normal ``[..., D]``), a one-sample reparameterised estimate of the
        squashed action's entropy ``H(u) + E[log |da/du|]`` at ``u = mean + std noise``
        (Brax's tanh-normal entropy; it penalises saturated actions, which ``H(u)``
        alone rewards). Without ``noise`` a squashed one gives ``H(u)``."""
        log_std = self._log_std()
        h = jnp.sum(log_std + 0.5 * (1.0 + _LOG_2PI), axis=-1)
        if self.squash and noise is not None:
            u = self.mean + jnp.exp(log_std) * noise
            h = h + jnp.sum(log1m_tanh_sq(u), axis=-1)
        return h

    def mode(self) -> Array:
        """The mean ``[..., D]`` (pre-squash where ``squash``: ``tanh`` of it is the
        squashed mode's usual stand-in, the median)."""
        return self.mean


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
        ls_p, ls_q = p._log_std(), q._log_std()
        var_p, var_q = jnp.exp(2 * ls_p), jnp.exp(2 * ls_q)
        terms = ls_q - ls_p + (var_p + (p.mean - q.mean) ** 2) / (2 * var_q) - 0.5
        return jnp.sum(terms, axis=-1)
    raise TypeError(f"kl_divergence needs two distributions of one kind, got {type(p)}, "
                    f"{type(q)}")


def sample_action(
    dist: Categorical | DiagGaussian, key: PRNGKey, deterministic: bool = False
) -> tuple[Array, Array]:
    """An action (the mode if ``deterministic``, else a sample) and its log-probability.

    For a squashed ``DiagGaussian`` the action is the pre-squash ``u`` (see its docstring);
    ``env_action`` maps it into the environment's bounds.
    """
    a = dist.mode() if deterministic else dist.sample(key)
    return a, dist.log_prob(a)


def env_action(space: Discrete | Box, squash: bool = False) -> Callable[[Array], Array] | None:
    """The map from a learner's action to the environment's, applied at the boundary only.

    Discrete spaces: none (the action is the environment's). ``Box`` spaces: with
    ``squash``, ``u -> low + (tanh(u) + 1) (high - low) / 2`` (the bounds must be finite);
    without, ``a -> clip(a, low, high)``. The learner keeps (and scores) its own action, so
    its stored log-probability is that of what it sampled.

    Raises:
        ValueError: for ``squash`` on a ``Box`` with an infinite bound.
    """
    if isinstance(space, Discrete):
        if squash:
            raise ValueError("squash=True is for Box action spaces; this one is "
                             f"{space}")
        return None
    low, high = (np.asarray(b, np.float32) for b in space._bounds())
    if squash:
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(
                f"squash=True needs a bounded Box action space, but {space} has an "
                "infinite bound: use squash=False (actions clipped to the bounds) or "
                "rescale the environment's actions")
        half = (high - low) / 2.0
        if np.all(low == -1.0) and np.all(high == 1.0):
            return jnp.tanh
        lo, scale = jnp.asarray(low), jnp.asarray(half)
        return lambda u: lo + (jnp.tanh(u) + 1.0) * scale
    if not (np.any(np.isfinite(low)) or np.any(np.isfinite(high))):
        return None
    return lambda a: jnp.clip(a, low, high)
