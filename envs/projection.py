r"""The camera projection: world points to the pixels of a frame rendered with PyBullet's matrices.

A frame of ``getCameraImage`` (:mod:`envs.rendering`) is rendered with a
view matrix :math:`V` and a projection matrix :math:`P` (column-major 4 x 4,
as PyBullet returns them). A world point :math:`x` lands on pixel

.. math::

    c = P V \begin{pmatrix} x \\ 1 \end{pmatrix}, \qquad
    u = \tfrac{W}{2} (1 + c_x / c_w), \qquad v = \tfrac{H}{2} (1 - c_y / c_w),

(pixel centres at half-integers, row 0 at the top). The overlays
(:mod:`envs.overlays`) are drawn through this function, so they line up with
the bodies; it needs neither PyBullet nor the renderer, so both modules
import it and neither imports the other's drawing.
"""

from __future__ import annotations

import numpy as np

__all__ = ["project"]


def project(points: np.ndarray, view: tuple, proj: tuple, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) (column u, row v; floats) of world points (N, 3), and (N,) in front of the camera.

    ``view`` and ``proj`` are PyBullet's 16-tuples (column-major), ``size``
    the frame's (width, height). A point at or behind the camera plane reads
    ``False`` (its pixel is meaningless).
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    width, height = size
    v = np.asarray(view, dtype=float).reshape(4, 4).T  # column-major -> row-major
    pr = np.asarray(proj, dtype=float).reshape(4, 4).T
    clip = np.c_[points, np.ones(len(points))] @ (pr @ v).T
    w = clip[:, 3]
    front = w > 1e-9
    safe = np.where(front, w, 1.0)
    u = 0.5 * width * (1.0 + clip[:, 0] / safe)
    row = 0.5 * height * (1.0 - clip[:, 1] / safe)
    return np.c_[u, row], front
