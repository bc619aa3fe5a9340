"""Networks as ``Network(init, apply)`` pairs; flax.linen stays inside this file.

``init(key, dummy_obs) -> params`` and ``apply(params, obs) -> output`` where ``obs`` has
any leading batch shape ``[..., *obs_shape]``. Policy networks return a distribution
(``Categorical`` or ``DiagGaussian``); value networks return values ``[...]``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, cast

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from pgjax.distributions import Categorical, DiagGaussian, env_action, floor_probabilities
from pgjax.envs.spaces import Box, Discrete
from pgjax.types import Array, PRNGKey

Params = Any
ACTIVATIONS: dict[str, Callable[[Array], Array]] = {
    "tanh": jnp.tanh,
    "relu": jax.nn.relu,
    "elu": jax.nn.elu,
    "gelu": jax.nn.gelu,
    "swish": jax.nn.swish,
}
KERNEL_INITS = ("orthogonal", "lecun_uniform")
POLICY_STDS = ("param", "state")


class Network(NamedTuple):
    """A pair of pure functions: ``init(key, dummy_obs)`` and ``apply(params, obs)``."""

    init: Callable[[PRNGKey, Array], Params]
    apply: Callable[[Params, Array], Any]


def _flat(obs: Array, obs_ndim: int) -> Array:
    """Flatten the trailing ``obs_ndim`` observation axes into one feature axis."""
    obs = jnp.asarray(obs, jnp.float32)
    if obs_ndim == 0:
        return obs[..., None]
    return obs.reshape(obs.shape[: obs.ndim - obs_ndim] + (-1,))


def _activation(name: str) -> Callable[[Array], Array]:
    if name not in ACTIVATIONS:
        raise ValueError(f"activation={name!r} is not one of {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[name]


def orthogonal(scale: float) -> Callable[..., Array]:
    """Flax's orthogonal initialiser, run one matrix at a time under ``vmap``.

    Vmapping over seeds would otherwise batch the QR decomposition, and jaxlib's batched
    LAPACK kernels fan out on the CPU thread pool: two of them running at once (actor and
    critic) can each wait for the other's threads and deadlock on a 2-core machine.
    """
    base = nn.initializers.orthogonal(scale)

    def init(key: PRNGKey, shape: Sequence[int], dtype: Any = jnp.float32) -> Array:
        one = jax.custom_batching.sequential_vmap(lambda k: base(k, tuple(shape), dtype))
        return cast(Array, one(key))

    return init


def _kernel(kernel_init: str, scale: float) -> Callable[..., Array]:
    """``orthogonal(scale)`` or Brax's ``lecun_uniform`` (which ignores ``scale``)."""
    if kernel_init == "lecun_uniform":
        return nn.initializers.lecun_uniform()
    return orthogonal(scale)


class _MLP(nn.Module):
    hidden_sizes: Sequence[int]
    out_size: int
    activation: str
    out_scale: float
    kernel_init: str = "orthogonal"

    @nn.compact
    def __call__(self, x: Array) -> Array:
        act = ACTIVATIONS[self.activation]
        for size in self.hidden_sizes:
            x = act(nn.Dense(size, kernel_init=_kernel(self.kernel_init, float(np.sqrt(2))))(x))
        return nn.Dense(self.out_size, kernel_init=_kernel(self.kernel_init, self.out_scale))(x)


def _check_choice(name: str, value: str, choices: Sequence[str]) -> None:
    if value not in choices:
        raise ValueError(f"{name}={value!r} is not allowed; allowed: {list(choices)}")


def _mlp(
    obs_ndim: int, out_size: int, hidden_sizes: Sequence[int], activation: str,
    out_scale: float, kernel_init: str = "orthogonal",
) -> Network:
    _activation(activation)
    _check_choice("kernel_init", kernel_init, KERNEL_INITS)
    module = _MLP(tuple(int(h) for h in hidden_sizes), out_size, activation, out_scale,
                  kernel_init)

    def init(key: PRNGKey, dummy_obs: Array) -> Params:
        return module.init(key, _flat(dummy_obs, obs_ndim))

    def apply(params: Params, obs: Array) -> Array:
        return cast(Array, module.apply(params, _flat(obs, obs_ndim)))

    return Network(init, apply)


