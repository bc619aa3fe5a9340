"""Convolutional torsos (``torso="cnn"`` / ``"nature_cnn"``) for image observations: the
pixel gridworld solved from frames, and bad shapes refused before anything compiles."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pgjax
from pgjax.nets import CONV_PRESETS, ConvSpec, check_conv, make_policy

PIXELS = {"env_options": {"obs_mode": "pixels"}}


def test_pixel_gridworld_frames() -> None:
    env, params = pgjax.make("Gridworld-v0", obs_mode="pixels")
    assert env.observation_space.shape == (3, 4, 3)
    model = env.unwrapped.model(params)
    frames = np.asarray(model.obs)
    assert np.all(frames[:, :, :, 0].sum(axis=(1, 2)) == 1)  # one agent cell per frame
    assert frames[0, 1, 1, 1] == 1.0 and frames[0, 2, 3, 2] == 1.0 and frames[0, 1, 3, 2] == -1
    assert len({f.tobytes() for f in frames}) == len(frames)  # no two cells look alike


def test_conv_shapes_match_flax() -> None:
    policy = make_policy(pgjax.make("Gridworld-v0", obs_mode="pixels")[0].observation_space,
                         pgjax.make("Gridworld-v0")[0].action_space, conv=ConvSpec((8, 4),
                                                                                 (2, 2),
                                                                                 (1, 1)))
    params = policy.init(jax.random.key(0), jnp.zeros((3, 4, 3)))
    kernels = [x.shape for x in jax.tree.leaves(params) if x.ndim == 4]
    assert kernels == [(2, 2, 3, 8), (2, 2, 8, 4)]
    dense = [x.shape for x in jax.tree.leaves(params) if x.ndim == 2]
    assert dense[0][0] == int(np.prod(check_conv(ConvSpec((8, 4), (2, 2), (1, 1)),
                                                 (3, 4, 3))))  # 1 x 2 x 4 features
    # a batch [T, B] of frames goes through as a batch
    dist = policy.apply(params, jnp.zeros((5, 2, 3, 4, 3)))
    assert dist.logits.shape == (5, 2, 4)
    assert check_conv(CONV_PRESETS["nature_cnn"], (84, 84, 4)) == (7, 7, 64)


@pytest.mark.parametrize(("shape", "kernel", "stride"), [((10, 10, 4), 3, 1),
                                                         ((21, 19, 3), 8, 4),
                                                         ((9, 9, 2), 4, 2)])
def test_convolution_is_flaxs(shape: tuple, kernel: int, stride: int) -> None:
    """The windows-times-kernel convolution equals ``flax.linen.Conv`` (VALID) with the
    same parameters, and so does its kernel gradient."""
    import flax.linen as nn

    from pgjax.nets import _ConvLayer

    x = jax.random.normal(jax.random.key(0), (3, *shape))
    ours = _ConvLayer(5, kernel, stride, nn.initializers.lecun_normal())
    flax = nn.Conv(5, (kernel, kernel), (stride, stride), padding="VALID")
    params = flax.init(jax.random.key(1), x)
    params = jax.tree.map(lambda p: p + 0.1, params)  # a bias that is not zero
    np.testing.assert_allclose(ours.apply(params, x), flax.apply(params, x), atol=1e-5)
    loss = lambda net: lambda p: jnp.sum(jnp.sin(net.apply(p, x)))  # noqa: E731
    for a, b in zip(jax.tree.leaves(jax.grad(loss(ours))(params)),
                    jax.tree.leaves(jax.grad(loss(flax))(params)), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-4)


def test_cnn_ppo_solves_the_pixel_gridworld() -> None:
    """From frames alone: the shortest safe path (5 moves, four -1 steps and the goal's +10)
    returns 6, the optimum."""
    result = pgjax.train("Gridworld-v0", "ppo", seed=0, torso="cnn", hidden_sizes=(32,),
                         num_envs=16, num_steps=32, total_steps=40_000, learning_rate=1e-3,
                         eval_episodes=20, **PIXELS)
    assert np.all(result.eval_returns == 6.0)


def test_cnn_with_a_recurrent_cell_and_shared_torso_trains() -> None:
    result = pgjax.train("Gridworld-v0", "ppo", seed=0, torso="cnn", policy="gru",
                         memory_size=8, hidden_sizes=(8,), shared_network=True, num_envs=4,
                         num_steps=16, total_steps=1024, eval_episodes=2, **PIXELS)
    kernels = [x for x in jax.tree.leaves(result.state.params) if x.ndim == 4]
    assert len(kernels) == 1 and kernels[0].shape == (3, 3, 3, 16)
    assert np.all(np.isfinite(result.eval_returns))


@pytest.mark.parametrize(("env", "settings", "match"), [
    ("CartPole-v1", {"torso": "cnn"}, r"needs image observations \[H, W, C\]; .*shape \(4,\)"),
    ("Gridworld-v0", {"torso": "cnn", "conv_kernels": (5,), **PIXELS},
     r"5x5 kernel but its input is 3x4 \(frames \(3, 4, 3\)\)"),
    ("Gridworld-v0", {"torso": "nature_cnn", **PIXELS}, "8x8 kernel but its input is 3x4"),
    ("Gridworld-v0", {"conv_channels": (8,), **PIXELS}, "allowed only with torso='cnn'"),
    ("Gridworld-v0", {"torso": "cnn", "conv_channels": (8, 8), **PIXELS},
     "one entry per convolution"),
    ("Gridworld-v0", {"torso": "cnn", "policy": "gru", "num_envs": 4, "num_steps": 16,
                      "conv_kernels": (4,), **PIXELS}, "4x4 kernel but its input is 3x4"),
])
def test_bad_torsos_fail_before_compiling(env: str, settings: dict, match: str) -> None:
    options = settings.pop("env_options", {})
    with pytest.raises(ValueError, match=match):
        pgjax.make_trainer(env, "ppo", env_options=options, **settings)


def test_reinforce_and_trpo_take_the_torso_too() -> None:
    # (Gridworld-v0's REINFORCE default is a linear policy, which has no torso)
    for algo, extra in (("reinforce_baseline", {"policy": "mlp"}), ("trpo", {})):
        trainer, hp = pgjax.make_trainer("Gridworld-v0", algo, torso="cnn",
                                         env_options={"obs_mode": "pixels"}, **extra)
        state = jax.eval_shape(trainer.learner.init, jax.random.key(0), hp)
        assert any(x.ndim == 4 for x in jax.tree.leaves(state))
