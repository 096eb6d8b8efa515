"""Obstacle maps from real data: OpenStreetMap buildings (GeoJSON) and elevation rasters (GeoTIFF).

Both converters put the result in the map's own frame (docs/ARCHITECTURE.md,
"Frames and units"): ENU metres from the datum, the south-west corner of
cell [0, 0]. The horizontal projection used for that is PROJ's ellipsoidal
orthographic centred on the datum (``+proj=ortho +ellps=WGS84``), which is
exactly the east/north of pymap3d's ``geodetic2enu`` about the same point
(they agree to 1e-9 m), so `maps.enu_to_geodetic` and
`maps.geodetic_to_enu` round-trip with the grid. The datum is the south-west
corner of the data's latitude/longitude bounding box (pushed out by a
margin for GeoJSON); every point of the data then has x >= 0 and y >= 0.

GeoJSON (RFC 7946, WGS84 longitude/latitude), as Overpass turbo, osmium or
osmtogeojson export it (tags flat in ``properties`` or under
``properties.tags``):

- Only features tagged ``building`` or ``building:part`` (any value but
  ``no``) with Polygon or MultiPolygon geometry are used; holes (courtyards)
  stay open. A cell belongs to a footprint when its centre lies inside it
  (rasterio ``all_touched=False``).
- Height of a feature: the ``height`` tag (metres, or with a unit: "12",
  "12 m", "12.5m", "40 ft", "40'", "40'6\\""), else ``building:height``,
  else (``building:levels`` + ``roof:levels``) x level height, else the
  default height. A height tag that cannot be read, or is not in
  (0, 1000] m, falls back to the levels and is counted in the report.
- OSM's simple 3D buildings scheme: a ``building:part`` describes one part
  of a building whose outline is the ``building`` feature, and the outline's
  own height is only the whole building's (usually its highest part's). So
  in every cell covered by a part, the parts decide (the highest part there)
  and the outline is ignored; cells of an outline covered by no part keep
  the outline's height, which can only over-block. ``min_height`` /
  ``building:min_level`` (a part that starts above the ground) are read for
  sanity only: a height map records the top of each cell and blocks
  everything below it, so the space under an overhang is treated as solid.
- Ground is flat at the datum (zeros); the datum's altitude is given by the
  caller (0 m AMSL by default).

GeoTIFF: a digital surface model (tops of buildings, trees, terrain) and
optionally a digital terrain model (bare ground), elevations in metres, in
any projected or geographic CRS. They are reprojected onto the local grid
with rasterio (DSM: the maximum of the source pixels in each cell, so
coarsening never lowers an obstacle; DTM: bilinear). Nodata, and the wedges
of the grid outside the raster's footprint, are filled: DSM cells with the
DTM's ground where a DTM is given, else with the nearest valid DSM cell;
DTM cells with the nearest valid DTM cell. The datum altitude is the lowest
ground (the DTM's minimum, or the DSM's without a DTM), so every height is
>= 0 above it; without a DTM the ground is flat at that datum.

The optional ``geo`` extra (rasterio, shapely, pyproj) is imported only when
a converter runs.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from scipy import ndimage

from ecoflight_companion.errors import InputError, MapError
from ecoflight_companion.maps import (
    DEFAULT_CEILING_AGL_M,
    MAX_VOXELS,
    ObstacleMap,
    layer_count,
)

#: Refuse a grid of more cells than this before allocating it.
MAX_CELLS = 2 * 10**8
#: Highest believable building height; larger tags are treated as typos.
MAX_BUILDING_HEIGHT_M = 1000.0
DEFAULT_HEIGHT_M = 9.0
DEFAULT_LEVEL_HEIGHT_M = 3.2
DEFAULT_MARGIN_M = 10.0
GEO_EXTRA = "pip install 'ecoflight-companion[geo]'"

_FEET_M = 0.3048
_INCH_M = 0.0254
_NUMBER = r"(\d+(?:\.\d*)?|\.\d+)"
_METRES = re.compile(rf"^{_NUMBER}\s*(m|metres?|meters?)?$", re.IGNORECASE)
_FEET = re.compile(rf"^{_NUMBER}\s*(ft|feet|foot|')$", re.IGNORECASE)
_FEET_INCHES = re.compile(rf"^{_NUMBER}\s*'\s*{_NUMBER}\s*(\"|in)$", re.IGNORECASE)
_WGS84_CRS_NAMES = {"urn:ogc:def:crs:OGC:1.3:CRS84", "urn:ogc:def:crs:EPSG::4326", "EPSG:4326"}


def _geo(what: str):
    """Import the optional geo libraries, or say which extra to install."""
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


def _grid_shape(name: str, width_m: float, depth_m: float, resolution_m: float,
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


def _north_up(rasterio, ny: int, resolution_m: float):
    """Affine transform of the local grid as a north-up raster (row 0 at the north edge)."""
    return rasterio.Affine(resolution_m, 0.0, 0.0, 0.0, -resolution_m, ny * resolution_m)


def _check_resolutions(resolution_m: float, vertical_resolution_m: float | None,
                       ceiling_agl_m: float) -> float:
    """Validate the grid parameters; return the vertical resolution to use."""
    for key, value in (("--resolution", resolution_m), ("--ceiling-agl", ceiling_agl_m),
                       ("--vertical-resolution", vertical_resolution_m)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError(f"{key} is {value!r}; expected a number of metres > 0.")
    return resolution_m if vertical_resolution_m is None else vertical_resolution_m


# --------------------------------------------------------------------------- GeoJSON


@dataclass(frozen=True)
class ImportReport:
    """What a GeoJSON conversion used, and why it skipped the rest.

    Attributes
    ----------
    used : int
        Building and building:part features rasterised.
    from_height : int
        Of those, how many had a readable height tag.
    from_levels : int
        How many took their height from building:levels (+ roof:levels).
    defaulted : int
        How many got the default height.
    parts : int
        How many of the used features were building:part.
    unreadable_height : int
        Height tags that could not be read (they fell back to levels/default).
    skipped : dict
        Reason -> number of features not used.
    """

    used: int
    from_height: int
    from_levels: int
    defaulted: int
    parts: int
    unreadable_height: int
    skipped: dict[str, int] = field(default_factory=dict)

    def summary(self) -> str:
        """One line for a person, e.g. "used 12 buildings (5 height tag, ...); skipped 3 (...)"."""
        text = (
            f"used {self.used} buildings ({self.from_height} height tag, {self.from_levels} levels, "
            f"{self.defaulted} default height; {self.parts} building:part)"
        )
        if self.unreadable_height:
            text += f"; {self.unreadable_height} unreadable height tags fell back"
        skipped = sum(self.skipped.values())
        if skipped:
            reasons = ", ".join(f"{n} {why}" for why, n in sorted(self.skipped.items()))
            text += f"; skipped {skipped} ({reasons})"
        return text


def parse_height_m(text: object) -> float | None:
    """A height tag in metres, or None if it cannot be read.

    Plain numbers are metres (OSM's default unit); "m", "ft", "'" and
    feet-and-inches (6'7") are understood.

    Example
    -------
    >>> [parse_height_m(t) for t in ("12", "12 m", "12.5m", "40 ft", "40'", "x")]
    [12.0, 12.0, 12.5, 12.192, 12.192, None]
    """
    if isinstance(text, bool):
        return None
    if isinstance(text, (int, float)):
        return float(text) if math.isfinite(text) else None
    if not isinstance(text, str):
        return None
    text = text.strip()
    if match := _METRES.match(text):
        return float(match.group(1))
    if match := _FEET.match(text):
        return float(match.group(1)) * _FEET_M
    if match := _FEET_INCHES.match(text):
        return float(match.group(1)) * _FEET_M + float(match.group(2)) * _INCH_M
    return None


def _levels(value: object) -> float | None:
    """A levels tag as a number >= 0, or None."""
    try:
        levels = float(str(value).strip())
    except ValueError:
        return None
    return levels if math.isfinite(levels) and levels >= 0 else None


def building_height_m(tags: Mapping[str, Any], *, level_height_m: float = DEFAULT_LEVEL_HEIGHT_M,
                      default_height_m: float = DEFAULT_HEIGHT_M) -> tuple[float, str, bool]:
    """Height of one building from its OSM tags.

    Parameters
    ----------
    tags : mapping
        The feature's OSM tags.
    level_height_m, default_height_m : float
        Metres per level, and the height when no tag tells.

    Returns
    -------
    (height_m, source, unreadable)
        `source` is "height", "levels" or "default"; `unreadable` is True when
        a height tag was present but could not be used.

    Example
    -------
    >>> building_height_m({"building:levels": "3", "roof:levels": "1"})
    (12.8, 'levels', False)
    >>> building_height_m({"height": "40 ft"})
    (12.192, 'height', False)
    """
    unreadable = False
    for key in ("height", "building:height"):
        if key in tags and tags[key] is not None:
            height = parse_height_m(tags[key])
            if height is not None and 0 < height <= MAX_BUILDING_HEIGHT_M:
                return height, "height", False
            unreadable = True
    levels = _levels(tags.get("building:levels"))
    if levels is not None:
        total = levels + (_levels(tags.get("roof:levels")) or 0.0)
        if total > 0:
            return total * level_height_m, "levels", unreadable
    return default_height_m, "default", unreadable


def _min_height_m(tags: Mapping[str, Any], level_height_m: float) -> float:
    """Where a part starts above the ground (min_height, else building:min_level), metres."""
    if (value := parse_height_m(tags.get("min_height"))) is not None:
        return value
    return (_levels(tags.get("building:min_level")) or 0.0) * level_height_m


def read_geojson(path: str | os.PathLike) -> dict:
    """Read a GeoJSON file.

    Raises
    ------
    MapError
        If the file is missing or is not GeoJSON (a FeatureCollection or Feature).
    """
    name = str(path)
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MapError(f"{name}: no such file.") from None
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise MapError(f"{name} is not GeoJSON: it cannot be read as JSON ({error}).") from None
    _features(data, name)
    return data


def _features(data: object, name: str) -> list:
    """The features of a FeatureCollection or of a single Feature, or MapError."""
    kind = data.get("type") if isinstance(data, dict) else None
    if kind == "FeatureCollection" and isinstance(data.get("features"), list):
        features = data["features"]
    elif kind == "Feature":
        features = [data]
    else:
        shown = repr(kind) if kind is not None else f"a JSON {type(data).__name__}"
        raise MapError(
            f"{name} is not GeoJSON: its top level is {shown}; expected a FeatureCollection "
            "(or a Feature)."
        )
    crs = data.get("crs")
    crs_name = crs.get("properties", {}).get("name") if isinstance(crs, dict) else None
    if crs is not None and crs_name not in _WGS84_CRS_NAMES:
        raise MapError(
            f"{name}: 'crs' is {crs_name or crs!r}; expected WGS84 longitude/latitude (RFC 7946)."
        )
    return features


def _tags(feature: object) -> dict:
    """OSM tags of a feature: flat properties, or properties.tags (osmtogeojson)."""
    props = feature.get("properties") if isinstance(feature, dict) else None
    if not isinstance(props, dict):
        return {}
    nested = props.get("tags")
    return {**props, **nested} if isinstance(nested, dict) else props


def _is_tagged(tags: Mapping[str, Any], key: str) -> bool:
    value = tags.get(key)
    return value is not None and str(value).strip().lower() not in ("no", "")


def _parse_bbox(bbox: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """(lat0, lon0, lat1, lon1) in any corner order -> (south, west, north, east)."""
    lat0, lon0, lat1, lon1 = (float(v) for v in bbox)
    south, north = sorted((lat0, lat1))
    west, east = sorted((lon0, lon1))
    if not (-90 <= south < north <= 90 and -180 <= west < east <= 180):
        raise InputError(
            f"--bbox is {lat0:g},{lon0:g},{lat1:g},{lon1:g}; expected lat0,lon0,lat1,lon1 in "
            "degrees with two different latitudes (-90..90) and longitudes (-180..180)."
        )
    return south, west, north, east


class _Building(NamedTuple):
    shape: Any  # shapely (Multi)Polygon, lon/lat degrees, later local metres
    height_m: float
    is_part: bool
    source: str  # "height", "levels" or "default"
    unreadable: bool  # a height tag was there but could not be used


def _buildings(features: list, shapely, level_height_m: float,
               default_height_m: float) -> tuple[list[_Building], int, Counter]:
    """The usable building footprints, the number of polygon features, and skip reasons."""
    skipped: Counter[str] = Counter()
    polygons = 0
    buildings = []
    for feature in features:
        geometry = feature.get("geometry") if isinstance(feature, dict) else None
        kind = geometry.get("type") if isinstance(geometry, dict) else None
        if kind not in ("Polygon", "MultiPolygon"):
            skipped[f"{kind or 'no'} geometry"] += 1
            continue
        polygons += 1
        tags = _tags(feature)
        is_part = _is_tagged(tags, "building:part")
        if not (is_part or _is_tagged(tags, "building")):
            skipped["not a building"] += 1
            continue
        try:
            shape = shapely.geometry.shape(geometry)
        except (ValueError, TypeError, AttributeError, IndexError):
            skipped["malformed geometry"] += 1
            continue
        if not shape.is_valid:  # e.g. a self-touching ring: keep its polygonal parts
            shape = shapely.make_valid(shape)
            shape = shapely.union_all([g for g in getattr(shape, "geoms", [shape])
                                       if g.geom_type in ("Polygon", "MultiPolygon")])
        if shape.is_empty or shape.area == 0:
            skipped["empty footprint"] += 1
            continue
        height, source, unreadable = building_height_m(
            tags, level_height_m=level_height_m, default_height_m=default_height_m)
        if _min_height_m(tags, level_height_m) >= height:
            skipped["min_height not below height"] += 1
            continue
        buildings.append(_Building(shape, height, is_part, source, unreadable))
    return buildings, polygons, skipped


def _rasterise(rasterio, buildings: list[_Building], ny: int, nx: int,
               resolution_m: float) -> np.ndarray:
    """Top of the buildings per cell (cell centres inside), parts before outlines."""
    transform = _north_up(rasterio, ny, resolution_m)

    def paint(shapes: list) -> np.ndarray:
        grid = np.full((ny, nx), np.nan, dtype=np.float32)
        if shapes:
            # Painted in ascending height, each cell keeps its highest footprint.
            rasterio.features.rasterize(sorted(shapes, key=lambda s: s[1]), out=grid,
                                        transform=transform, all_touched=False)
        return np.flipud(grid)  # rasters run north to south; heights[iy] runs south to north

    parts = paint([(b.shape, b.height_m) for b in buildings if b.is_part])
    outlines = paint([(b.shape, b.height_m) for b in buildings if not b.is_part])
    return np.where(np.isnan(parts), np.nan_to_num(outlines, nan=0.0), parts).astype(np.float32)


def geojson_to_map(
    data: Mapping[str, Any],
    *,
    name: str = "GeoJSON",
    resolution_m: float = 1.0,
    bbox: tuple[float, float, float, float] | None = None,
    default_height_m: float = DEFAULT_HEIGHT_M,
    level_height_m: float = DEFAULT_LEVEL_HEIGHT_M,
    margin_m: float = DEFAULT_MARGIN_M,
    datum_alt_amsl_m: float = 0.0,
    vertical_resolution_m: float | None = None,
    ceiling_agl_m: float = DEFAULT_CEILING_AGL_M,
) -> tuple[ObstacleMap, ImportReport]:
    """Rasterise OpenStreetMap building footprints into an obstacle map.

    Parameters
    ----------
    data : mapping
        Parsed GeoJSON (see `read_geojson`), WGS84 longitude/latitude.
    name : str
        What to call the data in messages (the file name).
    resolution_m : float
        Metres per cell.
    bbox : (lat0, lon0, lat1, lon1), optional
        Keep only buildings that intersect this box, and make the grid cover
        exactly the box (datum at its south-west corner). Without it the grid
        covers the buildings' bounds plus `margin_m` on every side.
    default_height_m, level_height_m : float
        Height of a building without a usable tag; metres per level.
    margin_m : float
        Open space kept around the buildings when no bbox is given.
    datum_alt_amsl_m : float
        Altitude of the (flat) ground, metres AMSL, written to the origin.
    vertical_resolution_m : float, optional
        Metres per voxel layer (default `resolution_m`).
    ceiling_agl_m : float
        Highest allowed flight above the ground.

    Returns
    -------
    (ObstacleMap, ImportReport)
        Heights above the datum, ground zeros, origin = (lat, lon, alt) of the
        SW corner of cell [0, 0].

    Raises
    ------
    MapError
        Not GeoJSON, no polygon features, no buildings, a bbox that selects
        nothing, coordinates that are not longitude/latitude, a grid too large.
    InputError
        A bad parameter, or the geo extra is not installed.

    Example
    -------
    >>> city, report = geojson_to_map(read_geojson("buildings.geojson"))  # doctest: +SKIP
    >>> report.summary()  # doctest: +SKIP
    'used 93 buildings (40 height tag, 50 levels, 3 default height; 0 building:part)'
    """
    rasterio, shapely, pyproj = _geo("from-geojson")
    vres = _check_resolutions(resolution_m, vertical_resolution_m, ceiling_agl_m)
    for key, value in (("--default-height", default_height_m), ("--level-height", level_height_m)):
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"{key} is {value!r}; expected a number of metres > 0.")
    if not (math.isfinite(margin_m) and margin_m >= 0):
        raise InputError(f"--margin is {margin_m!r}; expected a number of metres >= 0.")
    features = _features(data, name)
    buildings, polygons, skipped = _buildings(features, shapely, level_height_m, default_height_m)

    if polygons == 0:
        raise MapError(
            f"{name} has no Polygon or MultiPolygon features ({len(features)} features in all); "
            "expected building footprints."
        )
    if not buildings:
        raise MapError(
            f"{name}: none of its {polygons} polygon features is a usable building "
            "(tagged building or building:part)."
        )
    west, south, east, north = shapely.union_all([b.shape.envelope for b in buildings]).bounds
    if not (-180 <= west <= east <= 180 and -90 <= south <= north <= 90):
        raise MapError(
            f"{name}: coordinates reach ({west:g}, {south:g})..({east:g}, {north:g}), which are "
            "not longitude/latitude degrees; expected WGS84 (RFC 7946)."
        )

    if bbox is not None:
        south, west, north, east = _parse_bbox(bbox)
        box = shapely.geometry.box(west, south, east, north)
        inside = [b for b in buildings if b.shape.intersects(box)]
        if not inside:
            raise MapError(
                f"--bbox {south:g},{west:g},{north:g},{east:g} selects none of the "
                f"{len(buildings)} buildings in {name}."
            )
        if len(inside) < len(buildings):
            skipped["outside the bbox"] = len(buildings) - len(inside)
        buildings = inside
        datum = (south, west)
        margin = 0.0
    else:
        # Push the datum out by the margin, measured in the frame at the data's SW corner.
        to_geo = pyproj.Transformer.from_crs(local_frame_proj(south, west), "EPSG:4326",
                                             always_xy=True)
        lon0, lat0 = to_geo.transform(-margin_m, -margin_m)
        datum = (lat0, lon0)
        margin = margin_m

    to_local = pyproj.Transformer.from_crs("EPSG:4326", local_frame_proj(*datum), always_xy=True)

    def project(lon_lat: np.ndarray) -> np.ndarray:
        return np.column_stack(to_local.transform(lon_lat[:, 0], lon_lat[:, 1]))

    local = [b._replace(shape=shapely.transform(b.shape, project)) for b in buildings]
    if bbox is not None:
        corners = np.array([[west, south], [east, south], [east, north], [west, north]])
        xs, ys = to_local.transform(corners[:, 0], corners[:, 1])
        width, depth = max(xs), max(ys)
    else:
        _, _, max_x, max_y = shapely.union_all([b.shape.envelope for b in local]).bounds
        width, depth = max_x + margin, max_y + margin
    ny, nx = _grid_shape(name, width, depth, resolution_m, vres, ceiling_agl_m)

    sources = Counter(b.source for b in buildings)
    report = ImportReport(
        used=len(buildings),
        from_height=sources["height"],
        from_levels=sources["levels"],
        defaulted=sources["default"],
        parts=sum(b.is_part for b in buildings),
        unreadable_height=sum(b.unreadable for b in buildings),
        skipped=dict(skipped),
    )
    obstacle_map = ObstacleMap(
        heights=_rasterise(rasterio, local, ny, nx, resolution_m),
        resolution=resolution_m,
        vertical_resolution=vres,
        ceiling_agl=ceiling_agl_m,
        origin=(float(datum[0]), float(datum[1]), float(datum_alt_amsl_m)),
        source=name,
    )
    return obstacle_map, report


# --------------------------------------------------------------------------- GeoTIFF


@dataclass(frozen=True)
class RasterReport:
    """What a GeoTIFF conversion did.

    Attributes
    ----------
    datum_amsl_m : float
        Elevation of the datum (the lowest ground), in the rasters' vertical units (metres).
    dsm_filled_from_dtm, dsm_filled_nearest, dtm_filled_nearest : int
        Cells that had no data (nodata, or outside a raster) and how they were filled.
    """

    datum_amsl_m: float
    dsm_filled_from_dtm: int
    dsm_filled_nearest: int
    dtm_filled_nearest: int

    def summary(self) -> str:
        """One line for a person."""
        return (
            f"datum {self.datum_amsl_m:.2f} m (lowest ground); nodata cells filled: "
            f"{self.dsm_filled_from_dtm} DSM from DTM, {self.dsm_filled_nearest} DSM nearest, "
            f"{self.dtm_filled_nearest} DTM nearest"
        )


def _open_raster(rasterio, path: str | os.PathLike, role: str):
    """Open a georeferenced raster, or MapError naming the file."""
    name = str(path)
    if not Path(path).is_file():
        raise MapError(f"{name}: no such {role} file.")
    try:
        dataset = rasterio.open(path)
    except rasterio.errors.RasterioIOError as error:
        raise MapError(f"{name}: not a readable GeoTIFF {role} ({error}).") from None
    if dataset.crs is None:
        dataset.close()
        raise MapError(
            f"{name}: the {role} has no CRS (coordinate reference system); expected a "
            "georeferenced GeoTIFF."
        )
    return dataset


def _reproject(rasterio, dataset, frame: str, transform, shape, resampling) -> np.ndarray:
    """Band 1 of `dataset` on the local grid, NaN where it has no data (south-up rows)."""
    grid = np.full(shape, np.nan, dtype=np.float32)
    nodata = dataset.nodata
    if nodata is None and np.dtype(dataset.dtypes[0]).kind == "f":
        nodata = np.nan  # a float raster without a declared nodata marks gaps with NaN
    rasterio.warp.reproject(
        source=rasterio.band(dataset, 1), destination=grid, src_nodata=nodata,
        dst_transform=transform, dst_crs=frame, dst_nodata=np.nan, resampling=resampling)
    return np.flipud(grid)


def _fill_nearest(grid: np.ndarray) -> int:
    """Replace NaN cells by the nearest valid cell, in place; return how many."""
    missing = np.isnan(grid)
    count = int(missing.sum())
    if count:
        index = ndimage.distance_transform_edt(missing, return_distances=False, return_indices=True)
        grid[missing] = grid[tuple(index)][missing]
    return count


def geotiff_to_map(
    dsm_path: str | os.PathLike,
    dtm_path: str | os.PathLike | None = None,
    *,
    resolution_m: float = 1.0,
    vertical_resolution_m: float | None = None,
    ceiling_agl_m: float = DEFAULT_CEILING_AGL_M,
) -> tuple[ObstacleMap, RasterReport]:
    """Resample a surface model (and a terrain model) onto a local obstacle map.

    Parameters
    ----------
    dsm_path : path
        Digital surface model GeoTIFF (band 1, metres), any CRS.
    dtm_path : path, optional
        Digital terrain model GeoTIFF giving `ground`; any CRS and extent.
    resolution_m : float
        Metres per cell of the output grid.
    vertical_resolution_m : float, optional
        Metres per voxel layer (default `resolution_m`).
    ceiling_agl_m : float
        Highest allowed flight above the ground.

    Returns
    -------
    (ObstacleMap, RasterReport)
        The grid covers the DSM's footprint; origin = (lat, lon) of the SW
        corner of its latitude/longitude bounds and the lowest ground as altitude.

    Raises
    ------
    MapError
        A file missing or not a raster, a raster without a CRS, a DSM with no
        valid cell, a DTM that does not overlap the DSM, a grid too large.
    InputError
        A bad parameter, or the geo extra is not installed.

    Example
    -------
    >>> city, report = geotiff_to_map("dsm.tif", "dtm.tif", resolution_m=2)  # doctest: +SKIP
    """
    rasterio, _, _ = _geo("from-geotiff")
    vres = _check_resolutions(resolution_m, vertical_resolution_m, ceiling_agl_m)
    name = str(dsm_path)
    with _open_raster(rasterio, dsm_path, "DSM") as dsm_src:
        west, south, _, _ = rasterio.warp.transform_bounds(
            dsm_src.crs, "EPSG:4326", *dsm_src.bounds, densify_pts=21)
        frame = local_frame_proj(south, west)
        _, _, right, top = rasterio.warp.transform_bounds(
            dsm_src.crs, frame, *dsm_src.bounds, densify_pts=21)
        ny, nx = _grid_shape(name, right, top, resolution_m, vres, ceiling_agl_m)
        transform = _north_up(rasterio, ny, resolution_m)
        dsm = _reproject(rasterio, dsm_src, frame, transform, (ny, nx), rasterio.enums.Resampling.max)
    if np.isnan(dsm).all():
        raise MapError(f"{name}: the DSM has no valid (non-nodata) cells.")

    dtm = None
    dtm_filled = dsm_from_dtm = 0
    if dtm_path is not None:
        with _open_raster(rasterio, dtm_path, "DTM") as dtm_src:
            dtm = _reproject(rasterio, dtm_src, frame, transform, (ny, nx),
                             rasterio.enums.Resampling.bilinear)
        if np.isnan(dtm).all():
            raise MapError(f"{dtm_path}: the DTM has no valid cells over the area of the DSM {name}.")
        dtm_filled = _fill_nearest(dtm)
        gaps = np.isnan(dsm)
        dsm_from_dtm = int(gaps.sum())
        dsm[gaps] = dtm[gaps]
        np.maximum(dsm, dtm, out=dsm)  # a surface below the terrain is noise
    dsm_nearest = _fill_nearest(dsm)

    datum = float((dtm if dtm is not None else dsm).min())
    heights = dsm - np.float32(datum)
    ground = None if dtm is None else dtm - np.float32(datum)
    obstacle_map = ObstacleMap(
        heights=heights,
        resolution=resolution_m,
        ground=ground,
        vertical_resolution=vres,
        ceiling_agl=ceiling_agl_m,
        origin=(float(south), float(west), datum),
        source=name,
    )
    return obstacle_map, RasterReport(datum, dsm_from_dtm, dsm_nearest, dtm_filled)
