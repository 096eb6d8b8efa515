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

- Buildings: features tagged ``building`` or ``building:part`` (any value
  but ``no``) with Polygon or MultiPolygon geometry (osmium-style exports
  give multipolygon relations so), and building relations that the export
  gives as their member ways: Overpass turbo (osmtogeojson) writes a
  relation it did not assemble as untagged LineString/Polygon features with
  the relation's role and tags under ``@relations``; their outer ways (role
  ``outer`` or empty, ``outline`` for ``type=building``) are joined into
  rings, the inner rings cut out, and the relation's tags give the height.
  A ring left open (a way missing from the export) is closed with a straight
  edge. Holes (courtyards) stay open.
- Rasterised conservatively: a cell is an obstacle when any part of its
  square touches a footprint (rasterio ``all_touched=True``), so no building
  shrinks and thin structures do not vanish; the report says how many cells
  that adds over the cell-centre rule.
- Height of a feature: the ``height`` tag (metres, or with a unit: "12",
  "12 m", "12.5m", "40 ft", "40'", "40'6\\""), else ``building:height``,
  else (``building:levels`` + ``roof:levels``) x level height. A height tag
  that cannot be read, or is not in (0, 1000] m, falls back to the levels
  and is counted in the report.
- A building with neither gets a guessed height, learnt from the same file
  (`guess_heights`): the median height of the tagged buildings of its kind
  (``building=*`` value) when there are at least `MIN_TAGGED_PER_TYPE`,
  else the median of every known height in the file, else
  `FALLBACK_HEIGHT_M` (20 m); or one fixed ``default_height_m`` if the
  caller gives it. The report lists each guess and its basis, and the map's
  ``guessed`` layer marks the cells whose top is a guess (`maps.guessed_under`
  tells how many of them a route crosses, and at what clearance).
- OSM's simple 3D buildings scheme: a ``building:part`` describes one part
  of a building whose outline is the ``building`` feature, and the outline's
  own height is only the whole building's (usually its highest part's). So
  where a part stands, the parts decide (the highest part there); what of
  an outline no part covers keeps the outline's height, which can only
  over-block. ``min_height`` / ``building:min_level`` (a part that starts
  above the ground): a height map records the top of each cell and blocks
  everything below it, so the space under an overhang is treated as solid;
  a part whose min_height is not below its height is read as standing on it
  (top = min_height + height) rather than dropped.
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
#: Fewest buildings of one `building=*` kind with a known height whose median the untagged
#: buildings of that kind take (with fewer: the median of every known height in the file).
MIN_TAGGED_PER_TYPE = 3
#: Height of an untagged building when the file has fewer than MIN_TAGGED_PER_TYPE known
#: heights to learn from: a six-storey block, high on purpose, since a guess that is too
#: low is what puts a drone into a roof (the old flat default was 9 m).
FALLBACK_HEIGHT_M = 20.0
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
class HeightGuess:
    """The height given to the buildings of one kind that had no height or levels tag.

    Attributes
    ----------
    kind : str
        The ``building=*`` value (``building:part=*`` for parts), e.g. "apartments".
    buildings : int
        How many buildings of that kind got this height.
    height_m : float
        The guessed height.
    basis : str
        "type": the median of the buildings of this kind with a known height;
        "all": too few of this kind, the median of every known height in the file;
        "fallback": too few known heights in the file, `FALLBACK_HEIGHT_M`;
        "given": the caller's fixed `default_height_m`.
    samples : int
        How many known heights the median is of (0 for "fallback" and "given").
    """

    kind: str
    buildings: int
    height_m: float
    basis: str
    samples: int

    def why(self) -> str:
        """e.g. "median of 187 tagged"."""
        return {
            "type": f"median of {self.samples} tagged",
            "all": f"median of all {self.samples} tagged",
            "fallback": f"fallback: fewer than {MIN_TAGGED_PER_TYPE} tagged in the file",
            "given": "--default-height",
        }[self.basis]

    def describe(self) -> str:
        """e.g. "apartments 368 at 16 m (median of 187 tagged)"."""
        return f"{self.kind} {self.buildings} at {round(self.height_m, 1):g} m ({self.why()})"


