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
from pgjax.ops import reset_memory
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


TORSOS = ("mlp", "cnn", "nature_cnn")


class ConvSpec(NamedTuple):
    """Convolutions before the dense layers, for image observations ``[H, W, C]``: one
    layer per entry (ReLU, ``VALID`` padding), then the features flattened.

    ``TORSOS``' presets: ``"cnn"`` is Young & Tian's MinAtar baseline (one 3x3 conv of 16,
    stride 1), ``"nature_cnn"`` Mnih et al.'s (32 8x8 stride 4, 64 4x4 stride 2, 64 3x3
    stride 1) for larger frames.
    """

    channels: tuple[int, ...]
    kernels: tuple[int, ...]
    strides: tuple[int, ...]


CONV_PRESETS = {"cnn": ConvSpec((16,), (3,), (1,)),
                "nature_cnn": ConvSpec((32, 64, 64), (8, 4, 3), (4, 2, 1))}


def conv_spec(torso: str, channels: Sequence[int] | None = None,
              kernels: Sequence[int] | None = None, strides: Sequence[int] | None = None
              ) -> ConvSpec | None:
    """The convolutions of ``torso`` (``None`` for ``"mlp"``), the preset's layers with
    any of ``channels``, ``kernels``, ``strides`` replaced (all of one length)."""
    _check_choice("torso", torso, TORSOS)
    if torso == "mlp":
        return None
    base = CONV_PRESETS[torso]
    spec = ConvSpec(*(tuple(int(v) for v in (given if given is not None else default))
                      for given, default in ((channels, base.channels),
                                             (kernels, base.kernels),
                                             (strides, base.strides))))
    if len({len(spec.channels), len(spec.kernels), len(spec.strides)}) != 1:
        raise ValueError(f"conv_channels={list(spec.channels)}, conv_kernels="
                         f"{list(spec.kernels)} and conv_strides={list(spec.strides)} must "
                         "have one entry per convolution each")
    return spec


def check_conv(conv: ConvSpec, obs_shape: tuple[int, ...]) -> tuple[int, ...]:
    """The ``[H', W', C']`` after ``conv`` on frames ``obs_shape``; ``ValueError`` naming
    the shapes for an observation that is not ``[H, W, C]`` or a kernel larger than what
    reaches it."""
    if len(obs_shape) != 3:
        raise ValueError(f"a convolutional torso needs image observations [H, W, C]; this "
                         f"environment's observations have shape {tuple(obs_shape)} (use "
                         "torso='mlp' for vectors)")
    h, w, c = obs_shape
    for i, (ch, k, st) in enumerate(zip(conv.channels, conv.kernels, conv.strides,
                                        strict=True)):
        if k > h or k > w:
            raise ValueError(f"convolution {i} has a {k}x{k} kernel but its input is "
                             f"{h}x{w} (frames {tuple(obs_shape)}); choose conv_kernels "
                             f"and conv_strides that fit")
        h, w, c = (h - k) // st + 1, (w - k) // st + 1, ch
    return h, w, c


def patches(x: Array, kernel: int, stride: int) -> Array:
    """The ``kernel x kernel`` windows of frames ``x[..., H, W, C]`` at ``stride`` (no
    padding), each flattened in ``(row, column, channel)`` order: ``[..., H', W', k k C]``
    with ``H' = (H - k) // stride + 1`` (likewise ``W'``).

    Plain slices: a convolution is then one matrix product whose gradient is one too.
    XLA's CPU convolution is several times slower, and slower still inside a loop such
    as the update's minibatch scan (its kernel gradient most of all).
    """
    rows = (x.shape[-3] - kernel) // stride + 1
    cols = (x.shape[-2] - kernel) // stride + 1
    return jnp.concatenate(
        [x[..., i:i + stride * (rows - 1) + 1:stride, j:j + stride * (cols - 1) + 1:stride, :]
         for i in range(kernel) for j in range(kernel)], axis=-1)


class _ConvLayer(nn.Module):
    """A ``VALID`` convolution with ``flax.linen.Conv``'s parameters (``kernel[k, k, C,
    F]``, ``bias[F]``) and results, computed as windows times the flattened kernel."""

    features: int
    kernel: int
    stride: int
    kernel_init: Callable[..., Array]

    @nn.compact
    def __call__(self, x: Array) -> Array:
        k = self.kernel
        w = self.param("kernel", self.kernel_init, (k, k, x.shape[-1], self.features))
        b = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        return patches(x, k, self.stride) @ w.reshape(-1, self.features) + b


