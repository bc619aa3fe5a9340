"""Pictures of environment states: matplotlib drawers for the classic tasks and the
gridworlds, and brax through MuJoCo's renderer or pgjax's projection of the geoms.

``StateDrawer(env, params, width, height)`` draws ``env.unwrapped``'s states; the
gymnasium adapter's ``render()`` and ``pgjax.render``'s GIFs both use it. It sits below the
gymnasium adapter and knows nothing of training (``pgjax.render`` runs episodes of a
trained policy and writes the GIFs; its docstring says what is drawn and how).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple, cast

import numpy as np

from pgjax.envs.brax import BraxEnv
from pgjax.envs.cartpole import CartPole
from pgjax.envs.classic import Acrobot, MountainCarBase, Pendulum
from pgjax.envs.core import Environment, check_action
from pgjax.envs.gridworld import Gridworld
from pgjax.envs.gymnax import GymnaxEnv
from pgjax.envs.spaces import Box, Discrete

if TYPE_CHECKING:
    from matplotlib.axes import Axes

Drawer = Callable[["Axes", Any], None]
"""``draw(ax, state)``: draws one state on cleared axes."""

RENDERERS = ("auto", "mujoco", "geometry")
"""How brax environments are drawn: ``"mujoco"`` (brax's ``brax.io.image``, needs OpenGL),
``"geometry"`` (pgjax's projection of the geoms, no OpenGL) or ``"auto"`` (the first one
that works here). Other environments are always drawn with matplotlib."""

_DPI = 100
_BACKGROUND = "#dde5ee"
_INK = "#333333"
_ACCENT = "#c0533a"


def _supported_text() -> str:
    names = ", ".join(name for _, name, _ in _DRAWERS)
    return (f"{names}, brax/<name> (any BraxEnv) and gymnax/<name> with image "
            "observations (MinAtar's)")


def _drawer_factory(env: Environment) -> Callable[[Environment, Any], Drawer] | None:
    for cls, _, factory in _DRAWERS:
        if isinstance(env, cls):
            return factory
    if isinstance(env, GymnaxEnv) and len(env.observation_space.shape) == 3:
        return _frames  # MinAtar's games: their [H, W, C] frames
    return None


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


def _frames(env: Environment, params: Any) -> Drawer:
    """A gymnax environment's frame ``[H, W, C]`` (its ``get_obs`` of the state), each
    channel in its own colour, a later channel over an earlier one (MinAtar's own
    pictures colour the channels so)."""
    from matplotlib import colormaps
    from matplotlib.colors import to_rgb

    game = cast(GymnaxEnv, env)
    channels = int(game.observation_space.shape[-1])
    palette = np.asarray(colormaps["tab10"](np.arange(channels) % 10))[:, :3]
    background = np.asarray(to_rgb("#111111"))

    def draw(ax: Axes, state: Any) -> None:
        frame = np.asarray(game.env.get_obs(state, params), np.float64)
        rows, cols = frame.shape[:2]
        picture = np.broadcast_to(background, (rows, cols, 3)).copy()
        for c in range(channels):
            picture[frame[..., c] > 0] = palette[c]
        ax.imshow(picture, extent=(-0.5, cols - 0.5, rows - 0.5, -0.5), interpolation="nearest")
        _axes(ax, (-0.5, cols - 0.5), (-0.5, rows - 0.5), invert_y=True)

    return draw


# (class, name shown in errors, drawer factory); subclasses match too (AliasedGridworld)
_DRAWERS: tuple[tuple[type, str, Callable[[Environment, Any], Drawer]], ...] = (
    (CartPole, "CartPole-v1", _cartpole),
    (Pendulum, "Pendulum-v1", _pendulum),
    (Acrobot, "Acrobot-v1", _acrobot),
    (MountainCarBase, "MountainCar-v0, MountainCarContinuous-v0", _mountain_car),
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



__all__ = ["RENDERERS", "Drawer", "StateDrawer", "can_draw", "checked_action"]