def _linear(obs_ndim: int, out_size: int, init_weights: Sequence[float] | None) -> Network:
    def init(key: PRNGKey, dummy_obs: Array) -> Params:
        num_features = _flat(dummy_obs, obs_ndim).shape[-1]
        if init_weights is None:
            w = jnp.zeros((num_features, out_size), jnp.float32)
        else:
            w = jnp.asarray(init_weights, jnp.float32)
            if w.size != num_features * out_size:
                raise ValueError(
                    f"init_weights has {w.size} values; this linear network needs "
                    f"{num_features} features x {out_size} outputs = {num_features * out_size}"
                )
            w = w.reshape(num_features, out_size)
        return {"w": w}

    def apply(params: Params, obs: Array) -> Array:
        # A broadcast multiply-sum rather than a matmul: under vmap over runs a matmul
        # becomes thousands of tiny batched GEMMs, which XLA on CPU runs one by one.
        x = _flat(obs, obs_ndim)
        return jnp.sum(x[..., :, None] * params["w"], axis=-2)

    return Network(init, apply)


def _categorical_head(net: Network, min_prob: float) -> Network:
    def apply(params: Params, obs: Array) -> Categorical:
        logits = net.apply(params, obs)
        if min_prob > 0.0:
            logits = floor_probabilities(logits, min_prob)
        return Categorical(logits)

    return Network(net.init, apply)


def make_linear_softmax(
    obs_shape: tuple[int, ...],
    num_actions: int,
    min_prob: float = 0.0,
    init_weights: Sequence[float] | None = None,
) -> Network:
    """Linear softmax policy: ``logits[a] = theta . phi(s, a)`` with ``phi(s, a) = obs (x) e_a``.

    The parameters are ``{"w": [num_features, num_actions]}``; ``theta`` flattened in
    row-major order. With the corridor's constant observation ``[1.0]`` the logits are
    ``theta`` itself, the book's features ``x(s, right) = [1, 0]``, ``x(s, left) = [0, 1]``.

    Args:
        obs_shape: observation shape.
        num_actions: number of discrete actions.
        min_prob: floor on every action probability (see ``floor_probabilities``).
        init_weights: initial ``theta`` (zeros by default).

    Returns:
        A ``Network`` whose ``apply(params, obs[..., *obs_shape])`` is a ``Categorical``.
    """
    _check_min_prob(min_prob, num_actions)
    return _categorical_head(_linear(len(obs_shape), num_actions, init_weights), min_prob)


def make_mlp_categorical(
    obs_shape: tuple[int, ...],
    num_actions: int,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    min_prob: float = 0.0,
) -> Network:
    """MLP softmax policy with orthogonal initialisation (output layer scaled 0.01).

    Returns:
        A ``Network`` whose ``apply(params, obs[..., *obs_shape])`` is a ``Categorical``.
    """
    _check_min_prob(min_prob, num_actions)
    net = _mlp(len(obs_shape), num_actions, hidden_sizes, activation, 0.01)
    return _categorical_head(net, min_prob)