class _Conv(nn.Module):
    spec: ConvSpec
    kernel_init: str = "orthogonal"

    @nn.compact
    def __call__(self, x: Array) -> Array:
        x = jnp.asarray(x, jnp.float32)
        init = _kernel(self.kernel_init, float(np.sqrt(2)))
        for i, (ch, k, st) in enumerate(zip(self.spec.channels, self.spec.kernels,
                                            self.spec.strides, strict=True)):
            x = jax.nn.relu(_ConvLayer(ch, k, st, init, name=f"Conv_{i}")(x))
        return x.reshape(x.shape[:-3] + (-1,))


def _features(x: Array, obs_ndim: int, conv: ConvSpec | None) -> Array:
    """What the dense layers see: flattened observations, or a convolutional torso's
    output (computed inside the module that owns it)."""
    return jnp.asarray(x, jnp.float32) if conv is not None else _flat(x, obs_ndim)


class _MLP(nn.Module):
    hidden_sizes: Sequence[int]
    out_size: int
    activation: str
    out_scale: float
    kernel_init: str = "orthogonal"
    conv: ConvSpec | None = None

    @nn.compact
    def __call__(self, x: Array) -> Array:
        act = ACTIVATIONS[self.activation]
        if self.conv is not None:
            x = _Conv(self.conv, self.kernel_init)(x)
        for size in self.hidden_sizes:
            x = act(nn.Dense(size, kernel_init=_kernel(self.kernel_init, float(np.sqrt(2))))(x))
        return nn.Dense(self.out_size, kernel_init=_kernel(self.kernel_init, self.out_scale))(x)


def _check_choice(name: str, value: str, choices: Sequence[str]) -> None:
    if value not in choices:
        raise ValueError(f"{name}={value!r} is not allowed; allowed: {list(choices)}")


def _mlp(
    obs_ndim: int, out_size: int, hidden_sizes: Sequence[int], activation: str,
    out_scale: float, kernel_init: str = "orthogonal", conv: ConvSpec | None = None,
) -> Network:
    _activation(activation)
    _check_choice("kernel_init", kernel_init, KERNEL_INITS)
    module = _MLP(tuple(int(h) for h in hidden_sizes), out_size, activation, out_scale,
                  kernel_init, conv)

    def init(key: PRNGKey, dummy_obs: Array) -> Params:
        return module.init(key, _features(dummy_obs, obs_ndim, conv))

    def apply(params: Params, obs: Array) -> Array:
        return cast(Array, module.apply(params, _features(obs, obs_ndim, conv)))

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
    conv: ConvSpec | None = None,
) -> Network:
    """MLP softmax policy with orthogonal initialisation (output layer scaled 0.01),
    after ``conv``'s convolutions when given.

    Returns:
        A ``Network`` whose ``apply(params, obs[..., *obs_shape])`` is a ``Categorical``.
    """
    _check_min_prob(min_prob, num_actions)
    net = _mlp(len(obs_shape), num_actions, hidden_sizes, activation, 0.01, conv=conv)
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
    conv: ConvSpec | None = None,
) -> Network:
    """MLP Gaussian policy (orthogonal init with output scale 0.01, or Brax's
    ``lecun_uniform``), std as ``GaussianHead``, after ``conv``'s convolutions when given.

    Returns:
        A ``Network`` whose ``apply(params, obs)`` is a ``DiagGaussian`` over
        ``[..., action_dim]``.
    """
    head = GaussianHead(action_dim, policy_std, init_log_std, min_std, squash, learn_std)
    net = _mlp(len(obs_shape), head.out_size, hidden_sizes, activation, 0.01, kernel_init,
               conv)
    return _gaussian_head(net, head)


