"""Watch a policy: one episode written as an animated GIF (``pgjax render``).

``render_episode(env, params, policy, path)`` runs one episode of a random policy, a
trained ``pgjax.Result`` or any ``obs -> action`` function and writes it to ``path``
(``.gif``), one frame per state: frame 0 is the state ``reset`` returned and frame ``t``
the state after step ``t``, so an episode of ``T`` steps gives ``T + 1`` frames. Every
frame carries a caption (environment, step, return so far), so no two frames are alike
even where the state repeats (a gridworld move into a wall): GIF writers merge identical
frames, and the count would no longer match the steps.

Pictures are drawn from the environment's state:

- CartPole, Pendulum, Acrobot, MountainCar(-Continuous) and the gridworlds: matplotlib
  (cart and pole, pendulum rod, two-link arm, car on the hill curve, grid with the agent).
- brax environments: MuJoCo's renderer through ``brax.io.image`` where OpenGL is there
  (it needs a system EGL or OSMesa library, which no pip package brings, and ``MUJOCO_GL=egl``
  or ``osmesa`` set before brax imports MuJoCo); otherwise, and with ``renderer="geometry"``,
  pgjax projects the system's geoms (spheres, capsules, ellipsoids, cylinders, boxes and
  a checkered floor; meshes and height fields are left out) with matplotlib, shaded, in
  the heading of the model's ``track`` camera (else from the side) and from at least 20
  degrees above (an orthographic view). brax's HTML viewer file
  (``brax.io.html``, interactive, three.js from a CDN) is written beside the GIF as
  ``<name>.html``.

The episode runs on ``env.unwrapped``, whose state the pictures read; pgjax's wrappers
change no observation, and the wrapped environment's time limit still ends the episode.
matplotlib, Pillow and brax are imported only when a GIF is drawn.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple, cast

import jax
import numpy as np

from pgjax.api import Result
from pgjax.envs.brax import BraxEnv
from pgjax.envs.cartpole import CartPole
from pgjax.envs.classic import Acrobot, Pendulum, _MountainCarBase
from pgjax.envs.core import Environment, check_action
from pgjax.envs.gridworld import Gridworld
from pgjax.envs.registry import make
from pgjax.envs.spaces import Box, Discrete
from pgjax.settings import check_count
from pgjax.types import PRNGKey
from pgjax.writers import _atomic_open

if TYPE_CHECKING:
    from matplotlib.axes import Axes

Policy = Result | Callable[[Any], Any] | None
"""``None`` (uniform random actions), a ``pgjax.Result`` or a function ``obs -> action``."""

Drawer = Callable[["Axes", Any], None]
"""``draw(ax, state)``: draws one state on cleared axes."""

RENDERERS = ("auto", "mujoco", "geometry")
"""How brax environments are drawn: ``"mujoco"`` (brax's ``brax.io.image``, needs OpenGL),
``"geometry"`` (pgjax's projection of the geoms, no OpenGL) or ``"auto"`` (the first one
that works here). Other environments are always drawn with matplotlib."""

DEFAULT_MAX_STEPS = 1000  # the episode cap of an environment without a time limit
_DPI = 100
_BACKGROUND = "#dde5ee"
_INK = "#333333"
_ACCENT = "#c0533a"


class RenderResult(NamedTuple):
    """What ``render_episode`` wrote.

    Attributes:
        path: the GIF.
        html_path: brax's HTML viewer file beside it (``None`` for other environments).
        num_steps: environment steps ``T`` of the episode.
        num_frames: frames in the GIF, ``T + 1`` (the reset state, then one per step).
        episode_return: the undiscounted return.
        terminated: the episode ended for real (``False``: time limit or ``max_steps``).
        renderer: ``"matplotlib"``, ``"mujoco"`` or ``"geometry"``.
    """

    path: Path
    html_path: Path | None
    num_steps: int
    num_frames: int
    episode_return: float
    terminated: bool
    renderer: str


class _Episode(NamedTuple):
    states: list[Any]  # T + 1 states of env.unwrapped, the reset state first
    rewards: list[float]  # T
    terminated: bool


# --------------------------------------------------------------------------- checks


def _check_free(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise ValueError(f"{str(path)!r} exists; choose another path or pass overwrite=True "
                         "(--overwrite)")


def _supported_text() -> str:
    names = ", ".join(name for _, name, _ in _DRAWERS)
    return f"{names} and brax/<name> (any BraxEnv)"


def _drawer_factory(env: Environment) -> Callable[[Environment, Any], Drawer] | None:
    for cls, _, factory in _DRAWERS:
        if isinstance(env, cls):
            return factory
    return None


def _resolve(env: str | Environment | None, params: Any, policy: Policy,
             env_options: dict[str, Any] | None) -> tuple[Environment, Any]:
    """``(env, params)`` of the episode: ``params=None`` means the registry's (for a name),
    the result's (for ``env=None``) or the environment's defaults."""
    if env is None:
        if not isinstance(policy, Result):
            raise ValueError("env=None is allowed only with a pgjax.Result policy (its "
                             "environment); otherwise give a registered name or an "
                             "Environment")
        trainer = policy.trainer
        return trainer.env, trainer.env_params if params is None else params
    if isinstance(env, str):
        built, made = make(env, **dict(env_options or {}))
        return built, made if params is None else params
    if not isinstance(env, Environment):
        raise ValueError(f"env={env!r} is not allowed: a registered name (pgjax envs), a "
                         "pgjax Environment, or None with a pgjax.Result policy")
    if env_options:
        raise ValueError("env_options is allowed only with a registered environment name")
    return env, env.default_params if params is None else params


def _act_fn(policy: Policy, env: Environment, deterministic: bool
            ) -> Callable[[PRNGKey, np.ndarray], Any]:
    """The policy as ``act(key, obs[*obs_shape]) -> action`` (one observation)."""
    space = env.action_space
    if policy is None:
        return lambda key, obs: space.sample(key)
    if isinstance(policy, Result):
        trained = policy.trainer.env.spec
        if trained != env.spec:
            raise ValueError(f"the Result was trained on {policy.trainer.env.name} with spaces "
                             f"{trained}, which differ from {env.name}'s {env.spec}")
        exported = policy.policy_for(0, greedy=deterministic)
        if deterministic:
            return lambda key, obs: exported(obs)
        return lambda key, obs: exported(obs, key)
    if callable(policy):
        return lambda key, obs: policy(obs)
    raise ValueError(f"policy={policy!r} is not allowed: None (random actions), a "
                     "pgjax.Result or a function obs -> action")


# --------------------------------------------------------------------------- episode


def checked_action(space: Discrete | Box, action: Any) -> np.ndarray:
    """A policy's action checked against ``space`` (the jitted step cannot raise) and cast
    to its dtype: shape ``[]`` for ``Discrete`` (``[1]`` is accepted), the space's shape for
    a ``Box``.

    Raises:
        ValueError: for a batch of actions, or an action outside the space.
    """
    raw = np.asarray(action)
    if isinstance(space, Discrete) and raw.size == 1:
        raw = raw.reshape(())
    if raw.shape != space.shape:
        raise ValueError(f"the policy returned an action of shape {raw.shape}; one action of "
                         f"shape {space.shape} is needed for {space}")
    check_action(space, raw)
    return raw.astype(space.dtype)


def _run_episode(key: PRNGKey, env: Environment, params: Any,
                 act: Callable[[PRNGKey, np.ndarray], Any], max_steps: int) -> _Episode:
    """Run one episode of ``env`` (unwrapped: its states are drawn) for at most
    ``max_steps`` steps, stopping where it terminates or is truncated.

    A Python loop over a jitted step, not ``pgjax.rollout``'s ``lax.scan``: the policy may
    be any Python function of a numpy observation. Step ``t`` (from 0) draws its action
    and step keys from ``fold_in(k_run, t)``.
    """
    space = env.action_space
    k_reset, k_run = jax.random.split(key)
    step = jax.jit(env.step)
    state, ts = jax.jit(env.reset)(k_reset, params)
    states, rewards = [state], []
    terminated = False
    for t in range(max_steps):
        k_act, k_step = jax.random.split(jax.random.fold_in(k_run, t))
        action = checked_action(space, act(k_act, np.asarray(ts.obs)))
        state, ts = step(k_step, state, action, params)
        states.append(state)
        rewards.append(float(ts.reward))
        terminated = bool(ts.terminated)
        if terminated or bool(ts.truncated):
            break
    return _Episode(states, rewards, terminated)


# --------------------------------------------------------------------------- frames


def _axes(ax: Axes, xlim: tuple[float, float], ylim: tuple[float, float],
          invert_y: bool = False) -> None:
    """Frame ``ax`` (which fills its figure): background, no ticks, and the limits widened
    about their centre to the figure's shape, so one unit is as long across as up."""
    ax.set_facecolor(_BACKGROUND)
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_visible(False)
    fig_w, fig_h = ax.get_figure().get_size_inches()  # type: ignore[union-attr]
    (x0, x1), (y0, y1) = xlim, ylim
    half_x, half_y = (x1 - x0) / 2, (y1 - y0) / 2
    half_x, half_y = max(half_x, half_y * fig_w / fig_h), max(half_y, half_x * fig_h / fig_w)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    ax.set_xlim(cx - half_x, cx + half_x)
    ax.set_ylim(*((cy + half_y, cy - half_y) if invert_y else (cy - half_y, cy + half_y)))


def _draw_frames(draw: Drawer, states: Sequence[Any], width: int, height: int
                 ) -> list[np.ndarray]:
    """``[height, width, 3]`` uint8 pictures of ``states``, one matplotlib figure reused."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width / _DPI, height / _DPI), dpi=_DPI, facecolor=_BACKGROUND)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    frames = []
    for state in states:
        ax.cla()
        draw(ax, state)
        canvas.draw()
        frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    return frames


def _cartpole(env: Environment, params: Any) -> Drawer:
    from matplotlib.patches import Circle, Rectangle

    pole, bound = 2 * float(params.length), float(params.x_threshold)

    def draw(ax: Axes, state: Any) -> None:
        x, _, theta, _ = np.asarray(state, np.float64)
        _axes(ax, (-1.2 * bound, 1.2 * bound), (-0.4, 1.3 * pole))
        ax.axhline(0.0, color=_INK, lw=1)
        for side in (-bound, bound):
            ax.axvline(side, color=_INK, lw=1, ls="--", alpha=0.5)
        ax.add_patch(Rectangle((x - 0.25, -0.08), 0.5, 0.16, color=_INK))
        ax.plot([x, x + pole * math.sin(theta)], [0.0, pole * math.cos(theta)],
                color=_ACCENT, lw=6, solid_capstyle="round")
        ax.add_patch(Circle((x, 0.0), 0.04, color="#8fa5bf", zorder=3))

    return draw


def _pendulum(env: Environment, params: Any) -> Drawer:
    from matplotlib.patches import Circle

    length = float(params.length)

    def draw(ax: Axes, state: Any) -> None:
        theta = float(np.asarray(state)[0])  # 0 upright; drawn as gymnasium does
        _axes(ax, (-1.3 * length, 1.3 * length), (-1.3 * length, 1.3 * length))
        ax.plot([0.0, -length * math.sin(theta)], [0.0, length * math.cos(theta)],
                color=_ACCENT, lw=10, solid_capstyle="round")
        ax.add_patch(Circle((0.0, 0.0), 0.05 * length, color=_INK, zorder=3))

    return draw


_ACROBOT_LINK_2 = 1.0  # gymnasium's LINK_LENGTH_2 (AcrobotParams leaves it out: it only draws)


def _acrobot(env: Environment, params: Any) -> Drawer:
    l1, l2 = float(params.link_length_1), _ACROBOT_LINK_2
    reach = 1.1 * (l1 + l2)

    def draw(ax: Axes, state: Any) -> None:
        th1, th2 = (float(v) for v in np.asarray(state)[:2])  # 0, 0: hanging down
        elbow = (l1 * math.sin(th1), -l1 * math.cos(th1))
        tip = (elbow[0] + l2 * math.sin(th1 + th2), elbow[1] - l2 * math.cos(th1 + th2))
        _axes(ax, (-reach, reach), (-reach, reach))
        ax.axhline(1.0, color=_INK, lw=1, ls="--", alpha=0.6)  # the tip's goal height
        ax.plot([0.0, elbow[0], tip[0]], [0.0, elbow[1], tip[1]], color=_ACCENT, lw=7,
                solid_capstyle="round")
        ax.plot([0.0, elbow[0]], [0.0, elbow[1]], "o", color=_INK, ms=6)

    return draw


def _hill(x: np.ndarray) -> np.ndarray:
    """The mountain car's track height (gymnasium's ``_height``)."""
    return 0.45 * np.sin(3 * x) + 0.55


def _mountain_car(env: Environment, params: Any) -> Drawer:
    from matplotlib.patches import Circle, Polygon

    low, high, goal = (float(params.min_position), float(params.max_position),
                       float(params.goal_position))
    xs = np.linspace(low, high, 200)
    ys = _hill(xs)
    length, tall = 0.16, 0.07

    def draw(ax: Axes, state: Any) -> None:
        pos = float(np.asarray(state)[0])
        _axes(ax, (low - 0.05, high + 0.05), (-0.05, 1.25))
        ax.fill_between(xs, -0.1, ys, color="#b9c7a6")
        ax.plot(xs, ys, color=_INK, lw=1.5)
        flag_y = float(_hill(np.asarray(goal)))
        ax.plot([goal, goal], [flag_y, flag_y + 0.15], color=_INK, lw=1.5)
        ax.add_patch(Polygon([(goal, flag_y + 0.15), (goal, flag_y + 0.11),
                              (goal + 0.06, flag_y + 0.13)], color="#e3b23c"))
        angle = math.atan(1.35 * math.cos(3 * pos))  # the slope d(height)/dx
        along = np.array([math.cos(angle), math.sin(angle)])
        normal = np.array([-along[1], along[0]])
        base = np.array([pos, float(_hill(np.asarray(pos)))]) + 0.02 * normal
        half = along * length / 2
        body = [base - half, base + half, base + half + normal * tall, base - half + normal * tall]
        ax.add_patch(Polygon(body, color=_ACCENT, zorder=3))
        for side in (-0.3, 0.3):
            ax.add_patch(Circle(tuple(base + along * side * length), 0.018, color=_INK,
                                zorder=4))

    return draw


_CELL_COLORS = {"#": "#4a4a4a", "G": "#7bc47f", "P": "#e07b6a", "S": "#f4f1de", ".": "#ffffff"}


def _gridworld(env: Environment, params: Any) -> Drawer:
    from matplotlib.colors import to_rgb
    from matplotlib.patches import Circle

    grid = cast(Gridworld, env)
    rows, cols = len(grid.grid), len(grid.grid[0])
    picture = np.array([[to_rgb(_CELL_COLORS[ch]) for ch in row] for row in grid.grid])

    def draw(ax: Axes, state: Any) -> None:
        r, c = grid.cells[int(np.asarray(state))]
        ax.imshow(picture, extent=(-0.5, cols - 0.5, rows - 0.5, -0.5), interpolation="nearest")
        _axes(ax, (-0.5, cols - 0.5), (-0.5, rows - 0.5), invert_y=True)
        ax.hlines(np.arange(rows + 1) - 0.5, -0.5, cols - 0.5, color="#999999", lw=0.8)
        ax.vlines(np.arange(cols + 1) - 0.5, -0.5, rows - 0.5, color="#999999", lw=0.8)
        for i, row in enumerate(grid.grid):
            for j, ch in enumerate(row):
                if ch in "GP":
                    ax.text(j, i, ch, ha="center", va="center", color=_INK, fontsize=12)
        ax.add_patch(Circle((c, r), 0.3, color="#3a6ea5", zorder=3))

    return draw


# (class, name shown in errors, drawer factory); subclasses match too (AliasedGridworld)
_DRAWERS: tuple[tuple[type, str, Callable[[Environment, Any], Drawer]], ...] = (
    (CartPole, "CartPole-v1", _cartpole),
    (Pendulum, "Pendulum-v1", _pendulum),
    (Acrobot, "Acrobot-v1", _acrobot),
    (_MountainCarBase, "MountainCar-v0, MountainCarContinuous-v0", _mountain_car),
    (Gridworld, "Gridworld-v0, AliasedGridworld-v0", _gridworld),
)


# --------------------------------------------------------------------------- brax


def _track_camera(model: Any) -> str | None:
    """The name of the model's ``track`` camera, or ``None``."""
    import mujoco

    return "track" if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "track") >= 0 \
        else None


