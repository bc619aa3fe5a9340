"""CartPole-v1 with gymnasium's dynamics, in pure JAX."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from pgjax.envs.core import Environment, check_observe, make_timestep
from pgjax.envs.spaces import Box, Discrete
from pgjax.types import Array, PRNGKey, TimeStep


@struct.dataclass
class CartPoleParams:
    """Physical constants, the same as gymnasium's ``CartPoleEnv``."""

    gravity: float = 9.8
    masscart: float = 1.0
    masspole: float = 0.1
    length: float = 0.5  # half the pole's length
    force_mag: float = 10.0
    tau: float = 0.02
    theta_threshold: float = 12 * 2 * math.pi / 360
    x_threshold: float = 2.4
    reset_bound: float = 0.05


class CartPole(Environment):
    """Gymnasium's CartPole: explicit Euler, reward +1 on every step, terminal included.

    The state is ``[x, x_dot, theta, theta_dot]`` (float32) and is also the observation.
    Action 0 pushes left, 1 pushes right. Reset draws each component uniformly in
    ``(-reset_bound, reset_bound)``. ``pgjax.make("CartPole-v1")`` adds the 500-step
    ``TimeLimit``.

    ``observe="positions"`` hides the velocities: the observation is ``[x, theta]``, shape
    ``(2,)`` (POPGym's stateless CartPole), a task for policies with memory.
    """

    name = "CartPole-v1"

    def __init__(self, observe: str = "full"):
        self.observe = check_observe(self.name, observe)

    @property
    def default_params(self) -> CartPoleParams:
        return CartPoleParams()

    @property
    def observation_space(self) -> Box:
        high: tuple[float, ...] = (4.8, float("inf"), 24 * 2 * math.pi / 360, float("inf"))
        if self.observe == "positions":
            high = high[0::2]
        return Box(tuple(-h for h in high), high, (len(high),))

    def _obs(self, state: Array) -> Array:
        return state[0::2] if self.observe == "positions" else state

    @property
    def action_space(self) -> Discrete:
        return Discrete(2)

    def reset_env(self, key: PRNGKey, params: CartPoleParams) -> tuple[Array, TimeStep]:
        b = params.reset_bound
        state = jax.random.uniform(key, (4,), jnp.float32, -b, b)
        return state, make_timestep(self._obs(state), 0.0, False)

    def step_env(
        self, key: PRNGKey, state: Array, action: Array, params: CartPoleParams
    ) -> tuple[Array, TimeStep]:
        x, x_dot, theta, theta_dot = state
        force = jnp.where(action == 1, params.force_mag, -params.force_mag)
        total_mass = params.masscart + params.masspole
        polemass_length = params.masspole * params.length
        cos, sin = jnp.cos(theta), jnp.sin(theta)
        temp = (force + polemass_length * theta_dot**2 * sin) / total_mass
        theta_acc = (params.gravity * sin - cos * temp) / (
            params.length * (4.0 / 3.0 - params.masspole * cos**2 / total_mass)
        )
        x_acc = temp - polemass_length * theta_acc * cos / total_mass
        new = jnp.stack(
            [
                x + params.tau * x_dot,
                x_dot + params.tau * x_acc,
                theta + params.tau * theta_dot,
                theta_dot + params.tau * theta_acc,
            ]
        ).astype(jnp.float32)
        terminated = (jnp.abs(new[0]) > params.x_threshold) | (
            jnp.abs(new[2]) > params.theta_threshold
        )
        return new, make_timestep(self._obs(new), 1.0, terminated)