class _SharedMLP(nn.Module):
    hidden_sizes: Sequence[int]
    out_size: int
    activation: str
    kernel_init: str = "orthogonal"
    conv: ConvSpec | None = None

    @nn.compact
    def __call__(self, x: Array) -> tuple[Array, Array]:
        act = ACTIVATIONS[self.activation]
        if self.conv is not None:
            x = _Conv(self.conv, self.kernel_init)(x)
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
    conv: ConvSpec | None = None,
) -> Network:
    """One MLP torso (after ``conv``'s convolutions when given) with a policy head and a
    value head.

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
    if conv is not None:
        check_conv(conv, tuple(observation_space.shape))
    module = _SharedMLP(tuple(int(h) for h in hidden_sizes), out, activation, kernel_init,
                        conv)

    def init(key: PRNGKey, dummy_obs: Array) -> Params:
        params: dict[str, Any] = {"net": module.init(key, _features(dummy_obs, obs_ndim,
                                                                    conv))}
        return {**params, **(head.init() if head is not None else {})}

    def apply(params: Params, obs: Array) -> tuple[Any, Array]:
        out, value = cast(tuple[Array, Array],
                          module.apply(params["net"], _features(obs, obs_ndim, conv)))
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
    kernel_init: str = "orthogonal", conv: ConvSpec | None = None,
) -> Network:
    """MLP state value (orthogonal init with output scale 1, or ``lecun_uniform``), after
    ``conv``'s convolutions when given; ``apply`` gives ``[...]``."""
    net = _mlp(len(obs_shape), 1, hidden_sizes, activation, 1.0, kernel_init, conv)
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
    conv: ConvSpec | None = None,
) -> Network:
    """The policy network for a pair of spaces: ``kind`` is ``"linear"`` or ``"mlp"``
    (an MLP after ``conv``'s convolutions when given: image observations).

    Discrete action spaces get a softmax policy, ``Box`` spaces a Gaussian whose std and
    squashing ``gaussian`` describes (default: a learned state-free log std starting at 0,
    no squashing). This is the only place where the two cases differ.

    Raises:
        ValueError: for an unknown kind, or ``gaussian.squash`` on an unbounded ``Box``.
    """
    obs_shape = tuple(observation_space.shape)
    if kind not in ("linear", "mlp"):
        raise ValueError(f"policy kind={kind!r} is not one of ['linear', 'mlp']")
    if conv is not None:
        if kind == "linear":
            raise ValueError("a convolutional torso needs policy='mlp' (a linear policy "
                             "has no torso)")
        check_conv(conv, obs_shape)
    if isinstance(action_space, Discrete):
        if gaussian is not None and gaussian.squash:
            env_action(action_space, squash=True)  # raises: squash needs a Box
        if kind == "linear":
            return make_linear_softmax(obs_shape, action_space.n, min_prob, init_weights)
        return make_mlp_categorical(obs_shape, action_space.n, hidden_sizes, activation, min_prob,
                                    conv)
    (action_dim,) = action_space.shape
    g = (gaussian or GaussianHead(action_dim))._replace(action_dim=action_dim)
    env_action(action_space, g.squash)  # raises for squash on an unbounded Box
    if kind == "linear":
        return make_linear_gaussian(obs_shape, action_dim, g.learn_std, g.init_log_std,
                                    g.squash, g.policy_std, g.min_std)
    return make_mlp_gaussian(obs_shape, action_dim, hidden_sizes, activation, g.learn_std,
                             g.init_log_std, g.squash, g.policy_std, g.min_std, kernel_init,
                             conv)


