"""Actor-critic learners on streaming rollouts: PPO (clipped or adaptive-KL) and A2C.

One Learner, ``make_actor_critic``, covers both: PPO takes several epochs of shuffled
minibatches of the importance-weighted surrogate; A2C (``objective="a2c"``) takes one
gradient step of ``-log pi(a | s) A`` on the whole batch. Advantages come from GAE or n-step
returns, both truncation-correct (a truncated step bootstraps from ``V(final_obs)``, a
terminated one never bootstraps). Optional: observation normalisation with running
statistics kept in the learner state (used identically when acting, evaluating and
exporting), reward scaling by the running std of the discounted return, and clipping.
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
from jax.flatten_util import ravel_pytree

from pgjax.algos.common import (
    OPTIMIZERS,
    NetworkSettings,
    check_minibatches,
    head_sizes_setting,
    learner_env_action,
    linear_decay,
    make_optimizer,
    memory_size_setting,
    policy_network,
    recurrent_act,
    sgd_epochs,
    value_network,
)
from pgjax.distributions import sample_action
from pgjax.envs.core import EnvSpec
from pgjax.nets import (
    Network,
    RecurrentNetwork,
    make_recurrent_actor_critic,
    make_shared_actor_critic,
)
from pgjax.normalize import RunningStats, init_stats, normalize, update_stats
from pgjax.returns import (
    batch_advantages_and_targets,
    explained_variance,
    normalize_advantages,
)
from pgjax.settings import check_fields, setting
from pgjax.types import Array, Learner, Metrics, PRNGKey, RunShape, Transition

OBJECTIVES = ("clip", "kl_penalty", "a2c")
ADVANTAGES = ("gae", "vtrace", "nstep")
RECOMPUTE = ("once", "epoch", "minibatch")
POLICIES = ("mlp", "gru", "lstm")


@dataclass(frozen=True)
class ActorCriticConfig(NetworkSettings):
    """Static settings of PPO / A2C (``pgjax algos ppo`` lists each with its meaning).

    The run's shape (environments, rollout length, number of updates) is not here: the
    trainer passes it to ``make_actor_critic``.
    """

    objective: str = setting("clip", "clip (PPO clipped surrogate), kl_penalty (adaptive "
                             "KL penalty) or a2c (plain advantage actor-critic)",
                             choices=OBJECTIVES)
    num_epochs: int = setting(4, "passes over each batch", low=1)
    num_minibatches: int = setting(4, "minibatches per epoch (must divide num_envs x "
                                   "num_steps)", low=1)
    advantage: str = setting("gae", "advantage estimator: gae, vtrace (r + gamma v_next - "
                             "V with v the lambda-returns: brax.training's) or nstep",
                             choices=ADVANTAGES)
    n_step: int = setting(5, "steps of the n-step return (advantage=nstep)", low=1)
    advantage_segment: int | None = setting(
        None, "steps of the segments advantages are computed over, each bootstrapping "
        "where it ends (brax.training's unroll_length; none: the whole rollout; must "
        "divide num_steps)", low=1)
    advantage_recompute: str = setting(
        "once", "when advantages and value targets are computed: once per update, at "
        "every epoch, or in every minibatch of whole segments (brax.training's), each "
        "time with the current critic", choices=RECOMPUTE)
    obs_stats_first: bool = setting(False, "update the observation statistics with the "
                                    "rollout before the update (brax.training's order) "
                                    "rather than after it")
    noise_per_epoch: bool = setting(False, "draw the squashed Gaussian's entropy-estimate "
                                    "noise again at every epoch (brax.training draws it "
                                    "per minibatch) rather than once per update")
    optimizer: str = setting("adam", "optax optimiser (after global-norm clipping)",
                             choices=OPTIMIZERS)
    normalize_advantages: bool = setting(True, "standardise advantages per minibatch")
    clip_value: bool = setting(True, "clip the value update around the old value")
    anneal_lr: bool = setting(True, "decay the learning rate linearly to 0 at the last "
                              "update of the run")
    target_kl: float | None = setting(None, "stop an update's epochs once the approximate "
                                      "KL exceeds 1.5x this (none: never)", low=0.0,
                                      low_open=True)
    normalize_observations: bool = setting(False, "normalise observations by running "
                                           "statistics")
    scale_rewards: bool = setting(False, "divide rewards by the running std of the "
                                  "discounted return")
    obs_clip: float = setting(10.0, "clip of normalised observations", low=0.0,
                              low_open=True)
    reward_clip: float = setting(10.0, "clip of scaled rewards", low=0.0, low_open=True)
    bootstrap_truncated: bool = setting(True, "bootstrap truncated steps from "
                                        "V(final_obs); false treats a time limit as a "
                                        "terminal state, for comparison")
    shared_network: bool = setting(False, "one torso with policy and value heads (with a "
                                   "recurrent policy: one torso and cell)")
    policy: str = setting("mlp", "policy network: mlp (no memory), gru or lstm (recurrent: "
                          "an MLP torso of hidden_sizes, a cell of memory_size, then the "
                          "heads; trained on whole sequences of environments)",
                          choices=POLICIES)
    memory_size: int = memory_size_setting()
    head_sizes: tuple[int, ...] = head_sizes_setting()
    sequence_length: int | None = setting(None, "steps a recurrent update backpropagates "
                                          "through, each sequence from the memory stored "
                                          "at its first step (none: the rollout length; "
                                          "must divide num_steps)", low=1)

    def __post_init__(self) -> None:
        check_fields(self)


@struct.dataclass
class ActorCriticHParams:
    """Numeric hyperparameters of PPO / A2C (a pytree: ``jax.vmap`` can sweep them)."""

    learning_rate: float | Array = setting(2.5e-4, "optimiser step size", low=0.0,
                                           low_open=True)
    gamma: float | Array = setting(0.99, "discount", low=0.0, high=1.0)
    gae_lambda: float | Array = setting(0.95, "GAE trace parameter", low=0.0, high=1.0)
    clip_eps: float | Array = setting(0.2, "PPO ratio clip", low=0.0, low_open=True)
    value_clip_eps: float | Array = setting(0.2, "value clip around the old value",
                                            low=0.0, low_open=True)
    entropy_coef: float | Array = setting(0.01, "entropy bonus weight", low=0.0)
    value_coef: float | Array = setting(0.5, "value loss weight", low=0.0)
    max_grad_norm: float | Array = setting(0.5, "global-norm gradient clip", low=0.0,
                                           low_open=True)
    kl_target: float | Array = setting(0.01, "target KL of the adaptive penalty", low=0.0,
                                       low_open=True)
    kl_coef: float | Array = setting(1.0, "initial KL penalty coefficient", low=0.0)
    reward_scale: float | Array = setting(1.0, "multiply rewards by this before learning "
                                          "(Brax's reward_scaling; before scale_rewards)",
                                          low=0.0, low_open=True)

    def __post_init__(self) -> None:
        check_fields(self)


class ActorCriticState(NamedTuple):
    """Learner state: both networks, the optimiser, statistics and counters.

    ``opt_state`` is the optimiser's state over the parameters raveled into one vector
    (``jax.flatten_util.ravel_pytree`` order): one vector makes the clipping and Adam a few
    fused kernels instead of several per leaf, a fifth of a minibatch step on a CPU.
    """

    params: Any
    opt_state: Any
    obs_stats: RunningStats
    return_stats: RunningStats
    discounted_return: Array
    kl_coef: Array
    num_updates: Array


def clipped_surrogate(ratio: Array, advantage: Array, clip_eps: float | Array) -> Array:
    """PPO's per-sample objective ``min(r A, clip(r, 1 - eps, 1 + eps) A)`` (maximised)."""
    return jnp.minimum(ratio * advantage, jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
                       * advantage)