class GaussianHead(NamedTuple):
    """How a network's output becomes a ``DiagGaussian`` over ``action_dim`` actions.

    Attributes:
        action_dim: ``D``.
        policy_std: ``"param"``: a learned state-independent log-std vector (parameter
            ``log_std``, starting at ``init_log_std``; fixed there if not ``learn_std``);
            ``"state"``: the network also outputs the std, ``softplus(x) + min_std`` as
            Brax's tanh-normal policies do.
        init_log_std: initial (or fixed) log-std of ``"param"``.
        min_std: the std's floor under ``"state"``.
        squash: tanh-squash the Gaussian (see ``DiagGaussian``).
        learn_std: learn the ``"param"`` log-std.
    """

    action_dim: int
    policy_std: str = "param"
    init_log_std: float = 0.0
    min_std: float = 1e-3
    squash: bool = False
    learn_std: bool = True

    @property
    def out_size(self) -> int:
        """The network outputs this head reads: ``D`` or ``2 D`` (``"state"``)."""
        return self.action_dim * (2 if self.policy_std == "state" else 1)

    def init(self) -> dict[str, Array]:
        """The head's own parameters (the ``"param"`` log-std), possibly empty."""
        if self.policy_std == "param" and self.learn_std:
            return {"log_std": jnp.full((self.action_dim,), self.init_log_std, jnp.float32)}
        return {}

    def __call__(self, params: Params, out: Array) -> DiagGaussian:
        """``out[..., out_size]`` -> the distribution over ``[..., D]``."""
        if self.policy_std == "state":
            mean, raw = out[..., : self.action_dim], out[..., self.action_dim :]
            log_std = jnp.log(jax.nn.softplus(raw) + self.min_std)
        else:
            mean = out
            log_std = params.get("log_std", jnp.full((self.action_dim,), self.init_log_std))
            log_std = jnp.broadcast_to(log_std, mean.shape)
        return DiagGaussian(mean, log_std, self.squash)


def _gaussian_head(net: Network, head: GaussianHead) -> Network:
    _check_choice("policy_std", head.policy_std, POLICY_STDS)

    def init(key: PRNGKey, dummy_obs: Array) -> Params:
        return {"net": net.init(key, dummy_obs), **head.init()}

    def apply(params: Params, obs: Array) -> DiagGaussian:
        return head(params, net.apply(params["net"], obs))

    return Network(init, apply)


def make_linear_gaussian(
    obs_shape: tuple[int, ...],
    action_dim: int,
    learn_std: bool = True,
    init_log_std: float = 0.0,
    squash: bool = False,
    policy_std: str = "param",
    min_std: float = 1e-3,
) -> Network:
    """Linear Gaussian policy: mean ``phi(s) . theta`` (zeros at init), std as ``GaussianHead``.

    Returns:
        A ``Network`` whose ``apply(params, obs[..., *obs_shape])`` is a ``DiagGaussian``
        over ``[..., action_dim]``.
    """
    head = GaussianHead(action_dim, policy_std, init_log_std, min_std, squash, learn_std)
    return _gaussian_head(_linear(len(obs_shape), head.out_size, None), head)


def make_mlp_gaussian(
    obs_shape: tuple[int, ...],
    action_dim: int,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    learn_std: bool = True,
    init_log_std: float = 0.0,
    squash: bool = False,
    policy_std: str = "param",
    min_std: float = 1e-3,
    kernel_init: str = "orthogonal",
) -> Network:
    """MLP Gaussian policy (orthogonal init with output scale 0.01, or Brax's
    ``lecun_uniform``), std as ``GaussianHead``.

    Returns:
        A ``Network`` whose ``apply(params, obs)`` is a ``DiagGaussian`` over
        ``[..., action_dim]``.
    """
    head = GaussianHead(action_dim, policy_std, init_log_std, min_std, squash, learn_std)
    net = _mlp(len(obs_shape), head.out_size, hidden_sizes, activation, 0.01, kernel_init)
    return _gaussian_head(net, head)


class _SharedMLP(nn.Module):
    hidden_sizes: Sequence[int]
    out_size: int
    activation: str
    kernel_init: str = "orthogonal"

    @nn.compact
    def __call__(self, x: Array) -> tuple[Array, Array]:
        act = ACTIVATIONS[self.activation]
        for size in self.hidden_sizes:
            x = act(nn.Dense(size, kernel_init=_kernel(self.kernel_init, float(np.sqrt(2))))(x))
        head = nn.Dense(self.out_size, kernel_init=_kernel(self.kernel_init, 0.01))(x)
        value = nn.Dense(1, kernel_init=_kernel(self.kernel_init, 1.0))(x)[..., 0]
        return head, value


