"""The experiment's own check that a flight, as the autopilot flies it, keeps clear.

An autopilot does not pass through a corner waypoint: it switches to the next
leg on entering the acceptance radius and flies inside the triangle (radius
before the corner, corner, radius after it). A mission whose corner cut
passes over a roof lower than the clearance is not safe to fly, however
cheap. The planners repair such corners (`refine`) and report what they could
not repair; this module decides again, independently of their code, for
every algorithm alike: it samples every leg and every corner's cut chord
finely and measures each sample against every building column near it.

A sample fails when it is lower than a column's top + clearance while
horizontally nearer to the column's footprint than the margin (for margin 0:
over the footprint's interior). Columns stand on the squares
[ix res, (ix + 1) res] x [iy res, (iy + 1) res] (local ENU metres, as the
waypoints). Sampling can only miss a failure (one thinner than the step), never
invent one.

Example
-------
>>> import numpy as np
>>> heights = np.zeros((10, 10)); heights[4:6, 4:6] = 8.0
>>> flown_track_clear(heights, 1.0, [(2.5, 5.0, 5.0), (5.0, 5.0, 5.0), (5.0, 8.5, 5.0)],
...                   acceptance_radius_m=2.0, clearance_m=1.0, margin_m=0.0)
False
>>> flown_track_clear(heights, 1.0, [(2.5, 2.5, 5.0), (8.5, 2.5, 5.0)],
...                   acceptance_radius_m=2.0, clearance_m=1.0, margin_m=0.0)
True
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: Distance between samples along a leg or chord (m).
SAMPLE_STEP_M = 0.02
#: A sample this much (m) below top + clearance is not yet too low: rounding, not a failure.
TOLERANCE_M = 1e-6
#: With margin 0, how far (in columns) around a sample it must be over too-tall columns.
HAIR = 1e-7


def flown_lines(waypoints_m: np.ndarray, acceptance_radius_m: float) -> list[tuple]:
    """The legs of a flight, then each corner's cut chord: from `acceptance_radius_m`
    before the corner to as far after it (no farther than the legs' lengths)."""
    w = np.asarray(waypoints_m, dtype=np.float64).reshape(-1, 3)
    lines = [(w[k], w[k + 1]) for k in range(len(w) - 1)]
    for k in range(1, len(w) - 1):
        u, v = w[k] - w[k - 1], w[k + 1] - w[k]
        lu, lv = np.linalg.norm(u), np.linalg.norm(v)
        if lu > 0 and lv > 0:
            lines.append((w[k] - u * min(acceptance_radius_m, lu) / lu,
                          w[k] + v * min(acceptance_radius_m, lv) / lv))
    return lines


def _samples(lines: list[tuple], step_m: float) -> np.ndarray:
    """Points along every line, both ends included, at most `step_m` apart: [n, 3]."""
    parts = []
    for a, b in lines:
        count = max(2, math.ceil(float(np.linalg.norm(b - a)) / step_m) + 1)
        t = np.linspace(0.0, 1.0, count)[:, None]
        parts.append(a + t * (b - a))
    return np.concatenate(parts) if parts else np.empty((0, 3))


def flown_track_clear(heights_m: np.ndarray, resolution_m: float,
                      waypoints_m: Sequence[Sequence[float]] | np.ndarray, *,
                      acceptance_radius_m: float, clearance_m: float, margin_m: float,
                      step_m: float = SAMPLE_STEP_M) -> bool:
    """Whether every leg and every corner cut of `waypoints_m` keeps clear of the columns.

    Parameters
    ----------
    heights_m : float [ny, nx]
        Each column's top (m, the map's `heights`).
    resolution_m : float
        Column width (m).
    waypoints_m : array_like [N, 3]
        The flight's waypoints, local ENU metres.
    acceptance_radius_m : float
        Where the autopilot switches legs before a corner (m).
    clearance_m, margin_m : float
        Least height above a top, for a point horizontally nearer than the margin to its
        footprint (margin 0: over it), m.
    step_m : float
        Sampling step along the track (m).

    Returns
    -------
    bool
    """
    heights = np.asarray(heights_m, dtype=np.float64)
    ny, nx = heights.shape
    points = _samples(flown_lines(waypoints_m, acceptance_radius_m), step_m)
    if not len(points):
        return True
    x, y, z = points[:, 0] / resolution_m, points[:, 1] / resolution_m, points[:, 2]

    def too_low(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        """Whether each sample is lower than column (ix, iy)'s top + clearance."""
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        top = heights[np.clip(iy, 0, ny - 1), np.clip(ix, 0, nx - 1)]
        return inside & (z < top + clearance_m - TOLERANCE_M)

    if margin_m <= 0:
        # over the interior of the columns it is too low for: every point within a hair
        # of it is over one of them (so a line along two roofs' shared edge is over them)
        over = np.ones(len(points), dtype=bool)
        for ex in (-HAIR, HAIR):
            for ey in (-HAIR, HAIR):
                over &= too_low(np.floor(x + ex).astype(np.int64),
                                np.floor(y + ey).astype(np.int64))
        return not over.any()
    reach = int(math.ceil(margin_m / resolution_m))
    ix0, iy0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    for dy in range(-reach, reach + 1):
        for dx in range(-reach, reach + 1):
            ix, iy = ix0 + dx, iy0 + dy
            gap_x = np.maximum(np.maximum(ix - x, x - (ix + 1)), 0.0) * resolution_m
            gap_y = np.maximum(np.maximum(iy - y, y - (iy + 1)), 0.0) * resolution_m
            if np.any((np.hypot(gap_x, gap_y) < margin_m) & too_low(ix, iy)):
                return False
    return True


__all__ = ["flown_track_clear", "flown_lines", "SAMPLE_STEP_M"]