def actor_critic_loss(
    params: Any,
    minibatch: dict[str, Array],
    hparams: ActorCriticHParams,
    apply_fn: Callable[[Any, Any], tuple[Any, Array]],
    objective: str = "clip",
    normalize_adv: bool = True,
    clip_value: bool = True,
    kl_coef: float | Array = 0.0,
    fresh: Callable[[Array], tuple[Array, Array]] | None = None,
) -> tuple[Array, Metrics]:
    """The PPO / A2C loss on one minibatch (minimised).

    Args:
        params: parameters passed to ``apply_fn``.
        minibatch: ``obs[M, ...]``, ``action[M, ...]``, ``log_prob[M]`` (behaviour
            policy), ``adv[M]``, ``target[M]`` (value targets) and ``value[M]`` (old values);
            for a squashed Gaussian policy also ``noise[M, D]`` (standard normal, for the
            entropy estimate).
        hparams: coefficients and clip sizes.
        apply_fn: ``apply_fn(params, minibatch["obs"]) -> (distribution, value[M])`` (a
            recurrent policy's ``obs`` is what ``replay_sequences`` reads, and ``[M]`` is
            ``[M, W]``: every other entry is ``[M, W]`` sequences too).
        objective: ``"clip"``, ``"kl_penalty"`` or ``"a2c"`` (``-log pi(a|s) A``).
        normalize_adv: standardise the minibatch's advantages.
        clip_value: clip the value prediction around the old value (not for A2C).
        kl_coef: the adaptive KL penalty's coefficient (``"kl_penalty"``).
        fresh: ``fresh(values) -> (adv, target)`` from the minibatch's own value
            predictions (without gradient), replacing ``adv``, ``target`` and ``value``
            (``advantage_recompute="minibatch"``: one pass of the critic serves both).

    Returns:
        ``(loss, metrics)`` with policy and value loss, entropy, approximate KL and the
        clip fraction.
    """
    dist, v = apply_fn(params, minibatch["obs"])
    metrics = {}
    if fresh is not None:
        old_v = jax.lax.stop_gradient(v)
        adv, target = fresh(old_v)
        minibatch = dict(minibatch, adv=adv, target=target, value=old_v)
        metrics["explained_variance"] = explained_variance(old_v.reshape(-1),
                                                           target.reshape(-1))
    logp = dist.log_prob(minibatch["action"])
    a = normalize_advantages(minibatch["adv"]) if normalize_adv else minibatch["adv"]
    log_ratio = logp - minibatch["log_prob"]
    ratio = jnp.exp(log_ratio)
    approx_kl = jnp.mean((ratio - 1.0) - log_ratio)
    if objective == "clip":
        pg_loss = -jnp.mean(clipped_surrogate(ratio, a, hparams.clip_eps))
    elif objective == "kl_penalty":
        pg_loss = -jnp.mean(ratio * a) + kl_coef * approx_kl
    else:
        pg_loss = -jnp.mean(logp * a)
    v_loss = (v - minibatch["target"]) ** 2
    if clip_value and objective != "a2c":
        old = minibatch["value"]
        v_clip = old + jnp.clip(v - old, -hparams.value_clip_eps, hparams.value_clip_eps)
        v_loss = jnp.maximum(v_loss, (v_clip - minibatch["target"]) ** 2)
    v_loss = 0.5 * jnp.mean(v_loss)
    # a squashed Gaussian's entropy is estimated with the minibatch's noise (see
    # DiagGaussian.entropy); other distributions have it in closed form
    entropy = jnp.mean(dist.entropy(minibatch["noise"]) if "noise" in minibatch
                       else dist.entropy())
    loss = pg_loss + hparams.value_coef * v_loss - hparams.entropy_coef * entropy
    clip_frac = jnp.mean(jnp.abs(ratio - 1.0) > hparams.clip_eps)
    return loss, {"policy_loss": pg_loss, "value_loss": v_loss, "entropy": entropy,
                  "approx_kl": approx_kl, "clip_fraction": clip_frac, **metrics}