def make_shared_actor_critic(
    observation_space: Discrete | Box,
    action_space: Discrete | Box,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    kernel_init: str = "orthogonal",
    gaussian: GaussianHead | None = None,
) -> Network:
    """One MLP torso with a policy head and a value head.

    Args:
        observation_space, action_space: the spaces.
        hidden_sizes, activation, kernel_init: the torso.
        gaussian: the head of a ``Box`` action space (default: a learned state-free
            log-std starting at 0); its ``action_dim`` is set from the space.

    Returns:
        A ``Network`` whose ``apply(params, obs[..., *obs_shape])`` is
        ``(distribution, value[...])``.
    """
    _activation(activation)
    _check_choice("kernel_init", kernel_init, KERNEL_INITS)
    obs_ndim = len(observation_space.shape)
    head: GaussianHead | None = None
    if isinstance(action_space, Discrete):
        out = action_space.n
    else:
        head = (gaussian or GaussianHead(0))._replace(action_dim=int(action_space.shape[0]))
        _check_choice("policy_std", head.policy_std, POLICY_STDS)
        out = head.out_size
    module = _SharedMLP(tuple(int(h) for h in hidden_sizes), out, activation, kernel_init)

    def init(key: PRNGKey, dummy_obs: Array) -> Params:
        params: dict[str, Any] = {"net": module.init(key, _flat(dummy_obs, obs_ndim))}
        return {**params, **(head.init() if head is not None else {})}

    def apply(params: Params, obs: Array) -> tuple[Any, Array]:
        out, value = cast(tuple[Array, Array],
                          module.apply(params["net"], _flat(obs, obs_ndim)))
        if head is None:
            return Categorical(out), value
        return head(params, out), value

    return Network(init, apply)


def make_linear_value(obs_shape: tuple[int, ...]) -> Network:
    """Linear state value ``v(s) = w . phi(s)`` (zeros at init); ``apply`` gives ``[...]``."""
    net = _linear(len(obs_shape), 1, None)
    return Network(net.init, lambda params, obs: net.apply(params, obs)[..., 0])


def make_mlp_value(
    obs_shape: tuple[int, ...], hidden_sizes: Sequence[int] = (64, 64), activation: str = "tanh",
    kernel_init: str = "orthogonal",
) -> Network:
    """MLP state value (orthogonal init with output scale 1, or ``lecun_uniform``);
    ``apply`` gives ``[...]``."""
    net = _mlp(len(obs_shape), 1, hidden_sizes, activation, 1.0, kernel_init)
    return Network(net.init, lambda params, obs: net.apply(params, obs)[..., 0])


def make_policy(
    observation_space: Discrete | Box,
    action_space: Discrete | Box,
    kind: str = "mlp",
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    min_prob: float = 0.0,
    init_weights: Sequence[float] | None = None,
    kernel_init: str = "orthogonal",
    gaussian: GaussianHead | None = None,
) -> Network:
    """The policy network for a pair of spaces: ``kind`` is ``"linear"`` or ``"mlp"``.

    Discrete action spaces get a softmax policy, ``Box`` spaces a Gaussian whose std and
    squashing ``gaussian`` describes (default: a learned state-free log std starting at 0,
    no squashing). This is the only place where the two cases differ.

    Raises:
        ValueError: for an unknown kind, or ``gaussian.squash`` on an unbounded ``Box``.
    """
    obs_shape = tuple(observation_space.shape)
    if kind not in ("linear", "mlp"):
        raise ValueError(f"policy kind={kind!r} is not one of ['linear', 'mlp']")
    if isinstance(action_space, Discrete):
        if gaussian is not None and gaussian.squash:
            env_action(action_space, squash=True)  # raises: squash needs a Box
        if kind == "linear":
            return make_linear_softmax(obs_shape, action_space.n, min_prob, init_weights)
        return make_mlp_categorical(obs_shape, action_space.n, hidden_sizes, activation, min_prob)
    (action_dim,) = action_space.shape
    g = (gaussian or GaussianHead(action_dim))._replace(action_dim=action_dim)
    env_action(action_space, g.squash)  # raises for squash on an unbounded Box
    if kind == "linear":
        return make_linear_gaussian(obs_shape, action_dim, g.learn_std, g.init_log_std,
                                    g.squash, g.policy_std, g.min_std)
    return make_mlp_gaussian(obs_shape, action_dim, hidden_sizes, activation, g.learn_std,
                             g.init_log_std, g.squash, g.policy_std, g.min_std, kernel_init)