@dataclass(frozen=True)
class ImportReport:
    """What a GeoJSON conversion used, and why it skipped the rest.

    Attributes
    ----------
    used : int
        Building and building:part footprints rasterised (features and assembled relations).
    from_height : int
        Of those, how many had a readable height tag.
    from_levels : int
        How many took their height from building:levels (+ roof:levels).
    guessed : int
        How many got a guessed height (see `guesses`); their cells are marked in the
        map's `guessed` layer.
    parts : int
        How many of the used features were building:part.
    unreadable_height : int
        Height tags that could not be read (they fell back to levels/guess).
    relations : int
        Buildings assembled from the member ways of a relation (Overpass exports give
        those as untagged LineString/Polygon features with the tags under "@relations").
    open_rings : int
        Outer or inner rings of those relations that did not close (a member way missing
        from the export) and were closed with a straight edge.
    raised_parts : int
        Parts whose min_height was not below their height, read as stacked on it
        (top = min_height + height) rather than dropped.
    skipped : dict
        Reason -> number of features not used.
    guesses : tuple of HeightGuess
        One per building kind that got a guessed height, most buildings first.
    cells, cells_by_centre : int
        Obstacle cells of the map (every cell a footprint touches), and how many the
        old rule (cell centre inside a footprint) would have marked.
    """

    used: int
    from_height: int
    from_levels: int
    guessed: int
    parts: int
    unreadable_height: int
    relations: int = 0
    open_rings: int = 0
    raised_parts: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    guesses: tuple[HeightGuess, ...] = ()
    cells: int = 0
    cells_by_centre: int = 0

    def summary(self) -> str:
        """One line for a person, e.g. "used 12 buildings (5 height tag, ...); skipped 3 (...)"."""
        text = (
            f"used {self.used} buildings ({self.from_height} height tag, {self.from_levels} levels, "
            f"{self.guessed} guessed height; {self.parts} building:part; {self.relations} "
            "relations assembled from member ways)"
        )
        if self.cells:
            text += (f"; {self.cells} obstacle cells ({self.cells - self.cells_by_centre} more "
                     "than by cell centres)")
        if self.open_rings:
            text += f"; {self.open_rings} open relation rings closed with a straight edge"
        if self.unreadable_height:
            text += f"; {self.unreadable_height} unreadable height tags fell back"
        if self.raised_parts:
            text += f"; {self.raised_parts} parts with min_height >= height stacked on it"
        skipped = sum(self.skipped.values())
        if skipped:
            reasons = ", ".join(f"{n} {why}" for why, n in sorted(self.skipped.items()))
            text += f"; skipped {skipped} ({reasons})"
        return text

    def guess_summary(self) -> str:
        """One line, e.g. "759 buildings got a guessed height: apartments 368 at 16 m (median
        of 187 tagged), ...; 367 others at 12.8 m (median of all 255 tagged: yes 228, ...)"
        ("" when every height was tagged)."""
        if not self.guessed:
            return ""
        own = [g.describe() for g in self.guesses if g.basis == "type"]
        pooled = [g for g in self.guesses if g.basis != "type"]
        if pooled:
            first = pooled[0]
            kinds = ", ".join(f"{g.kind} {g.buildings}" for g in pooled[:6])
            kinds += ", ..." if len(pooled) > 6 else ""
            label = "others" if own else "buildings"
            own.append(f"{sum(g.buildings for g in pooled)} {label} at "
                       f"{round(first.height_m, 1):g} m ({first.why()}: {kinds})")
        return f"{self.guessed} buildings got a guessed height: " + ", ".join(own[:-1]) + \
            ("; " if len(own) > 1 else "") + own[-1]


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
                      default_height_m: float = FALLBACK_HEIGHT_M) -> tuple[float, str, bool]:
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


class Building(NamedTuple):
    """One footprint to rasterise, as `collect_buildings` finds it."""

    shape: Any  # shapely (Multi)Polygon, lon/lat degrees (local metres once projected)
    height_m: float  # top above the ground; NaN until guessed when source is "guessed"
    is_part: bool  # a building:part (parts decide over the outline where they stand)
    source: str  # "height", "levels" or "guessed"
    kind: str  # the building=* (or building:part=*) value, e.g. "apartments"
    osm_id: str  # "way/1", "relation/2", ... as far as the export tells ("" if not)
    unreadable: bool = False  # a height tag was there but could not be used
    min_height_m: float = 0.0  # where a part starts above the ground


