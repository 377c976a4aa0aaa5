"""What the shield sees, drawn on the frames: world-space overlays.

An :class:`Overlay` is geometry in world coordinates (m): polylines, point
markers, labels at world points, and status lines for the frame's corner.
It knows no camera. The same overlay is drawn

- on a rendered frame by :func:`draw_overlay`, every point projected with the
  view and projection matrices the frame was rendered with
  (:func:`envs.projection.project`), so it lines up with the bodies;
- in PyBullet's GUI as debug lines and text by :func:`draw_debug`
  (the interactive viewer, :mod:`envs.view`).

Builders:

- :func:`shield_overlay`: one robot's shield step (a
  :class:`cbf_gym.shield.filter.FilterResult`): every DCBF row as a line from
  the robot point ``p`` to the obstacle point ``q`` coloured by the pair's
  threat index (green 0, yellow, red at :attr:`OverlayConfig.threat_red`),
  thick where the row is active (at its bound); a ring of radius D_min around
  ``q`` of the closest row (horizontal, at ``q``'s height; red when the pair
  is closer than D_min); and a status line: status (``ok`` / ``relaxed`` /
  ``failed``), the intervention size :math:`\\|W(\\nu - \\nu_{ref})\\|`, the
  active and total rows and the segment-model distance.
- :func:`contact_overlay`: a ground-truth contact (PyBullet's closest points,
  :class:`envs.world.HumanContact`) as a cross at the robot point and a line.
- :func:`paths_overlay`: any world-space polylines with a colour.

The data hook for the predictive mode (its humans' predicted paths and the
robot's planned path over the horizon, not wired yet): the code that has
them calls, once per step,
``env.set_overlay("predictive/robot_0", paths_overlay(human_paths, PREDICTED_HUMAN)
+ paths_overlay([ee_plan], PLANNED_ROBOT))`` on the env (either env class
in :mod:`envs`; each path an (N, 3) array of world points over the horizon).
The env draws every layer set at the step it renders or the step before
(:meth:`envs.mobile_cbf_v0.MobileCBFParallelEnv.set_overlay`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Sequence

import numpy as np

from envs.projection import project

__all__ = ["Color", "Polyline", "Marker", "Label", "Overlay", "OverlayConfig", "threat_color", "shield_overlay",
           "contact_overlay", "paths_overlay", "draw_overlay", "draw_debug", "STATUS_COLORS", "PREDICTED_HUMAN",
           "PLANNED_ROBOT"]

Color = tuple[int, int, int]

#: Status line colours of the shield's QP statuses.
STATUS_COLORS: dict[str, Color] = {"ok": (120, 230, 120), "relaxed": (255, 170, 40), "failed": (255, 70, 70)}
#: Colours for the predictive mode's paths (:func:`paths_overlay`).
PREDICTED_HUMAN: Color = (200, 120, 255)
PLANNED_ROBOT: Color = (60, 200, 255)
CONTACT: Color = (255, 0, 255)
RING: Color = (255, 255, 255)
TEXT: Color = (235, 235, 235)


def _color(value: Any, what: str) -> Color:
    c = tuple(int(v) for v in value) if isinstance(value, (tuple, list, np.ndarray)) else ()
    if len(c) != 3 or not all(0 <= v <= 255 for v in c):
        raise ValueError(f"{what}: a colour is (r, g, b) with each value in 0..255, got {value!r}")
    return c  # type: ignore[return-value]


def _points(value: Any, what: str, minimum: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < minimum:
        raise ValueError(f"{what}: points must have shape (N >= {minimum}, 3) (world, m), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what}: points contain NaN or inf")
    return arr


@dataclass(frozen=True)
class Polyline:
    """A world-space polyline: ``points`` (N >= 2, 3) (m), ``width`` in pixels, optionally ``closed``."""

    points: np.ndarray
    color: Color
    width: int = 2
    closed: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "points", _points(self.points, "Polyline", 2))
        object.__setattr__(self, "color", _color(self.color, "Polyline"))
        if int(self.width) < 1:
            raise ValueError(f"Polyline: width must be >= 1 pixel, got {self.width!r}")


@dataclass(frozen=True)
class Marker:
    """A point marker at ``position`` (3,) (m): ``shape`` ``"dot"`` or ``"cross"``, ``size`` its radius (px)."""

    position: np.ndarray
    color: Color
    size: int = 3
    shape: str = "dot"

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _points(np.reshape(self.position, (-1, 3)), "Marker", 1)[0])
        object.__setattr__(self, "color", _color(self.color, "Marker"))
        if self.shape not in ("dot", "cross"):
            raise ValueError(f"Marker: shape must be 'dot' or 'cross', got {self.shape!r}")


@dataclass(frozen=True)
class Label:
    """``text`` drawn at the world point ``position`` (3,) (m)."""

    position: np.ndarray
    text: str
    color: Color = TEXT

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _points(np.reshape(self.position, (-1, 3)), "Label", 1)[0])
        object.__setattr__(self, "color", _color(self.color, "Label"))


@dataclass(frozen=True)
class Overlay:
    """World-space geometry and status lines for one frame; ``a + b`` draws both (``b`` on top)."""

    polylines: tuple[Polyline, ...] = ()
    markers: tuple[Marker, ...] = ()
    labels: tuple[Label, ...] = ()
    text: tuple[tuple[str, Color], ...] = field(default=())

    def __add__(self, other: Overlay) -> Overlay:
        if not isinstance(other, Overlay):
            return NotImplemented
        return Overlay(self.polylines + other.polylines, self.markers + other.markers, self.labels + other.labels,
                       self.text + other.text)

    @staticmethod
    def join(overlays: Sequence[Overlay]) -> Overlay:
        out = Overlay()
        for overlay in overlays:
            out = out + overlay
        return out


@dataclass(frozen=True)
class OverlayConfig:
    """How :func:`shield_overlay` draws a shield step."""

    #: Threat index drawn fully red. k = k_I (k_A + 1) with k_I = dt / (time to closest approach)
    #: (eqs. 25-31): 0.2 is a head-on approach (k_A = 1) one second away at dt = 0.1 s.
    threat_red: float = 0.2
    active_width: int = 3  # px, a row at its bound
    inactive_width: int = 1  # px, a row that holds with room
    ring_segments: int = 32  # the D_min ring's polygon


def threat_color(k: float, red: float = OverlayConfig.threat_red) -> Color:
    """Green (k = 0) -> yellow (k = red / 2) -> red (k >= red)."""
    x = float(np.clip(k / red, 0.0, 1.0)) if red > 0 else 1.0
    if x <= 0.5:
        return (int(round(510 * x)), 220, 60)
    return (255, int(round(220 * (2.0 - 2.0 * x))), 60)


def _ring(centre: np.ndarray, radius: float, n: int) -> np.ndarray:
    angle = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return centre + radius * np.c_[np.cos(angle), np.sin(angle), np.zeros(n)]


def shield_overlay(result: Any, name: str, d_min: float, config: OverlayConfig = OverlayConfig()) -> Overlay:
    """One robot's shield step drawn (module docstring); ``result`` is a :class:`~cbf_gym.shield.filter.FilterResult`.

    A result without pair points (``result.pairs is None``: no obstacles)
    gets its status line only.
    """
    qp = result.qp
    rows = np.asarray(result.rows, dtype=int).reshape(-1, 2)
    active = np.asarray(qp.active, dtype=bool)
    n_active = int(active.sum())
    status_line = (f"{name}: {qp.status}  |W dnu| {result.correction:.2f}  rows {n_active}/{int(qp.n_rows)} "
                   f"active  d {result.min_distance:.2f} m", STATUS_COLORS.get(qp.status, TEXT))
    pairs = getattr(result, "pairs", None)
    horizon = _horizon_lines(result)
    if pairs is None or not len(rows):
        return Overlay(horizon, text=(status_line,))
    i, n = rows[:, 0], rows[:, 1]
    p, q, k, d = pairs.p[i, n], pairs.q[i, n], pairs.k[i, n], pairs.distance[i, n]
    is_active = active if active.shape == (len(rows),) else np.zeros(len(rows), dtype=bool)
    order = np.argsort(is_active, kind="stable")  # active rows drawn last, on top
    lines = tuple(Polyline(np.stack([p[r], q[r]]), threat_color(k[r], config.threat_red),
                           config.active_width if is_active[r] else config.inactive_width) for r in order)
    markers = tuple(Marker(q[r], threat_color(k[r], config.threat_red), 2) for r in order)
    closest = int(np.argmin(d))
    ring = Polyline(_ring(q[closest], d_min, config.ring_segments), STATUS_COLORS["failed"] if d[closest] < d_min
                    else RING, 1, closed=True)
    return Overlay(horizon + lines + (ring,), markers, (), (status_line,))


def _horizon_lines(result: Any) -> tuple[Polyline, ...]:
    """The predictive mode's horizon (``PredictiveResult.human_paths``, ``robot_path``): the humans' predicted
    axes and the platform centre along the plan; nothing for the one-step modes."""
    humans, robot = getattr(result, "human_paths", None), getattr(result, "robot_path", None)
    lines = tuple(Polyline(path, PREDICTED_HUMAN, 1) for path in (humans if humans is not None else ()))
    return lines + ((Polyline(robot, PLANNED_ROBOT, 2),) if robot is not None and len(robot) > 1 else ())


def contact_overlay(contact: Any, name: str) -> Overlay:
    """A ground-truth human contact (:class:`envs.world.HumanContact`) marked: a cross and a status line."""
    text = (f"{name}: CONTACT with human {contact.human} ({contact.distance:+.3f} m)", CONTACT)
    return Overlay((Polyline(np.stack([contact.robot_point, contact.human_point]), CONTACT, 2),),
                   (Marker(contact.robot_point, CONTACT, 7, "cross"),), (Label(contact.robot_point, "contact",
                                                                                CONTACT),), (text,))


def paths_overlay(paths: Sequence[Any], color: Color, width: int = 2) -> Overlay:
    """World-space paths (each (N >= 2, 3), m) as polylines of one colour: the predictive mode's hook."""
    return Overlay(tuple(Polyline(path, color, width) for path in paths))


