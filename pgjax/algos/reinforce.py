"""The REINFORCE family: likelihood-ratio policy gradients as one Learner.

Estimators (``ReinforceConfig.estimator``):

* ``"return"``: each step weighted by the whole return ``R(tau)`` (Williams 1992).
* ``"reward_to_go"``: each step weighted by ``G_t``.

Baselines (``ReinforceConfig.baseline``, one ``Baseline`` abstraction used by both update
paths): ``"none"``, ``"learned"`` (a linear or MLP ``b(s)`` fitted to the weights by
regression: the "vanilla policy gradient"), or ``"average"`` (the running mean of the
weights, as in the gradient bandit of Sutton & Barto section 2.8). With a learned
baseline, a truncated episode bootstraps its returns from ``b(final_obs)``; a terminated
one never does.

Updates are either one per batch of episodes (``per_step_updates=False``) with the
unbiased estimator ``(1/N) sum_episodes sum_t w_t grad log pi(a_t | s_t)``, or, as in the
book's pseudocode, one per time step inside each episode (``per_step_updates=True``).
The Monte-Carlo gradient estimator on its own is ``pgjax.estimators.estimate_gradient``.

With ``policy="gru"`` or ``"lstm"`` the policy has memory: each episode starts from zeros,
the rollout carries the memory step by step, and the batch update replays every episode
from its start (backpropagation through the whole episode). The baseline stays a
function of the current observation (any such function leaves the estimator unbiased).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from pgjax.algos.common import (
    OPTIMIZERS,
    NetworkSettings,
    head_sizes_setting,
    learner_env_action,
    make_optimizer,
    memory_size_setting,
    policy_network,
    recurrent_act,
)
from pgjax.distributions import sample_action
from pgjax.envs.core import EnvSpec
from pgjax.envs.spaces import Box
from pgjax.estimators import ESTIMATORS, step_weights
from pgjax.nets import (
    CELLS,
    ConvSpec,
    Network,
    RecurrentNetwork,
    make_recurrent_actor_critic,
    make_value,
)
from pgjax.ops import block_length, global_norm, masked_mean, scan_blocks
from pgjax.settings import check_fields, setting
from pgjax.types import Array, Learner, Metrics, PRNGKey, RunShape, Transition

BASELINES = ("none", "learned", "average")


@dataclass(frozen=True)
class ReinforceConfig(NetworkSettings):
    """Static settings (shapes, branches) of the REINFORCE learner (``pgjax algos
    reinforce`` lists them)."""

    estimator: str = setting("reward_to_go", "step weights: return (R(tau)) or "
                             "reward_to_go (G_t)", choices=ESTIMATORS)
    baseline: str = setting("learned", "baseline: none, learned b(s) or average of the "
                            "weights", choices=BASELINES)
    policy: str = setting("mlp", "policy network: linear, mlp (no memory), gru or lstm "
                          "(recurrent: an MLP torso of hidden_sizes, a cell of memory_size, "
                          "then the head; each episode replayed from its start)",
                          choices=("linear", "mlp") + CELLS)
    memory_size: int = memory_size_setting()
    head_sizes: tuple[int, ...] = head_sizes_setting()
    baseline_net: str = setting("mlp", "learned baseline network", choices=("linear", "mlp"))
    optimizer: str = setting("adam", "policy optimiser (sgd reproduces the book)",
                             choices=OPTIMIZERS)
    baseline_optimizer: str = setting("adam", "baseline optimiser", choices=OPTIMIZERS)
    per_step_updates: bool = setting(False, "one update per time step (the book) instead "
                                     "of one per batch")
    discount_weights: bool = setting(False, "multiply step t's weight by gamma^t (the "
                                     "book's factor)")
    normalize_advantages: bool = setting(False, "standardise the weights over the batch "
                                         "(batch updates)")
    baseline_epochs: int = setting(1, "regression steps on the baseline per batch", low=1)
    min_prob: float = setting(0.0, "floor on action probabilities (discrete actions)",
                              low=0.0, high=1.0, high_open=True)
    policy_init: tuple[float, ...] | None = setting(None, "initial weights of a linear "
                                                    "policy, flattened (none: zeros)")
    bootstrap_truncated: bool = setting(True, "bootstrap truncated episodes from the "
                                        "learned baseline")

    def __post_init__(self) -> None:
        check_fields(self)
        if self.policy in CELLS:
            for name, value, plain in (("per_step_updates", self.per_step_updates, False),
                                       ("policy_init", self.policy_init, None),
                                       ("min_prob", self.min_prob, 0.0)):
                if value != plain:
                    raise ValueError(
                        f"{name}={value!r} is not allowed with policy={self.policy!r}: a "
                        "recurrent policy is updated once per batch of whole episodes, "
                        f"replayed from their start (allowed: {name}={plain!r})")


@struct.dataclass
class ReinforceHParams:
    """Numeric hyperparameters (a pytree: ``jax.vmap`` can sweep any of them)."""

    learning_rate: float | Array = setting(1e-2, "policy step size", low=0.0, low_open=True)
    baseline_learning_rate: float | Array = setting(1e-2, "baseline step size", low=0.0,
                                                    low_open=True)
    gamma: float | Array = setting(0.99, "discount", low=0.0, high=1.0)
    entropy_coef: float | Array = setting(0.0, "entropy bonus weight", low=0.0)
    max_grad_norm: float | Array | None = setting(None, "global-norm gradient clip (none: "
                                                  "no clipping)", low=0.0, low_open=True)

    def __post_init__(self) -> None:
        check_fields(self)


class Baseline(NamedTuple):
    """A baseline ``b(s)`` for the likelihood-ratio estimator, as pure functions.

    Attributes:
        init: ``init(key, hparams) -> state``.
        value: ``value(state, obs[..., *obs_shape]) -> b[...]``.
        fit: ``fit(state, obs[N, ...], weights[N], mask[N], hparams, num_epochs) ->
            (state, loss)``; rows outside ``mask`` are ignored, and a mask without any
            row leaves the state unchanged.
        fit_first: fit on the step's weights before using ``b`` (the running average,
            as in the book's companion code) rather than after (a learned ``b(s)``).
    """

    init: Callable[[PRNGKey, Any], Any]
    value: Callable[[Any, Any], Array]
    fit: Callable[[Any, Any, Array, Array, Any, int], tuple[Any, Array]]
    fit_first: bool = False


def make_baseline(kind: str, spec: EnvSpec, net: str = "mlp",
                  hidden_sizes: tuple[int, ...] = (64, 64), activation: str = "tanh",
                  optimizer: str = "adam", kernel_init: str = "orthogonal",
                  conv: ConvSpec | None = None) -> Baseline:
    """The baseline of ``kind`` (``"none"``, ``"learned"`` or ``"average"``).

    A learned baseline is the value network ``net`` regressed on the weights with
    ``optimizer`` at ``hparams.baseline_learning_rate`` (after ``conv``'s convolutions
    when given: image observations); the average is the running mean of all weights seen.
    """
    zero = jnp.zeros((), jnp.float32)
    if kind == "none":
        return Baseline(lambda key, h: (), lambda s, obs: zero,
                        lambda s, obs, w, mask, h, n: (s, zero))
    if kind == "average":

        def fit_average(s: tuple[Array, Array], obs: Any, w: Array, mask: Array, h: Any,
                        num_epochs: int) -> tuple[tuple[Array, Array], Array]:
            mean, count = s
            count = count + jnp.sum(mask)
            mean = mean + jnp.sum(jnp.where(mask, w - mean, 0.0)) / jnp.maximum(count, 1.0)
            return (mean, count), zero

        return Baseline(lambda key, h: (zero, zero), lambda s, obs: s[0], fit_average,
                        fit_first=True)
    value = make_value(spec.observation_space, net, hidden_sizes, activation, kernel_init,
                       conv if net == "mlp" else None)
    dummy = spec.observation_space.dummy()

    def tx(h: Any) -> optax.GradientTransformation:
        return make_optimizer(optimizer, h.baseline_learning_rate, h.max_grad_norm)

    def init(key: PRNGKey, h: Any) -> tuple[Any, Any]:
        params = value.init(key, dummy)
        return params, tx(h).init(params)

    def loss_fn(params: Any, obs: Any, w: Array, mask: Array) -> Array:
        return 0.5 * masked_mean((value.apply(params, obs) - w) ** 2, mask)

    def fit_learned(s: tuple[Any, Any], obs: Any, w: Array, mask: Array, h: Any,
                    num_epochs: int) -> tuple[tuple[Any, Any], Array]:
        def step(c: tuple[Any, Any], _: None) -> tuple[tuple[Any, Any], Array]:
            params, opt = c
            loss, g = jax.value_and_grad(loss_fn)(params, obs, w, mask)
            upd, opt = tx(h).update(g, opt, params)
            return (optax.apply_updates(params, upd), opt), loss

        new, losses = jax.lax.scan(step, s, None, num_epochs)
        # an all-padding step must not move Adam's moments or the parameters
        new = jax.tree.map(lambda a, b: jnp.where(jnp.any(mask), a, b), new, s)
        return new, losses[0]

    return Baseline(init, lambda s, obs: value.apply(s[0], obs), fit_learned)


def baseline_step(baseline: Baseline, state: Any, obs: Any, weights: Array, mask: Array,
                  hparams: Any, num_epochs: int = 1) -> tuple[Array, Any, Array]:
    """The baseline values for ``weights`` and the fitted baseline, in the baseline's order.

    Returns:
        ``(b[...], new_state, loss)``: ``b`` from before the fit for a learned baseline,
        after it for the running average.
    """
    if baseline.fit_first:
        state, loss = baseline.fit(state, obs, weights, mask, hparams, num_epochs)
        return jnp.broadcast_to(baseline.value(state, obs), weights.shape), state, loss
    b = jnp.broadcast_to(baseline.value(state, obs), weights.shape)
    state, loss = baseline.fit(state, obs, weights, mask, hparams, num_epochs)
    return b, state, loss


class ReinforceState(NamedTuple):
    """Learner state: policy parameters, their optimiser state and the baseline's state."""

    policy_params: Any
    policy_opt_state: Any
    baseline: Any


