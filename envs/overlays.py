"""What the shield sees, drawn on the frames: world-space overlays.

An :class:`Overlay` is geometry in world coordinates (m): polylines, point
markers, labels at world points, and status lines for the frame's corner.
It knows no camera. The same overlay is drawn

- on a rendered frame by :func:`draw_overlay`, every point projected with the
  view and projection matrices the frame was rendered with
  (:func:`envs.projection.project`), so it lines up with the bodies;
- in PyBullet's GUI as debug lines and text by :class:`DebugDrawing`
  (the interactive viewer, :mod:`cbf_gym.rollout.viewer`), which keeps its items and
  moves them from one step to the next.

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

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Sequence

import numpy as np
import pybullet as pb

from envs.projection import project

__all__ = ["Color", "Polyline", "Marker", "Label", "Overlay", "OverlayConfig", "threat_color", "shield_overlay",
           "contact_overlay", "paths_overlay", "draw_overlay", "DebugDrawing", "DebugStyle",
           "rendering_paused", "STATUS_COLORS", "PREDICTED_HUMAN",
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
@dataclass(frozen=True)
class DebugStyle:
    """How :class:`DebugDrawing` shows an overlay in PyBullet's GUI.

    The GUI's floor is light, so text is drawn dark (its colour times
    ``text_shade``) and near-white lines (the D_min ring) dark grey. The
    status lines are stacked at the top left of the view, ``line_spacing``
    text heights apart, placed for the GUI camera at every draw
    (:meth:`DebugDrawing._panel`). Every debug line is one
    GUI call, a whole set of points one: so the DCBF rows (two-point
    polylines) and the contact lines are lines, and the longer polylines
    (the predicted paths, the D_min rings) are dotted, a point every
    ``dot_spacing`` metres, all in one call.
    """

    text_size: float = 1.3  # PyBullet's textSize of every label and status line
    text_height: float = 0.028  # one status line's height as a fraction of the view's (measured, llvmpipe)
    line_spacing: float = 1.5  # status lines this many text heights apart
    text_shade: float = 0.45  # text colours times this
    light: int = 600  # a line colour whose r + g + b exceeds this is drawn as ``light_as``
    light_as: Color = (70, 70, 70)
    panel_margin: tuple[float, float] = (0.04, 0.06)  # the first status line's offset from the top left (fractions)
    dotted_from: int = 3  # polylines of this many points or more are dotted
    dot_spacing: float = 0.04  # m between the dots of a dotted polyline
    dot_size: float = 3.0  # px
    marker_size: float = 6.0  # px, the dot markers


#: PyBullet's GUI: vertical field of view (deg) and default window (px), as ``getDebugVisualizerCamera`` reports.
GUI_FOV = 90.0
GUI_WINDOW = (1024, 768)

_PARKED = ((0.0, 0.0, -100.0), (0.0, 0.0, -100.0), (0, 0, 0), 1.0)  # a spare line: zero length, under the floor


class DebugDrawing:
    """An :class:`Overlay` kept in PyBullet's GUI (``client``) as debug lines, points and text, moved in place.

    Every GUI debug call waits for the GUI thread, which, while it renders,
    answers about once a frame: re-creating ~200 items a step took tens of
    seconds with software OpenGL. So :meth:`draw` keeps its items and moves
    them (``replaceItemUniqueId``), re-issues only the items whose geometry,
    colour or text changed, draws a segment that two layers share once (both
    robots' shields predict the same humans), puts the dotted polylines and
    the dot markers in two points items (:class:`DebugStyle`), adds items
    only when an overlay needs more than it has, and
    parks the spare ones (zero length, text emptied) instead of removing
    them. Call it inside :func:`rendering_paused`, so that no call waits for
    a frame at all. In PyBullet's DIRECT mode (no GUI) the calls do nothing.
    """

    def __init__(self, client: int, style: DebugStyle = DebugStyle(),
                 camera: tuple[float, float, float, Sequence[float]] | None = None) -> None:
        self.client = int(client)
        self.style = style
        #: The GUI camera set by the caller (distance, yaw, pitch, target), for when PyBullet cannot report it.
        self.camera = camera
        self._lines: list[int] = []
        self._line_shown: list[tuple] = []  # what each line item shows now (from, to, colour, width)
        self._texts: dict[str, list[int]] = {"labels": [], "status": []}
        self._text_shown: dict[str, list[tuple]] = {"labels": [], "status": []}
        self._points: dict[str, int] = {}  # "paths", "markers": one points item each
        self._points_shown: dict[str, tuple] = {"paths": (), "markers": ()}
        self._shown = (0, 0, 0)
        self._pending: list[tuple] = []  # the calls planned by draw: (function, args, kwargs, store(item id))
        self.calls = 0  #: GUI debug calls made so far (the cost: each one a hand-over to the GUI thread)

    @property
    def shown(self) -> tuple[int, int, int]:
        """How many lines, labels and status lines the last :meth:`draw` showed."""
        return self._shown

    @property
    def items(self) -> int:
        """Debug items held (shown or parked)."""
        return len(self.item_ids)

    @property
    def item_ids(self) -> tuple[int, ...]:
        """PyBullet's ids of the items held: lines, labels, status lines, points (-1 each in DIRECT mode)."""
        return tuple(self._lines + self._texts["labels"] + self._texts["status"]) + tuple(self._points.values())

    def draw(self, overlay: Overlay) -> tuple[int, int, int]:
        """Show ``overlay`` (replacing the last one); returns :attr:`shown`."""
        style = self.style
        short = Overlay(tuple(line for line in overlay.polylines if len(line.points) + line.closed < style.dotted_from),
                        tuple(m for m in overlay.markers if m.shape == "cross"))
        segments = list(dict.fromkeys((a, b, _gui_line_color(color, style), width)
                                      for a, b, color, width in _segments(short)))
        for k, segment in enumerate(segments):
            self._line(k, segment)
        for k in range(len(segments), len(self._lines)):
            self._line(k, _PARKED)
        dotted = [line for line in overlay.polylines if len(line.points) + line.closed >= style.dotted_from]
        paths = dict.fromkeys((point, _gui_line_color(line.color, style))
                              for line in dotted for point in _dots(line, style.dot_spacing))
        self._dots("paths", tuple(paths), style.dot_size)
        self._dots("markers", tuple((tuple(m.position.tolist()), m.color) for m in overlay.markers if m.shape == "dot"),
                   style.marker_size)
        anchor, down = self._panel() if overlay.text or self._text_shown["status"] else (None, None)
        labels = [(label.text, tuple(label.position.tolist()), label.color) for label in overlay.labels]
        status = [(text, tuple((anchor + row * down).tolist()), color)
                  for row, (text, color) in enumerate(overlay.text)]
        for pool, items in (("labels", labels), ("status", status)):
            for k, (text, position, color) in enumerate(items):
                self._text(pool, k, (text, position, tuple(round(style.text_shade * c) for c in color)))
            for k in range(len(items), len(self._texts[pool])):
                self._text(pool, k, ("", _PARKED[0], (0, 0, 0)))
        self._shown = (len(segments), len(labels), len(status))
        self._flush()
        return self._shown

    def _flush(self) -> None:
        """Make the planned calls back to back: PyBullet's GUI thread answers a call at once while it is busy
        with calls, and only after a nap (about a millisecond, more on a loaded machine) once it ran idle,
        so the drawing computes everything first and then hands the calls over in one burst."""
        pending, self._pending = self._pending, []
        for function, args, kwargs, store in pending:
            store(function(*args, physicsClientId=self.client, **kwargs))
        self.calls += len(pending)

    def clear(self) -> None:
        """Remove every item (idempotent; nothing to do once the client is gone)."""
        if pb.isConnected(self.client):
            for item in self.item_ids:
                pb.removeUserDebugItem(item, physicsClientId=self.client)
        self.__init__(self.client, self.style, self.camera)

    def _line(self, k: int, segment: tuple) -> None:
        """Plan line item ``k`` to show ``segment`` (unless it does already)."""
        lines, shown = self._lines, self._line_shown
        if k < len(lines) and shown[k] == segment:
            return
        a, b, color, width = segment
        if k < len(lines):
            shown[k] = segment
            replace, store = {"replaceItemUniqueId": lines[k]}, lambda item: lines.__setitem__(k, item)
        else:
            shown.append(segment)
            lines.append(-1)
            replace, store = {}, lambda item: lines.__setitem__(k, item)
        self._pending.append((pb.addUserDebugLine, (list(a), list(b), [c / 255.0 for c in color]),
                              dict(lineWidth=float(width), **replace), store))

    def _dots(self, pool: str, dots: tuple, size: float) -> None:
        """Plan the points item ``pool`` to show ``dots`` ((position, colour) pairs; none: one parked point)."""
        if dots == self._points_shown[pool] or (not dots and pool not in self._points):
            return
        shown = dots or ((_PARKED[0], (0, 0, 0)),)
        replace = {"replaceItemUniqueId": self._points[pool]} if pool in self._points else {}
        self._points.setdefault(pool, -1)
        self._points_shown[pool] = dots
        self._pending.append((pb.addUserDebugPoints, ([list(p) for p, _ in shown],
                                                      [[c / 255.0 for c in color] for _, color in shown]),
                              dict(pointSize=size, **replace), lambda item: self._points.__setitem__(pool, item)))

    def _text(self, pool: str, k: int, item: tuple) -> None:
        """Plan text item ``k`` of ``pool`` to show ``item`` (text, position, colour)."""
        ids, shown = self._texts[pool], self._text_shown[pool]
        if k < len(ids) and shown[k] == item:
            return
        text, position, color = item
        if k < len(ids):
            shown[k] = item
            replace = {"replaceItemUniqueId": ids[k]}
        else:
            shown.append(item)
            ids.append(-1)
            replace = {}
        self._pending.append((pb.addUserDebugText, (text, list(position), [c / 255.0 for c in color]),
                              dict(textSize=self.style.text_size, **replace), lambda new: ids.__setitem__(k, new)))

    def _panel(self) -> tuple[np.ndarray, np.ndarray]:
        """World point of the first status line and the step (world vector) to the next: the top-left corner
        of the view, in the plane through the camera's target facing the camera.

        The camera is the GUI's own (``getDebugVisualizerCamera``), so the lines follow the user's camera.
        PyBullet reports it only for a GUI that is the process's first client; otherwise the camera given
        to the drawing (``camera``: distance, yaw, pitch, target, as ``resetDebugVisualizerCamera`` takes
        them) with the GUI's field of view (:data:`GUI_FOV`) and window (:data:`GUI_WINDOW`), or, with
        none, fixed lines at the scene's top left.
        """
        style = self.style
        camera = pb.getDebugVisualizerCamera(physicsClientId=self.client)
        if camera[0] and camera[1] and camera[3][5]:
            width, height, proj, distance, target = camera[0], camera[1], camera[3], camera[10], camera[11]
            right, up = np.asarray(camera[6], dtype=float), np.asarray(camera[7], dtype=float)
            right, up = right / np.linalg.norm(right), up / np.linalg.norm(up)
            tan_half = 1.0 / float(proj[5])
        elif self.camera is not None:
            distance, yaw, pitch, target = self.camera
            view = np.asarray(pb.computeViewMatrixFromYawPitchRoll(list(target), distance, yaw, pitch, 0.0, 2),
                              dtype=float).reshape(4, 4).T  # column-major -> rows: the camera's axes in world
            right, up = view[0, :3], view[1, :3]
            (width, height), tan_half = GUI_WINDOW, float(np.tan(np.radians(GUI_FOV) / 2.0))
        else:
            return np.array([-4.0, 4.5, 2.5]), np.array([0.0, 0.0, -0.3])
        half_height = float(distance) * tan_half  # at the target's depth
        half_width = half_height * width / height
        mx, my = style.panel_margin
        anchor = np.asarray(target, dtype=float) - (1.0 - 2.0 * mx) * half_width * right \
            + (1.0 - 2.0 * my) * half_height * up
        step = 2.0 * half_height * style.text_height * style.line_spacing
        return anchor, -step * up


def _segments(overlay: Overlay) -> list[tuple[tuple, tuple, Color, float]]:
    """The overlay's polylines and markers (each a cross of two segments) as straight segments
    ``(from, to, colour, width)``."""
    out = []
    for line in overlay.polylines:
        pts = np.vstack([line.points, line.points[:1]]) if line.closed else line.points
        pts = [tuple(p) for p in pts.tolist()]
        out += [(a, b, line.color, float(line.width)) for a, b in zip(pts[:-1], pts[1:])]
    for marker in overlay.markers:
        r = 0.02 * marker.size
        for axis in np.eye(3)[:2]:
            out.append((tuple((marker.position - r * axis).tolist()), tuple((marker.position + r * axis).tolist()),
                        marker.color, 2.0))
    return out


def _dots(line: Polyline, spacing: float) -> list[tuple[float, float, float]]:
    """Points along ``line`` about ``spacing`` m apart, its vertices' ends included."""
    pts = np.vstack([line.points, line.points[:1]]) if line.closed else line.points
    out = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        out.append(a + np.outer(np.arange(1, n + 1) / n, b - a))
    return [tuple(p) for p in np.vstack(out).tolist()]


def _gui_line_color(color: Color, style: DebugStyle) -> Color:
    return style.light_as if sum(color) > style.light else color


_PAUSED: dict[int, int] = {}  # client -> depth of the rendering_paused blocks open on it


@contextmanager
def rendering_paused(client: int) -> Iterator[None]:
    """Stop PyBullet's GUI from rendering inside the block (``COV_ENABLE_RENDERING``), then render again.

    The GUI answers debug and posing calls between frames; with rendering
    off it answers at once, so a batch of them (a world step, a
    :meth:`DebugDrawing.draw`) costs no frames. Blocks nest (only the
    outermost switches); rendering is switched back on even if the block
    raises, unless the window was closed meanwhile.
    """
    depth = _PAUSED.get(client, 0)
    if depth == 0:
        pb.configureDebugVisualizer(pb.COV_ENABLE_RENDERING, 0, physicsClientId=client)
    _PAUSED[client] = depth + 1
    try:
        yield
    finally:
        if depth:
            _PAUSED[client] = depth
        else:
            del _PAUSED[client]
            if pb.isConnected(client):
                pb.configureDebugVisualizer(pb.COV_ENABLE_RENDERING, 1, physicsClientId=client)