def _obs_stats(state: ActorCriticState) -> RunningStats:
    """Where an actor-critic state keeps its observation statistics
    (``Learner.observation_stats``)."""
    return state.obs_stats


class ActorCriticNets(NamedTuple):
    """The networks of an actor-critic learner: policy and value (both heads of one
    torso with ``shared_network``), and the map of its actions to the environment's."""

    policy: Network
    value: Network
    shared: Network | None
    env_action: Any

    def policy_params(self, params: Any) -> Any:
        return params["shared"] if self.shared is not None else params["policy"]

    def value_params(self, params: Any) -> Any:
        return params["shared"] if self.shared is not None else params["value"]

    def policy_and_value(self, params: Any, obs: Array) -> tuple[Any, Array]:
        """Both heads; with a shared torso one pass gives both (the loss needs both)."""
        if self.shared is not None:
            return self.shared.apply(params["shared"], obs)  # type: ignore[no-any-return]
        return self.policy.apply(params["policy"], obs), self.value.apply(params["value"], obs)


def actor_critic_nets(cfg: ActorCriticConfig, spec: EnvSpec) -> ActorCriticNets:
    """The networks ``cfg`` describes for ``spec``'s spaces."""
    if cfg.shared_network:
        env_action = learner_env_action(cfg, spec)  # raises for squash on an unbounded Box
        shared = make_shared_actor_critic(spec.observation_space, spec.action_space,
                                          cfg.hidden_sizes, cfg.activation, cfg.kernel_init,
                                          cfg.gaussian_head(), cfg.conv())
        return ActorCriticNets(Network(shared.init, lambda p, o: shared.apply(p, o)[0]),
                               Network(shared.init, lambda p, o: shared.apply(p, o)[1]),
                               shared, env_action)
    policy = policy_network(cfg, spec)
    value = value_network(cfg, spec)
    return ActorCriticNets(policy, value, None, learner_env_action(cfg, spec))


