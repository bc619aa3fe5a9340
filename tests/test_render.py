"""Episodes as GIFs: one frame per state, frames that differ, brax's picture and HTML viewer,
trained and hand-written policies, bad input refused before anything runs, the command."""

from __future__ import annotations

import base64
import re
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

import pgjax
import pgjax.render as render_module
from pgjax.cli import main
from pgjax.render import render_episode

WIDTH, HEIGHT = 200, 140
CAPTION_ROWS = 24  # the caption box's height at this size; the picture lies below it


def _frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as im:
        assert im.format == "GIF" and im.size == (WIDTH, HEIGHT)
        frames = []
        for k in range(im.n_frames):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB")))
        return frames


def _check_gif(result: Any, max_steps: int) -> list[np.ndarray]:
    """The GIF holds the reset state and one frame per step, each unlike the one before,
    and the picture itself (below the caption) moves during the episode."""
    frames = _frames(result.path)
    assert 1 <= result.num_steps <= max_steps
    assert len(frames) == result.num_frames == result.num_steps + 1
    assert all(not np.array_equal(a, b) for a, b in zip(frames, frames[1:], strict=False))
    pictures = [f[CAPTION_ROWS:] for f in frames]
    assert any(not np.array_equal(pictures[0], p) for p in pictures[1:])
    assert not list(result.path.parent.glob(".*.tmp"))  # written atomically
    return frames


@pytest.mark.parametrize(
    "name", ["CartPole-v1", "Pendulum-v1", "Acrobot-v1", "MountainCar-v0", "Gridworld-v0"])
def test_classic_and_gridworld_gifs(name: str, tmp_path: Path) -> None:
    path = tmp_path / "episode.gif"
    result = render_episode(name, path=path, max_steps=12, seed=1, frame_ms=80,
                            width=WIDTH, height=HEIGHT)
    assert result.path == path and result.html_path is None
    assert result.renderer == "matplotlib"
    _check_gif(result, 12)
    with Image.open(path) as im:
        assert im.info["duration"] == 80 and im.info["loop"] == 0
    if name == "CartPole-v1" and result.terminated:
        assert result.num_steps < 12 and result.episode_return == result.num_steps


@pytest.mark.filterwarnings("ignore:Brax System:UserWarning")
def test_brax_gif_without_opengl_and_html_viewer(tmp_path: Path) -> None:
    env, params = pgjax.make("brax/inverted_pendulum", max_steps=20)
    path = tmp_path / "pendulum.gif"
    result = render_episode(env, params, lambda obs: np.zeros(1, np.float32), path,
                            width=WIDTH, height=HEIGHT, renderer="geometry")
    assert result.renderer == "geometry"
    _check_gif(result, 20)
    assert result.html_path == tmp_path / "pendulum.html"
    text = result.html_path.read_text()
    encoded = re.search(r'var system = "([A-Za-z0-9+/=]+)"', text)
    assert encoded is not None, text[:500]
    system = zlib.decompress(base64.b64decode(encoded.group(1))).decode()
    assert '"cart"' in system and '"pole"' in system and '"states"' in system


def test_trained_policy_is_the_greedy_policy_with_its_env_action(tmp_path: Path) -> None:
    result = pgjax.train("Pendulum-v1", "reinforce", num_envs=2, num_steps=200,
                         total_steps=800, eval_episodes=1, squash=True)
    kwargs: dict[str, Any] = {"max_steps": 8, "width": WIDTH, "height": HEIGHT}
    trained = render_episode(None, policy=result, path=tmp_path / "a.gif", **kwargs)
    by_hand = render_episode("Pendulum-v1", policy=result.policy, path=tmp_path / "b.gif",
                             **kwargs)
    random = render_episode("Pendulum-v1", path=tmp_path / "c.gif", **kwargs)
    assert trained.num_steps == by_hand.num_steps == 8
    assert trained.episode_return == pytest.approx(by_hand.episode_return, rel=1e-6)
    assert trained.episode_return != pytest.approx(random.episode_return)
    with pytest.raises(ValueError, match="trained on Pendulum-v1"):
        render_episode("CartPole-v1", policy=result, path=tmp_path / "d.gif")