class _Parts(NamedTuple):
    """What REINFORCE's pieces share: the settings, the policy (``memory`` for a
    recurrent one, ``policy`` otherwise), the baseline."""

    cfg: ReinforceConfig
    policy: Network | None
    baseline: Any
    learned: bool
    dummy_obs: Any
    memory: RecurrentNetwork | None = None


def _policy_tx(m: _Parts, h: ReinforceHParams) -> optax.GradientTransformation:
    return make_optimizer(m.cfg.optimizer, h.learning_rate, h.max_grad_norm)

def _init(m: _Parts, key: PRNGKey, hparams: ReinforceHParams) -> ReinforceState:
    k_pi, k_b = jax.random.split(key)
    net = m.memory if m.memory is not None else m.policy
    assert net is not None
    pp = net.init(k_pi, m.dummy_obs)
    return ReinforceState(pp, _policy_tx(m, hparams).init(pp), m.baseline.init(k_b, hparams))

def _act(m: _Parts, key: PRNGKey, state: ReinforceState, obs: Any,
         deterministic: bool = False, memory: Any = None) -> tuple[Any, ...]:
    if m.memory is not None:
        return recurrent_act(m.memory, state.policy_params, key, obs, deterministic, memory,
                             m.cfg.policy)
    assert m.policy is not None
    return sample_action(m.policy.apply(state.policy_params, obs), key, deterministic)