@dataclass
class _Collected:
    buildings: list[Building]
    polygons: int = 0  # Polygon/MultiPolygon features seen
    assembled: set[str] = field(default_factory=set)  # ids of relations built from member ways
    open_rings: int = 0
    skipped: Counter = field(default_factory=Counter)


def _osm_id(feature: dict) -> str:
    """ "way/1", "relation/2", ...: the feature's id, its "@id", or osmtogeojson's type + id."""
    props = feature.get("properties") if isinstance(feature.get("properties"), dict) else {}
    for value in (props.get("@id"), feature.get("id")):
        if isinstance(value, str) and "/" in value:
            return value
    if props.get("type") in ("node", "way", "relation") and props.get("id") is not None:
        return f"{props['type']}/{props['id']}"
    return ""


def _memberships(feature: dict) -> list[dict]:
    """The relations a feature is a member of: "@relations" (flat osmtogeojson properties,
    as Overpass turbo exports) or "relations" (nested), each {"role", "rel", "reltags"}."""
    props = feature.get("properties")
    if not isinstance(props, dict):
        return []
    entries = props.get("@relations", props.get("relations"))
    return [e for e in entries if isinstance(e, dict)] if isinstance(entries, list) else []


def _building_kind(tags: Mapping[str, Any]) -> tuple[bool, bool, str]:
    """(is a building or part, is a part, kind) of a tag set."""
    is_part = _is_tagged(tags, "building:part")
    is_building = is_part or _is_tagged(tags, "building")
    value = tags.get("building:part") if is_part else tags.get("building")
    return is_building, is_part, str(value).strip().lower() if is_building else ""


def _lines_of(shapely, geometry: dict) -> list:
    """The line work of a member way's geometry (LineString, or a Polygon's rings)."""
    try:
        shape = shapely.geometry.shape(geometry)
    except (ValueError, TypeError, AttributeError, IndexError, KeyError):
        return []
    if shape.is_empty:
        return []
    if shape.geom_type in ("LineString", "LinearRing"):
        return [shapely.geometry.LineString(shape.coords)]
    if shape.geom_type == "MultiLineString":
        return list(shape.geoms)
    if shape.geom_type in ("Polygon", "MultiPolygon"):
        polygons = getattr(shape, "geoms", [shape])
        return [shapely.geometry.LineString(ring.coords)
                for polygon in polygons for ring in (polygon.exterior, *polygon.interiors)]
    return []


def _polygonal(shapely, shape):
    """The polygonal part of a shape, repaired if invalid (e.g. a self-touching ring)."""
    if shape.is_valid and shape.geom_type in ("Polygon", "MultiPolygon"):
        return shape
    shape = shapely.make_valid(shape)
    parts = [g for g in getattr(shape, "geoms", [shape]) if g.geom_type in ("Polygon", "MultiPolygon")]
    return shapely.union_all(parts) if parts else shapely.geometry.Polygon()


def _rings(shapely, lines: list) -> tuple[Any, int]:
    """Member ways joined end to end into rings -> (their polygons' union, rings left open).

    Ways that join into a closed ring make a polygon; a chain that stays open (a way
    missing from the export) is closed with a straight edge between its ends, so what
    it outlines is still blocked.
    """
    merged = shapely.line_merge(shapely.geometry.MultiLineString(lines)) if lines else None
    polygons, open_rings = [], 0
    for line in getattr(merged, "geoms", [merged] if merged is not None else []):
        coords = list(line.coords)
        if len(coords) < 3:
            continue
        if not line.is_closed:
            open_rings += 1
            coords.append(coords[0])
        polygons.append(_polygonal(shapely, shapely.geometry.Polygon(coords)))
    return shapely.union_all(polygons) if polygons else shapely.geometry.Polygon(), open_rings


#: Member roles that outline a building relation, and that cut holes in it.
_OUTER_ROLES = {"multipolygon": ("outer", ""), "building": ("outline",)}
_INNER_ROLES = {"multipolygon": ("inner",), "building": ()}


