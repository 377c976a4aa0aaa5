r"""Proven lower bounds of collision-shape distances from the segment model (the ground-truth gate).

:meth:`envs.world.World.ground_truth` is the minimum of PyBullet's
``getClosestPoints`` over (robot link, other link) pairs. Most pairs are far
apart, and a pair whose distance provably exceeds the best found so far (or
the search range) need not be queried. The bound comes from the keypoints
the world already has (robot forward kinematics, human keypoints), with no
PyBullet call:

- **Features.** For every collision link ``l`` of a body, the keypoints that
  are rigid in ``l``'s frame (their link-frame position does not change with
  the joints; found by sampling random joint values), and the features
  :math:`F_l`: every segment between two of them (a single rigid keypoint is
  a point feature).
- **Deviation.** :math:`\delta_l = \max_{x \in S_l} d(x, F_l)`, the farthest
  point of the link's collision shape :math:`S_l` (spheres, capsules, boxes,
  convex meshes, each a convex core :math:`\mathrm{conv}(V)` plus a radius
  :math:`r`, grown by PyBullet's collision margin) from the nearest feature.
  :math:`f(x) = d(x, F_l)` is 1-Lipschitz, so with cells of edge :math:`h`
  and half-diagonal :math:`\rho = \sqrt 3 h / 2` covering the core's box,

  .. math:: \delta_l \le \max_{c \in C} f(c) + \rho + r, \qquad
            C = \{c : n_i \cdot c + b_i \le \rho \ \forall \text{ facets } (n_i, b_i) \text{ of } \mathrm{conv}(V)\}

  (every core point lies within :math:`\rho` of its cell centre, and that
  centre is in :math:`C`). A core that is a point or a segment (sphere,
  capsule) is sampled along its length instead (:math:`\rho = h/2`). The
  features are rigid in the link, so :math:`\delta_l` holds in every pose.
- **Bound.** For links ``a`` and ``b`` of two bodies, any :math:`x \in S_a`,
  :math:`y \in S_b` have features :math:`f, g` within :math:`\delta_a`,
  :math:`\delta_b`, so

  .. math:: d(S_a, S_b) \ge \min_{f \in F_a, g \in F_b} d(f, g) - \delta_a - \delta_b .
  :label: gate

  A bound at or below 0 says nothing about a penetration depth and is
  reported as ``-inf`` (the pair is always queried).
- **Boxes.** A robot link whose collision shape is rigid in the platform
  frame (the platform, the arm's base; found by the same sampling) also
  has a box :math:`B_a` there holding its shape (the cores' box grown by
  their radius and the margin). Any :math:`y \in S_b` lies within
  :math:`\delta_b` of a feature :math:`g` of ``b``, so

  .. math:: d(S_a, S_b) \ge \min_{g \in F_b} d(B_a, g) - \delta_b ,
  :label: box

  with :math:`d(B, g)` the segment-box distance in the platform frame, from
  below to 1e-7 m (:func:`_segment_box_distance`); the larger of eqs. (gate) and (box)
  counts. The platform's features are its keypoints, up to 0.27 m from its
  corners; its box is the shape itself. :func:`link_pair_bounds`
  evaluates eq. (gate) for all link pairs of a robot against N bodies in one
  compiled call; :func:`ordered_link_pairs` does it for every robot of a step
  and lists, robot by robot, the pairs within reach in the order the search
  queries them.

``tests/envs/test_shape_bounds.py`` checks eq. (gate) against ``getClosestPoints``
on recorded episodes and random poses, and the gated ground truth against
the whole-body query.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pybullet as p
from numba import njit
from scipy.spatial import ConvexHull, QhullError

from cbf_gym.kernels import segment as _segment_kernel
from cbf_gym.kernels.cache import njit_cached
from cbf_gym.kernels.segment import bounding_ball, segment_distance

__all__ = ["LinkFeatures", "link_features", "link_pair_bounds", "ordered_link_pairs", "GRID_STEP",
           "RIGID_TOLERANCE"]

#: Cell edge (m) of the grid that bounds a link's deviation (adds at most sqrt(3)/2 of it to the bound).
GRID_STEP = 0.01
#: A keypoint is rigid in a link when its link-frame position varies by less than this over the samples (m).
#: PyBullet's link states of the humanoid carry ~1e-7 m of rounding; a joint between link and keypoint
#: moves it by 0.1 m or more in these bodies. The largest spread of a rigid keypoint is added to the
#: deviation.
RIGID_TOLERANCE = 1e-5
#: Subtracted from every bound (m): the segment distance's error (:mod:`cbf_gym.kernels.segment`: rounding,
#: and for (near-)parallel features at most sqrt(PARALLEL_SIN_SQ) = 3.2e-7 m per metre of feature; features
#: here are at most about 1 m long), far below the 0.01 m slack of the search, which covers GJK's tolerance.
_ROUNDING = 1e-6


@dataclass(frozen=True)
class LinkFeatures:
    r"""The gate's data of one body type (read-only arrays).

    Attributes:
        links: PyBullet link indices with a collision shape, in the order of the arrays (L,).
        features: Keypoint index pairs of every feature segment of the body, shape (F, 2) (a point: i, i).
        offsets: Features of link ``l`` are ``members[offsets[l]:offsets[l + 1]]``, shape (L + 1,).
        members: Feature indices, grouped by link.
        deviation: :math:`\delta_l` of every link (m), shape (L,); ``inf`` for a link without a rigid keypoint.
        radius: Largest deviation (m; ``inf`` if a link has none): every shape point is within it of a
            feature, so within it of the keypoints' convex hull (the bounding-sphere test).
        box: For a body with a platform frame (a pose ``(x, y, theta)`` in the floor plane), each link's
            collision shape as a box in that frame where the shape is rigid in it, shape (L, 2, 3) (lower,
            upper corner; m); NaN for the links that move in it and for a body without one (eq. box).
    """

    links: tuple[int, ...]
    features: np.ndarray
    offsets: np.ndarray
    members: np.ndarray
    deviation: np.ndarray
    radius: float
    box: np.ndarray


def _rotation(quaternion) -> np.ndarray:
    return np.array(p.getMatrixFromQuaternion(quaternion)).reshape(3, 3)


def _inertial_frame(client: int, body: int, link: int) -> tuple[np.ndarray, np.ndarray]:
    """World pose (position, rotation) of a link's inertial frame, where collision shapes are placed."""
    if link == -1:
        position, orientation = p.getBasePositionAndOrientation(body, physicsClientId=client)
    else:
        state = p.getLinkState(body, link, computeForwardKinematics=1, physicsClientId=client)
        position, orientation = state[0], state[1]
    return np.asarray(position, dtype=float), _rotation(orientation)


