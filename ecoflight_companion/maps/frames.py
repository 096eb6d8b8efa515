"""Frames: lattice cells <-> local ENU metres <-> WGS84, and the ground under a point.

Local frame: ENU metres from the datum, the south-west corner of cell [0, 0]
(docs/ARCHITECTURE.md, "Frames and units"). Lattice node (ix, iy, iz) is the
voxel centre ((ix+.5)*res, (iy+.5)*res, (iz+.5)*vres). Geodetic conversions go
through pymap3d about the map's `origin`.
"""

from __future__ import annotations

import numpy as np
import pymap3d

from ecoflight_companion.errors import MapError, PlanInputError
from ecoflight_companion.maps.model import ObstacleMap


def _result(values: tuple, scalar: bool) -> tuple:
    """Return plain Python numbers for scalar input, arrays otherwise."""
    return tuple(v.item() for v in values) if scalar else values


def _is_scalar(*values) -> bool:
    return all(np.ndim(v) == 0 for v in values)


def cell_to_enu(obstacle_map: ObstacleMap, ix, iy, iz) -> tuple:
    """ENU metres of voxel centres ((ix+.5)*res, (iy+.5)*res, (iz+.5)*vres).

    Scalars in, floats out; arrays in (broadcast), float64 arrays out.
    """
    res, vres = obstacle_map.resolution, obstacle_map.vertical_resolution
    x = (np.asarray(ix, dtype=np.float64) + 0.5) * res
    y = (np.asarray(iy, dtype=np.float64) + 0.5) * res
    z = (np.asarray(iz, dtype=np.float64) + 0.5) * vres
    return _result(np.broadcast_arrays(x, y, z), _is_scalar(ix, iy, iz))


def enu_to_cell(obstacle_map: ObstacleMap, x, y, z) -> tuple:
    """Indices (ix, iy, iz) of the voxel containing ENU point(s) (floor; not bounds-checked).

    Scalars in, ints out; arrays in (broadcast), int64 arrays out.
    """
    res, vres = obstacle_map.resolution, obstacle_map.vertical_resolution
    ix = np.floor(np.asarray(x, dtype=np.float64) / res).astype(np.int64)
    iy = np.floor(np.asarray(y, dtype=np.float64) / res).astype(np.int64)
    iz = np.floor(np.asarray(z, dtype=np.float64) / vres).astype(np.int64)
    return _result(np.broadcast_arrays(ix, iy, iz), _is_scalar(x, y, z))


def _require_origin(obstacle_map: ObstacleMap) -> tuple[float, float, float]:
    if obstacle_map.origin is None:
        raise MapError(
            "the map has no 'origin' (lat_deg, lon_deg, alt_amsl_m), so its local metres "
            "cannot be placed on the Earth."
        )
    return obstacle_map.origin


def enu_to_geodetic(obstacle_map: ObstacleMap, x, y, z) -> tuple:
    """WGS84 (lat_deg, lon_deg, alt_amsl_m) of ENU point(s), through pymap3d.

    The datum's altitude is taken as the ellipsoidal height of the ENU origin,
    so altitudes come out in the datum's (AMSL) sense; the geoid's slope over a
    city is negligible.

    Raises
    ------
    MapError
        If the map has no origin.
    """
    lat0, lon0, alt0 = _require_origin(obstacle_map)
    values = pymap3d.enu2geodetic(
        np.asarray(x, dtype=np.float64),
        np.asarray(y, dtype=np.float64),
        np.asarray(z, dtype=np.float64),
        lat0,
        lon0,
        alt0,
    )
    return _result(tuple(np.asarray(v, dtype=np.float64) for v in values), _is_scalar(x, y, z))


def geodetic_to_enu(obstacle_map: ObstacleMap, lat_deg, lon_deg, alt_amsl_m) -> tuple:
    """ENU metres of WGS84 point(s); the inverse of `enu_to_geodetic`.

    Raises
    ------
    MapError
        If the map has no origin.
    """
    lat0, lon0, alt0 = _require_origin(obstacle_map)
    values = pymap3d.geodetic2enu(
        np.asarray(lat_deg, dtype=np.float64),
        np.asarray(lon_deg, dtype=np.float64),
        np.asarray(alt_amsl_m, dtype=np.float64),
        lat0,
        lon0,
        alt0,
    )
    return _result(
        tuple(np.asarray(v, dtype=np.float64) for v in values),
        _is_scalar(lat_deg, lon_deg, alt_amsl_m),
    )


def ground_at(obstacle_map: ObstacleMap, x, y):
    """Ground elevation (m above datum) of the cell under ENU point(s) (x, y).

    Raises
    ------
    PlanInputError
        If a point lies outside the map.
    """
    m = obstacle_map
    ix, iy, _ = enu_to_cell(m, x, y, 0.0)
    ix, iy = np.asarray(ix), np.asarray(iy)
    outside = (ix < 0) | (ix >= m.nx) | (iy < 0) | (iy >= m.ny)
    if outside.any():
        width, depth, _ = m.extent_m
        raise PlanInputError(
            f"point (x={x}, y={y}) m is outside the map, which spans x 0..{width:g} and "
            f"y 0..{depth:g} m."
        )
    ground = m.ground[iy, ix].astype(np.float64)
    return float(ground) if ground.ndim == 0 else ground
