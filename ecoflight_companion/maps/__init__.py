"""Obstacle maps: the .npz file, the blocked-voxel rule, frames and random cities.

A map is a 2.5-D height field: `heights[iy, ix]` is the top of whatever stands
in horizontal cell (ix, iy), in metres above the datum, and `ground[iy, ix]`
is the terrain under it. The local frame is ENU metres from the datum at the
south-west corner of cell [0, 0] (see docs/ARCHITECTURE.md, "Frames and
units"). Which voxels a drone may occupy is decided in one place,
`occupancy()`, and kept column-wise so a kilometre-square city at 1 m costs a
few megabytes, not a dense voxel array.

The package namespace is the public API (`from ecoflight_companion import
maps; maps.load(...)`); the modules behind it:

- `model`: ObstacleMap, `validate` and the limits every map is held to
- `npz_file`: `load` and `save`
- `free_space`: Occupancy, `occupancy`, `dilated_tops` (the blocked-voxel rule)
- `frames`: cells <-> ENU metres <-> WGS84, `ground_at`
- `guessed`: `guessed_under` (buildings of guessed height under a flight)
- `generate`: `random_city`, `density`

Maps from real data (optional extra ``geo``, not imported here):
`geojson_import` (OpenStreetMap buildings, with `osm_buildings` and
`osm_heights`) and `raster_import` (GeoTIFF DSM/DTM), on the grid of
`local_grid`.
"""

from ecoflight_companion.maps.frames import (
    cell_to_enu,
    enu_to_cell,
    enu_to_geodetic,
    geodetic_to_enu,
    ground_at,
)
from ecoflight_companion.maps.free_space import Occupancy, dilated_tops, occupancy
from ecoflight_companion.maps.generate import density, random_city
from ecoflight_companion.maps.guessed import GuessedUnder, guessed_under
from ecoflight_companion.maps.model import (
    DEFAULT_CEILING_AGL_M,
    ELEVATION_RANGE_M,
    MAX_CELLS,
    MAX_VOXELS,
    ORIGIN_ALT_RANGE_M,
    SCALAR_RANGES,
    ObstacleMap,
    check_scalar,
    layer_count,
    validate,
)
from ecoflight_companion.maps.npz_file import load, save

__all__ = [
    "DEFAULT_CEILING_AGL_M",
    "ELEVATION_RANGE_M",
    "MAX_CELLS",
    "MAX_VOXELS",
    "ORIGIN_ALT_RANGE_M",
    "SCALAR_RANGES",
    "GuessedUnder",
    "ObstacleMap",
    "Occupancy",
    "cell_to_enu",
    "check_scalar",
    "density",
    "dilated_tops",
    "enu_to_cell",
    "enu_to_geodetic",
    "geodetic_to_enu",
    "ground_at",
    "guessed_under",
    "layer_count",
    "load",
    "occupancy",
    "random_city",
    "save",
    "validate",
]
