"""Render one evaluation episode of a policy to an MP4 or a GIF, headless.

MuJoCo renders off-screen through EGL (`MUJOCO_GL=egl`, the default set here when nothing else is),
or OSMesa (`MUJOCO_GL=osmesa`) where EGL is missing. MP4 needs the `imageio-ffmpeg` wheel
(`pip install 'offline-rl[video]'`); a GIF needs only pillow.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from typing import Any

import imageio.v2 as imageio
import numpy as np

VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov")


def check_video_path(path: str | os.PathLike) -> Path:
    """Raise ValueError now, before any work, when `path` cannot be written: an unknown format, or an MP4
    without the video extra (imageio-ffmpeg). Returns the path."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".gif":
        return path
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"unknown video format '{suffix or path.name}' for {path}; use .mp4 or .gif")
    try:  # the ffmpeg extra: looked up, not imported
        found = importlib.util.find_spec("imageio_ffmpeg") is not None
    except ValueError:  # a module set to None in sys.modules (how tests hide it)
        found = False
    if not found:
        raise ValueError(f"writing {path} needs imageio-ffmpeg: pip install 'offline-rl[video]' "
                         "(or imageio-ffmpeg), or ask for a .gif")
    return path


def _frames_to_file(frames: list[np.ndarray], path: Path, fps: int) -> Path:
    check_video_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, frames, duration=1000.0 / fps, loop=0)  # duration per frame in ms
    else:
        imageio.mimsave(path, frames, fps=fps, macro_block_size=1)
    return path


def record_episode(policy: Any, spec: Any, path: str | os.PathLike, seed: int = 0, width: int = 320,
                   height: int = 320, fps: int | None = None, max_steps: int | None = None) -> Path:
    """Run one episode of `policy` in `spec.make_env(render_mode="rgb_array")` and write its frames.

    `policy` has `act(obs_batch) -> action_batch` (an offline_rl policy); it is called with a batch of
    one observation. The episode length is the dataset's (the env spec's TimeLimit), or `max_steps`.
    Returns the path written (`record_episode_with_return` also gives the episode's return and length).
    """
    return record_episode_with_return(policy, spec, path, seed, width, height, fps, max_steps)[0]


def record_episode_with_return(policy: Any, spec: Any, path: str | os.PathLike, seed: int = 0, width: int = 320,
                               height: int = 320, fps: int | None = None,
                               max_steps: int | None = None) -> tuple[Path, float, int]:
    """As `record_episode`, and also return (path, episode return, episode length)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    path = Path(path)
    try:
        env = spec.make_env(render_mode="rgb_array", width=width, height=height)
    except TypeError:  # an env without width/height arguments
        env = spec.make_env(render_mode="rgb_array")
    frames, total, steps = [], 0.0, 0
    try:
        obs, _ = env.reset(seed=seed)
        if hasattr(policy, "reset"):
            policy.reset(1)
        frames.append(env.render())
        while True:
            action = np.asarray(policy.act(np.asarray(obs)[None]))[0]
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            steps += 1
            if hasattr(policy, "observe"):
                policy.observe(np.array([reward]), np.array([terminated or truncated]))
            frames.append(env.render())
            if terminated or truncated or (max_steps is not None and steps >= max_steps):
                break
        if fps is None:
            fps = int(env.metadata.get("render_fps", 25)) or 25
    except Exception as e:  # noqa: BLE001 - OpenGL failures name the fix
        if "EGL" in str(e) or "OpenGL" in str(e) or "GLFW" in str(e) or "mujoco" in type(e).__module__:
            raise RuntimeError(f"off-screen rendering failed with MUJOCO_GL={os.environ.get('MUJOCO_GL')} ({e}); "
                               "try MUJOCO_GL=osmesa (apt install libosmesa6) or MUJOCO_GL=egl "
                               "(libegl1)") from None
        raise
    finally:
        env.close()
    return _frames_to_file(frames, path, fps), total, steps
