"""An open-loop quadruped gait in the spirit of Kohl and Stone (2004), for brax's ant.

Kohl and Stone learned the AIBO's trot as 12 numbers: every foot runs through a
half-elliptical locus, fixed in time, whatever the robot senses. This module gives the
brax ant the same kind of policy:

* ``gait_targets(params[12], t)``: the eight joint-angle targets at time ``t`` (seconds),
  periodic with the cycle period ``params[10]``. ``make_gait_network()`` wraps it as a
  ``Network`` whose only input is the clock, so any ``Searcher`` can search its 12
  parameters through ``pgjax.train`` (``make_search_learner(..., network=...)``).
* ``GaitServo``: the environment seen by that policy. Its observation is the clock only
  (``[t]``, the time at the start of the step, ``k * control_dt`` after ``k`` steps), its
  action the eight joint-angle targets (in joint-range radians), and its actuator model a
  position servo, as the AIBO's: a PD controller, run at every physics step, turns the
  targets into the ant's motor torques from the joint angles and velocities of the brax
  state (the policy never sees them). Its reward is the torso's forward (``+x``)
  displacement over the step, so an episode's return is the distance walked in the
  episode's fixed time; there is no survival bonus, no control cost and no fall.
* ``make_gait_env(...)``: the ant built for it (control and survival terms off, falls not
  terminal) inside ``GaitServo`` and a ``TimeLimit``.

The foot locus (every leg, phase ``p`` in ``[0, 1)`` of the cycle): on the ground for the
fraction ``beta`` of the cycle, the foot slides from ``L / 2`` in front of its centre to
``L / 2`` behind at a constant speed; in the air it comes back along a half ellipse,
``u = -(L / 2) cos(pi s)``, lifted ``z = H sin(pi s)`` (``s`` from 0 to 1). The locus is
centred at the fore-aft offset ``x`` of its leg pair and skewed forward by ``skew * z``.
The legs trot (diagonal pairs half a cycle apart), shifted by their pair's phase offset.

The 12 parameters (``GAIT_PARAM_NAMES``; lengths in metres, time in seconds), against
Kohl and Stone's front locus (height, x, y), rear locus (height, x, y), locus length, locus
skew multiplier, front and rear body heights, time through the locus and fraction on the
ground:

====  ================  ==============================================================
  0   front_height      swing lift ``H`` of the front feet
  1   front_x           fore-aft offset of the front loci (+ forward)
  2   front_phase       phase offset of the front legs (fraction of the cycle)
  3   rear_height       swing lift of the rear feet
  4   rear_x            fore-aft offset of the rear loci
  5   rear_phase        phase offset of the rear legs
  6   locus_length      stride ``L``, the fore-aft length of every locus
  7   skew              forward shift of a lifted foot per metre of lift
  8   front_body        height of the front hips above the ground in stance
  9   rear_body         height of the rear hips
 10   period            time through the locus (one full cycle)
 11   ground_fraction   ``beta``, the fraction of the cycle on the ground
====  ================  ==============================================================

The ant's leg has a hip yaw and an ankle pitch: its foot reaches a two-dimensional set of
positions (fore-aft and height), so there is no lateral offset to set; the AIBO's
``y`` slots hold the front and rear legs' phase offsets instead (0 and 0: a trot).

The fixed geometric map from a foot position to joint angles (the ant's legs: a
horizontal thigh of ``THIGH`` from the hip to the ankle and a shin of ``SHIN`` to the
centre of a foot of radius ``FOOT_RADIUS``): the depth of the foot centre below the hip,
``body - FOOT_RADIUS - z``, gives the ankle angle ``asin(depth / SHIN)`` (down from the
horizontal), and the fore-aft displacement ``u`` the hip yaw ``u sqrt(2) / R`` with
``R = THIGH + SHIN cos(ankle)`` the foot's reach (the legs stand at 45 degrees to the
body's axis; small-angle map). ``GaitServo``'s action space clips the targets to the
joint ranges (hips +-30, ankles 30 to 70 degrees).

brax is imported only through ``pgjax.envs.brax`` when ``make_gait_env`` runs.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.distributions import LOG_STD_MIN, DiagGaussian
from pgjax.envs.brax import BraxEnv, make_brax
from pgjax.envs.core import Environment, make_timestep
from pgjax.envs.spaces import Box
from pgjax.envs.wrappers import TimeLimit, Wrapper
from pgjax.nets import Network
from pgjax.settings import check_count
from pgjax.types import Array, PRNGKey, TimeStep

GAIT_PARAM_NAMES = (
    "front_height", "front_x", "front_phase", "rear_height", "rear_x", "rear_phase",
    "locus_length", "skew", "front_body", "rear_body", "period", "ground_fraction",
)
NUM_GAIT_PARAMS = len(GAIT_PARAM_NAMES)

DEFAULT_GAIT = (0.05, 0.0, 0.0, 0.05, 0.0, 0.0, 0.08, 0.0, 0.50, 0.50, 0.8, 0.6)
"""A slow hand-made trot: 5 cm lift, 8 cm stride, hips 50 cm up, 0.8 s cycle, 60 %
on the ground."""

GAIT_SCALES = (0.02, 0.02, 0.05, 0.02, 0.02, 0.05, 0.02, 0.25, 0.02, 0.02, 0.05, 0.05)
"""A natural perturbation size per parameter (metres, cycles, seconds), for
``KohlStoneConfig(parameter_scales=GAIT_SCALES)``: ``epsilon = 1`` perturbs each
parameter by its scale."""

THIGH = 0.2 * math.sqrt(2.0)  # hip joint to ankle joint (horizontal), m
SHIN = 0.4 * math.sqrt(2.0)  # ankle joint to the foot's centre, m
FOOT_RADIUS = 0.08
MIN_PERIOD = 0.1  # s: a perturbed period is kept above this
MIN_FRACTION, MAX_FRACTION = 0.05, 0.95
_MIN_ANKLE, _MAX_ANKLE = math.radians(30.0), math.radians(70.0)

# Legs in the ant's joint order (hip_1, ankle_1, ..., hip_4, ankle_4): leg 1 at (+x, +y),
# 2 at (-x, +y), 3 at (-x, -y), 4 at (+x, -y); +x is forward.
_FRONT = np.array([1.0, 0.0, 0.0, 1.0])  # legs 1 and 4 are in front
_TROT = np.array([0.0, 0.5, 0.0, 0.5])  # diagonal pairs (1, 3) and (2, 4)
_FORWARD_SIGN = np.array([-1.0, -1.0, 1.0, 1.0])  # hip angle sign that moves a foot to +x
_DOWN_SIGN = np.array([1.0, -1.0, -1.0, 1.0])  # ankle angle sign that lowers a foot


def gait_phase(params: Array, t: Array) -> Array:
    """The cycle phase ``(t / period) mod 1`` of every leg, ``[..., 4]`` for times ``[...]``
    (the trot's offsets plus each pair's ``front_phase`` / ``rear_phase``)."""
    period = jnp.maximum(params[10], MIN_PERIOD)
    offset = _TROT + _FRONT * params[2] + (1.0 - _FRONT) * params[5]
    return jnp.mod(jnp.asarray(t, jnp.float32)[..., None] / period + offset, 1.0)


def foot_locus(params: Array, t: Array) -> tuple[Array, Array]:
    """Every foot's fore-aft displacement ``u`` and lift ``z`` (metres), ``[..., 4]`` each,
    at times ``t`` ``[...]`` (seconds)."""
    beta = jnp.clip(params[11], MIN_FRACTION, MAX_FRACTION)
    length = params[6]
    p = gait_phase(params, t)
    on_ground = p < beta
    s_stance = p / beta
    s_swing = (p - beta) / (1.0 - beta)
    lift = _FRONT * params[0] + (1.0 - _FRONT) * params[3]
    centre = _FRONT * params[1] + (1.0 - _FRONT) * params[4]
    u = jnp.where(on_ground, length * (0.5 - s_stance),
                  -0.5 * length * jnp.cos(jnp.pi * s_swing))
    z = jnp.where(on_ground, 0.0, lift * jnp.sin(jnp.pi * s_swing))
    return u + centre + params[7] * z, z


def gait_targets(params: Array, t: Array) -> Array:
    """The ant's eight joint-angle targets (radians, the ant's joint order ``hip_1,
    ankle_1, ..., hip_4, ankle_4``) at times ``t``.

    Args:
        params: ``[12]`` gait parameters (``GAIT_PARAM_NAMES``).
        t: times ``[...]`` in seconds.

    Returns:
        ``[..., 8]`` targets, periodic in ``t`` with period ``max(params[10], MIN_PERIOD)``
        (not yet clipped to the joint ranges: ``GaitServo``'s action space does that).
    """
    params = jnp.asarray(params, jnp.float32)
    u, z = foot_locus(params, t)
    body = _FRONT * params[8] + (1.0 - _FRONT) * params[9]
    depth = body - FOOT_RADIUS - z
    ankle = jnp.arcsin(jnp.clip(depth / SHIN, math.sin(_MIN_ANKLE), math.sin(_MAX_ANKLE)))
    reach = THIGH + SHIN * jnp.cos(ankle)
    hip = _FORWARD_SIGN * u * math.sqrt(2.0) / reach
    joints = jnp.stack([hip, _DOWN_SIGN * ankle], axis=-1)  # [..., 4, 2]
    return joints.reshape(joints.shape[:-2] + (8,))


def make_gait_network(initial: tuple[float, ...] | Array = DEFAULT_GAIT) -> Network:
    """The open-loop gait as a ``Network`` whose input is the clock.

    ``init(key, obs)`` returns ``{"gait": initial}`` (``[12]``; the key is unused: a
    search starts from the given gait); ``apply(params, obs[..., 1])`` reads the time from
    ``obs[..., 0]`` and returns a ``DiagGaussian`` whose mode is ``gait_targets`` ``[...,
    8]`` (its std is the smallest pgjax allows; search policies act with the mode).

    Raises:
        ValueError: unless ``initial`` has 12 finite values.
    """
    x0 = np.asarray(initial, np.float32)
    if x0.shape != (NUM_GAIT_PARAMS,) or not np.all(np.isfinite(x0)):
        names = ", ".join(GAIT_PARAM_NAMES)
        raise ValueError(f"initial={np.asarray(initial).tolist()!r} is not allowed: "
                         f"{NUM_GAIT_PARAMS} finite gait parameters ({names})")

    def init(key: PRNGKey, obs: Array) -> dict[str, Array]:
        return {"gait": jnp.asarray(x0)}

    def apply(params: dict[str, Array], obs: Array) -> DiagGaussian:
        mean = gait_targets(params["gait"], jnp.asarray(obs, jnp.float32)[..., 0])
        return DiagGaussian(mean, jnp.full(mean.shape, LOG_STD_MIN, jnp.float32))

    return Network(init, apply)


class GaitState(NamedTuple):
    """``GaitServo``'s state: the brax state and the steps taken."""

    inner: Any
    step_count: Array


class _Actuators(NamedTuple):
    q_index: np.ndarray  # [A] qpos index of each actuator's joint
    qd_index: np.ndarray  # [A] dof index
    target_index: np.ndarray  # [A] which action entry each actuator tracks
    ctrl_low: np.ndarray  # [A]
    ctrl_high: np.ndarray  # [A]
    joint_low: np.ndarray  # [A'] the action space: joint ranges in qpos order
    joint_high: np.ndarray


def _actuators(env: BraxEnv) -> _Actuators:
    """The hinge joints the motors drive, read from the MuJoCo model."""
    model = env.env.sys.mj_model
    joints = np.asarray(model.actuator_trnid[:, 0])
    hinge = int(_mujoco_hinge())
    if np.any(np.asarray(model.jnt_type)[joints] != hinge):
        raise ValueError(f"GaitServo: {env.name}'s motors must all drive hinge joints")
    q_index = np.asarray(model.jnt_qposadr)[joints]
    order = np.argsort(q_index)
    target_index = np.empty_like(order)
    target_index[order] = np.arange(len(order))
    ranges = np.asarray(model.jnt_range)[joints]
    ctrl = np.asarray(model.actuator_ctrlrange)
    return _Actuators(q_index, np.asarray(model.jnt_dofadr)[joints], target_index,
                      ctrl[:, 0].astype(np.float32), ctrl[:, 1].astype(np.float32),
                      ranges[order, 0].astype(np.float32), ranges[order, 1].astype(np.float32))


def _mujoco_hinge() -> int:
    import mujoco

    return int(mujoco.mjtJoint.mjJNT_HINGE)


def _check_gains(kp: float, kd: float) -> None:
    if not (math.isfinite(kp) and kp > 0):
        raise ValueError(f"GaitServo: kp={kp!r} is not allowed: a finite gain > 0")
    if not (math.isfinite(kd) and kd >= 0):
        raise ValueError(f"GaitServo: kd={kd!r} is not allowed: a finite gain >= 0")


class GaitServo(Wrapper):
    """An open-loop view of a brax legged robot: the clock in, joint-angle targets out,
    a PD position servo in between, forward distance as the reward.

    Observation ``[1]``: the time ``k * control_dt`` at the start of step ``k`` (0 after
    ``reset``), in seconds. Action ``[A]``: target angles (radians) of the ``A`` actuated
    hinge joints in the model's joint order (for the ant ``hip_1, ankle_1, ..., ankle_4``),
    bounded by the joint ranges. Each step runs ``substeps`` physics steps of the wrapped
    environment; before each, the servo sets every motor's control to
    ``clip(kp (target - q) - kd qdot, ctrl_range)`` from that joint's angle ``q`` and
    velocity ``qdot`` in the brax state (gains in control units per radian and per
    radian per second; the ant's gear is 150 N m per unit). Reward: the ``+x``
    displacement of the model's first body (the ant's torso) over the step (metres), so a
    return is the distance walked. Terminated:
    the wrapped environment's ``done`` (none for ``make_gait_env``'s ant).

    Args:
        env: a ``BraxEnv`` whose motors drive hinge joints, best built with
            ``n_frames=1`` so the servo runs at the physics rate.
        substeps: physics steps (``env.step`` calls) per control step.
        kp, kd: the servo's gains (> 0 and >= 0).

    Raises:
        ValueError: for another environment, a non-positive ``substeps`` or ``kp``, or a
            negative ``kd``.
    """

    def __init__(self, env: BraxEnv, substeps: int = 5, kp: float = 2.0, kd: float = 0.1):
        if not isinstance(env, BraxEnv):
            raise ValueError(f"GaitServo: env={env!r} is not allowed: a BraxEnv (the servo "
                             "reads joint angles from the brax state)")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"GaitServo: substeps={substeps!r} is not allowed: a positive "
                             "integer")
        _check_gains(kp, kd)
        super().__init__(env)
        self.name = f"{env.name}+gait_servo"
        self.substeps = int(substeps)
        self.kp, self.kd = float(kp), float(kd)
        self.control_dt = float(env.env.dt) * self.substeps
        self._act = _actuators(env)

    @property
    def observation_space(self) -> Box:
        """``Box(0, inf, (1,))``: the clock in seconds."""
        return Box(0.0, jnp.inf, (1,))

    @property
    def action_space(self) -> Box:
        """Joint-angle targets within the joint ranges, ``[A]``."""
        return Box(tuple(self._act.joint_low.tolist()), tuple(self._act.joint_high.tolist()),
                   (len(self._act.joint_low),))

    def clock(self, step_count: Array) -> Array:
        """The observation after ``step_count`` steps: ``[step_count * control_dt]``."""
        return (jnp.asarray(step_count, jnp.float32) * self.control_dt)[None]

    def servo(self, pipeline_state: Any, target: Array) -> Array:
        """The motors' controls ``[A]`` (actuator order) tracking ``target`` ``[A]``."""
        a = self._act
        q = pipeline_state.q[a.q_index]
        qd = pipeline_state.qd[a.qd_index]
        ctrl = self.kp * (target[a.target_index] - q) - self.kd * qd
        return jnp.clip(ctrl, a.ctrl_low, a.ctrl_high)

    def inner_state(self, state: GaitState) -> Any:
        return state.inner

    def reset_env(self, key: PRNGKey, params: Any) -> tuple[GaitState, TimeStep]:
        inner, _ = self.env.reset(key, params)
        count = jnp.zeros((), jnp.int32)
        return GaitState(inner, count), make_timestep(self.clock(count), 0.0, False)

    def step_env(  # type: ignore[override]  # nothing is drawn ahead below the servo
        self, key: PRNGKey, state: GaitState, action: Array, params: Any
    ) -> tuple[GaitState, TimeStep]:
        target = jnp.asarray(action, jnp.float32)
        x_before = state.inner.pipeline_state.x.pos[0, 0]

        def physics(carry: tuple[Any, Array], k: PRNGKey) -> tuple[tuple[Any, Array], None]:
            inner, done = carry
            ctrl = self.servo(inner.pipeline_state, target)
            inner, ts = self.env.step(k, inner, ctrl, params)
            return (inner, done | ts.terminated), None

        keys = jax.random.split(key, self.substeps)
        (inner, done), _ = jax.lax.scan(physics, (state.inner, jnp.zeros((), bool)), keys)
        reward = inner.pipeline_state.x.pos[0, 0] - x_before
        count = state.step_count + 1
        return GaitState(inner, count), make_timestep(self.clock(count), reward, done)

    def __repr__(self) -> str:
        return (f"GaitServo({self.env!r}, substeps={self.substeps}, kp={self.kp}, "
                f"kd={self.kd})")


