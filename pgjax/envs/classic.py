"""Gymnasium's classic-control tasks in pure JAX: Pendulum, MountainCar and Acrobot.

Each environment follows gymnasium 1.x step for step (dynamics, reward, termination and
reset distribution); ``pgjax.make`` adds gymnasium's time limit (``Pendulum-v1`` 200 steps,
``MountainCarContinuous-v0`` 999, ``MountainCar-v0`` 200, ``Acrobot-v1`` 500). States are
float32 arrays and hold no PRNG key. ``CartPole-v1`` lives in ``cartpole.py``.

Where float32 would drift from gymnasium's float64 arithmetic, the step is written to keep
the error at a few float32 ulps per step:

- Pendulum keeps its angle in ``[-pi, pi]``. Gymnasium lets it grow without bound; the
  observation and reward are 2*pi-periodic in it, so nothing observable changes, but a
  float32 angle near 80 rad (reachable by step 200) would lose 4e-6 rad per step.
- Acrobot evaluates ``cos(x - pi / 2)`` as ``sin(x)`` (equal in exact arithmetic) rather
  than subtracting a rounded pi / 2 first.

One limit remains. Acrobot's single RK4 step of 0.2 s is ill-conditioned at high speeds
(its stages then turn the links by up to ~15 rad and their derivatives reach ~1e3), so it
magnifies rounding up to ~1e4-fold. Measured from uniform states, with ``v`` the larger of
``|dth1| / (4 pi)`` and ``|dth2| / (9 pi)``: float32 stays within 5e-6 of gymnasium's
float64 for ``v < 0.5``; above, 1e-5 is exceeded in 0.05% of states (``v`` in 0.5-0.6)
rising to 7% (``v`` near 1), by up to 2e-3. Random and energy-pumping play from the reset
distribution reached ``v`` ~0.8 with errors below 2e-6. Meeting 1e-5 everywhere would take
emulated float64 (float-float arithmetic, for the params too), many times this step's cost.

The continuous environments clip the action inside the step, so any real action works
under ``jit`` (an eager ``step`` still checks it against the action space).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import struct

from pgjax.envs.core import Environment, check_observe, make_timestep
from pgjax.envs.spaces import Box, Discrete
from pgjax.types import Array, PRNGKey, TimeStep


def _wrap_angle(x: Array) -> Array:
    """``x`` plus a multiple of ``2 * pi``, in ``[-pi, pi]``; ``x`` itself where it is already.

    The identity on ``[-pi, pi]`` (``round`` ties go to even, so ``+-pi`` stay put), which
    gymnasium's ``angle_normalize`` and ``wrap`` also are up to rounding.

    Args:
        x: angles in radians, any shape.

    Returns:
        The wrapped angles, the shape and dtype of ``x``.
    """
    return x - (2 * math.pi) * jnp.round(x / (2 * math.pi))


def _uniform(
    key: PRNGKey, low: Array | float, high: Array | float, shape: tuple[int, ...]
) -> Array:
    """Float32 draws of ``shape``, uniform on ``[low, high)``."""
    return jax.random.uniform(key, shape, jnp.float32, low, high)


# -- Pendulum ---------------------------------------------------------------------------


@struct.dataclass
class PendulumParams:
    """Constants of gymnasium's ``PendulumEnv`` (``g`` is ``gravity`` here)."""

    max_speed: float = 8.0
    max_torque: float = 2.0
    dt: float = 0.05
    gravity: float = 10.0
    mass: float = 1.0
    length: float = 1.0
    reset_angle: float = math.pi  # theta ~ U[-reset_angle, reset_angle]
    reset_speed: float = 1.0  # theta_dot ~ U[-reset_speed, reset_speed]