def _with_height(tags: Mapping[str, Any], level_height_m: float) -> tuple[float, str, bool]:
    """(height or NaN, "height" | "levels" | "guessed", unreadable) from the tags."""
    height, source, unreadable = building_height_m(tags, level_height_m=level_height_m,
                                                   default_height_m=math.nan)
    return height, ("guessed" if source == "default" else source), unreadable


def collect_buildings(data: Mapping[str, Any], *, name: str = "GeoJSON",
                      level_height_m: float = DEFAULT_LEVEL_HEIGHT_M) -> tuple[list[Building], _Collected]:
    """Every building footprint of a GeoJSON export, in longitude/latitude.

    - Features tagged ``building`` or ``building:part`` with Polygon or MultiPolygon
      geometry, one building each (osmium exports give multipolygon relations this way).
    - Buildings made of the member ways of a relation (Overpass turbo / osmtogeojson
      exports give a relation that they did not assemble themselves as its member ways,
      untagged LineString or Polygon features carrying the relation's role and tags
      under "@relations"): the outer ways (role outer or empty; outline for
      ``type=building``) joined into rings, minus the inner rings, with the relation's
      tags. A relation that is also in the export as a feature of its own is not
      assembled again.

    Heights are the tags' (see `building_height_m`); a building without one gets
    NaN and source "guessed" (`geojson_to_map` fills it in).

    Returns
    -------
    (buildings, collected)
        `collected` carries the counts for the report.
    """
    _, shapely, _ = _geo("from-geojson")
    features = _features(data, name)
    found = _Collected([])
    present: set[str] = set()
    members: dict[str, dict] = {}
    for feature in features:
        geometry = feature.get("geometry") if isinstance(feature, dict) else None
        kind = geometry.get("type") if isinstance(geometry, dict) else None
        if not isinstance(feature, dict):
            found.skipped["not a feature"] += 1
            continue
        osm_id = _osm_id(feature)
        tags = _tags(feature)
        is_building, is_part, building_kind = _building_kind(tags)
        member_of = []
        for entry in _memberships(feature):
            reltags = entry.get("reltags")
            if not isinstance(reltags, dict) or not _building_kind(reltags)[0]:
                continue
            rel_type = str(reltags.get("type", "multipolygon"))
            role = str(entry.get("role") or "")
            side = ("outer" if role in _OUTER_ROLES.get(rel_type, ()) else
                    "inner" if role in _INNER_ROLES.get(rel_type, ()) else None)
            if side is not None and entry.get("rel") is not None:
                member_of.append((f"relation/{entry['rel']}", side, reltags))
        for rel_id, side, reltags in member_of:
            relation = members.setdefault(rel_id, {"tags": reltags, "outer": [], "inner": []})
            relation[side].extend(_lines_of(shapely, geometry) if kind else [])

        if kind in ("Polygon", "MultiPolygon"):
            found.polygons += 1
        if not is_building:
            if not member_of:
                found.skipped[f"{kind or 'no'} geometry" if kind not in ("Polygon", "MultiPolygon")
                              else "not a building"] += 1
            continue
        if kind not in ("Polygon", "MultiPolygon"):
            found.skipped[f"{kind or 'no'} geometry"] += 1
            continue
        try:
            shape = shapely.geometry.shape(geometry)
        except (ValueError, TypeError, AttributeError, IndexError, KeyError):
            found.skipped["malformed geometry"] += 1
            continue
        shape = _polygonal(shapely, shape)
        if shape.is_empty or shape.area == 0:
            found.skipped["empty footprint"] += 1
            continue
        if osm_id.startswith("relation/"):
            present.add(osm_id)
        height, source, unreadable = _with_height(tags, level_height_m)
        found.buildings.append(Building(shape, height, is_part, source, building_kind, osm_id,
                                        unreadable, _min_height_m(tags, level_height_m)))

    for rel_id, relation in members.items():
        if rel_id in present:
            continue
        outer, open_outer = _rings(shapely, relation["outer"])
        if outer.is_empty or outer.area == 0:
            found.skipped["relation without a closed outer ring"] += 1
            continue
        inner, open_inner = _rings(shapely, relation["inner"])
        shape = _polygonal(shapely, outer.difference(inner) if not inner.is_empty else outer)
        if shape.is_empty or shape.area == 0:
            found.skipped["empty footprint"] += 1
            continue
        tags = relation["tags"]
        _, is_part, building_kind = _building_kind(tags)
        height, source, unreadable = _with_height(tags, level_height_m)
        found.buildings.append(Building(shape, height, is_part, source, building_kind, rel_id,
                                        unreadable, _min_height_m(tags, level_height_m)))
        found.assembled.add(rel_id)
        found.open_rings += open_outer + open_inner
    return found.buildings, found