def make_value(
    observation_space: Discrete | Box,
    kind: str = "mlp",
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    kernel_init: str = "orthogonal",
    conv: ConvSpec | None = None,
) -> Network:
    """The value network for an observation space: ``kind`` is ``"linear"`` or ``"mlp"``
    (after ``conv``'s convolutions when given)."""
    obs_shape = tuple(observation_space.shape)
    if kind == "linear":
        return make_linear_value(obs_shape)
    if kind == "mlp":
        if conv is not None:
            check_conv(conv, obs_shape)
        return make_mlp_value(obs_shape, hidden_sizes, activation, kernel_init, conv)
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
        sequence: ``sequence(params, memory[S, ...], obs[S, W, *obs_shape], done[S, W])
            -> (distribution over [S, W, ...], value[S, W])``: ``S`` sequences of ``W``
            steps from their first memory, the memory reset to zeros after a step where
            ``done``. The torso and heads run on all steps at once, only the cell step by
            step (``apply``'s results, in one pass).
    """

    init: Callable[[PRNGKey, Array], Params]
    initial_memory: Callable[[int], Memory]
    apply: Callable[[Params, Memory, Array], tuple[Memory, Any, Array]]
    sequence: Callable[[Params, Memory, Array, Array], tuple[Any, Array]]


def _blocks_orthogonal(blocks: int) -> Callable[..., Array]:
    """An init of a ``[H, blocks H]`` recurrent kernel: ``blocks`` orthogonal ``[H, H]``
    matrices side by side (each gate's recurrent kernel as flax's cells draw it)."""
    base = orthogonal(1.0)

    def init(key: PRNGKey, shape: Sequence[int], dtype: Any = jnp.float32) -> Array:
        rows, cols = int(shape[0]), int(shape[1])
        keys = jax.random.split(key, blocks)
        return jnp.concatenate([base(k, (rows, cols // blocks), dtype) for k in keys], axis=1)

    return init


class _Cell(nn.Module):
    """A GRU or LSTM cell with flax.linen's equations (``nn.GRUCell``,
    ``nn.OptimizedLSTMCell``; inputs lecun-normal, each gate's recurrent kernel
    orthogonal, biases zero), its gates' weights in one matrix each, and its input
    projection a method of its own: a sequence projects all its steps at once and runs
    only the recurrent part step by step. GRU: ``r, z = sigmoid(x W_r + h U_r), ...``,
    ``n = tanh(x W_n + r (h U_n + b_n))``, ``h' = (1 - z) n + z h``; LSTM: ``i, f, o``
    sigmoid, ``g`` tanh, ``c' = f c + i g``, ``h' = o tanh(c')``."""

    kind: str
    features: int

    def setup(self) -> None:
        gates = 3 if self.kind == "gru" else 4
        self.inputs = nn.Dense(gates * self.features, use_bias=self.kind == "gru")
        self.hidden = nn.Dense(gates * self.features, use_bias=True,
                               kernel_init=_blocks_orthogonal(gates))

    def project(self, x: Array) -> Array:
        """The input's share of every gate, ``[..., gates H]`` (any leading axes)."""
        return cast(Array, self.inputs(x))

    def step(self, memory: Memory, px: Array) -> tuple[Memory, Array]:
        """One step from the projected input ``px[B, gates H]``: ``(memory, output)``."""
        hh = self.features
        if self.kind == "gru":
            h = memory
            ph = self.hidden(h)
            r = jax.nn.sigmoid(px[..., :hh] + ph[..., :hh])
            z = jax.nn.sigmoid(px[..., hh:2 * hh] + ph[..., hh:2 * hh])
            n = jnp.tanh(px[..., 2 * hh:] + r * ph[..., 2 * hh:])
            new = (1.0 - z) * n + z * h
            return new, new
        c, h = memory
        g = px + self.hidden(h)
        i, f = jax.nn.sigmoid(g[..., :hh]), jax.nn.sigmoid(g[..., hh:2 * hh])
        cand, o = jnp.tanh(g[..., 2 * hh:3 * hh]), jax.nn.sigmoid(g[..., 3 * hh:])
        c = f * c + i * cand
        h = o * jnp.tanh(c)
        return (c, h), h


class _RecurrentBranch(nn.Module):
    """An MLP torso, a recurrent cell, then heads: ``(memory, x) -> (memory, outputs)``.

    The parts are methods too, so that a sequence runs the torso, the cell's input
    projection and the heads on all its steps at once and only the cell's recurrent part
    step by step (``embed``, ``cell_step``, ``read``).
    """

    cell: str
    memory_size: int
    torso_sizes: Sequence[int]
    head_sizes: Sequence[int]
    out_sizes: Sequence[int]
    out_scales: Sequence[float]
    activation: str
    kernel_init: str
    conv: ConvSpec | None = None

    def setup(self) -> None:
        hidden = _kernel(self.kernel_init, float(np.sqrt(2)))
        self.convs = _Conv(self.conv, self.kernel_init) if self.conv is not None else None
        self.torso = [nn.Dense(size, kernel_init=hidden) for size in self.torso_sizes]
        self.recurrent = _Cell(self.cell, self.memory_size)
        self.heads = [[nn.Dense(size, kernel_init=hidden) for size in self.head_sizes]
                      + [nn.Dense(out, kernel_init=_kernel(self.kernel_init, scale))]
                      for out, scale in zip(self.out_sizes, self.out_scales, strict=True)]

    def embed(self, x: Array) -> Array:
        """``[..., features]`` (or frames) -> the cell's projected input ``[..., gates H]``
        (the torso, then the input's share of the cell's gates)."""
        act = ACTIVATIONS[self.activation]
        if self.convs is not None:
            x = self.convs(x)
        for layer in self.torso:
            x = act(layer(x))
        return self.recurrent.project(x)

    def cell_step(self, memory: Memory, px: Array) -> tuple[Memory, Array]:
        """One step of the cell from ``px[B, gates H]``: ``(memory, output[B, H])``."""
        return self.recurrent.step(memory, px)

    def read(self, y: Array) -> list[Array]:
        """The heads' outputs of the cell's output ``y[..., H]``."""
        act = ACTIVATIONS[self.activation]
        outs = []
        for layers in self.heads:
            h = y
            for layer in layers[:-1]:
                h = act(layer(h))
            outs.append(layers[-1](h))
        return outs

    def __call__(self, memory: Memory, x: Array) -> tuple[Memory, list[Array]]:
        memory, y = self.cell_step(memory, self.embed(x))
        return memory, self.read(y)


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
    conv: ConvSpec | None = None,
) -> RecurrentNetwork:
    """A recurrent actor-critic: MLP torso, a GRU or LSTM cell (flax.linen), policy and
    value heads (each with ``head_sizes`` hidden layers).

    With ``shared`` one torso and cell feed both heads (PureJaxRL's ``ppo_rnn.py``);
    otherwise the value has its own torso and cell, and the memory is
    ``{"policy": ..., "value": ...}``.

    Args:
        observation_space, action_space: the spaces (any observation shape: it is
            flattened, unless ``conv`` reads it as frames).
        cell: ``"gru"`` or ``"lstm"``.
        memory_size: the cell's features ``H``.
        torso_sizes, head_sizes, activation, kernel_init: the dense layers (orthogonal
            init: hidden gain sqrt 2, policy output 0.01, value output 1).
        gaussian: the head of a ``Box`` action space (see ``make_shared_actor_critic``).
        shared: one torso and cell for both heads.
        conv: convolutions before the torso (image observations ``[H, W, C]``).

    Returns:
        A ``RecurrentNetwork``; its memory is ``[B, H]`` (GRU) or a pair of them (LSTM's
        ``(c, h)``), per branch.
    """
    _activation(activation)
    _check_choice("kernel_init", kernel_init, KERNEL_INITS)
    _check_choice("cell", cell, CELLS)
    obs_ndim = len(observation_space.shape)
    if conv is not None:
        check_conv(conv, tuple(observation_space.shape))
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
                                tuple(scales), activation, kernel_init, conv)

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
        x = _features(dummy_obs, obs_ndim, conv)[None]
        keys = dict(zip(modules, jax.random.split(key, len(modules)), strict=True))
        params: dict[str, Any] = {
            name: m.init(keys[name], one_memory(1), x) for name, m in modules.items()}
        return {**params, **(head.init() if head is not None else {})}

    def outputs(params: Params, outs: list[Array]) -> tuple[Any, Array]:
        logits, value = outs[0], outs[1][..., 0]
        return (Categorical(logits) if head is None else head(params, logits)), value

    def apply(params: Params, memory: Memory, obs: Array) -> tuple[Memory, Any, Array]:
        x = _features(obs, obs_ndim, conv)
        new: dict[str, Any] = {}
        outs: list[Array] = []
        for name, m in modules.items():
            new[name], o = cast(tuple[Memory, list[Array]],
                                m.apply(params[name], memory[name], x))
            outs.extend(o)
        dist, value = outputs(params, outs)
        return new, dist, value

    def sequence(params: Params, memory: Memory, obs: Array, done: Array
                 ) -> tuple[Any, Array]:
        x = jnp.swapaxes(_features(obs, obs_ndim, conv), 0, 1)  # [W, S, ...]
        done_t = jnp.swapaxes(done, 0, 1)
        outs: list[Array] = []
        for name, m in modules.items():
            p = params[name]
            inputs = cast(Array, m.apply(p, x, method=_RecurrentBranch.embed))

            def step(mem: Memory, xs: tuple[Array, Array], m: Any = m, p: Any = p
                     ) -> tuple[Memory, Array]:
                e, d = xs
                new, y = m.apply(p, mem, e, method=_RecurrentBranch.cell_step)
                return reset_memory(new, d), y

            _, ys = jax.lax.scan(step, memory[name], (inputs, done_t))
            outs.extend(cast(list[Array], m.apply(p, jnp.swapaxes(ys, 0, 1),
                                                  method=_RecurrentBranch.read)))
        return outputs(params, outs)

    return RecurrentNetwork(init, initial_memory, apply, sequence)