def _optimizer(cfg: ActorCriticConfig, h: ActorCriticHParams, lr_scale: Array
               ) -> optax.GradientTransformation:
    return make_optimizer(cfg.optimizer, h.learning_rate * lr_scale, h.max_grad_norm)


def _prepare(cfg: ActorCriticConfig, state: ActorCriticState, obs: Array) -> Array:
    """The observations the networks see (normalised when ``normalize_observations``)."""
    if not cfg.normalize_observations:
        return obs
    return normalize(state.obs_stats, obs, cfg.obs_clip)


def scaled_rewards(state: ActorCriticState, batch: Transition, gamma: float | Array,
                   reward_clip: float) -> tuple[Array, RunningStats, Array]:
    """Rewards ``[T, B]`` divided by the running std of the discounted return (which
    continues across rollouts, restarting where an episode ends), clipped; the updated
    statistics and the returns carried to the next rollout."""

    def body(acc: Array, xs: tuple[Array, Array]) -> tuple[Array, Array]:
        r, done = xs
        acc = acc * gamma + r
        return jnp.where(done, 0.0, acc), acc

    done = batch.terminated | batch.truncated
    last, returns = jax.lax.scan(body, state.discounted_return, (batch.reward, done))
    stats = update_stats(state.return_stats, returns.reshape(-1))
    scaled = jnp.clip(batch.reward / jnp.sqrt(stats.var + 1e-8), -reward_clip, reward_clip)
    return scaled, stats, last


def _init(cfg: ActorCriticConfig, nets: ActorCriticNets | RecurrentNetwork, spec: EnvSpec,
          num_envs: int, key: PRNGKey, hparams: ActorCriticHParams) -> ActorCriticState:
    dummy = spec.observation_space.dummy()
    k_pi, k_v = jax.random.split(key)
    if isinstance(nets, RecurrentNetwork):
        params = nets.init(k_pi, dummy)
    elif nets.shared is not None:
        params = {"shared": nets.policy.init(k_pi, dummy)}
    else:
        params = {"policy": nets.policy.init(k_pi, dummy),
                  "value": nets.value.init(k_v, dummy)}
    return ActorCriticState(
        params=params,
        opt_state=_optimizer(cfg, hparams, jnp.ones(())).init(ravel_pytree(params)[0]),
        obs_stats=init_stats(tuple(spec.observation_space.shape)),
        return_stats=init_stats(()),
        discounted_return=jnp.zeros((num_envs,)),
        kl_coef=jnp.asarray(hparams.kl_coef, jnp.float32),
        num_updates=jnp.zeros((), jnp.int32),
    )


def _flat_batch(obs: Array, batch: Transition, adv: Array, targets: Array, values: Array
                ) -> dict[str, Array]:
    """The ``[T, B]`` batch as ``[T * B]`` rows for the minibatch epochs."""
    n = adv.size
    return {
        "obs": obs.reshape((n,) + obs.shape[2:]),
        "action": batch.action.reshape((n,) + batch.action.shape[2:]),
        "log_prob": batch.log_prob.reshape(n),
        "adv": adv.reshape(n),
        "target": targets.reshape(n),
        "value": values.reshape(n),
    }


def adapted_kl_coef(kl: Array, kl_coef: Array, kl_target: float | Array) -> Array:
    """The adaptive KL penalty's coefficient: doubled above 1.5 x the target, halved below
    the target / 1.5 (Schulman et al. 2017)."""
    return jnp.where(kl > 1.5 * kl_target, kl_coef * 2.0,
                     jnp.where(kl < kl_target / 1.5, kl_coef / 2.0, kl_coef))


def replay_sequences(net: RecurrentNetwork, params: Any, memory: Any, obs: Array,
                     done: Array) -> tuple[Any, Array]:
    """Replay ``S`` sequences of ``W`` steps through a recurrent network, batch-major.

    Step ``t`` of a sequence sees ``obs[:, t]`` with memory ``m_t``; then
    ``m_{t+1} = cell(m_t, obs_t)``, reset to zeros where ``done[:, t]`` (the episode ended
    on that step), exactly as the rollout carried it.

    Args:
        net: the network.
        params: its parameters.
        memory: ``[S, ...]`` the memory at each sequence's first step.
        obs: ``[S, W, *obs_shape]``.
        done: ``[S, W]`` the step ended its episode (terminated or truncated).

    Returns:
        ``(the distribution over [S, W, ...], value [S, W])``.
    """

    return net.sequence(params, memory, obs, done)