def make_gait_env(backend: str = "generalized", num_steps: int = 200,
                  control_dt: float = 0.05, kp: float = 2.0, kd: float = 0.1,
                  reset_noise_scale: float = 0.1) -> tuple[Environment, None]:
    """brax's ant walking open-loop: ``TimeLimit(GaitServo(ant), num_steps)``.

    The ant is built with ``n_frames=1`` (the servo runs at every physics step), no
    control cost, no survival bonus and falls not terminal, so the return of an episode
    is the forward distance in ``num_steps * control_dt`` seconds.

    Args:
        backend: brax's pipeline (``pgjax.envs.brax.BACKENDS``).
        num_steps: control steps per episode (the fixed time).
        control_dt: seconds per control step, a whole number of physics steps (the ant's
            physics step is 0.01 s in ``generalized``, 0.005 s in ``spring`` and
            ``positional``).
        kp, kd: the servo's gains (``GaitServo``).
        reset_noise_scale: brax's noise on the initial joint angles and velocities.

    Returns:
        ``(env, None)``.

    Raises:
        ValueError: for a bad backend, ``num_steps``, ``control_dt`` or gain.
    """
    check_count("num_steps", num_steps)
    if not (math.isfinite(control_dt) and control_dt > 0):
        raise ValueError(f"control_dt={control_dt!r} is not allowed: a positive number of "
                         "seconds")
    _check_gains(kp, kd)
    base, _ = make_brax("ant", backend=backend, max_steps=None, n_frames=1,
                        ctrl_cost_weight=0.0, healthy_reward=0.0,
                        terminate_when_unhealthy=False, reset_noise_scale=reset_noise_scale)
    assert isinstance(base, BraxEnv)
    physics_dt = float(base.env.dt)
    substeps = round(float(control_dt) / physics_dt)
    if substeps < 1 or abs(substeps * physics_dt - control_dt) > 1e-6:
        raise ValueError(f"control_dt={control_dt!r} is not allowed on backend {backend!r}: "
                         f"a positive multiple of its physics step {physics_dt:g} s")
    return TimeLimit(GaitServo(base, substeps, kp, kd), num_steps), None


__all__ = [
    "DEFAULT_GAIT",
    "GAIT_PARAM_NAMES",
    "GAIT_SCALES",
    "NUM_GAIT_PARAMS",
    "GaitServo",
    "GaitState",
    "foot_locus",
    "gait_phase",
    "gait_targets",
    "make_gait_env",
    "make_gait_network",
]
