"""Videos of evaluation episodes (``python -m hip_jax.evaluate --video``): MuJoCo's offscreen
``Renderer`` on the host, after the jitted rollout, from the joint positions it recorded (one
frame per agent step: the environment's control rate times the action repeat), with the
model's first camera (Gymnasium's ``track`` and dm_control's ``side``/``cam0`` follow the
robot), a caption (the agent, the task, the running return), written as MP4 (imageio-ffmpeg)
and GIF.

``MUJOCO_GL`` defaults to ``egl`` where no display is set and libEGL exists
(``hip_jax/__init__.py``: MuJoCo reads it when first imported); a machine without any OpenGL
backend gets :class:`RenderError` (the command prints one line and exits with code 2).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

HEIGHT, WIDTH = 240, 320


class RenderError(RuntimeError):
    """No OpenGL backend for MuJoCo's renderer."""


def renderer(mj_model, height: int = HEIGHT, width: int = WIDTH):
    """A ``mujoco.Renderer`` for ``mj_model``, or :class:`RenderError` naming the backend."""
    import mujoco

    try:
        return mujoco.Renderer(mj_model, height, width)
    except Exception as err:  # no EGL / OSMesa / GLFW context: a one-line error, not a trace
        backend = os.environ.get("MUJOCO_GL", "default")
        raise RenderError(f"MuJoCo cannot render here (MUJOCO_GL={backend}): "
                          f"{str(err).splitlines()[0] if str(err) else type(err).__name__}; "
                          "install EGL or OSMesa, or set MUJOCO_GL") from None


def _caption(frame: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    draw.rectangle((0, 0, frame.shape[1], 14), fill=(0, 0, 0))
    draw.text((3, 1), text, fill=(255, 255, 255))
    return np.asarray(image)


def render(mj_model, qpos: np.ndarray, rewards: np.ndarray | None = None, caption: str = "",
           height: int = HEIGHT, width: int = WIDTH) -> np.ndarray:
    """``[T, height, width, 3]`` uint8 frames of the joint positions ``qpos`` ``[T, nq]``, the
    caption followed by the running return of ``rewards`` ``[T]`` when given."""
    import mujoco

    data = mujoco.MjData(mj_model)
    cam = 0 if mj_model.ncam > 0 else -1
    frames = []
    total = 0.0
    with renderer(mj_model, height, width) as r:
        for t, q in enumerate(np.asarray(qpos, np.float64)):
            data.qpos[:] = q
            mujoco.mj_forward(mj_model, data)
            r.update_scene(data, camera=cam)
            frame = r.render().copy()
            if rewards is not None:
                total += float(rewards[t])
            text = f"{caption}  return {total:.1f}" if rewards is not None else caption
            frames.append(_caption(frame, text) if text else frame)
    return np.stack(frames)


def render_episode(mj_model, episodes: dict, seed: int, episode: int, action_repeat: int,
                   caption: str = "") -> np.ndarray:
    """The frames of one episode of ``training.evaluation.episodes``'s output (``video=True``):
    its recorded joint positions up to its end, captioned with the running return."""
    steps = int(round(float(episodes["length"][seed, episode]) / action_repeat))
    return render(mj_model, np.asarray(episodes["qpos"][seed, episode, :steps]),
                  np.asarray(episodes["reward_trace"][seed, episode, :steps]), caption)


def grid(clips: Sequence[Sequence[np.ndarray]]) -> np.ndarray:
    """Rows x columns of clips tiled into one, each held on its last frame to the longest."""
    length = max(len(c) for row in clips for c in row)
    pad = lambda c: np.concatenate([c, np.repeat(c[-1:], length - len(c), 0)])  # noqa: E731
    rows = [np.concatenate([pad(c) for c in row], axis=2) for row in clips]
    width = max(r.shape[2] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, 0), (0, width - r.shape[2]), (0, 0))) for r in rows]
    return np.concatenate(rows, axis=1)


def fps(env, action_repeat: int) -> float:
    """Frames per second of one frame per agent step: the control rate over the repeat."""
    return 1.0 / (env.dt * action_repeat)


def save(frames: np.ndarray, path: str | os.PathLike, fps: float, gif: bool = True
         ) -> list[Path]:
    """``path.mp4`` and (with ``gif``, at half size) ``path.gif`` of ``frames`` (``path`` without
    its extension)."""
    import imageio.v2 as imageio

    path = Path(path)  # names may hold dots ("target_velocity-1.5"): append, do not replace
    mp4, gif_path = path.with_name(path.name + ".mp4"), path.with_name(path.name + ".gif")
    imageio.mimsave(mp4, list(frames), fps=fps, macro_block_size=1)
    if not gif:
        return [mp4]
    imageio.mimsave(gif_path, list(frames[:, ::2, ::2]), duration=1000.0 / fps, loop=0)
    return [mp4, gif_path]