_MUJOCO_PROBE: list[bool] = []  # the first probe's answer: a second failing probe aborts


def _mujoco_available(model: Any) -> bool:
    """Whether MuJoCo's OpenGL renderer starts here (a tiny offscreen context), probed
    once per process: where OpenGL is missing, a second attempt to create a context
    aborts the interpreter (glfw's recursive initialisation)."""
    if _MUJOCO_PROBE:
        return _MUJOCO_PROBE[0]
    _MUJOCO_PROBE.append(_probe_mujoco(model))
    return _MUJOCO_PROBE[0]


def _probe_mujoco(model: Any) -> bool:
    import mujoco

    try:
        with warnings.catch_warnings():  # a display-less glfw warns before it fails
            warnings.simplefilter("ignore")
            mujoco.Renderer(model, 8, 8).close()
    except Exception:  # ImportError, mujoco.FatalError, RuntimeError: no usable OpenGL
        return False
    return True


def _lathe(radius: np.ndarray, z: np.ndarray, segments: int = 16) -> np.ndarray:
    """Quads ``[(K - 1) * segments, 4, 3]`` of the profile ``(radius[k], z[k])``, ``[K]``,
    turned around the z axis (spheres, capsules, cylinders)."""
    phi = np.linspace(0.0, 2 * math.pi, segments + 1)
    ring = np.stack([np.cos(phi), np.sin(phi)], -1)  # [segments + 1, 2]
    pts = np.concatenate([radius[:, None, None] * ring[None],
                          np.broadcast_to(z[:, None, None], (len(z), segments + 1, 1))], -1)
    quads = np.stack([pts[:-1, :-1], pts[:-1, 1:], pts[1:, 1:], pts[1:, :-1]], 2)
    return quads.reshape(-1, 4, 3)