class Pendulum(Environment):
    """Gymnasium's Pendulum-v1: swing a pendulum up and hold it, by torque on its joint.

    The state is ``[theta, theta_dot]`` (float32, shape ``(2,)``; ``theta = 0`` upright,
    kept in ``[-pi, pi]``), the observation ``[cos theta, sin theta, theta_dot]``, shape
    ``(3,)``. The action is the torque, shape ``(1,)``, clipped to ``[-max_torque,
    max_torque]`` inside the step. Reward ``-(theta^2 + 0.1 theta_dot^2 + 0.001 u^2)`` of
    the state before the step and the clipped torque ``u``; then a semi-implicit Euler step
    with the speed clipped to ``max_speed``. Never terminates; ``pgjax.make("Pendulum-v1")``
    adds the 200-step ``TimeLimit``.

    ``observe="positions"`` hides the speed: the observation is ``[cos theta, sin
    theta]``, shape ``(2,)``, a task for policies with memory.
    """

    name = "Pendulum-v1"

    def __init__(self, observe: str = "full"):
        self.observe = check_observe(self.name, observe)

    @property
    def default_params(self) -> PendulumParams:
        return PendulumParams()

    @property
    def observation_space(self) -> Box:
        high = (1.0, 1.0, PendulumParams.max_speed)[: 2 if self.observe == "positions" else 3]
        return Box(tuple(-h for h in high), high, (len(high),))

    @property
    def action_space(self) -> Box:
        return Box(-PendulumParams.max_torque, PendulumParams.max_torque, (1,))

    def _obs(self, state: Array) -> Array:
        theta, theta_dot = state
        if self.observe == "positions":
            return jnp.stack([jnp.cos(theta), jnp.sin(theta)])
        return jnp.stack([jnp.cos(theta), jnp.sin(theta), theta_dot])

    def reset_env(self, key: PRNGKey, params: PendulumParams) -> tuple[Array, TimeStep]:
        high = jnp.stack([jnp.asarray(params.reset_angle, jnp.float32),
                          jnp.asarray(params.reset_speed, jnp.float32)])
        state = _uniform(key, -high, high, (2,))
        return state, make_timestep(self._obs(state), 0.0, False)

    def step_env(
        self, key: PRNGKey, state: Array, action: Array, params: PendulumParams
    ) -> tuple[Array, TimeStep]:
        theta, theta_dot = state
        u = jnp.clip(jnp.asarray(action, jnp.float32)[0], -params.max_torque, params.max_torque)
        cost = _wrap_angle(theta) ** 2 + 0.1 * theta_dot**2 + 0.001 * u**2
        accel = (3 * params.gravity / (2 * params.length) * jnp.sin(theta)
                 + 3.0 / (params.mass * params.length**2) * u)
        theta_dot = jnp.clip(theta_dot + accel * params.dt, -params.max_speed, params.max_speed)
        new = jnp.stack([_wrap_angle(theta + theta_dot * params.dt), theta_dot])
        return new, make_timestep(self._obs(new), -cost, False)


# -- MountainCar ------------------------------------------------------------------------


@struct.dataclass
class MountainCarParams:
    """Constants of gymnasium's ``MountainCarEnv``.

    ``force`` is the acceleration per unit of action: ``(action - 1) * force`` for the
    discrete car, ``clip(action) * force`` for the continuous one (gymnasium's ``power``).
    """

    min_position: float = -1.2
    max_position: float = 0.6
    max_speed: float = 0.07
    goal_position: float = 0.5
    goal_velocity: float = 0.0
    force: float = 0.001
    gravity: float = 0.0025
    reset_low: float = -0.6  # position ~ U[reset_low, reset_high], velocity 0
    reset_high: float = -0.4


@struct.dataclass
class MountainCarContinuousParams(MountainCarParams):
    """Constants of gymnasium's ``Continuous_MountainCarEnv``: a nearer goal, more power,
    a goal bonus and an action cost."""

    goal_position: float = 0.45
    force: float = 0.0015
    max_action: float = 1.0
    goal_reward: float = 100.0
    action_cost: float = 0.1


class MountainCarBase(Environment):
    """The car in the valley shared by both action types; state ``[position, velocity]``."""

    @property
    def observation_space(self) -> Box:
        p = MountainCarParams
        return Box((p.min_position, -p.max_speed), (p.max_position, p.max_speed), (2,))

    def reset_env(self, key: PRNGKey, params: MountainCarParams) -> tuple[Array, TimeStep]:
        position = _uniform(key, params.reset_low, params.reset_high, ())
        state = jnp.stack([position, jnp.zeros((), jnp.float32)])
        return state, make_timestep(state, 0.0, False)

    @staticmethod
    def _move(state: Array, push: Array, params: MountainCarParams) -> tuple[Array, Array]:
        """One step of the car under acceleration ``push``: ``(new_state [2], at_goal)``.

        The velocity and position are clipped; the car stops dead at the left wall.
        """
        position, velocity = state
        velocity = velocity + push - params.gravity * jnp.cos(3 * position)
        velocity = jnp.clip(velocity, -params.max_speed, params.max_speed)
        position = jnp.clip(position + velocity, params.min_position, params.max_position)
        velocity = jnp.where((position == params.min_position) & (velocity < 0), 0.0, velocity)
        at_goal = (position >= params.goal_position) & (velocity >= params.goal_velocity)
        return jnp.stack([position, velocity]).astype(jnp.float32), at_goal


