r"""Compiled step of :meth:`cbf_gym.lookahead.prediction.HumanPredictor.update` (numba), the one implementation: the
filtered body velocity and turn rate of each human and its cylinder (centre, radius, top), in one loop over
the humans instead of ~40 numpy calls on arrays of a few numbers. ``tests/lookahead/test_prediction.py`` checks the
predictor's behaviour (filtering, turns, lost tracks) and, in ``test_predictor_matches_its_definition``,
every field against a plain-Python evaluation of the formulas of the class docstring. Compiled for one
signature at import, cached on disk.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

__all__ = ["predictor_step", "replay"]

_F1 = types.Array(types.float64, 1, "A", readonly=True)
_F2 = types.Array(types.float64, 2, "A", readonly=True)
_F3 = types.Array(types.float64, 3, "A", readonly=True)
_f = types.float64
_out2 = types.float64[:, ::1]
_out1 = types.float64[::1]


@njit(types.Tuple((_out2, _out2, _out1, _out2, _out2, _out1, _out1, _out1))(
    _F3, _F3, _F2, _F2, _F2, _F1, types.Array(types.boolean, 1, "A", readonly=True), _f, _f, _f, _f, _f, _f, _f,
    types.int64), cache=True)
def predictor_step(kp, vel, ages, velocity, measured, turn, new, gain, elapsed, max_turn_rate, heading_speed,
                   limb_swing, lost_track_speed, tau, pelvis):
    r"""One update: ``(velocity, measured, turn, centre, velocity_out, radius, top, oldest)``.

    Args:
        kp, vel: Tracked keypoints and their velocities (H, K, 3); ``ages`` (H, K) s.
        velocity, measured, turn: The filter's state (H, 2), (H, 2), (H,) (ignored for a ``new`` human).
        new: (H,) humans with no state yet: the estimate starts at the measured pelvis velocity if fresh (0 else).
        gain: :math:`\Delta t / (\tau + \Delta t)`; ``elapsed``: time since the last update (s, 0: none).
        max_turn_rate: Clip of the measured turn rate (rad/s); 0: no turn filtering.
        heading_speed: Speed (m/s) below which a heading is not measured.
        limb_swing, lost_track_speed: Radius terms (m, m/s per s of age).
        tau: Velocity filter time constant (s): the turning estimate is turned forward by
            :math:`\hat\omega \tau`, the filter's lag.
        pelvis: Index of the pelvis keypoint (the body's axis).
    """
    n_h, n_k = kp.shape[0], kp.shape[1]
    v_new = np.empty((n_h, 2))
    m_new = np.empty((n_h, 2))
    t_new = np.zeros(n_h)
    centre = np.empty((n_h, 2))
    v_out = np.empty((n_h, 2))
    radius = np.empty(n_h)
    top = np.empty(n_h)
    oldest = np.empty(n_h)
    for h in range(n_h):
        fresh = ages[h, pelvis] == 0.0
        mx, my = vel[h, pelvis, 0], vel[h, pelvis, 1]
        if new[h]:
            vx, vy = (mx, my) if fresh else (0.0, 0.0)
            v_new[h, 0], v_new[h, 1] = vx, vy
            m_new[h, 0], m_new[h, 1] = vx, vy
        else:
            vx, vy = velocity[h, 0], velocity[h, 1]
            if fresh:  # a lost pelvis keeps its estimate
                vx, vy = vx + gain * (mx - vx), vy + gain * (my - vy)
            v_new[h, 0], v_new[h, 1] = vx, vy
            w = turn[h]
            if max_turn_rate > 0 and elapsed > 0:
                # heading change of the measured velocity over the step, clipped (a reversal is not a turn)
                px, py = measured[h, 0], measured[h, 1]
                rate = 0.0
                if math.hypot(px, py) > heading_speed and math.hypot(mx, my) > heading_speed:
                    rate = math.atan2(px * my - py * mx, px * mx + py * my) / elapsed
                rate = min(max(rate, -max_turn_rate), max_turn_rate)
                if fresh:
                    w = w + gain * (rate - w)
            t_new[h] = w
            if fresh:
                m_new[h, 0], m_new[h, 1] = mx, my
            else:
                m_new[h, 0], m_new[h, 1] = measured[h, 0], measured[h, 1]
        age = -np.inf
        high = -np.inf
        for k in range(n_k):
            age = max(age, ages[h, k])
            high = max(high, kp[h, k, 2])
        oldest[h], top[h] = age, high
        ax, ay = kp[h, pelvis, 0], kp[h, pelvis, 1]
        spread = -np.inf
        for k in range(n_k):  # the keypoints' horizontal spread about the axis, in every direction
            ox, oy = kp[h, k, 0] - ax, kp[h, k, 1] - ay
            spread = max(spread, math.sqrt(ox * ox + oy * oy))
        radius[h] = spread + limb_swing + lost_track_speed * age
        if max_turn_rate > 0:
            # the filter lags a turning velocity by about w tau: turn the estimate forward by that angle
            lag = t_new[h] * tau
            c, s = math.cos(lag), math.sin(lag)
            vx, vy = c * vx - s * vy, s * vx + c * vy
        v_out[h, 0], v_out[h, 1] = vx, vy
        centre[h, 0], centre[h, 1] = ax + age * vx, ay + age * vy
    return v_new, m_new, t_new, centre, v_out, radius, top, oldest


#: m, the slack of :func:`replay`'s skip: an update is skipped only when its lower bound clears ``match`` by this
#: (the arc lengths' rounding is some 1e-13 m).
SKIP_SLACK = 1e-6


@njit(types.boolean[::1](_F3, _F3, types.float64[:, ::1], types.int64, types.Array(types.int64, 1, "A", readonly=True),
                         _F2, _F2, types.float64[:, :, ::1], types.int64, _f, _f, _f, _f, _f), cache=True)
def replay(past_c, past_v, arc, n, start, centre, velocity, axes, lag, dt, match, away, cos_min, min_speed):
    r"""Replace in ``axes`` (T, H, 2) the look-ahead of each human that walked here before by its own past.

    ``past_c``, ``past_v``: the axis positions and velocities (as measured) recorded at the last ``n`` updates,
    one per control period ``dt``, the last being now (first ``n`` rows of (N, H, 2)); human ``h``'s record
    starts at update ``start[h]`` (it entered then; the rows before are not its). A past update
    :math:`i \le n - 1 - \text{lag}` matches when its axis is within ``match`` (m) of ``centre``, the axis
    went farther than ``away`` (m) from ``centre`` at some update after :math:`i`, and its velocity makes
    :math:`\cos > \text{cos\_min}` with ``velocity`` (forward) or :math:`< -\text{cos\_min}` (backward).
    Matches come in passes (runs of consecutive updates); in the latest forward pass the update nearest to
    ``centre`` is replayed, :math:`c + p_{i+j} - p_i` at step :math:`j`; failing that the nearest of the
    latest backward pass is retraced, :math:`c + p_{i-j} - p_i`, and beyond the recorded past goes straight
    on at the reverse of the first velocity. Humans slower than ``min_speed`` keep ``axes``. Returns which
    humans were replayed (H,).

    ``arc`` (N, H) is each human's path length from the start of its record to each update (m, summed update to
    update); this call writes its row of the last update, ``n - 1`` (0 where the record starts). The scan
    skips the updates that cannot match: after an update :math:`i` at distance :math:`d_i >` ``match`` from
    ``centre`` (once the axis has gone farther than ``away``), an update :math:`k < i` is at least
    :math:`d_i - (a_i - a_k)` away (the triangle inequality along the path), so the updates with
    :math:`a_i - a_k < d_i - \text{match}` are passed over at once (a binary search on the non-decreasing
    ``arc``, less :data:`SKIP_SLACK`). They are no matches, and the scan's state is what they would leave: a pass
    already ended at :math:`i`, and the axis has gone. The same answer as the whole scan; the work grows with
    the revisits, not with the record's length.
    """
    n_t, n_h = axes.shape[0], axes.shape[1]
    replayed = np.zeros(n_h, dtype=np.bool_)
    if n < 1:
        return replayed
    for h in range(n_h):  # the path length to the last update
        if start[h] >= n - 1:
            arc[n - 1, h] = 0.0
        else:
            dx, dy = past_c[n - 1, h, 0] - past_c[n - 2, h, 0], past_c[n - 1, h, 1] - past_c[n - 2, h, 1]
            arc[n - 1, h] = arc[n - 2, h] + math.sqrt(dx * dx + dy * dy)
    last = n - 1 - lag
    if last < 0:
        return replayed
    for h in range(n_h):
        cx, cy = centre[h, 0], centre[h, 1]
        vx, vy = velocity[h, 0], velocity[h, 1]
        speed = math.sqrt(vx * vx + vy * vy)
        if speed < min_speed:
            continue
        forward, backward = -1, -1
        best_f, best_b = np.inf, np.inf
        run = 0  # the kind of the run of matches being walked: 1 forward, -1 backward, 0 none
        gone = False  # the axis was farther than `away` at some update after i (scanning i downwards)
        first = start[h]
        i = n
        while i > first:
            i -= 1
            px, py = past_c[i, h, 0], past_c[i, h, 1]
            dx, dy = px - cx, py - cy
            d2 = dx * dx + dy * dy
            kind = 0
            if i <= last and gone and d2 < match * match:
                ux, uy = past_v[i, h, 0], past_v[i, h, 1]
                norm = math.sqrt(ux * ux + uy * uy) * speed
                if norm > 1e-9:
                    cos = (ux * vx + uy * vy) / norm
                    kind = 1 if cos > cos_min else -1 if cos < -cos_min else 0
            if run == 1 and kind != 1:
                break  # the latest forward pass is walked: its nearest update wins
            if run == -1 and kind != -1:
                run = 2  # the latest backward pass is walked; forward ones may still come
            if kind == 1:
                run = 1
                if d2 < best_f:
                    forward, best_f = i, d2
            elif kind == -1 and run in (0, -1):
                run = -1
                if d2 < best_b:
                    backward, best_b = i, d2
            if d2 > away * away:
                gone = True
            if gone and d2 > match * match:  # skip the updates that cannot come within `match` (docstring)
                gap = math.sqrt(d2) - match - SKIP_SLACK
                if gap > 0.0:
                    lo, hi, bound = first, i, arc[i, h] - gap  # the first k in [first, i) with arc[k] > bound
                    while lo < hi:
                        mid = (lo + hi) // 2
                        if arc[mid, h] > bound:
                            hi = mid
                        else:
                            lo = mid + 1
                    i = lo  # the loop's next update is lo - 1
        if forward >= 0:
            i = forward
            for j in range(n_t):
                k = min(i + j + 1, n - 1)
                axes[j, h, 0] = cx + past_c[k, h, 0] - past_c[i, h, 0]
                axes[j, h, 1] = cy + past_c[k, h, 1] - past_c[i, h, 1]
            replayed[h] = True
        elif backward >= 0:
            i = backward
            for j in range(n_t):
                k = i - j - 1
                extra = 0.0
                if k < first:
                    extra = (first - k) * dt
                    k = first
                axes[j, h, 0] = cx + past_c[k, h, 0] - past_c[i, h, 0] - extra * past_v[first, h, 0]
                axes[j, h, 1] = cy + past_c[k, h, 1] - past_c[i, h, 1] - extra * past_v[first, h, 1]
            replayed[h] = True
    return replayed
