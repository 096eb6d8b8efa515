"""What a flight passes over whose height was guessed (the map's `guessed` layer).

An imported building without a height or levels tag gets a guessed height
(`osm_heights.guess_heights`) and its cells are marked in `ObstacleMap.guessed`;
`guessed_under` tells a route how many such buildings it crosses, and with how
much room above their guessed tops.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy import ndimage

from ecoflight_companion.errors import PlanInputError
from ecoflight_companion.maps.model import ObstacleMap


class GuessedUnder(NamedTuple):
    """What a flight passes over whose height was guessed (see `guessed_under`)."""

    buildings: int  # groups of adjacent guessed cells (8-connected) the path crosses
    lowest_clearance_m: float | None  # least height of the path above their tops; None if none


def _cells_crossed(obstacle_map: ObstacleMap, points: np.ndarray) -> tuple[np.ndarray, ...]:
    """Every cell (ix, iy) whose square a polyline passes through (a segment of positive
    length inside it, or a lone point in it), with the lowest z of the polyline there."""
    res = obstacle_map.resolution
    cells_x, cells_y, lows = [], [], []
    if len(points) == 1:
        points = np.vstack([points, points])
    for p0, p1 in zip(points[:-1], points[1:], strict=True):
        d = p1 - p0
        # The parameters where the segment crosses a grid line, and its two ends.
        ts = [np.array([0.0, 1.0])]
        for axis in (0, 1):
            if d[axis] != 0.0:
                lo, hi = sorted((p0[axis] / res, p1[axis] / res))
                lines = np.arange(math.ceil(lo), math.floor(hi) + 1) * res
                ts.append((lines - p0[axis]) / d[axis])
        t = np.unique(np.clip(np.concatenate(ts), 0.0, 1.0))
        if len(t) == 1:  # a point: the cell it is in
            t = np.array([0.0, 0.0])
        # Each interval between crossings lies in one cell: the one holding its middle.
        centre = p0 + ((t[:-1] + t[1:]) / 2)[:, None] * d
        cells_x.append(np.floor(centre[:, 0] / res).astype(np.int64))
        cells_y.append(np.floor(centre[:, 1] / res).astype(np.int64))
        z = p0[2] + t * d[2]
        lows.append(np.minimum(z[:-1], z[1:]))  # z is linear along the interval
    return np.concatenate(cells_x), np.concatenate(cells_y), np.concatenate(lows)


def guessed_under(obstacle_map: ObstacleMap, points_m) -> GuessedUnder:
    """How many buildings of guessed height a flight passes over, and at what clearance.

    Parameters
    ----------
    obstacle_map : ObstacleMap
        Its `guessed` layer marks the cells whose top is a guess.
    points_m : float [N, 3]
        The flight as a polyline in the map's ENU metres (waypoints, N >= 1).

    Returns
    -------
    GuessedUnder(buildings, lowest_clearance_m)
        `buildings`: groups of adjacent (8-connected) guessed cells whose squares the
        polyline passes through, so a terrace of guessed houses counts once;
        `lowest_clearance_m`: the least height of the polyline above the top of any
        of those cells (None when it crosses none). Cells outside the map are ignored.

    Raises
    ------
    PlanInputError
        If `points_m` is not a non-empty [N, 3] array of finite numbers.

    Example
    -------
    >>> h = np.array([[0, 10, 10, 0]], np.float32)
    >>> m = ObstacleMap(h, 1.0, guessed=h > 0)
    >>> guessed_under(m, [(0.5, 0.5, 15.0), (3.5, 0.5, 12.0)])
    GuessedUnder(buildings=1, lowest_clearance_m=2.5)
    """
    try:
        points = np.array(points_m, dtype=np.float64)
    except (TypeError, ValueError):
        points = np.empty((0, 0))
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0 \
            or not np.isfinite(points).all():
        raise PlanInputError(
            f"guessed_under: points_m has shape {points.shape}; expected finite [N, 3] metres "
            "(N >= 1)."
        )
    m = obstacle_map
    if not m.guessed.any():
        return GuessedUnder(0, None)
    ix, iy, low = _cells_crossed(m, points)
    inside = (ix >= 0) & (ix < m.nx) & (iy >= 0) & (iy < m.ny)
    ix, iy, low = ix[inside], iy[inside], low[inside]
    over = m.guessed[iy, ix]
    if not over.any():
        return GuessedUnder(0, None)
    labels, _ = ndimage.label(m.guessed, structure=np.ones((3, 3), dtype=bool))
    groups = np.unique(labels[iy[over], ix[over]])
    clearance = low[over] - m.heights[iy[over], ix[over]].astype(np.float64)
    return GuessedUnder(int(len(groups)), float(clearance.min()))