def _geom_quads(kind: int, size: np.ndarray) -> np.ndarray:
    """The surface of one MuJoCo geom in its own frame, quads ``[F, 4, 3]`` (``F = 0`` for
    planes, drawn as the floor, and for meshes and height fields, not drawn)."""
    import mujoco

    g = mujoco.mjtGeom
    lat = np.linspace(0.0, math.pi, 9)
    if kind in (g.mjGEOM_SPHERE, g.mjGEOM_ELLIPSOID):
        quads = _lathe(np.sin(lat), np.cos(lat))
        radii = size[:3] if kind == g.mjGEOM_ELLIPSOID else np.full(3, size[0])
        return quads * radii
    if kind == g.mjGEOM_CAPSULE:
        r, half = size[0], size[1]
        top, bottom = lat[:5], lat[4:]  # the equator twice: the cylinder between
        return _lathe(r * np.sin(np.concatenate([top, bottom])),
                      np.concatenate([r * np.cos(top) + half, r * np.cos(bottom) - half]))
    if kind == g.mjGEOM_CYLINDER:
        r, half = size[0], size[1]
        return _lathe(np.array([0.0, r, r, 0.0]), np.array([half, half, -half, -half]))
    if kind == g.mjGEOM_BOX:
        corner = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64)
        faces = []
        for axis in range(3):
            for sign in (-1.0, 1.0):
                face = np.insert(corner, axis, sign, axis=1)
                faces.append(face)
        return np.stack(faces) * size[:3]
    return np.zeros((0, 4, 3))