# -- drawing on a frame ------------------------------------------------------------
@lru_cache(maxsize=8)
def _font(height: int):
    from PIL import ImageFont

    size = max(9, min(20, height // 28))
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType sizes: the bitmap font
        return ImageFont.load_default()


def draw_overlay(rgb: np.ndarray, overlay: Overlay, view: tuple, proj: tuple) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 with ``overlay`` drawn, every world point projected with ``view`` and ``proj``.

    A segment with an end behind the camera is skipped. Status lines go in a
    shaded panel at the top left. Drawing is deterministic (no antialiasing).
    """
    from PIL import Image, ImageDraw

    height, width = rgb.shape[:2]
    size = (width, height)
    image = Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8))
    draw = ImageDraw.Draw(image)
    paths = [np.vstack([line.points, line.points[:1]]) if line.closed else line.points for line in overlay.polylines]
    points = [marker.position[None] for marker in overlay.markers] + [label.position[None] for label in overlay.labels]
    if paths or points:  # every point in one projection
        uv_all, front_all = project(np.concatenate(paths + points), view, proj, size)
        uv_all, front_all = uv_all.tolist(), front_all.tolist()
    start = 0
    for line, pts in zip(overlay.polylines, paths):
        uv, front, start = uv_all[start:start + len(pts)], front_all[start:start + len(pts)], start + len(pts)
        for a in range(len(pts) - 1):
            if front[a] and front[a + 1]:
                draw.line([tuple(uv[a]), tuple(uv[a + 1])], fill=line.color, width=int(line.width))
    for marker in overlay.markers:
        (u, v), front, start = uv_all[start], front_all[start], start + 1
        if not front:
            continue
        r = marker.size
        if marker.shape == "dot":
            draw.ellipse([u - r, v - r, u + r, v + r], fill=marker.color)
        else:
            draw.line([(u - r, v - r), (u + r, v + r)], fill=marker.color, width=2)
            draw.line([(u - r, v + r), (u + r, v - r)], fill=marker.color, width=2)
    font = _font(height)
    for label in overlay.labels:
        (u, v), front, start = uv_all[start], front_all[start], start + 1
        if front:
            draw.text((u + 4, v - 4), label.text, fill=label.color, font=font, stroke_width=1, stroke_fill=(0, 0, 0))
    if overlay.text:
        boxes = [draw.textbbox((0, 0), text, font=font) for text, _ in overlay.text]
        step = max(b[3] - b[1] for b in boxes) + 3
        panel = Image.new("RGBA", image.size, (0, 0, 0, 0))
        ImageDraw.Draw(panel).rectangle([0, 0, max(b[2] for b in boxes) + 8, step * len(boxes) + 5],
                                        fill=(0, 0, 0, 150))
        image = Image.alpha_composite(image.convert("RGBA"), panel).convert("RGB")
        draw = ImageDraw.Draw(image)
        for row, (text, color) in enumerate(overlay.text):
            draw.text((4, 3 + row * step), text, fill=color, font=font)
    return np.asarray(image, dtype=np.uint8).copy()


# -- drawing in PyBullet's GUI ------------------------------------------------------------
def draw_debug(client: int, overlay: Overlay, text_anchor: Sequence[float] = (-4.0, 4.5, 2.5),
               previous: Sequence[int] = ()) -> list[int]:
    """Draw ``overlay`` as PyBullet debug lines and text in ``client``; returns the new items' ids.

    ``previous`` (the ids of the last call) are removed first. Status lines
    are stacked as text from ``text_anchor`` (world, m) downwards.
    """
    import pybullet as pb

    for item in previous:
        pb.removeUserDebugItem(item, physicsClientId=client)
    ids = []
    for line in overlay.polylines:
        pts = np.vstack([line.points, line.points[:1]]) if line.closed else line.points
        color = [c / 255.0 for c in line.color]
        for a, b in zip(pts[:-1], pts[1:]):
            ids.append(pb.addUserDebugLine(a.tolist(), b.tolist(), color, lineWidth=float(line.width),
                                           physicsClientId=client))
    for marker in overlay.markers:
        color, r = [c / 255.0 for c in marker.color], 0.02 * marker.size
        for axis in np.eye(3)[:2]:
            ids.append(pb.addUserDebugLine((marker.position - r * axis).tolist(), (marker.position + r * axis).tolist(),
                                           color, lineWidth=2.0, physicsClientId=client))
    for label in overlay.labels:
        ids.append(pb.addUserDebugText(label.text, label.position.tolist(), [c / 255.0 for c in label.color],
                                       textSize=1.2, physicsClientId=client))
    anchor = np.asarray(text_anchor, dtype=float)
    for row, (text, color) in enumerate(overlay.text):
        ids.append(pb.addUserDebugText(text, (anchor - [0.0, 0.0, 0.3 * row]).tolist(), [c / 255.0 for c in color],
                                       textSize=1.2, physicsClientId=client))
    return ids