def test_bad_input_is_refused_before_anything_runs(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    def no_episode(*args: Any) -> None:
        raise AssertionError("an episode ran before the input was checked")

    monkeypatch.setattr(render_module, "_run_episode", no_episode)
    gif = tmp_path / "x.gif"
    with pytest.raises(ValueError, match="cannot draw") as err:
        render_episode("Bandit-v0", path=gif)
    assert "CartPole-v1" in str(err.value) and "brax/<name>" in str(err.value)
    for bad in ("x.png", "x", "x.gif.txt"):
        with pytest.raises(ValueError, match="must end in .gif"):
            render_episode("CartPole-v1", path=tmp_path / bad)
    for steps in (0, -3, True, 2.5):
        with pytest.raises(ValueError, match="max_steps"):
            render_episode("CartPole-v1", path=gif, max_steps=steps)
    with pytest.raises(ValueError, match="frame_ms"):
        render_episode("CartPole-v1", path=gif, frame_ms=0)
    with pytest.raises(ValueError, match="renderer"):
        render_episode("CartPole-v1", path=gif, renderer="opengl")
    with pytest.raises(ValueError, match="does not exist"):
        render_episode("CartPole-v1", path=tmp_path / "missing" / "x.gif")
    with pytest.raises(ValueError, match="policy"):
        render_episode("CartPole-v1", policy="greedy", path=gif)  # type: ignore[arg-type]
    gif.write_bytes(b"keep")
    with pytest.raises(ValueError, match="overwrite=True"):
        render_episode("CartPole-v1", path=gif)
    assert gif.read_bytes() == b"keep"
    assert list(tmp_path.iterdir()) == [gif]


def test_overwrite_and_an_action_outside_the_space(tmp_path: Path) -> None:
    gif = tmp_path / "x.gif"
    gif.write_bytes(b"old")
    result = render_episode("CartPole-v1", path=gif, max_steps=3, overwrite=True,
                            width=WIDTH, height=HEIGHT)
    assert result.num_frames == len(_frames(gif))
    for action in (2, 1.0):
        with pytest.raises(ValueError, match="outside the action space"):
            render_episode("CartPole-v1", policy=lambda obs, a=action: a,
                           path=tmp_path / "y.gif")
    with pytest.raises(ValueError, match=r"shape \(2, 1\)"):
        render_episode("Pendulum-v1", policy=lambda obs: np.zeros((2, 1)),
                       path=tmp_path / "y.gif")
    assert not (tmp_path / "y.gif").exists()


def test_cli_render(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "grid.gif"
    args = ["render", "--env", "Gridworld-v0", "--env-set", "slip_prob=0.2", "--steps", "6",
            "--seed", "3", "--out", str(out)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "random policy, seed 3" in printed and str(out) in printed
    with Image.open(out) as im:
        assert im.n_frames == int(re.search(r"(\d+) frames", printed).group(1))  # type: ignore[union-attr]
    assert main(args) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main([*args, "--overwrite"]) == 0


def test_state_drawer_draws_one_state_and_refuses_what_it_cannot_draw() -> None:
    import jax
    import jax.numpy as jnp

    from pgjax.render import StateDrawer, can_draw

    env, params = pgjax.make("CartPole-v1")
    drawer = StateDrawer(env, params, 64, 48)
    state = env.unwrapped.reset(jax.random.key(0), params)[0]  # [x, x_dot, theta, theta_dot]
    upright, tilted = drawer.frames([np.asarray(state),
                                     np.asarray(state.at[2].add(jnp.float32(0.5)))])
    assert upright.shape == (48, 64, 3) and upright.dtype == np.uint8
    assert drawer.renderer == "matplotlib" and can_draw(env)
    assert not np.array_equal(upright, tilted)  # the pole is drawn from the state
    bandit, bandit_params = pgjax.make("Bandit-v0")
    assert not can_draw(bandit)
    with pytest.raises(ValueError, match="pgjax cannot draw this environment"):
        StateDrawer(bandit, bandit_params, 64, 48)
