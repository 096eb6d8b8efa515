"""The grid an imported map is made on: the map frame as a projection, its size, the geo extra.

Both converters (`geojson_import`, `raster_import`) put the result in the
map's own frame (docs/ARCHITECTURE.md, "Frames and units"): ENU metres from
the datum, the south-west corner of cell [0, 0]. The horizontal projection
used for that is PROJ's ellipsoidal orthographic centred on the datum
(``+proj=ortho +ellps=WGS84``), which is exactly the east/north of pymap3d's
``geodetic2enu`` about the same point (they agree to 1e-9 m), so
`maps.enu_to_geodetic` and `maps.geodetic_to_enu` round-trip with the grid.
The datum is the south-west corner of the data's latitude/longitude bounding
box (pushed out by a margin for GeoJSON); every point of the data then has
x >= 0 and y >= 0.

The optional ``geo`` extra (rasterio, shapely, pyproj) is imported only when
a converter runs (`require_geo`).
"""

from __future__ import annotations

import math
from types import ModuleType

from ecoflight_companion.errors import InputError, MapError
from ecoflight_companion.maps.model import MAX_CELLS, MAX_VOXELS, layer_count

GEO_EXTRA = "pip install 'ecoflight-companion[geo]'"


def require_geo(what: str) -> tuple[ModuleType, ModuleType, ModuleType]:
    """Import the optional geo libraries, or say which extra to install.

    Parameters
    ----------
    what : str
        The conversion that needs them, for the message (e.g. "from-geojson").

    Returns
    -------
    (rasterio, shapely, pyproj)
        With the submodules the converters use already imported.

    Raises
    ------
    InputError
        If one is missing, naming `GEO_EXTRA`.
    """
    try:
        import pyproj
        import rasterio
        import rasterio.enums
        import rasterio.errors
        import rasterio.features
        import rasterio.warp
        import shapely
        import shapely.geometry
    except ImportError as error:
        raise InputError(
            f"{what} needs the optional geo libraries (rasterio, shapely, pyproj), which are not "
            f"installed ({error.name} is missing): {GEO_EXTRA}."
        ) from None
    return rasterio, shapely, pyproj


def local_frame_proj(lat_deg: float, lon_deg: float) -> str:
    """PROJ string of the map frame about a datum: east/north as pymap3d's ENU there.

    Example
    -------
    >>> local_frame_proj(56.84, 60.64)
    '+proj=ortho +lat_0=56.84 +lon_0=60.64 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs'
    """
    return (
        f"+proj=ortho +lat_0={lat_deg!r} +lon_0={lon_deg!r} +x_0=0 +y_0=0 "
        "+ellps=WGS84 +units=m +no_defs"
    )


def grid_shape(name: str, width_m: float, depth_m: float, resolution_m: float,
               vertical_resolution_m: float, ceiling_agl_m: float) -> tuple[int, int]:
    """(ny, nx) covering width x depth metres, refused if absurd, before any allocation."""
    if not (math.isfinite(width_m) and math.isfinite(depth_m)):
        raise MapError(
            f"{name}: the area spans too much of the Earth for one local map (it does not fit "
            "a tangent plane); cut it into city-sized pieces."
        )
    # Rounded to a thousandth of a cell first, so that a corner a hair past a cell
    # edge (a latitude/longitude box is not quite a metric rectangle) adds no column.
    nx = max(1, math.ceil(round(width_m / resolution_m, 3)))
    ny = max(1, math.ceil(round(depth_m / resolution_m, 3)))
    cells = nx * ny
    if cells > MAX_CELLS:
        raise MapError(
            f"{name}: a {width_m:.0f} x {depth_m:.0f} m area at {resolution_m:g} m makes "
            f"{nx} x {ny} = {cells:.3g} cells, more than the limit of {MAX_CELLS:.0e}; "
            "choose a coarser --resolution or a smaller area."
        )
    # The ground is not known yet; the ceiling alone bounds the layers from below.
    voxels = cells * layer_count(0.0, ceiling_agl_m, vertical_resolution_m)
    if voxels > MAX_VOXELS:
        raise MapError(
            f"{name}: a {nx} x {ny} grid up to a {ceiling_agl_m:g} m ceiling at "
            f"{vertical_resolution_m:g} m layers makes {voxels:.3g} voxels, more than the limit "
            f"of {MAX_VOXELS:.0e}; choose a coarser resolution or a smaller area."
        )
    return ny, nx


def north_up_transform(rasterio: ModuleType, ny: int, resolution_m: float):
    """Affine transform of the local grid as a north-up raster (row 0 at the north edge)."""
    return rasterio.Affine(resolution_m, 0.0, 0.0, 0.0, -resolution_m, ny * resolution_m)


def check_resolutions(resolution_m: float, vertical_resolution_m: float | None,
                      ceiling_agl_m: float) -> float:
    """Validate the grid parameters; return the vertical resolution to use."""
    for key, value in (("--resolution", resolution_m), ("--ceiling-agl", ceiling_agl_m),
                       ("--vertical-resolution", vertical_resolution_m)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError(f"{key} is {value!r}; expected a number of metres > 0.")
    return resolution_m if vertical_resolution_m is None else vertical_resolution_m
