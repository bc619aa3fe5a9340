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

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import numpy as np

from pgjax.envs.brax import BraxEnv
from pgjax.envs.core import Environment
from pgjax.envs.drawing import (
    RENDERERS,
    StateDrawer,
    _brax_html,
    can_draw,
    checked_action,
)
from pgjax.envs.registry import make
from pgjax.export import MemoryPolicy
from pgjax.planner import Result
from pgjax.settings import check_count
from pgjax.types import PRNGKey
from pgjax.writers import atomic_open

if TYPE_CHECKING:
    pass

Policy = Result | Callable[[Any], Any] | None
"""``None`` (uniform random actions), a ``pgjax.Result`` or a function ``obs -> action``."""

DEFAULT_MAX_STEPS = 1000  # the episode cap of an environment without a time limit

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
        if isinstance(exported, MemoryPolicy):
            return _remembering(exported, deterministic)
        if deterministic:
            return lambda key, obs: exported(obs)
        return lambda key, obs: exported(obs, key)
    if isinstance(policy, MemoryPolicy) or getattr(policy, "has_memory", False):
        return _remembering(policy, bool(getattr(policy, "greedy", deterministic)))
    if callable(policy):
        return lambda key, obs: policy(obs)
    raise ValueError(f"policy={policy!r} is not allowed: None (random actions), a "
                     "pgjax.Result or a function obs -> action")


def _remembering(policy: Any, greedy: bool) -> Callable[[PRNGKey, np.ndarray], Any]:
    """``act(key, obs)`` of a policy with memory over one episode: the memory starts at
    the episode's start and is carried from step to step."""
    held: dict[str, Any] = {"memory": None}

    def act(key: PRNGKey, obs: np.ndarray) -> Any:
        action, held["memory"] = policy(obs, None if greedy else key, held["memory"])
        return action

    return act


# --------------------------------------------------------------------------- episode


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
    with atomic_open(path, binary=True) as f:
        frames[0].save(f, format="GIF", save_all=True, append_images=list(frames[1:]),
                       duration=frame_ms, loop=0)


def _write_html(path: Path | None, html: str | None) -> None:
    """brax's viewer page beside the GIF (nothing for other environments)."""
    if path is not None and html is not None:
        with atomic_open(path) as f:
            f.write(html)


def _checked_gif(path: str | os.PathLike[str], overwrite: bool) -> Path:
    """``path`` as the GIF to write: ending in .gif, in a folder that exists, free (or
    ``overwrite``)."""
    out = Path(path)
    if out.suffix.lower() != ".gif":
        raise ValueError(f"path={str(path)!r} is not allowed: the file must end in .gif")
    if not out.parent.is_dir():
        raise ValueError(f"path={str(path)!r}: the folder {str(out.parent)!r} does not exist")
    _check_free(out, overwrite)
    return out


def _captioned(name: str, frames: Sequence[np.ndarray], returns: np.ndarray) -> list[Any]:
    """Each frame ``t`` captioned with the environment, the step and the return so far."""
    num_steps = len(returns) - 1
    return [_caption(frame, f"{name}  step {t}/{num_steps}  return {ret:.2f}")
            for t, (frame, ret) in enumerate(zip(frames, returns, strict=True))]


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
    out = _checked_gif(path, overwrite)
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
    returns = np.concatenate([[0.0], np.cumsum(episode.rewards)])
    num_steps = len(episode.rewards)
    images = _captioned(env_obj.name, drawer.frames(episode.states), returns)
    _write_gif(out, images, frame_ms)
    _write_html(html_out, html)
    return RenderResult(out, html_out, num_steps, len(images), float(returns[-1]),
                        episode.terminated, drawer.renderer)



__all__ = ["DEFAULT_MAX_STEPS", "RENDERERS", "RenderResult", "StateDrawer", "can_draw",
           "checked_action", "render_episode"]
