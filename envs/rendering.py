"""Headless rendering (PyBullet TinyRenderer) and episode videos (imageio)."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np
import pybullet as p

__all__ = ["render_rgb", "write_video"]

#: Camera that frames the paper's 8 x 8 m scene from above and to the side.
CAMERA = dict(target=(0.3, 0.0, 0.0), distance=9.5, yaw=0.0, pitch=-65.0, fov=55.0)


def render_rgb(world, width: int = 480, height: int = 360) -> np.ndarray:
    """An (height, width, 3) uint8 image of ``world`` from :data:`CAMERA`."""
    view = p.computeViewMatrixFromYawPitchRoll(CAMERA["target"], CAMERA["distance"], CAMERA["yaw"],
                                               CAMERA["pitch"], 0.0, 2, physicsClientId=world.client)
    proj = p.computeProjectionMatrixFOV(CAMERA["fov"], width / height, 0.1, 50.0, physicsClientId=world.client)
    _, _, rgba, _, _ = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER,
                                        physicsClientId=world.client)
    return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()


def write_video(frames: Iterable[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Write frames to ``path``: MP4 (needs imageio-ffmpeg) or GIF, by the suffix."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = list(frames)
    if not frames:
        raise ValueError("write_video: no frames")
    suffix = path.suffix.lower()
    if suffix == ".gif":
        imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    elif suffix == ".mp4":
        with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=8) as writer:
            for frame in frames:
                writer.append_data(frame)
    else:
        raise ValueError(f"write_video: unknown video format {suffix!r} (use .mp4 or .gif)")
    return path