def _scores(m: _Parts, p: Any, obs: Any, action: Array, done: Array | None
            ) -> tuple[Array, Array]:
    """``(log pi(a|.)[...], entropy[...])`` of the batch's steps: of each observation
    alone, or, for a policy with memory, of ``[T, N]`` whole episodes replayed from the
    initial memory (``done[T, N]`` resets it after an episode's last step)."""
    if m.memory is None:
        assert m.policy is not None
        dist = m.policy.apply(p, obs)
        return dist.log_prob(action), dist.entropy()
    assert done is not None

    def swap(x: Array) -> Array:
        return jnp.swapaxes(x, 0, 1)

    dist, _ = m.memory.sequence(p, m.memory.initial_memory(done.shape[1]), swap(obs),
                                swap(done))
    return swap(dist.log_prob(swap(action))), swap(dist.entropy())

def _weights(m: _Parts, state: ReinforceState, batch: Transition,
             hparams: ReinforceHParams) -> tuple[Array, Array]:
    """Step weights and gamma^t factors; truncated steps bootstrap from the baseline."""
    fv = None
    if m.learned and m.cfg.bootstrap_truncated:
        fv = jax.lax.stop_gradient(m.baseline.value(state.baseline, batch.final_obs))
    return step_weights(batch, hparams.gamma, m.cfg.estimator, fv, m.cfg.discount_weights)