def make_value(
    observation_space: Discrete | Box,
    kind: str = "mlp",
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    kernel_init: str = "orthogonal",
) -> Network:
    """The value network for an observation space: ``kind`` is ``"linear"`` or ``"mlp"``."""
    obs_shape = tuple(observation_space.shape)
    if kind == "linear":
        return make_linear_value(obs_shape)
    if kind == "mlp":
        return make_mlp_value(obs_shape, hidden_sizes, activation, kernel_init)
    raise ValueError(f"value kind={kind!r} is not one of ['linear', 'mlp']")


def _check_min_prob(min_prob: float, num_actions: int) -> None:
    if not 0.0 <= float(min_prob) < 1.0 / num_actions:
        raise ValueError(
            f"min_prob={min_prob!r} must be in [0, 1/{num_actions}) for {num_actions} actions"
        )


# -- policies with memory ---------------------------------------------------------------
CELLS = ("gru", "lstm")
Memory = Any  # a recurrent network's state: a pytree of ``[B, ...]`` arrays, zeros at start


class RecurrentNetwork(NamedTuple):
    """An actor-critic with memory, as pure functions.

    Attributes:
        init: ``init(key, dummy_obs[*obs_shape]) -> params``.
        initial_memory: ``initial_memory(B) -> memory`` (zeros: the state at every
            episode start).
        apply: ``apply(params, memory[B, ...], obs[B, *obs_shape]) -> (memory[B, ...],
            distribution over [B, ...], value[B])``: one step of ``B`` environments, the
            memory after seeing ``obs`` and the action distribution and value there.
    """

    init: Callable[[PRNGKey, Array], Params]
    initial_memory: Callable[[int], Memory]
    apply: Callable[[Params, Memory, Array], tuple[Memory, Any, Array]]


class _RecurrentBranch(nn.Module):
    """An MLP torso, a recurrent cell, then heads: ``(memory, x) -> (memory, outputs)``."""

    cell: str
    memory_size: int
    torso_sizes: Sequence[int]
    head_sizes: Sequence[int]
    out_sizes: Sequence[int]
    out_scales: Sequence[float]
    activation: str
    kernel_init: str

    @nn.compact
    def __call__(self, memory: Memory, x: Array) -> tuple[Memory, list[Array]]:
        act = ACTIVATIONS[self.activation]
        hidden = _kernel(self.kernel_init, float(np.sqrt(2)))
        for size in self.torso_sizes:
            x = act(nn.Dense(size, kernel_init=hidden)(x))
        cell = (nn.GRUCell(self.memory_size) if self.cell == "gru"
                else nn.OptimizedLSTMCell(self.memory_size))
        memory, y = cell(memory, x)
        outs = []
        for out, scale in zip(self.out_sizes, self.out_scales, strict=True):
            h = y
            for size in self.head_sizes:
                h = act(nn.Dense(size, kernel_init=hidden)(h))
            outs.append(nn.Dense(out, kernel_init=_kernel(self.kernel_init, scale))(h))
        return memory, outs