def _shape_cores(client: int, body: int, link: int) -> list[tuple[np.ndarray, float]]:
    """Every collision shape of ``link`` as (core vertices in the inertial frame (n, 3), radius) (m).

    Spheres: the centre and the radius; capsules: the two axis ends (local z) and the radius; boxes and
    cylinders: the corners of their box; meshes: PyBullet's vertices (``getMeshData``, inertial frame).
    """
    cores = []
    for shape in p.getCollisionShapeData(body, link, physicsClientId=client):
        kind, dims = shape[2], shape[3]
        position, rotation = np.asarray(shape[5], dtype=float), _rotation(shape[6])
        if kind == p.GEOM_MESH:
            vertices = np.asarray(p.getMeshData(body, link, physicsClientId=client)[1], dtype=float)
            cores.append((vertices, 0.0))
            continue
        if kind == p.GEOM_SPHERE:
            local, radius = np.zeros((1, 3)), float(dims[0])
        elif kind == p.GEOM_CAPSULE:
            local, radius = np.array([[0.0, 0.0, -0.5 * dims[0]], [0.0, 0.0, 0.5 * dims[0]]]), float(dims[1])
        elif kind == p.GEOM_BOX:
            half = 0.5 * np.asarray(dims[:3], dtype=float)
            local, radius = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half, 0.0
        elif kind == p.GEOM_CYLINDER:
            r, half = float(dims[1]), 0.5 * float(dims[0])
            local = np.array([[x, y, z] for x in (-r, r) for y in (-r, r) for z in (-half, half)])
            radius = 0.0
        else:
            raise ValueError(f"link {link} of body {body}: collision shape type {kind} has no bound")
        cores.append((local @ rotation.T + position, radius))
    return cores