def _sequences(x: Array, window: int) -> Array:
    """``[T, B, ...]`` -> ``[T / W * B, W, ...]``: each environment's rollout cut into
    sequences of ``W`` steps (window-major, then environment)."""
    t, b = x.shape[:2]
    x = x.reshape((t // window, window, b) + x.shape[2:])
    return jnp.swapaxes(x, 1, 2).reshape((t // window * b, window) + x.shape[3:])


def _sequence_batch(obs: Array, batch: Transition, adv: Array, targets: Array,
                    values: Array, window: int) -> dict[str, Any]:
    """The ``[T, B]`` batch as ``[S, W]`` sequences for the minibatch epochs; ``obs`` is
    what ``replay_sequences`` reads: the observations, each sequence's first memory and
    where episodes ended."""
    t, b = adv.shape
    done = batch.terminated | batch.truncated
    first = jax.tree.map(lambda m: m[::window].reshape((t // window * b,) + m.shape[2:]),
                         batch.memory)
    seq = functools.partial(_sequences, window=window)
    return {"obs": (seq(obs), first, seq(done)), "action": seq(batch.action),
            "log_prob": seq(batch.log_prob), "adv": seq(adv), "target": seq(targets),
            "value": seq(values)}


def _recurrent_values(net: RecurrentNetwork, params: Any, memory: Any, obs: Array,
                      final_obs: Array) -> tuple[Array, Array]:
    """Values ``[T, B]`` of the observations with the memory each was seen with, and of
    the observations each step really reached (``final_obs``) with the memory after the
    step: a truncated episode bootstraps from its real last observation and the state it
    had there."""
    t, b = jax.tree.leaves(memory)[0].shape[:2]

    def flat(x: Array) -> Array:
        return x.reshape((t * b,) + x.shape[2:])

    after, _, values = net.apply(params, jax.tree.map(flat, memory), flat(obs))
    _, _, next_values = net.apply(params, after, flat(final_obs))
    return values.reshape(t, b), next_values.reshape(t, b)


def fresh_advantages(cfg: ActorCriticConfig, nets: ActorCriticNets, params: Any,
                     hparams: ActorCriticHParams, obs: Array, last_obs: Array,
                     rewards: Array, terminated: Array, truncated: Array,
                     truncated_values: Array, segment: int | None = None,
                     values: Array | None = None) -> tuple[Array, Array, Array]:
    """Advantages, value targets and values ``[T, B]`` with the critic of ``params`` (no
    gradient flows through them).

    Args:
        obs: ``[T, B, *obs_shape]`` the observations the network sees (normalised).
        last_obs: ``[B, *obs_shape]`` the observation the last step reached.
        rewards, terminated, truncated: ``[T, B]``.
        truncated_values: ``[T, B]`` ``V(final_obs)``, read only where a step before the
            last one is truncated (computed once per update: the critic at the update's
            start); every other bootstrap uses the current critic: ``V(obs[t + 1])`` is
            ``V(final_obs[t])`` wherever the episode goes on.
        segment: ``batch_advantages_and_targets``' segment.
        values: ``[T, B]`` the critic's values of ``obs`` when already computed.
    """
    p = jax.lax.stop_gradient(nets.value_params(params))
    values = nets.value.apply(p, obs) if values is None else values
    last = nets.value.apply(p, last_obs)
    following = jnp.where(truncated[:-1], truncated_values[:-1], values[1:])
    next_values = jnp.concatenate([following, last[None]])
    adv, targets = batch_advantages_and_targets(
        rewards, values, next_values, terminated, truncated, hparams.gamma,
        hparams.gae_lambda, cfg.advantage, cfg.n_step, segment)
    return adv, targets, values


def truncated_values(value_fn: Callable[[Array], Array], final_obs: Array,
                     truncated: Array) -> Array:
    """``V(final_obs)`` ``[T, B]`` where ``truncated`` (zeros elsewhere: nothing else
    reads them). A time limit ends at most about one episode per environment and rollout,
    so the critic sees only up to ``B`` gathered observations; a rollout with more
    truncations computes all ``T x B`` (``lax.cond``)."""
    t, b = truncated.shape
    flat_obs = final_obs.reshape((t * b,) + final_obs.shape[2:])
    flat = truncated.reshape(-1)
    count = jnp.sum(flat, dtype=jnp.int32)

    def few(_: None) -> Array:
        index = jnp.nonzero(flat, size=b, fill_value=0)[0]
        found = jnp.arange(b) < count
        values = jnp.where(found, value_fn(flat_obs[index]), 0.0)
        return jnp.zeros((t * b,), values.dtype).at[index].add(values)

    def every(_: None) -> Array:
        return jnp.where(flat, value_fn(flat_obs), 0.0)

    return jax.lax.cond(count > b, every, few, None).reshape(t, b)


def _segment_batch(obs: Array, final_obs: Array, batch: Transition, rewards: Array,
                   terminated: Array, next_values: Array, window: int) -> dict[str, Array]:
    """The ``[T, B]`` batch as ``[S, W]`` segments (``S = T / W x B``) with what each
    minibatch needs to compute its own advantages (``advantage_recompute="minibatch"``)."""
    seq = functools.partial(_sequences, window=window)
    return {"obs": seq(obs), "last_obs": seq(final_obs)[:, -1], "action": seq(batch.action),
            "log_prob": seq(batch.log_prob), "reward": seq(rewards),
            "terminated": seq(terminated), "truncated": seq(batch.truncated),
            "truncated_value": seq(next_values)}


def _update(cfg: ActorCriticConfig, nets: ActorCriticNets | RecurrentNetwork,
            num_iterations: int, state: ActorCriticState, batch: Transition, key: PRNGKey,
            hparams: ActorCriticHParams) -> tuple[ActorCriticState, Metrics]:
    n = batch.reward.size
    if cfg.normalize_observations and cfg.obs_stats_first:
        state = state._replace(obs_stats=update_stats(
            state.obs_stats, batch.obs.reshape((n,) + batch.obs.shape[2:])))
    obs = _prepare(cfg, state, batch.obs)
    final_obs = _prepare(cfg, state, batch.final_obs)
    batch = batch._replace(reward=batch.reward * hparams.reward_scale)
    rewards, return_stats, disc_ret = batch.reward, state.return_stats, state.discounted_return
    if cfg.scale_rewards:
        rewards, return_stats, disc_ret = scaled_rewards(state, batch, hparams.gamma,
                                                         cfg.reward_clip)
    terminated = batch.terminated
    if not cfg.bootstrap_truncated:
        terminated = terminated | batch.truncated
    refresh = fresh_minibatch = None
    values: Array | None
    if isinstance(nets, RecurrentNetwork):
        values, next_values = _recurrent_values(nets, state.params, batch.memory, obs,
                                                final_obs)
    elif cfg.advantage_recompute == "minibatch":
        # every minibatch computes its own: only the time limits' bootstraps come first
        values = None
        next_values = truncated_values(
            lambda o: nets.value.apply(nets.value_params(state.params), o), final_obs,
            batch.truncated & ~terminated)
    else:
        values = nets.value.apply(nets.value_params(state.params), obs)
        next_values = nets.value.apply(nets.value_params(state.params), final_obs)
    if values is not None:
        adv, targets = batch_advantages_and_targets(
            rewards, values, next_values, terminated, batch.truncated, hparams.gamma,
            hparams.gae_lambda, cfg.advantage, cfg.n_step, cfg.advantage_segment)
    if isinstance(nets, RecurrentNetwork):
        assert values is not None
        flat = _sequence_batch(obs, batch, adv, targets, values,
                               cfg.sequence_length or adv.shape[0])
        net = nets

        def apply_fn(params: Any, inputs: tuple[Array, Any, Array]) -> tuple[Any, Array]:
            seq_obs, first, done = inputs
            return replay_sequences(net, params, first, seq_obs, done)
    elif cfg.advantage_recompute == "minibatch":
        flat = _segment_batch(obs, final_obs, batch, rewards, terminated, next_values,
                              cfg.advantage_segment or batch.reward.shape[0])
        apply_fn = nets.policy_and_value  # type: ignore[assignment]
        ac_nets = nets

        def fresh_minibatch(params: Any, mb: dict[str, Array]
                            ) -> Callable[[Array], tuple[Array, Array]]:
            # each minibatch is [S, W] whole segments: time-major, one column each
            def tm(x: Array) -> Array:
                return jnp.swapaxes(x, 0, 1)

            def fresh(values: Array) -> tuple[Array, Array]:
                a, g, _ = fresh_advantages(
                    cfg, ac_nets, params, hparams, tm(mb["obs"]), mb["last_obs"],
                    tm(mb["reward"]), tm(mb["terminated"]), tm(mb["truncated"]),
                    tm(mb["truncated_value"]), values=tm(values))
                return tm(a), tm(g)

            return fresh
    else:
        assert values is not None
        flat = _flat_batch(obs, batch, adv, targets, values)
        apply_fn = nets.policy_and_value  # type: ignore[assignment]
        if cfg.advantage_recompute == "epoch":
            ac_nets, truncated = nets, batch.truncated

            def refresh(theta: Array, data: dict[str, Array], epoch: Array
                        ) -> dict[str, Array]:
                def recompute(d: dict[str, Array]) -> dict[str, Array]:
                    a, g, v = fresh_advantages(cfg, ac_nets, unravel(theta), hparams, obs,
                                               final_obs[-1], rewards, terminated,
                                               truncated, next_values, cfg.advantage_segment)
                    return dict(d, adv=a.reshape(n), target=g.reshape(n), value=v.reshape(n))

                # epoch 0's critic is the one the batch's advantages were computed with
                return jax.lax.cond(epoch > 0, recompute, lambda d: d, data)
    if cfg.squash and cfg.noise_per_epoch:  # a draw per epoch, picked at its start
        key, k_noise = jax.random.split(key)
        flat["noise"] = jax.random.normal(k_noise, (cfg.num_epochs,) + flat["action"].shape)
        inner = refresh

        def refresh(theta: Array, data: dict[str, Array], epoch: Array
                    ) -> dict[str, Array]:
            data = dict(data, noise=data["noise"][epoch])
            return data if inner is None else inner(theta, data, epoch)
    elif cfg.squash:  # one draw per update, fixed across its epochs
        key, k_noise = jax.random.split(key)
        flat["noise"] = jax.random.normal(k_noise, flat["action"].shape)
    frac = jnp.ones(())
    if cfg.anneal_lr:
        frac = linear_decay(state.num_updates, num_iterations)
    kl_coef = state.kl_coef
    flat_params, unravel = ravel_pytree(state.params)

    def loss_fn(theta: Array, mb: dict[str, Array]) -> tuple[Array, Metrics]:
        params = unravel(theta)
        fresh = None if fresh_minibatch is None else fresh_minibatch(params, mb)
        return actor_critic_loss(params, mb, hparams, apply_fn, cfg.objective,
                                 cfg.normalize_advantages, cfg.clip_value, kl_coef, fresh)

    stop = None
    if cfg.target_kl is not None:
        limit = 1.5 * cfg.target_kl
        stop = lambda info: info["approx_kl"] > limit  # noqa: E731
    flat_params, opt_state, metrics = sgd_epochs(
        loss_fn, flat_params, state.opt_state, _optimizer(cfg, hparams, frac), flat, key,
        cfg.num_epochs, cfg.num_minibatches, stop, refresh)
    metrics.pop("loss")
    if values is not None:  # (minibatch recomputation reports the minibatches' mean)
        metrics["explained_variance"] = explained_variance(values.reshape(n),
                                                           targets.reshape(n))
    metrics["learning_rate"] = hparams.learning_rate * frac
    if cfg.objective == "kl_penalty":
        kl_coef = adapted_kl_coef(metrics["approx_kl"], kl_coef, hparams.kl_target)
        metrics["kl_coef"] = kl_coef
    obs_stats = state.obs_stats
    if cfg.normalize_observations and not cfg.obs_stats_first:
        obs_stats = update_stats(obs_stats, batch.obs.reshape((n,) + batch.obs.shape[2:]))
    new = ActorCriticState(unravel(flat_params), opt_state, obs_stats, return_stats,
                           disc_ret, kl_coef, state.num_updates + 1)
    return new, metrics


def make_actor_critic(spec: EnvSpec, config: ActorCriticConfig, shape: RunShape) -> Learner:
    """Build PPO or A2C for an environment spec and a run shape (streaming rollouts).

    Args:
        spec: observation and action spaces.
        config: static settings.
        shape: the run's shape: reward scaling keeps one discounted return per
            environment, the minibatches must divide ``num_envs * num_steps``, and the
            learning rate anneals over ``num_iterations`` updates.

    Returns:
        A ``Learner`` with ``rollout_mode="stream"``.

    With ``policy="gru"`` or ``"lstm"`` the policy has memory (``make_recurrent``).

    Raises:
        ValueError: for minibatches that do not divide the batch.
    """
    cfg = config
    check_advantage_settings(cfg, shape)
    if cfg.policy != "mlp":
        return make_recurrent(spec, cfg, shape)
    if cfg.advantage_recompute != "minibatch":
        check_minibatches(cfg.num_minibatches, shape, "num_minibatches")
    nets = actor_critic_nets(cfg, spec)

    def distribution(state: ActorCriticState, obs: Any) -> Any:
        return nets.policy.apply(nets.policy_params(state.params), _prepare(cfg, state, obs))

    def value_fn(state: ActorCriticState, obs: Any) -> Array:
        return nets.value.apply(nets.value_params(state.params), _prepare(cfg, state, obs))

    def act(key: PRNGKey, state: ActorCriticState, obs: Any, deterministic: bool = False
            ) -> tuple[Array, Array]:
        return sample_action(distribution(state, obs), key, deterministic)

    return Learner(init=functools.partial(_init, cfg, nets, spec, int(shape.num_envs)),
                   act=act,
                   update=functools.partial(_update, cfg, nets, int(shape.num_iterations)),
                   rollout_mode="stream", distribution=distribution, value=value_fn,
                   spec=spec, env_action=nets.env_action,
                   observation_stats=_obs_stats if cfg.normalize_observations else None)


def check_advantage_settings(cfg: ActorCriticConfig, shape: RunShape) -> None:
    """``ValueError`` unless ``advantage_segment`` divides the rollout and, with
    ``advantage_recompute="minibatch"``, ``num_minibatches`` divides its segments; a
    recurrent policy takes only ``advantage_recompute="once"``."""
    segment = cfg.advantage_segment
    if cfg.advantage_recompute == "once":
        check_windows("advantage_segment", segment, shape, None, "")
        return
    if cfg.policy != "mlp":
        raise ValueError(f"advantage_recompute={cfg.advantage_recompute!r} is not allowed "
                         f"with policy={cfg.policy!r}: a recurrent policy's advantages are "
                         "computed once per update (allowed: 'once')")
    check_windows("advantage_segment", segment, shape,
                  cfg.num_minibatches if cfg.advantage_recompute == "minibatch" else None,
                  "segments of advantage_recompute='minibatch'")


def check_windows(name: str, value: int | None, shape: RunShape,
                  num_minibatches: int | None, what: str) -> int:
    """The window ``W`` a setting cuts each environment's rollout into (``None``: the whole
    rollout); ``ValueError`` unless it divides ``num_steps`` and, when minibatches are
    sets of whole windows (``num_minibatches`` given), they divide the
    ``num_envs x num_steps / W`` windows."""
    window = int(value or shape.num_steps)
    if shape.num_steps % window:
        raise ValueError(f"{name}={value} does not divide num_steps={shape.num_steps}; "
                         "choose a divisor of the rollout length (none: the whole rollout)")
    count = shape.num_envs * (shape.num_steps // window)
    if num_minibatches is not None and count % int(num_minibatches):
        raise ValueError(
            f"num_minibatches={num_minibatches} does not divide the {count} {what} "
            f"(num_envs x num_steps / {name} = {shape.num_envs} x {shape.num_steps} / "
            f"{window}): minibatches are whole windows of environments; choose a divisor")
    return window


def check_sequences(cfg: ActorCriticConfig, shape: RunShape) -> int:
    """The sequence length ``W`` of a recurrent update; ``ValueError`` unless it divides
    the rollout and ``num_minibatches`` divides the ``num_envs x num_steps / W``
    sequences (a minibatch is a set of whole sequences, never shuffled steps)."""
    return check_windows("sequence_length", cfg.sequence_length, shape,
                         cfg.num_minibatches, "sequences of a recurrent update")


def make_recurrent(spec: EnvSpec, config: ActorCriticConfig, shape: RunShape) -> Learner:
    """PPO or A2C with a recurrent policy (``policy="gru"`` or ``"lstm"``).

    The memory lives in the rollout carry, starts at zeros and is reset to zeros where an
    episode ends (terminated or truncated, so also at every automatic reset); each step
    stores the memory its action was chosen with. The update replays whole sequences:
    minibatches are sets of ``sequence_length``-step sequences of environments, each from
    the memory stored at its first step, with backpropagation through the sequence. A
    truncated step bootstraps from the value of its real final observation with the
    memory after that step.

    Returns:
        A ``Learner`` with ``initial_memory`` (its ``act`` takes and returns the memory);
        ``distribution`` is ``None``: the policy is not a function of one observation.
    """
    cfg = config
    check_sequences(cfg, shape)
    net = make_recurrent_actor_critic(spec.observation_space, spec.action_space, cfg.policy,
                                      cfg.memory_size, cfg.hidden_sizes, cfg.head_sizes,
                                      cfg.activation, cfg.kernel_init, cfg.gaussian_head(),
                                      cfg.shared_network, cfg.conv())

    def act(key: PRNGKey, state: ActorCriticState, obs: Any, deterministic: bool = False,
            memory: Any = None) -> tuple[Array, Array, Any]:
        return recurrent_act(net, state.params, key, _prepare(cfg, state, obs),
                             deterministic, memory, cfg.policy)

    return Learner(init=functools.partial(_init, cfg, net, spec, int(shape.num_envs)),
                   act=act,
                   update=functools.partial(_update, cfg, net, int(shape.num_iterations)),
                   rollout_mode="stream", spec=spec,
                   env_action=learner_env_action(cfg, spec),
                   observation_stats=_obs_stats if cfg.normalize_observations else None,
                   initial_memory=net.initial_memory)