def make_recurrent_actor_critic(
    observation_space: Discrete | Box,
    action_space: Discrete | Box,
    cell: str = "gru",
    memory_size: int = 128,
    torso_sizes: Sequence[int] = (128,),
    head_sizes: Sequence[int] = (),
    activation: str = "tanh",
    kernel_init: str = "orthogonal",
    gaussian: GaussianHead | None = None,
    shared: bool = True,
) -> RecurrentNetwork:
    """A recurrent actor-critic: MLP torso, a GRU or LSTM cell (flax.linen), policy and
    value heads (each with ``head_sizes`` hidden layers).

    With ``shared`` one torso and cell feed both heads (PureJaxRL's ``ppo_rnn.py``);
    otherwise the value has its own torso and cell, and the memory is
    ``{"policy": ..., "value": ...}``.

    Args:
        observation_space, action_space: the spaces (any observation shape: it is
            flattened; a ``torso`` of convolutions is a later option).
        cell: ``"gru"`` or ``"lstm"``.
        memory_size: the cell's features ``H``.
        torso_sizes, head_sizes, activation, kernel_init: the dense layers (orthogonal
            init: hidden gain sqrt 2, policy output 0.01, value output 1).
        gaussian: the head of a ``Box`` action space (see ``make_shared_actor_critic``).
        shared: one torso and cell for both heads.

    Returns:
        A ``RecurrentNetwork``; its memory is ``[B, H]`` (GRU) or a pair of them (LSTM's
        ``(c, h)``), per branch.
    """
    _activation(activation)
    _check_choice("kernel_init", kernel_init, KERNEL_INITS)
    _check_choice("cell", cell, CELLS)
    obs_ndim = len(observation_space.shape)
    head: GaussianHead | None = None
    if isinstance(action_space, Discrete):
        out = int(action_space.n)
    else:
        head = (gaussian or GaussianHead(0))._replace(action_dim=int(action_space.shape[0]))
        _check_choice("policy_std", head.policy_std, POLICY_STDS)
        env_action(action_space, head.squash)  # raises for squash on an unbounded Box
        out = head.out_size

    def branch(outs: Sequence[int], scales: Sequence[float]) -> _RecurrentBranch:
        return _RecurrentBranch(cell, int(memory_size), tuple(int(s) for s in torso_sizes),
                                tuple(int(s) for s in head_sizes), tuple(outs),
                                tuple(scales), activation, kernel_init)

    if shared:
        modules = {"shared": branch((out, 1), (0.01, 1.0))}
    else:
        modules = {"policy": branch((out,), (0.01,)), "value": branch((1,), (1.0,))}

    def one_memory(batch: int) -> Memory:
        zeros = jnp.zeros((batch, int(memory_size)), jnp.float32)
        return zeros if cell == "gru" else (zeros, zeros)

    def initial_memory(batch: int) -> Memory:
        return {name: one_memory(batch) for name in modules}

    def init(key: PRNGKey, dummy_obs: Array) -> Params:
        x = _flat(dummy_obs, obs_ndim)[None]
        keys = dict(zip(modules, jax.random.split(key, len(modules)), strict=True))
        params: dict[str, Any] = {
            name: m.init(keys[name], one_memory(1), x) for name, m in modules.items()}
        return {**params, **(head.init() if head is not None else {})}

    def apply(params: Params, memory: Memory, obs: Array) -> tuple[Memory, Any, Array]:
        x = _flat(obs, obs_ndim)
        new: dict[str, Any] = {}
        outs: list[Array] = []
        for name, m in modules.items():
            new[name], o = cast(tuple[Memory, list[Array]],
                                m.apply(params[name], memory[name], x))
            outs.extend(o)
        logits, value = outs[0], outs[1][..., 0]
        dist = Categorical(logits) if head is None else head(params, logits)
        return new, dist, value

    return RecurrentNetwork(init, initial_memory, apply)
