"""Which voxels a drone may occupy: the blocked-voxel rule of the whole project.

The rule is decided in one place, `occupancy()`, and kept column-wise (one
free interval of layers per horizontal cell), so a kilometre-square city at
1 m costs a few megabytes, not a dense voxel array.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy import ndimage

from ecoflight_companion.errors import MapError
from ecoflight_companion.maps.model import ObstacleMap


@dataclass(frozen=True, eq=False)
class Occupancy:
    """Which voxels a drone may occupy, one free interval per column.

    Voxel (ix, iy, iz) is free iff min_free_iz[iy, ix] <= iz <= max_free_iz[iy, ix];
    a column with max_free_iz < min_free_iz is blocked entirely. Built by
    `occupancy()`, which holds the rule.
    """

    min_free_iz: np.ndarray  # int32 [ny, nx]
    max_free_iz: np.ndarray  # int32 [ny, nx]
    nz: int

    @property
    def nx(self) -> int:
        return int(self.min_free_iz.shape[1])

    @property
    def ny(self) -> int:
        return int(self.min_free_iz.shape[0])

    def is_free(self, ix, iy, iz):
        """Whether voxel(s) (ix, iy, iz) are free; False outside the grid.

        Takes scalars (returns bool) or broadcastable integer arrays (returns a
        bool array).
        """
        ix, iy, iz = np.asarray(ix), np.asarray(iy), np.asarray(iz)
        inside = (
            (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny) & (iz >= 0) & (iz < self.nz)
        )
        cx = np.where(inside, ix, 0)
        cy = np.where(inside, iy, 0)
        free = inside & (iz >= self.min_free_iz[cy, cx]) & (iz <= self.max_free_iz[cy, cx])
        return bool(free) if free.ndim == 0 else free


def dilated_tops(obstacle_map: ObstacleMap, margin_m: float) -> np.ndarray:
    """Heights dilated horizontally by a safety margin (float32 [ny, nx]).

    Cell (ix, iy) takes the maximum height of every cell whose square comes
    within `margin_m` (strictly) of the cell's centre, so a free voxel centre
    is at least `margin_m` horizontally from anything higher than it allows.
    `margin_m` = 0 leaves the heights unchanged.
    """
    if margin_m < 0 or not math.isfinite(margin_m):
        raise MapError(f"margin_m is {margin_m!r}; expected a finite number >= 0.")
    reach = math.ceil(margin_m / obstacle_map.resolution + 0.5)
    offsets = np.arange(-reach, reach + 1)
    # Distance from a cell centre to the nearest point of the square `offset` cells away.
    gap = np.maximum(np.abs(offsets) - 0.5, 0.0) * obstacle_map.resolution
    disc = np.hypot(gap[:, None], gap[None, :]) < margin_m
    disc[reach, reach] = True
    if disc.sum() == 1:
        return obstacle_map.heights
    return ndimage.maximum_filter(obstacle_map.heights, footprint=disc, mode="nearest")


def occupancy(
    obstacle_map: ObstacleMap, clearance_m: float = 2.0, margin_m: float = 1.0
) -> Occupancy:
    """The blocked-voxel rule of the whole project, per column.

    Voxel (ix, iy, iz), whose centre is at z = (iz + 0.5) * vertical_resolution,
    is free iff

        z >= dilated_top[iy, ix] + clearance_m   and   z <= ground[iy, ix] + ceiling_agl

    where `dilated_top = dilated_tops(map, margin_m)` (the heights dilated by a
    disc of radius `margin_m`). Everything else is blocked, as is anything
    outside the grid.

    Parameters
    ----------
    obstacle_map : ObstacleMap
    clearance_m : float
        Vertical clearance above the (dilated) top of what stands below, >= 0.
    margin_m : float
        Horizontal safety margin around obstacles, >= 0.

    Returns
    -------
    Occupancy
        int32 [ny, nx] bounds of the free interval of each column; no dense
        voxel array is built.

    Raises
    ------
    MapError
        If `clearance_m` or `margin_m` is negative or not finite.

    Example
    -------
    >>> m = ObstacleMap(np.array([[0.0, 10.0]], np.float32), 1.0, ceiling_agl=20.0)
    >>> occ = occupancy(m, clearance_m=2.0, margin_m=0.0)
    >>> occ.min_free_iz.tolist(), occ.max_free_iz.tolist()
    ([[2, 12]], [[19, 19]])
    """
    if clearance_m < 0 or not math.isfinite(clearance_m):
        raise MapError(f"clearance_m is {clearance_m!r}; expected a finite number >= 0.")
    m = obstacle_map
    low, high = _free_bounds(dilated_tops(m, margin_m), m.ground, float(clearance_m),
                             float(m.ceiling_agl), float(m.vertical_resolution), int(m.nz))
    return Occupancy(min_free_iz=low, max_free_iz=high, nz=m.nz)


@njit(cache=True)
def _free_bounds(tops, ground, clearance_m, ceiling_agl_m, vres, nz):
    """(min_free_iz, max_free_iz) int32 [ny, nx] of the rule, column by column.

    Closed forms, then one correction step each way so that rounding never disagrees
    with the rule as written on voxel centres ((iz + 0.5) * vres); float64 throughout
    (one pass over the columns instead of a dozen whole-array temporaries).
    """
    ny, nx = tops.shape
    low = np.empty((ny, nx), dtype=np.int32)
    high = np.empty((ny, nx), dtype=np.int32)
    for iy in range(ny):
        for ix in range(nx):
            floor_m = np.float64(tops[iy, ix]) + clearance_m
            lo = np.ceil(floor_m / vres - 0.5)
            if (lo - 1 + 0.5) * vres >= floor_m:
                lo -= 1
            if (lo + 0.5) * vres < floor_m:
                lo += 1
            roof_m = np.float64(ground[iy, ix]) + ceiling_agl_m
            hi = np.floor(roof_m / vres - 0.5)
            if (hi + 1 + 0.5) * vres <= roof_m:
                hi += 1
            if (hi + 0.5) * vres > roof_m:
                hi -= 1
            low[iy, ix] = int(min(max(lo, 0.0), float(nz)))
            high[iy, ix] = int(min(max(hi, -1.0), float(nz - 1)))
    return low, high