def _policy_step(m: _Parts, pp: Any, opt: Any, obs: Any, action: Array, adv: Array, valid: Array,
                num_episodes: int, entropy_denominator: Array, hparams: ReinforceHParams,
                done: Array | None = None) -> tuple[Any, Any, Array]:
    """One optimiser step on ``-(1/N) sum valid A log pi - c H``; where no step is
    valid the parameters and optimiser state are kept. Returns ``[grad norm,
    policy loss, entropy]``."""

    def loss_fn(p: Any) -> tuple[Array, tuple[Array, Array]]:
        log_prob, entropy = _scores(m, p, obs, action, done)
        pg = -jnp.sum(jnp.where(valid, adv * log_prob, 0.0)) / num_episodes
        ent = jnp.sum(jnp.where(valid, entropy, 0.0)) / entropy_denominator
        return pg - hparams.entropy_coef * ent, (pg, ent)

    grads, (pg, ent) = jax.grad(loss_fn, has_aux=True)(pp)
    upd, new_opt = _policy_tx(m, hparams).update(grads, opt, pp)
    new_pp = optax.apply_updates(pp, upd)
    pp, opt = jax.tree.map(lambda a, b: jnp.where(jnp.any(valid), a, b),
                           (new_pp, new_opt), (pp, opt))
    return pp, opt, jnp.stack([global_norm(grads), pg, ent])

def _batch_update(m: _Parts, state: ReinforceState, batch: Transition, hparams: ReinforceHParams
                 ) -> tuple[ReinforceState, Metrics]:
    num_episodes = batch.reward.shape[1]
    w, disc = _weights(m, state, batch, hparams)
    b, b_state, b_loss = baseline_step(m.baseline, state.baseline, batch.obs, w,
                                       batch.valid, hparams, m.cfg.baseline_epochs)
    adv = jax.lax.stop_gradient(disc * (w - b))
    if m.cfg.normalize_advantages:
        mu = masked_mean(adv, batch.valid)
        sd = jnp.sqrt(masked_mean((adv - mu) ** 2, batch.valid))
        adv = (adv - mu) / (sd + 1e-8)
    num_valid = jnp.maximum(jnp.sum(batch.valid), 1).astype(jnp.float32)
    pp, p_opt, sums = _policy_step(m, state.policy_params, state.policy_opt_state, batch.obs,
                                  batch.action, adv, batch.valid, num_episodes, num_valid,
                                  hparams, batch.terminated | batch.truncated)
    metrics = {"policy_loss": sums[1], "baseline_loss": b_loss, "entropy": sums[2],
               "grad_norm": sums[0]}
    return ReinforceState(pp, p_opt, b_state), metrics