class _Pose(NamedTuple):
    xpos: np.ndarray  # [ngeom, 3] geom centres
    xmat: np.ndarray  # [ngeom, 3, 3] geom orientations
    com: np.ndarray  # [3] the system's centre of mass


class _Solids(NamedTuple):
    """Every drawn geom's surface in its own frame, concatenated."""

    quads: np.ndarray  # [F, 4, 3]
    geom: np.ndarray  # [F] the geom of each face
    color: np.ndarray  # [F, 3]

    def place(self, pose: _Pose) -> tuple[np.ndarray, np.ndarray]:
        """``(quads [F, 4, 3], outward [F, 3])`` in world coordinates; ``outward`` points
        from a face's geom centre to the face's centre."""
        rot, centre = pose.xmat[self.geom], pose.xpos[self.geom]
        world = np.einsum("fij,fkj->fki", rot, self.quads) + centre[:, None]
        return world, world.mean(1) - centre


def _view(model: Any, data: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(right, up, forward)`` unit vectors: the heading of the model's ``track`` camera
    (brax's tasks have one; else along +y, from the side) seen from at least 20 degrees
    above, since an orthographic level view shows the floor edge on."""
    import mujoco

    heading, elevation = np.array([0.0, 1.0, 0.0]), 0.0
    camera = _track_camera(model)
    if camera is not None:
        mujoco.mj_camlight(model, data)
        cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        look = -data.cam_xmat[cam].reshape(3, 3)[:, 2]
        if np.linalg.norm(look[:2]) > 1e-6:
            heading = np.array([look[0], look[1], 0.0]) / np.linalg.norm(look[:2])
            elevation = math.asin(float(np.clip(-look[2], -1.0, 1.0)))
    e = min(max(elevation, math.radians(20)), math.radians(80))
    forward = math.cos(e) * heading - math.sin(e) * np.array([0.0, 0.0, 1.0])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return right, np.cross(right, forward), forward


def _floor(rot: np.ndarray, origin: np.ndarray, centre: np.ndarray, tile: float, reach: float
           ) -> tuple[np.ndarray, np.ndarray]:
    """Checker tiles of the plane ``(rot [3, 3], origin [3])`` within ``reach`` of the point
    under ``centre [3]``: ``(quads [N, 4, 3], dark [N])``, on a grid fixed to the plane."""
    n = int(math.ceil(reach / tile))
    u0 = np.round((rot.T @ (centre - origin))[:2] / tile)
    ij = np.stack(np.meshgrid(np.arange(-n, n), np.arange(-n, n)), -1).reshape(-1, 2) + u0
    corners = (ij[:, None] + np.array([[0, 0], [1, 0], [1, 1], [0, 1]])) * tile
    flat = np.concatenate([corners, np.zeros(corners.shape[:2] + (1,))], -1)
    return flat @ rot.T + origin, ij.sum(1).astype(int) % 2 == 0


def _geometry_drawer(model: Any, qs: Sequence[np.ndarray]) -> tuple[Drawer, list[_Pose]]:
    """pgjax's OpenGL-free picture of a MuJoCo model in the joint positions ``qs``
    (``[nq]`` each): ``(draw, poses)``, ``draw(ax, pose)`` for each pose.

    Forward kinematics on MuJoCo's CPU (``mj_kinematics``) places every geom; the faces
    turned to the camera are shaded by a light over its shoulder and painted far to near
    (orthographic view, ``_view``), over a checkered floor for each plane. The window
    holds the largest extent of any one frame about its centre of mass; it stays put
    where the whole episode fits in three such extents, else it follows the centre of mass.
    """
    import mujoco
    from matplotlib.collections import PolyCollection

    g = mujoco.mjtGeom
    data = mujoco.MjData(model)
    shown = [i for i in range(model.ngeom) if model.geom_rgba[i, 3] > 0]
    shapes = {i: _geom_quads(int(model.geom_type[i]), np.asarray(model.geom_size[i]))
              for i in shown}
    solids = _Solids(
        np.concatenate([np.zeros((0, 4, 3)), *shapes.values()]),
        np.concatenate([np.zeros(0, int), *(np.full(len(s), i) for i, s in shapes.items())]),
        np.concatenate([np.zeros((0, 3)), *(np.repeat(model.geom_rgba[i:i + 1, :3], len(s), 0)
                                            for i, s in shapes.items())]))
    planes = [i for i in shown if model.geom_type[i] == g.mjGEOM_PLANE]

    def pose(q: np.ndarray) -> _Pose:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        return _Pose(data.geom_xpos.copy(), data.geom_xmat.reshape(-1, 3, 3).copy(),
                     data.subtree_com[0].copy())

    poses = [pose(np.asarray(q, np.float64)) for q in qs]
    right, up, forward = _view(model, data)
    screen = np.stack([right, up])  # world -> screen (x, y)
    light = up + 0.3 * right - forward
    light /= np.linalg.norm(light)

    half, low, high = np.full(2, 0.05), np.full(2, np.inf), np.full(2, -np.inf)
    for p in poses:
        points = solids.place(p)[0].reshape(-1, 3) @ screen.T if len(solids.quads) \
            else (screen @ p.com)[None]
        half = np.maximum(half, np.abs(points - screen @ p.com).max(0))
        low, high = np.minimum(low, points.min(0)), np.maximum(high, points.max(0))
    half = 1.15 * half + 0.05
    fixed = bool(np.all(high - low <= 3 * half))
    if fixed:
        half = np.maximum(half, 0.55 * (high - low))
    tile = float(min((0.25, 0.5, 1.0, 2.0, 5.0), key=lambda s: abs(s - half.max() / 2)))
    floor = np.array([[0.62, 0.67, 0.72], [0.72, 0.76, 0.81]])

    def draw(ax: Axes, p: _Pose) -> None:
        centre = (low + high) / 2 if fixed else screen @ p.com
        _axes(ax, (centre[0] - half[0], centre[0] + half[0]),
              (centre[1] - half[1], centre[1] + half[1]))
        for i in planes:
            tiles, dark = _floor(p.xmat[i], p.xpos[i], p.com, tile, 4 * float(half.max()))
            ax.add_collection(PolyCollection(tiles @ screen.T, facecolors=floor[dark.astype(int)],
                                             edgecolors="none"))
        quads, outward = solids.place(p)
        normal = np.cross(quads[:, 2] - quads[:, 0], quads[:, 3] - quads[:, 1])
        normal *= np.sign(np.sum(normal * outward, 1, keepdims=True))
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        seen = normal @ forward < 0
        order = np.argsort(-(quads[seen].mean(1) @ forward))  # far first
        shade = 0.4 + 0.6 * np.clip(normal[seen] @ light, 0.0, 1.0)
        colors = np.clip(solids.color[seen] * shade[:, None], 0.0, 1.0)[order]
        ax.add_collection(PolyCollection((quads[seen] @ screen.T)[order], facecolors=colors,
                                         edgecolors=colors, linewidths=0.3))

    return draw, poses


def _brax_renderer(env: BraxEnv, renderer: str) -> str:
    """``"mujoco"`` or ``"geometry"``: what ``renderer`` (one of ``RENDERERS``) means here.

    Raises:
        ValueError: for ``"mujoco"`` where MuJoCo's OpenGL renderer does not start.
    """
    if renderer == "geometry":
        return renderer
    usable = _mujoco_available(env.env.sys.mj_model)
    if renderer == "mujoco" and not usable:
        raise ValueError("renderer='mujoco': MuJoCo's OpenGL renderer does not start here; "
                         "it needs a system EGL or OSMesa library and MUJOCO_GL=egl (or "
                         "osmesa) set before MuJoCo is imported (brax imports it); "
                         "renderer='geometry' draws without OpenGL")
    return "mujoco" if usable else "geometry"


def _brax_frames(env: BraxEnv, states: Sequence[Any], width: int, height: int,
                 renderer: str) -> list[np.ndarray]:
    """``[height, width, 3]`` uint8 pictures of brax states (``State``, whose
    ``pipeline_state`` holds the physics) by ``renderer``, ``"mujoco"`` or ``"geometry"``."""
    sys_ = env.env.sys
    pipeline = [s.pipeline_state for s in states]
    if renderer == "mujoco":
        from brax.io import image

        camera = _track_camera(sys_.mj_model)
        return list(image.render_array(sys_, pipeline, height, width, camera))
    draw, poses = _geometry_drawer(sys_.mj_model, [np.asarray(p.q) for p in pipeline])
    return _draw_frames(draw, poses, width, height)


def _brax_html(env: BraxEnv, states: Sequence[Any]) -> str:
    """brax's HTML viewer of the episode (``brax.io.html.render``; needs no OpenGL)."""
    from brax.io import html

    return str(html.render(env.env.sys, [s.pipeline_state for s in states]))


# --------------------------------------------------------------------------- GIF


def _caption(frame: np.ndarray, text: str) -> Any:
    """``frame`` as a PIL image with ``text`` in its top-left corner."""
    from PIL import Image, ImageDraw, ImageFont

    image = Image.fromarray(frame)
    font = ImageFont.load_default(size=max(10, image.height // 22))
    pen = ImageDraw.Draw(image)
    box = pen.textbbox((6, 4), text, font=font)
    pen.rectangle((box[0] - 3, box[1] - 2, box[2] + 3, box[3] + 2), fill=(240, 240, 240))
    pen.text((6, 4), text, fill=(20, 20, 20), font=font)
    return image


def _write_gif(path: Path, frames: Sequence[Any], frame_ms: int) -> None:
    with _atomic_open(path, binary=True) as f:
        frames[0].save(f, format="GIF", save_all=True, append_images=list(frames[1:]),
                       duration=frame_ms, loop=0)


# --------------------------------------------------------------------------- entry point


def can_draw(env: Environment) -> bool:
    """Whether pgjax can draw ``env.unwrapped``'s states (``StateDrawer``)."""
    base = env.unwrapped
    return isinstance(base, BraxEnv) or _drawer_factory(base) is not None


class StateDrawer:
    """Pictures of an environment's own states (``env.unwrapped``'s), as the GIFs have them.

    Args:
        env: the environment (its ``unwrapped`` one is drawn).
        params: its parameters (the drawing reads sizes from them).
        width, height: pixels.
        renderer: for brax, one of ``RENDERERS``; others are drawn with matplotlib.

    Attributes:
        renderer: what draws: ``"mujoco"``, ``"geometry"`` or ``"matplotlib"``.

    Raises:
        ValueError: for an environment pgjax cannot draw, or ``renderer="mujoco"`` without
            OpenGL.
    """

    def __init__(self, env: Environment, params: Any, width: int, height: int,
                 renderer: str = "auto"):
        self.base = env.unwrapped
        self.width, self.height = int(width), int(height)
        self._draw: Drawer | None = None
        if isinstance(self.base, BraxEnv):
            self.renderer = _brax_renderer(self.base, renderer)
        else:
            factory = _drawer_factory(self.base)
            if factory is None:
                raise ValueError(f"{env.name}: pgjax cannot draw this environment; it draws "
                                 f"{_supported_text()}")
            self.renderer = "matplotlib"
            self._draw = factory(self.base, params)

    def frames(self, states: Sequence[Any]) -> list[np.ndarray]:
        """``[height, width, 3]`` uint8 pictures of unwrapped ``states`` (host values)."""
        if self._draw is None:
            assert isinstance(self.base, BraxEnv)
            return _brax_frames(self.base, states, self.width, self.height, self.renderer)
        return _draw_frames(self._draw, states, self.width, self.height)


def render_episode(
    env: str | Environment | None,
    params: Any = None,
    policy: Policy = None,
    path: str | os.PathLike[str] = "episode.gif",
    *,
    seed: int = 0,
    max_steps: int | None = None,
    frame_ms: int = 50,
    width: int = 480,
    height: int = 320,
    deterministic: bool = True,
    overwrite: bool = False,
    renderer: str = "auto",
    env_options: dict[str, Any] | None = None,
) -> RenderResult:
    """Run one episode of ``policy`` on ``env`` and write it as an animated GIF.

    Frame 0 is the state ``reset`` returned, frame ``t`` the state after step ``t``: an
    episode of ``T`` steps has ``T + 1`` frames, each captioned with the step and the
    return so far. The episode ends where it terminates, at the environment's time limit
    or after ``max_steps`` steps. Everything is checked before anything runs; the GIF (and
    for brax the HTML viewer, ``<name>.html`` beside it) is written to a temporary file
    and moved into place.

    Args:
        env: a registered name (``"CartPole-v1"``, ``"brax/ant"``), an ``Environment``,
            or ``None`` with a ``Result`` policy (the environment it was trained on).
        params: the environment's params (``None``: those of ``pgjax.make``, of the
            result, or ``env.default_params``).
        policy: ``None`` (uniform random actions from the action space), a
            ``pgjax.Result`` (its trained policy, run 0, with the learner's
            ``env_action``), or a function of one observation ``[*obs_shape]`` returning
            one action (``[]`` int for a ``Discrete`` space, ``[*action_shape]`` float for
            a ``Box``).
        path: the GIF to write, ending in ``.gif``.
        seed: the PRNG seed of the reset, random actions and a stochastic policy.
        max_steps: at most this many steps (``None``: the time limit, or
            ``DEFAULT_MAX_STEPS`` without one).
        frame_ms: how long each frame shows, in milliseconds (GIF counts hundredths of
            a second; many viewers show frames under 20 ms for 100 ms).
        width, height: the frame size in pixels.
        deterministic: a ``Result``'s policy acts with its distribution's mode; ``False``
            samples actions.
        overwrite: replace an existing file at ``path`` (and the ``.html`` beside it).
        renderer: how brax is drawn, one of ``RENDERERS``.
        env_options: options of ``pgjax.make`` for a registered name.

    Returns:
        A ``RenderResult`` (paths, steps, frames, return, renderer used).

    Raises:
        ValueError: before anything runs, for an environment pgjax cannot draw (the
            message names those it can), a path not ending in ``.gif`` or in a missing
            folder, an existing file without ``overwrite``, a non-positive ``max_steps``,
            ``frame_ms``, ``width`` or ``height``, a negative ``seed``, an unknown
            ``renderer`` (or ``"mujoco"`` where OpenGL is missing) or a ``Result`` of
            another environment; during the episode, for an action of another shape
            than the action space's or outside it.
    """
    out = Path(path)
    if out.suffix.lower() != ".gif":
        raise ValueError(f"path={str(path)!r} is not allowed: the file must end in .gif")
    if not out.parent.is_dir():
        raise ValueError(f"path={str(path)!r}: the folder {str(out.parent)!r} does not exist")
    _check_free(out, overwrite)
    limit = None if max_steps is None else check_count("max_steps", max_steps)
    frame_ms = check_count("frame_ms", frame_ms)
    width, height = check_count("width", width), check_count("height", height)
    check_count("seed", seed, 0)
    if renderer not in RENDERERS:
        raise ValueError(f"renderer={renderer!r} is not allowed; allowed: {', '.join(RENDERERS)}")
    env_obj, env_params = _resolve(env, params, policy, env_options)
    base = env_obj.unwrapped
    html_out = None
    if isinstance(base, BraxEnv):
        html_out = out.with_suffix(".html")
        _check_free(html_out, overwrite)
    drawer = StateDrawer(env_obj, env_params, width, height, renderer)
    act = _act_fn(policy, env_obj, bool(deterministic))
    time_limit = env_obj.max_episode_steps
    steps = (time_limit or DEFAULT_MAX_STEPS) if limit is None \
        else min(limit, time_limit or limit)

    episode = _run_episode(jax.random.key(int(seed)), base, env_params, act, steps)
    html = _brax_html(base, episode.states) if isinstance(base, BraxEnv) else None
    frames = drawer.frames(episode.states)
    returns = np.concatenate([[0.0], np.cumsum(episode.rewards)])
    num_steps = len(episode.rewards)
    images = [_caption(frame, f"{env_obj.name}  step {t}/{num_steps}  return {ret:.2f}")
              for t, (frame, ret) in enumerate(zip(frames, returns, strict=True))]
    _write_gif(out, images, frame_ms)
    if html_out is not None and html is not None:
        with _atomic_open(html_out) as f:
            f.write(html)
    return RenderResult(out, html_out, num_steps, len(images), float(returns[-1]),
                        episode.terminated, drawer.renderer)


__all__ = ["DEFAULT_MAX_STEPS", "RENDERERS", "RenderResult", "StateDrawer", "can_draw",
           "checked_action", "render_episode"]
