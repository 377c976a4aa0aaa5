"""Headless rendering (PyBullet TinyRenderer), cameras, projection and episode videos (imageio).

Three cameras (:func:`parse_camera`):

- ``fixed``: the paper's 8 x 8 m scene from above and to the side (:data:`CAMERA`);
- ``top``: straight down on the scene, +x to the right and +y up in the image;
- ``follow:<i>``: behind robot ``i``'s platform, looking along its heading.

Frames come from ``getCameraImage`` with the TinyRenderer (no display, no GPU),
so they are the same bytes for the same world state. Overlays
(:mod:`envs.overlays`) are projected with the camera's own view and
projection matrices, the ones ``getCameraImage`` renders with
(:func:`envs.projection.project`, re-exported here as :func:`project`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pybullet as p

from envs.overlays import Overlay, draw_overlay
from envs.projection import project

__all__ = ["CAMERA", "CAMERA_KINDS", "Camera", "CameraConfig", "Capture", "parse_camera", "parse_size",
           "camera_matrices", "project", "capture", "render_rgb", "write_video"]

#: Camera that frames the paper's 8 x 8 m scene from above and to the side.
CAMERA = dict(target=(0.3, 0.0, 0.0), distance=9.5, yaw=0.0, pitch=-65.0, fov=55.0)
#: Camera kinds accepted by :func:`parse_camera` (``follow`` takes a robot index: ``follow:0``).
CAMERA_KINDS = ("fixed", "top", "follow")
#: Frame sizes accepted by :func:`parse_size` (pixels, each side).
MIN_SIZE, MAX_SIZE = 16, 4096


@dataclass(frozen=True)
class CameraConfig:
    """Where the ``top`` and ``follow`` cameras sit (m, degrees); ``fixed`` is :data:`CAMERA`."""

    fov: float = 55.0  # vertical field of view of every camera (deg), as the fixed camera's
    near: float = 0.1
    far: float = 50.0
    top_centre: tuple[float, float] = (0.0, 0.0)  # the scene's centre (the paper's scenario is centred on 0)
    top_height: float = 10.0  # the 8 x 8 m scene fills the frame's height with about 1 m to spare
    follow_distance: float = 4.5  # behind the platform origin, along the heading
    follow_pitch: float = 30.0  # looking down by this much
    follow_height: float = 0.6  # the point looked at: above the platform origin (the arm's lower links)
    follow_lead: float = 1.0  # and this far ahead of it, along the heading


@dataclass(frozen=True)
class Camera:
    """One of :data:`CAMERA_KINDS`; ``robot`` is the followed robot (``follow`` only)."""

    kind: str = "fixed"
    robot: int = 0
    config: CameraConfig = CameraConfig()

    def __str__(self) -> str:
        return f"follow:{self.robot}" if self.kind == "follow" else self.kind


def parse_camera(spec: str | Camera, n_robots: int | None = None) -> Camera:
    """``"fixed"``, ``"top"``, ``"follow:<i>"`` (or a :class:`Camera`) -> :class:`Camera`.

    ``n_robots``: when given, a followed robot must be one of them. Anything
    else raises ``ValueError`` naming the accepted forms.
    """
    if isinstance(spec, Camera):
        camera = spec
    elif isinstance(spec, str):
        kind, _, robot = spec.strip().partition(":")
        if kind not in CAMERA_KINDS or (kind == "follow") != bool(robot):
            raise ValueError(f"camera {spec!r}: use one of fixed, top, follow:<robot index> (e.g. follow:0)")
        if kind == "follow" and not robot.isdigit():
            raise ValueError(f"camera {spec!r}: the robot of follow:<i> must be a non-negative integer")
        camera = Camera(kind, int(robot) if robot else 0)
    else:
        raise ValueError(f"camera must be a string (fixed, top, follow:<i>) or a Camera, got {spec!r}")
    if camera.kind not in CAMERA_KINDS:
        raise ValueError(f"camera kind {camera.kind!r}: known kinds {', '.join(CAMERA_KINDS)}")
    if n_robots is not None and camera.kind == "follow" and not 0 <= camera.robot < n_robots:
        raise ValueError(f"camera {camera}: there are {n_robots} robots (follow:0 ... follow:{n_robots - 1})")
    return camera


def parse_size(spec: str | tuple[int, int] | list[int]) -> tuple[int, int]:
    """``"640x480"`` or ``(640, 480)`` -> ``(width, height)``, each side within [16, 4096] pixels."""
    if isinstance(spec, str):
        parts = spec.lower().strip().split("x")
        if len(parts) != 2 or not all(part.strip().isdigit() for part in parts):
            raise ValueError(f"video size {spec!r}: use WIDTHxHEIGHT in pixels, e.g. 640x480")
        size = (int(parts[0]), int(parts[1]))
    elif isinstance(spec, (tuple, list)) and len(spec) == 2 and all(
            isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in spec):
        size = (int(spec[0]), int(spec[1]))
    else:
        raise ValueError(f"video size {spec!r}: give (width, height) integers or a 'WIDTHxHEIGHT' string")
    if not all(MIN_SIZE <= v <= MAX_SIZE for v in size):
        raise ValueError(f"video size {size[0]}x{size[1]}: each side must be within {MIN_SIZE}..{MAX_SIZE} pixels")
    return size


def camera_matrices(world: Any, camera: str | Camera, size: tuple[int, int]) -> tuple[tuple, tuple]:
    """PyBullet's (view, projection) matrices (16-tuples, column-major) of ``camera`` on ``world`` now.

    ``world`` is an :class:`envs.world.World` (its PyBullet client, and the
    robots' states for ``follow``).
    """
    camera = parse_camera(camera, getattr(world, "n_robots", None))
    width, height = parse_size(size)
    cfg, client = camera.config, world.client
    if camera.kind == "fixed":
        view = p.computeViewMatrixFromYawPitchRoll(CAMERA["target"], CAMERA["distance"], CAMERA["yaw"],
                                                   CAMERA["pitch"], 0.0, 2, physicsClientId=client)
        fov = CAMERA["fov"]
    elif camera.kind == "top":
        cx, cy = cfg.top_centre
        view = p.computeViewMatrix((cx, cy, cfg.top_height), (cx, cy, 0.0), (0.0, 1.0, 0.0),
                                   physicsClientId=client)
        fov = cfg.fov
    else:
        x, y, heading = (float(v) for v in world.states[camera.robot].q[:3])
        forward = np.array([math.cos(heading), math.sin(heading), 0.0])
        target = np.array([x, y, cfg.follow_height]) + cfg.follow_lead * forward
        pitch = math.radians(cfg.follow_pitch)
        eye = target - cfg.follow_distance * math.cos(pitch) * forward
        eye[2] += cfg.follow_distance * math.sin(pitch)
        view = p.computeViewMatrix(eye.tolist(), target.tolist(), (0.0, 0.0, 1.0), physicsClientId=client)
        fov = cfg.fov
    proj = p.computeProjectionMatrixFOV(fov, width / height, cfg.near, cfg.far, physicsClientId=client)
    return tuple(view), tuple(proj)


@dataclass(frozen=True)
class Capture:
    """One ``getCameraImage``: ``rgb`` (H, W, 3) uint8, ``segmentation`` (H, W) int (body id, -1 for none),
    and the ``view`` / ``proj`` matrices it was rendered with."""

    rgb: np.ndarray
    segmentation: np.ndarray
    view: tuple
    proj: tuple

    @property
    def size(self) -> tuple[int, int]:
        return self.rgb.shape[1], self.rgb.shape[0]


def capture(world: Any, camera: str | Camera = "fixed", size: tuple[int, int] | str = (480, 360)) -> Capture:
    """Render ``world`` (its PyBullet bodies as posed now) with the TinyRenderer from ``camera``."""
    width, height = parse_size(size)
    view, proj = camera_matrices(world, camera, (width, height))
    _, _, rgba, _, seg = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER,
                                          physicsClientId=world.client)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()
    return Capture(rgb, np.asarray(seg, dtype=np.int64).reshape(height, width), view, proj)


def render_rgb(world: Any, width: int = 480, height: int = 360, camera: str | Camera = "fixed",
               overlay: Overlay | None = None) -> np.ndarray:
    """An (height, width, 3) uint8 image of ``world`` from ``camera``, with ``overlay`` drawn on it.

    ``overlay`` is an :class:`envs.overlays.Overlay` in world coordinates (or None).
    """
    shot = capture(world, camera, (width, height))
    if overlay is None:
        return shot.rgb
    return draw_overlay(shot.rgb, overlay, shot.view, shot.proj)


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