#: building=* values that name no type of building: their guesses learn from the whole file.
_NO_TYPE = {"yes", "", "true", "1"}


def guess_heights(buildings: list[Building], default_height_m: float | None = None
                  ) -> tuple[list[Building], tuple[HeightGuess, ...]]:
    """Give every building without a height tag a height learnt from the same file.

    The guess for a building of kind K (its ``building=*`` value) is the median height
    of the buildings of kind K with a known height (height or levels tag), when there
    are at least `MIN_TAGGED_PER_TYPE` of them; else the median of every known height
    in the file (again at least `MIN_TAGGED_PER_TYPE`); else `FALLBACK_HEIGHT_M`.
    ``building=yes`` names no type (the small sheds that mappers tag with levels are
    no guide to the untagged blocks), so it always takes the median of the whole file.
    A `default_height_m` given by the caller replaces all of that with one fixed height.

    Example
    -------
    >>> box = None  # shapes do not matter here
    >>> known = [Building(box, h, False, "height", "apartments", "") for h in (15, 16, 20)]
    >>> done, guesses = guess_heights(known + [Building(box, math.nan, False, "guessed", "apartments", "")])
    >>> done[-1].height_m, guesses[0].describe()
    (16.0, 'apartments 1 at 16 m (median of 3 tagged)')
    """
    known: dict[str, list[float]] = {}
    for b in buildings:
        if b.source != "guessed":
            known.setdefault(b.kind, []).append(b.height_m)
    everything = [h for heights in known.values() for h in heights]
    rule: dict[str, tuple[float, str, int]] = {}

    def guess(kind: str) -> tuple[float, str, int]:
        if kind not in rule:
            if default_height_m is not None:
                rule[kind] = (float(default_height_m), "given", 0)
            elif kind not in _NO_TYPE and len(known.get(kind, ())) >= MIN_TAGGED_PER_TYPE:
                rule[kind] = (float(np.median(known[kind])), "type", len(known[kind]))
            elif len(everything) >= MIN_TAGGED_PER_TYPE:
                rule[kind] = (float(np.median(everything)), "all", len(everything))
            else:
                rule[kind] = (FALLBACK_HEIGHT_M, "fallback", 0)
        return rule[kind]

    done, counts = [], Counter()
    for b in buildings:
        if b.source == "guessed":
            b = b._replace(height_m=guess(b.kind)[0])
            counts[b.kind] += 1
        done.append(b)
    guesses = tuple(HeightGuess(kind, n, *rule[kind]) for kind, n in counts.most_common())
    return done, guesses


def _stack_parts(buildings: list[Building]) -> tuple[list[Building], int]:
    """A part whose min_height is not below its height is read as standing on its
    min_height (top = min_height + height): kept, never dropped."""
    raised, out = 0, []
    for b in buildings:
        if b.min_height_m > 0 and b.min_height_m >= b.height_m:
            b = b._replace(height_m=b.min_height_m + b.height_m)
            raised += 1
        out.append(b)
    return out, raised