class MountainCar(MountainCarBase):
    """Gymnasium's MountainCar-v0: drive an underpowered car up the right hill.

    The state and observation are ``[position, velocity]`` (float32, shape ``(2,)``).
    Actions 0, 1, 2 accelerate left, not at all, right. Reward -1 on every step;
    terminates on reaching ``goal_position`` with velocity at least ``goal_velocity``.
    Reset: position uniform in ``[reset_low, reset_high]``, velocity 0.
    ``pgjax.make("MountainCar-v0")`` adds the 200-step ``TimeLimit``.
    """

    name = "MountainCar-v0"

    @property
    def default_params(self) -> MountainCarParams:
        return MountainCarParams()

    @property
    def action_space(self) -> Discrete:
        return Discrete(3)

    def step_env(
        self, key: PRNGKey, state: Array, action: Array, params: MountainCarParams
    ) -> tuple[Array, TimeStep]:
        push = (jnp.asarray(action, jnp.float32) - 1) * params.force
        new, at_goal = self._move(state, push, params)
        return new, make_timestep(new, -1.0, at_goal)


class MountainCarContinuous(MountainCarBase):
    """Gymnasium's MountainCarContinuous-v0: the mountain car with a continuous throttle.

    The state and observation are ``[position, velocity]`` (float32, shape ``(2,)``). The
    action, shape ``(1,)``, is clipped to ``[-max_action, max_action]`` and times ``force``
    accelerates the car. Reward ``goal_reward`` on reaching the goal (which terminates)
    minus ``action_cost * a^2`` of the action as given (unclipped, as in gymnasium).
    ``pgjax.make("MountainCarContinuous-v0")`` adds the 999-step ``TimeLimit``.
    """

    name = "MountainCarContinuous-v0"

    @property
    def default_params(self) -> MountainCarContinuousParams:
        return MountainCarContinuousParams()

    @property
    def action_space(self) -> Box:
        bound = MountainCarContinuousParams.max_action
        return Box(-bound, bound, (1,))

    def step_env(
        self, key: PRNGKey, state: Array, action: Array, params: MountainCarContinuousParams
    ) -> tuple[Array, TimeStep]:
        a = jnp.asarray(action, jnp.float32)[0]
        push = jnp.clip(a, -params.max_action, params.max_action) * params.force
        new, at_goal = self._move(state, push, params)
        reward = jnp.where(at_goal, params.goal_reward, 0.0) - params.action_cost * a**2
        return new, make_timestep(new, reward, at_goal)


# -- Acrobot ----------------------------------------------------------------------------


@struct.dataclass
class AcrobotParams:
    """Constants of gymnasium's ``AcrobotEnv``. Action ``a`` applies torque
    ``(a - 1) * max_torque``. Absent: the link-2 length, which only draws the picture, and
    the torque noise, 0 in Acrobot-v1 (a draw per step would more than double the step's cost)."""

    dt: float = 0.2
    link_length_1: float = 1.0
    link_mass_1: float = 1.0
    link_mass_2: float = 1.0
    link_com_pos_1: float = 0.5
    link_com_pos_2: float = 0.5
    link_moi: float = 1.0
    max_vel_1: float = 4 * math.pi
    max_vel_2: float = 9 * math.pi
    max_torque: float = 1.0
    gravity: float = 9.8
    reset_bound: float = 0.1  # each state component ~ U[-reset_bound, reset_bound]