def _collision_margin(client: int, body: int, link: int, cores: list[tuple[np.ndarray, float]], pos: np.ndarray,
                      rot: np.ndarray) -> float:
    """PyBullet's collision margin of ``link`` (m): how far its ``getAABB`` exceeds the box of its shapes'
    ``cores`` (inertial frame ``pos``, ``rot``) grown by their largest radius."""
    box = np.asarray(p.getAABB(body, link, physicsClientId=client), dtype=float)
    world = np.concatenate([v @ rot.T + pos for v, _ in cores])
    radii = max(r for _, r in cores)
    return max(0.0, float(np.max(np.concatenate([world.min(axis=0) - radii - box[0],
                                                 box[1] - world.max(axis=0) - radii]))))


def _distance_to_features(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """min over segments (a_i, b_i) of the distance of every point x (n, 3) (m)."""
    best = np.full(len(x), np.inf)
    for ai, bi in zip(a, b):
        u = bi - ai
        uu = float(u @ u)
        s = np.zeros(len(x)) if uu == 0.0 else np.clip((x - ai) @ u / uu, 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(x - ai - s[:, None] * u, axis=1))
    return best


def _core_deviation(vertices: np.ndarray, a: np.ndarray, b: np.ndarray, step: float) -> float:
    """Upper bound of max over conv(vertices) of the distance to the nearest feature (module docstring)."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    try:
        hull = ConvexHull(vertices) if len(vertices) >= 4 else None
    except QhullError:  # flat or degenerate: a point or a segment
        hull = None
    if hull is None:
        far = int(np.argmax(np.linalg.norm(vertices - vertices[0], axis=1)))
        start, end = vertices[0], vertices[far]
        if len(vertices) > 2 and np.linalg.norm(np.cross(vertices - start, end - start), axis=1).max() > 1e-12:
            raise ValueError("flat collision mesh: not supported by the deviation bound")
        n = max(1, int(math.ceil(np.linalg.norm(end - start) / step)))
        centres = start + (np.arange(n)[:, None] + 0.5) / n * (end - start)
        return float(_distance_to_features(centres, a, b).max() + 0.5 * np.linalg.norm(end - start) / n)
    counts = np.maximum(1, np.ceil((hi - lo) / step).astype(int))
    axes = [lo[i] + (np.arange(counts[i]) + 0.5) * step for i in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    rho = 0.5 * math.sqrt(3.0) * step
    inside = np.all(centres @ hull.equations[:, :3].T + hull.equations[:, 3] <= rho, axis=1)
    return float(_distance_to_features(centres[inside], a, b).max() + rho)


def link_features(client: int, body: int, links: tuple[int, ...], keypoints: Callable[[], np.ndarray],
                  set_random_pose: Callable[[np.random.Generator], None], samples: int = 6,
                  step: float = GRID_STEP, platform: Callable[[], np.ndarray] | None = None) -> LinkFeatures:
    """The gate's features and deviations of a body (module docstring), from ``samples`` random poses.

    ``set_random_pose(rng)`` poses the PyBullet body at random joint values and ``keypoints()`` returns
    the body's keypoints (K, 3) at the current PyBullet pose, computed like the world computes them. The
    body is left in the last random pose (the caller re-poses it). The collision margin is measured as
    how far ``getAABB`` exceeds the box of the shapes' vertices and added to every deviation.
    ``platform()``, if given, returns the body's platform pose ``(x, y, theta)`` at the current pose: the
    links whose shapes are rigid in that frame get their box in it (:attr:`LinkFeatures.box`).
    """
    rng = np.random.default_rng(0)
    local = []  # per sample: (L, K, 3) keypoints in each link's inertial frame
    frames = []
    in_platform = []  # per sample: per link, its shapes' core vertices in the platform frame
    for _ in range(samples):
        set_random_pose(rng)
        kp = np.asarray(keypoints(), dtype=float)
        poses = [_inertial_frame(client, body, link) for link in links]
        local.append(np.stack([(kp - pos) @ rot for pos, rot in poses]))
        frames.append(poses)
        if platform is not None:
            x, y, theta = np.asarray(platform(), dtype=float)
            c, s_ = math.cos(theta), math.sin(theta)
            to_platform = np.array([[c, s_, 0.0], [-s_, c, 0.0], [0.0, 0.0, 1.0]])  # R_z(theta)^T
            in_platform.append([[((v @ rot.T + pos) - (x, y, 0.0)) @ to_platform.T
                                 for v, _ in _shape_cores(client, body, link)] for link, (pos, rot) in zip(links, poses)])
    local = np.stack(local)
    spread = np.abs(local - local[0]).max(axis=(0, 3))  # (L, K)
    feature_index: dict[tuple[int, int], int] = {}
    members, offsets, deviation = [], [0], []
    for li, link in enumerate(links):
        rigid = np.flatnonzero(spread[li] < RIGID_TOLERANCE).tolist()
        pairs = [(i, j) for k, i in enumerate(rigid) for j in rigid[k + 1:]] or [(i, i) for i in rigid]
        for pair in pairs:
            members.append(feature_index.setdefault(pair, len(feature_index)))
        offsets.append(len(members))
        if not pairs:
            deviation.append(np.inf)
            continue
        a = np.array([local[-1, li, i] for i, _ in pairs])
        b = np.array([local[-1, li, j] for _, j in pairs])
        worst = 0.0
        cores = _shape_cores(client, body, link)
        margin = _collision_margin(client, body, link, cores, *frames[-1][li])
        for vertices, radius in cores:
            worst = max(worst, _core_deviation(vertices, a, b, step) + radius)
        deviation.append(worst + margin + float(spread[li, rigid].max()))
    features = np.array(sorted(feature_index, key=feature_index.get), dtype=np.int64).reshape(-1, 2)
    deviation = np.array(deviation)
    boxes = np.full((len(links), 2, 3), np.nan)
    for li, link in enumerate(links if platform is not None else ()):
        vertices = [np.concatenate(sample[li]) for sample in in_platform]  # (V, 3) per sample
        moved = max(float(np.abs(v - vertices[0]).max()) for v in vertices)
        if moved >= RIGID_TOLERANCE:
            continue  # the shape moves in the platform frame (an arm link)
        cores = _shape_cores(client, body, link)
        grow = max(r for _, r in cores) + _collision_margin(client, body, link, cores, *frames[-1][li]) + moved
        boxes[li, 0] = np.min([v.min(axis=0) for v in vertices], axis=0) - grow
        boxes[li, 1] = np.max([v.max(axis=0) for v in vertices], axis=0) + grow
    out = LinkFeatures(tuple(links), features, np.array(offsets, dtype=np.int64), np.array(members, dtype=np.int64),
                       deviation, float(deviation.max()) if deviation.size else 0.0, boxes)
    for arr in (out.features, out.offsets, out.members, out.deviation, out.box):
        arr.setflags(write=False)
    return out


# -- the compiled bound ---------------------------------------------------------------------------

@njit(cache=True)
def _feature_balls(kp, feat):
    """Midpoint (F, 3) and half length (F,) (m) of every feature segment: the segment lies in that ball."""
    mid = np.empty((feat.shape[0], 3))
    half = np.empty(feat.shape[0])
    for f in range(feat.shape[0]):
        i, j = feat[f, 0], feat[f, 1]
        dx, dy, dz = kp[j, 0] - kp[i, 0], kp[j, 1] - kp[i, 1], kp[j, 2] - kp[i, 2]
        mid[f, 0], mid[f, 1], mid[f, 2] = kp[i, 0] + 0.5 * dx, kp[i, 1] + 0.5 * dy, kp[i, 2] + 0.5 * dz
        half[f] = 0.5 * math.sqrt(dx * dx + dy * dy + dz * dz)
    return mid, half


@njit(cache=True)
def _largest_finite(values):
    """The largest finite entry of ``values`` (0 if none): a link without features has an infinite deviation."""
    top = 0.0
    for v in values:
        if math.isfinite(v):
            top = max(top, v)
    return top


@njit(cache=True)
def _segment_box_distance(x0, y0, z0, x1, y1, z1, box):
    """A lower bound (m), within 1e-7 m of the distance, of the segment (x0, y0, z0)-(x1, y1, z1) to the
    axis-aligned box ``box`` (2, 3). The distance of the segment's point at t is convex in t and
    ``|p1 - p0|``-Lipschitz: a golden-section search keeps a minimiser in its bracket, so the least value
    found, less the length times the last bracket, is below the minimum."""
    dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    lo, hi = 0.0, 1.0
    ratio = 0.6180339887498949
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    fa = _point_box_distance(x0 + a * dx, y0 + a * dy, z0 + a * dz, box)
    fb = _point_box_distance(x0 + b * dx, y0 + b * dy, z0 + b * dz, box)
    best = min(fa, fb, _point_box_distance(x0, y0, z0, box), _point_box_distance(x1, y1, z1, box))
    while (hi - lo) * length > 1e-7 and best > 0.0:
        if fa <= fb:  # a minimiser lies in [lo, b]
            hi, b, fb = b, a, fa
            a = hi - ratio * (hi - lo)
            fa = _point_box_distance(x0 + a * dx, y0 + a * dy, z0 + a * dz, box)
            best = min(best, fa)
        else:  # in [a, hi]
            lo, a, fa = a, b, fb
            b = lo + ratio * (hi - lo)
            fb = _point_box_distance(x0 + b * dx, y0 + b * dy, z0 + b * dz, box)
            best = min(best, fb)
    return max(best - (hi - lo) * length, 0.0)


@njit(cache=True)
def _point_box_distance(x, y, z, box):
    """Distance (m) of the point (x, y, z) to the axis-aligned box ``box`` (2, 3)."""
    gx = max(box[0, 0] - x, x - box[1, 0], 0.0)
    gy = max(box[0, 1] - y, y - box[1, 1], 0.0)
    gz = max(box[0, 2] - z, z - box[1, 2], 0.0)
    return math.sqrt(gx * gx + gy * gy + gz * gz)


@njit_cached(depends=(_segment_kernel,))
def _link_pair_bounds(kp_a, feat_a, off_a, mem_a, dev_a, rad_a, box_a, frame_a, kp_b, feat_b, off_b, mem_b, dev_b,
                      rad_b, cutoff, out):
    la, lb, fa, fb = dev_a.size, dev_b.size, feat_a.shape[0], feat_b.shape[0]
    # Bounding sphere of robot a's keypoints: every shape point is within (max keypoint radius + rad_a).
    ax, ay, az, ra = bounding_ball(kp_a)
    # Two features whose balls are this far apart put every link pair of theirs at least cutoff away (the
    # largest deviations and two roundings, of the balls' gap and of the bound): their exact distance is not
    # needed, the gap stands in for it.
    far = cutoff + _largest_finite(dev_a) + _largest_finite(dev_b) + 2.0 * _ROUNDING
    mid_a, half_a = _feature_balls(kp_a, feat_a)
    dist = np.empty((fa, fb))
    for n in range(kp_b.shape[0]):
        kp = kp_b[n]
        bx, by, bz, rb = bounding_ball(kp)
        gap = math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2) - ra - rb
        if gap - rad_a - rad_b - _ROUNDING >= cutoff:
            out[:, n * lb:(n + 1) * lb] = np.inf  # the whole body is out of reach
            continue
        mid_b, half_b = _feature_balls(kp, feat_b)
        for i in range(fa):
            a0, a1 = feat_a[i, 0], feat_a[i, 1]
            for j in range(fb):
                dx, dy, dz = mid_a[i, 0] - mid_b[j, 0], mid_a[i, 1] - mid_b[j, 1], mid_a[i, 2] - mid_b[j, 2]
                gap = math.sqrt(dx * dx + dy * dy + dz * dz) - half_a[i] - half_b[j]
                if gap >= far:
                    dist[i, j] = gap
                    continue
                b0, b1 = feat_b[j, 0], feat_b[j, 1]
                dist[i, j] = segment_distance(kp_a[a0, 0], kp_a[a0, 1], kp_a[a0, 2], kp_a[a1, 0], kp_a[a1, 1],
                                              kp_a[a1, 2], kp[b0, 0], kp[b0, 1], kp[b0, 2], kp[b1, 0],
                                              kp[b1, 1], kp[b1, 2])[2]
        boxed = False  # body n's keypoints in a's platform frame, once a link with a box needs them
        for x in range(la):
            for y in range(lb):
                best = np.inf
                for u in range(off_a[x], off_a[x + 1]):
                    for v in range(off_b[y], off_b[y + 1]):
                        best = min(best, dist[mem_a[u], mem_b[v]])
                bound = best - dev_a[x] - dev_b[y] - _ROUNDING
                if bound < cutoff and not math.isnan(box_a[x, 0, 0]):  # eq. (box): maybe closer to the truth
                    if not boxed:
                        local = _in_platform(kp, frame_a)
                        boxed = True
                    near = np.inf
                    for v in range(off_b[y], off_b[y + 1]):
                        b0, b1 = feat_b[mem_b[v], 0], feat_b[mem_b[v], 1]
                        near = min(near, _segment_box_distance(local[b0, 0], local[b0, 1], local[b0, 2],
                                                               local[b1, 0], local[b1, 1], local[b1, 2], box_a[x]))
                    bound = max(bound, near - dev_b[y] - _ROUNDING)
                out[x, n * lb + y] = np.inf if bound >= cutoff else bound if bound > 0.0 else -np.inf
    return out


@njit(cache=True)
def _in_platform(kp, frame):
    """Points ``kp`` (K, 3) in the platform frame ``frame`` = (x, y, theta): R_z(theta)^T (p - (x, y, 0))."""
    c, s = math.cos(frame[2]), math.sin(frame[2])
    out = np.empty_like(kp)
    for k in range(kp.shape[0]):
        dx, dy = kp[k, 0] - frame[0], kp[k, 1] - frame[1]
        out[k, 0], out[k, 1], out[k, 2] = c * dx + s * dy, -s * dx + c * dy, kp[k, 2]
    return out


def link_pair_bounds(keypoints_a: np.ndarray, a: LinkFeatures, keypoints_b: np.ndarray, b: LinkFeatures,
                     cutoff: float, frame_a: np.ndarray | None = None) -> np.ndarray:
    """Lower bounds (eq. gate) of the distance of every link of body ``a`` to every link of N bodies ``b``.

    Args:
        keypoints_a: Keypoints of body a (Ka, 3) (m).
        a: Its :class:`LinkFeatures` (La links).
        keypoints_b: Keypoints of the N other bodies, all of one type, shape (N, Kb, 3).
        b: Their :class:`LinkFeatures` (Lb links).
        cutoff: Bounds at least this large (m) are reported as ``inf``, and computed only as far as
            needed: bodies whose bounding spheres are this far apart get ``inf`` everywhere without computing
            their features' distances, and two features whose balls (midpoint, half length) are far enough
            apart for every link pair of theirs to be out of reach get the balls' gap instead of their distance.
        frame_a: Body a's platform pose ``(x, y, theta)``: its links with a box (:attr:`LinkFeatures.box`)
            also get eq. (box), and the larger bound counts. None: eq. (gate) alone.

    Returns:
        Shape (La, N * Lb), column ``n * Lb + l`` for link ``l`` of body ``n``; ``-inf`` where the bound is
        at most 0 (a penetration is possible, nothing bounds its depth), ``inf`` where out of reach (a bound
        of at least ``cutoff``).
    """
    out = np.empty((a.deviation.size, keypoints_b.shape[0] * b.deviation.size))
    box, frame = _boxes(a, None if frame_a is None else np.asarray(frame_a, dtype=float).reshape(1, 3), 1)
    return _link_pair_bounds(keypoints_a, a.features, a.offsets, a.members, a.deviation, a.radius, box, frame[0],
                             keypoints_b, b.features, b.offsets, b.members, b.deviation, b.radius, float(cutoff), out)


def _boxes(a: LinkFeatures, frames: np.ndarray | None, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Body a's boxes and its ``count`` platform frames for the kernels: without frames, no boxes."""
    if frames is None:
        return np.full_like(a.box, np.nan), np.zeros((count, 3))
    return a.box, frames


@njit_cached(depends=(_segment_kernel,))
def _ordered_link_pairs(robots, kp_a, feat_a, off_a, mem_a, dev_a, rad_a, box_a, frames_a, kp_b, feat_b, off_b,
                        mem_b, dev_b, rad_b, same, cutoffs):
    la, lb, n_b = dev_a.size, dev_b.size, kp_b.shape[0]
    n_other = n_b - 1 if same else n_b
    others = np.empty((n_other, kp_b.shape[1], 3))  # bodies b but robot i itself (same type)
    body = np.empty(n_other, dtype=np.int64)
    bounds = np.empty((la, n_other * lb))
    width = n_other * lb
    start = np.empty(robots.size + 1, dtype=np.int64)
    pairs = np.empty((robots.size * la * width, 3), dtype=np.int64)
    lower = np.empty(robots.size * la * width)
    flat = np.empty(la * width, dtype=np.int64)
    n = 0
    for k in range(robots.size):
        i, cutoff = robots[k], cutoffs[k]
        start[k] = n
        m = 0
        for j in range(n_b):
            if not (same and j == i):
                others[m] = kp_b[j]
                body[m] = j
                m += 1
        _link_pair_bounds(kp_a[i], feat_a, off_a, mem_a, dev_a, rad_a, box_a, frames_a[i], others, feat_b, off_b,
                          mem_b, dev_b, rad_b, cutoff, bounds)
        count = 0
        for x in range(la):
            for y in range(width):
                if bounds[x, y] < cutoff:
                    flat[count] = x * width + y
                    count += 1
        values = np.empty(count)
        for c in range(count):
            values[c] = bounds[flat[c] // width, flat[c] % width]
        order = np.argsort(values, kind="mergesort")  # stable: ties in the order of the link pairs
        for c in range(count):
            x, y = flat[order[c]] // width, flat[order[c]] % width
            pairs[n, 0], pairs[n, 1], pairs[n, 2] = x, body[y // lb], y % lb
            lower[n] = values[order[c]]
            n += 1
    start[robots.size] = n
    return start, pairs[:n], lower[:n]


def ordered_link_pairs(robots: np.ndarray, keypoints_a: np.ndarray, a: LinkFeatures, keypoints_b: np.ndarray,
                       b: LinkFeatures, same: bool, cutoff: float | np.ndarray, frames_a: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The link pairs within reach of each robot in ``robots``, in the order of their bounds, one compiled call.

    For robot ``i`` (keypoints ``keypoints_a[i]``), eq. (gate) against the N bodies ``keypoints_b``
    (:func:`link_pair_bounds`; with ``same``, the bodies are the robots themselves and robot ``i`` is left
    out), keeping the pairs whose bound is below ``cutoff`` (m), sorted by bound (stable: ties in the order
    of :func:`link_pair_bounds`' columns). :meth:`envs.world.World.ground_truth` queries them in this order.

    Args:
        robots: Indices into ``keypoints_a`` of the robots to list, (Q,) int64.
        keypoints_a: Keypoints of every body a, (R, Ka, 3) (m); ``a`` their features (La links).
        keypoints_b: Keypoints of the N bodies b, (N, Kb, 3) (m); ``b`` their features (Lb links).
        same: Whether the bodies b are the bodies a (a robot is not paired with itself).
        cutoff: Bound (m) from which a pair is out of reach: one for all, or one per robot of ``robots`` (Q,).
        frames_a: The platform poses ``(x, y, theta)`` of every body a, (R, 3): eq. (box) too
            (:func:`link_pair_bounds`). None: eq. (gate) alone.

    Returns:
        ``(start, pairs, bounds)``: robot ``robots[k]``'s pairs are rows ``start[k]:start[k + 1]`` of
        ``pairs`` (n, 3) (index of the link in ``a.links``, body index into ``keypoints_b``, index of the link in
        ``b.links``) and of ``bounds`` (n,) (m; ``-inf`` where a contact is possible).
    """
    box, frames = _boxes(a, frames_a, keypoints_a.shape[0])
    cutoffs = np.asarray(cutoff, dtype=float)
    if cutoffs.shape != robots.shape:  # one for all (the world's cutoffs come one per robot already)
        cutoffs = np.broadcast_to(cutoffs, robots.shape)
    return _ordered_link_pairs(robots, keypoints_a, a.features, a.offsets, a.members, a.deviation, a.radius, box,
                               frames, keypoints_b, b.features, b.offsets, b.members, b.deviation, b.radius,
                               bool(same), np.ascontiguousarray(cutoffs))