def _rasterise(rasterio, shapely, buildings: list[Building], ny: int, nx: int,
               resolution_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(top of the buildings per cell, its top from known heights only, top with
    all_touched=False for comparison's sake) over every cell a footprint touches.

    Conservative: a cell is painted when any part of its square touches a footprint
    (rasterio ``all_touched=True``), so no footprint shrinks and nothing thin vanishes.
    Parts decide where they stand (the highest part); the part of an outline that no
    part covers keeps the outline's height. Each cell keeps its highest footprint.
    """
    transform = _north_up(rasterio, ny, resolution_m)

    def paint(shapes: list, all_touched: bool = True) -> np.ndarray:
        grid = np.full((ny, nx), np.nan, dtype=np.float32)
        if shapes:
            # Painted in ascending height, each cell keeps its highest footprint.
            rasterio.features.rasterize(sorted(shapes, key=lambda s: s[1]), out=grid,
                                        transform=transform, all_touched=all_touched)
        return np.flipud(grid)  # rasters run north to south; heights[iy] runs south to north

    parts = [b for b in buildings if b.is_part]
    tree = shapely.STRtree([b.shape for b in parts])
    outlines = []  # (what of the outline no part covers, height, guessed)
    for b in buildings:
        if b.is_part:
            continue
        near = tree.query(b.shape, predicate="intersects") if parts else []
        rest = b.shape.difference(shapely.union_all([parts[i].shape for i in near])) \
            if len(near) else b.shape
        if not rest.is_empty:
            outlines.append((rest, b.height_m, b.source == "guessed"))

    def top(items: list, all_touched: bool = True) -> np.ndarray:
        return paint([(s, h) for s, h, _ in items], all_touched)

    part_items = [(b.shape, b.height_m, b.source == "guessed") for b in parts]
    every = part_items + outlines
    known = [item for item in every if not item[2]]
    with np.errstate(invalid="ignore"):
        heights = np.nan_to_num(top(every), nan=0.0)
        from_known = np.nan_to_num(top(known), nan=0.0)
        centres = np.nan_to_num(np.fmax(top(part_items, False), top(outlines, False)), nan=0.0)
    return heights.astype(np.float32), from_known.astype(np.float32), centres.astype(np.float32)


def geojson_to_map(
    data: Mapping[str, Any],
    *,
    name: str = "GeoJSON",
    resolution_m: float = 1.0,
    bbox: tuple[float, float, float, float] | None = None,
    default_height_m: float | None = None,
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
    default_height_m : float, optional
        A fixed height for every building without a height or levels tag. By
        default (None) it is learnt from the file, per building kind (see
        `guess_heights`).
    level_height_m : float
        Metres per level.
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
        Heights above the datum over every cell a footprint touches, ground zeros,
        origin = (lat, lon, alt) of the SW corner of cell [0, 0], and `guessed`
        marking the cells whose top is a guessed height.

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
    'used 93 buildings (40 height tag, 50 levels, 3 guessed height; 0 building:part; ...)'
    """
    rasterio, shapely, pyproj = _geo("from-geojson")
    vres = _check_resolutions(resolution_m, vertical_resolution_m, ceiling_agl_m)
    for key, value in (("--default-height", default_height_m), ("--level-height", level_height_m)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError(f"{key} is {value!r}; expected a number of metres > 0.")
    if not (math.isfinite(margin_m) and margin_m >= 0):
        raise InputError(f"--margin is {margin_m!r}; expected a number of metres >= 0.")
    features = _features(data, name)
    buildings, found = collect_buildings(data, name=name, level_height_m=level_height_m)
    skipped = found.skipped

    if found.polygons == 0 and not buildings:
        raise MapError(
            f"{name} has no Polygon or MultiPolygon features ({len(features)} features in all); "
            "expected building footprints."
        )
    if not buildings:
        raise MapError(
            f"{name}: none of its {found.polygons} polygon features is a usable building "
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

    # Learnt from the buildings the map keeps (within the bbox, if one is given).
    buildings, guesses = guess_heights(buildings, default_height_m)
    buildings, raised = _stack_parts(buildings)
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
    heights, from_known, centres = _rasterise(rasterio, shapely, local, ny, nx, resolution_m)
    report = ImportReport(
        used=len(buildings),
        from_height=sources["height"],
        from_levels=sources["levels"],
        guessed=sources["guessed"],
        parts=sum(b.is_part for b in buildings),
        unreadable_height=sum(b.unreadable for b in buildings),
        relations=sum(b.osm_id in found.assembled for b in buildings),
        open_rings=found.open_rings,
        raised_parts=raised,
        skipped=dict(skipped),
        guesses=guesses,
        cells=int(np.count_nonzero(heights)),
        cells_by_centre=int(np.count_nonzero(centres)),
    )
    obstacle_map = ObstacleMap(
        heights=heights,
        resolution=resolution_m,
        vertical_resolution=vres,
        ceiling_agl=ceiling_agl_m,
        origin=(float(datum[0]), float(datum[1]), float(datum_alt_amsl_m)),
        source=name,
        guessed=heights > from_known,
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