def _acrobot_derivatives(s: Array, torque: Array, p: AcrobotParams) -> Array:
    """``d[th1, th2, dth1, dth2]/dt`` of the book's acrobot (Sutton & Barto), shape ``[4]``."""
    th1, th2, dth1, dth2 = s
    m1, m2, l1 = p.link_mass_1, p.link_mass_2, p.link_length_1
    lc1, lc2, i1, i2 = p.link_com_pos_1, p.link_com_pos_2, p.link_moi, p.link_moi
    cos2, sin2 = jnp.cos(th2), jnp.sin(th2)
    d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cos2) + i1 + i2
    d2 = m2 * (lc2**2 + l1 * lc2 * cos2) + i2
    phi2 = m2 * lc2 * p.gravity * jnp.sin(th1 + th2)  # cos(th1 + th2 - pi / 2)
    phi1 = (
        -m2 * l1 * lc2 * dth2**2 * sin2
        - 2 * m2 * l1 * lc2 * dth2 * dth1 * sin2
        + (m1 * lc1 + m2 * l1) * p.gravity * jnp.sin(th1)  # cos(th1 - pi / 2)
        + phi2
    )
    ddth2 = (torque + d2 / d1 * phi1 - m2 * l1 * lc2 * dth1**2 * sin2 - phi2) / (
        m2 * lc2**2 + i2 - d2**2 / d1
    )
    ddth1 = -(d2 * ddth2 + phi1) / d1
    return jnp.stack([dth1, dth2, ddth1, ddth2])


def _rk4(derivs_fn: Callable[[Array], Array], y: Array, dt: Array | float) -> Array:
    """One classical Runge-Kutta step from time 0 to ``dt`` (gymnasium's ``rk4`` on the time
    points ``[0, dt]``).

    Args:
        derivs_fn: ``dy/dt`` as a function of ``y`` alone (time-invariant system).
        y: the state, any shape.
        dt: the step length.

    Returns:
        The state at ``dt``, the shape of ``y``.
    """
    k1 = derivs_fn(y)
    k2 = derivs_fn(y + dt / 2 * k1)
    k3 = derivs_fn(y + dt / 2 * k2)
    k4 = derivs_fn(y + dt * k3)
    return y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


class Acrobot(Environment):
    """Gymnasium's Acrobot-v1: swing the tip of a two-link pendulum above the bar.

    The state is ``[th1, th2, dth1, dth2]`` (float32, shape ``(4,)``; angles in
    ``[-pi, pi]``, ``th1 = 0`` hanging down, ``th2`` relative to link 1), the observation
    ``[cos th1, sin th1, cos th2, sin th2, dth1, dth2]``, shape ``(6,)``. Actions 0, 1, 2
    apply torque -1, 0, +1 to the joint between the links. One RK4 step of length ``dt``
    per action, then the angles are wrapped and the speeds clipped to ``max_vel_1`` and
    ``max_vel_2``. Terminates when ``-cos th1 - cos(th1 + th2) > 1``; reward -1 per step,
    0 on the terminal step. ``pgjax.make("Acrobot-v1")`` adds the 500-step ``TimeLimit``.
    """

    name = "Acrobot-v1"

    @property
    def default_params(self) -> AcrobotParams:
        return AcrobotParams()

    @property
    def observation_space(self) -> Box:
        high = (1.0, 1.0, 1.0, 1.0, AcrobotParams.max_vel_1, AcrobotParams.max_vel_2)
        return Box(tuple(-h for h in high), high, (6,))

    @property
    def action_space(self) -> Discrete:
        return Discrete(3)

    @staticmethod
    def _obs(state: Array) -> Array:
        th1, th2, dth1, dth2 = state
        return jnp.stack([jnp.cos(th1), jnp.sin(th1), jnp.cos(th2), jnp.sin(th2), dth1, dth2])

    def reset_env(self, key: PRNGKey, params: AcrobotParams) -> tuple[Array, TimeStep]:
        state = _uniform(key, -params.reset_bound, params.reset_bound, (4,))
        return state, make_timestep(self._obs(state), 0.0, False)

    def step_env(
        self, key: PRNGKey, state: Array, action: Array, params: AcrobotParams
    ) -> tuple[Array, TimeStep]:
        torque = (jnp.asarray(action, jnp.float32) - 1) * params.max_torque
        s = _rk4(lambda y: _acrobot_derivatives(y, torque, params), state, params.dt)
        new = jnp.stack([
            _wrap_angle(s[0]),
            _wrap_angle(s[1]),
            jnp.clip(s[2], -params.max_vel_1, params.max_vel_1),
            jnp.clip(s[3], -params.max_vel_2, params.max_vel_2),
        ]).astype(jnp.float32)
        terminated = -jnp.cos(new[0]) - jnp.cos(new[1] + new[0]) > 1.0
        reward = jnp.where(terminated, 0.0, -1.0)
        return new, make_timestep(self._obs(new), reward, terminated)