def _per_step_update(m: _Parts, state: ReinforceState, batch: Transition, hparams: ReinforceHParams
                    ) -> tuple[ReinforceState, Metrics]:
    num_episodes = batch.reward.shape[1]
    w, disc = _weights(m, state, batch, hparams)

    def body(s: ReinforceState, xs: tuple[Any, ...]) -> tuple[ReinforceState, Array]:
        # Per-step sums [grad norm, policy loss, entropy, baseline loss].
        obs, action, w_t, disc_t, valid = xs
        b, b_state, b_loss = baseline_step(m.baseline, s.baseline, obs, w_t, valid, hparams)
        adv = jax.lax.stop_gradient(disc_t * (w_t - b))
        pp, p_opt, sums = _policy_step(m, s.policy_params, s.policy_opt_state, obs, action,
                                      adv, valid, num_episodes,
                                      jnp.asarray(num_episodes, jnp.float32), hparams)
        sums = jnp.concatenate([sums, (b_loss * jnp.any(valid))[None]])
        return ReinforceState(pp, p_opt, b_state), sums

    xs = (batch.obs, batch.action, w, disc, batch.valid)
    num_steps = batch.reward.shape[0]

    # Valid steps form a prefix in episode mode: stop at the first block that starts
    # with padding only (masked steps inside a block leave the state unchanged).
    block = block_length(num_steps)

    def go_on(i: Array, _: ReinforceState) -> Array:
        return jnp.any(batch.valid[jnp.minimum(i * block, num_steps - 1)])

    def fold(acc: Array, sums: Array, _: Array) -> Array:
        return jnp.concatenate([jnp.maximum(acc[:1], sums[:, 0].max()),
                                acc[1:] + sums[:, 1:].sum(0)])

    # Metrics are summed inside the loop: evaluating the policy on the whole padded
    # batch afterwards would cost more than the updates themselves.
    new, _, acc = scan_blocks(body, state, xs, num_steps, go_on, fold=fold,
                              initial=jnp.zeros((4,), jnp.float32))
    num_valid = jnp.maximum(jnp.sum(batch.valid), 1).astype(jnp.float32)
    num_updates = jnp.maximum(jnp.sum(jnp.any(batch.valid, axis=1)), 1).astype(jnp.float32)
    metrics = {
        "policy_loss": acc[1],
        "baseline_loss": acc[3] / num_updates,
        "entropy": acc[2] * num_episodes / num_valid,
        "grad_norm": acc[0],
    }
    return new, metrics

def _update(m: _Parts, state: ReinforceState, batch: Transition, key: PRNGKey,
            hparams: ReinforceHParams) -> tuple[ReinforceState, Metrics]:
    if m.cfg.per_step_updates:
        return _per_step_update(m, state, batch, hparams)
    return _batch_update(m, state, batch, hparams)


def make_reinforce(spec: EnvSpec, config: ReinforceConfig, shape: RunShape) -> Learner:
    """Build the REINFORCE learner for an environment spec.

    Args:
        spec: observation and action spaces.
        config: static settings.
        shape: the run's shape (REINFORCE needs nothing from it beyond the rollout the
            trainer gives it: whole episodes of up to ``num_steps`` steps).

    Returns:
        A ``Learner`` (episode-mode rollouts); with a recurrent policy it has
        ``initial_memory`` and its ``act`` takes and returns the memory.
    """
    cfg = config
    memory = policy = None
    if cfg.policy in CELLS:
        # the actor-critic's cell with one torso; its value head is left untrained (the
        # baseline is its own network of the observation)
        memory = make_recurrent_actor_critic(spec.observation_space, spec.action_space,
                                             cfg.policy, cfg.memory_size, cfg.hidden_sizes,
                                             cfg.head_sizes, cfg.activation,
                                             cfg.kernel_init, cfg.gaussian_head(), True,
                                             cfg.conv())
    else:
        policy = reinforce_policy(spec, cfg)
    sizes = cfg.value_hidden_sizes if cfg.value_hidden_sizes is not None else cfg.hidden_sizes
    baseline = make_baseline(cfg.baseline, spec, cfg.baseline_net, sizes, cfg.activation,
                             cfg.baseline_optimizer, cfg.kernel_init, cfg.conv())
    learned = cfg.baseline == "learned"
    m = _Parts(cfg, policy, baseline, learned, spec.observation_space.dummy(), memory)
    distribution = None if policy is None else (
        lambda s, o: policy.apply(s.policy_params, o))

    return Learner(init=functools.partial(_init, m), act=functools.partial(_act, m),
                   update=functools.partial(_update, m), rollout_mode="episodes",
                   distribution=distribution,
                   value=(lambda s, o: baseline.value(s.baseline, o)) if learned else None,
                   spec=spec, env_action=learner_env_action(cfg, spec),
                   initial_memory=None if memory is None else memory.initial_memory)


def reinforce_policy(spec: EnvSpec, config: ReinforceConfig | None = None) -> Network:
    """The policy network ``make_reinforce`` builds for ``spec`` and ``config``."""
    cfg = config or ReinforceConfig()
    if cfg.policy_init is not None and isinstance(spec.action_space, Box):
        raise ValueError("policy_init is not allowed for continuous actions: it sets the "
                         "weights of a linear softmax policy")
    return policy_network(cfg, spec, cfg.policy, cfg.min_prob, cfg.policy_init)
