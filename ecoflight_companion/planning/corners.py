"""The geometry of a waypoint's corner: the autopilot's cut, the turn, the offset.

An autopilot switches to the next leg within its acceptance radius R of a
waypoint and flies a curve inside the corner, inside the triangle of the
corner and the points R before and R after it; the innermost line of that
triangle, the *cut chord* from the point R before the corner to the point R
after it (less where a leg is shorter), is what must keep the clearance
(`corner_chord`, judged by `clearance.Keepout`). A waypoint that barely turns
the path (`turn_deg`) or lies almost on the line through its neighbours
(`offset_m`) is redundant (`is_collinear`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: Acceptance radius (m) the missions send (mission.build_mission's default).
ACCEPTANCE_RADIUS_M = 2.0
#: A waypoint whose legs turn by less than this (degrees) is "collinear" with its neighbours.
COLLINEAR_DEG = 3.0
#: ... or one that lies within this distance (m) of the line through its neighbours.
COLLINEAR_OFFSET_M = 0.1


def corner_chord(before_m: Sequence[float], corner_m: Sequence[float], after_m: Sequence[float],
                 radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The cut chord of a corner: from `radius_m` before it to `radius_m` after it.

    The points lie on the incoming and the outgoing leg, at most a leg's length
    from the corner. An autopilot that switches legs within `radius_m` of a
    waypoint flies inside the triangle (chord start, corner, chord end); the
    chord is that triangle's innermost line.

    Example
    -------
    >>> a, b = corner_chord((0, 0, 0), (10, 0, 0), (10, 10, 0), 2.0)
    >>> a.tolist(), b.tolist()
    ([8.0, 0.0, 0.0], [10.0, 2.0, 0.0])
    """
    p = np.asarray(before_m, dtype=np.float64)
    c = np.asarray(corner_m, dtype=np.float64)
    n = np.asarray(after_m, dtype=np.float64)
    u, v = c - p, n - c
    lu, lv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
    a = c - u * (min(radius_m, lu) / lu) if lu > 0 else c.copy()
    b = c + v * (min(radius_m, lv) / lv) if lv > 0 else c.copy()
    return a, b


def turn_deg(before_m, corner_m, after_m) -> float:
    """How much the path turns at `corner_m`, in degrees (0: straight on)."""
    u = [float(c) - float(b) for b, c in zip(before_m, corner_m, strict=False)]
    v = [float(a) - float(c) for c, a in zip(corner_m, after_m, strict=False)]
    lu, lv = math.hypot(*u), math.hypot(*v)
    if lu == 0 or lv == 0:
        return 0.0
    cos = (u[0] * v[0] + u[1] * v[1] + u[2] * v[2]) / (lu * lv)
    return math.degrees(math.acos(min(1.0, max(-1.0, cos))))


def offset_m(before_m, corner_m, after_m) -> float:
    """Distance from `corner_m` to the segment joining its neighbours."""
    p = [float(v) for v in before_m]
    c = [float(v) for v in corner_m]
    d = [float(n) - q for q, n in zip(p, after_m, strict=False)]
    length2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    t = 0.0
    if length2 > 0:
        t = ((c[0] - p[0]) * d[0] + (c[1] - p[1]) * d[1] + (c[2] - p[2]) * d[2]) / length2
        t = min(1.0, max(0.0, t))
    return math.hypot(p[0] + t * d[0] - c[0], p[1] + t * d[1] - c[1], p[2] + t * d[2] - c[2])


def is_collinear(before_m, corner_m, after_m, *, max_turn_deg: float = COLLINEAR_DEG,
                 max_offset_m: float = COLLINEAR_OFFSET_M) -> bool:
    """Whether a waypoint is redundant in line: it turns the path by less than `max_turn_deg`,
    or lies within `max_offset_m` of the segment joining its neighbours."""
    return (turn_deg(before_m, corner_m, after_m) < max_turn_deg
            or offset_m(before_m, corner_m, after_m) < max_offset_m)
