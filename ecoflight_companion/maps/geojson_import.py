"""Obstacle maps from OpenStreetMap buildings: footprints rasterised onto the local grid.

The buildings and their heights come from `osm_buildings` and `osm_heights`;
the grid and its frame from `local_grid`.

- Rasterised conservatively: a cell is an obstacle when any part of its
  square touches a footprint (rasterio ``all_touched=True``), so no building
  shrinks and thin structures do not vanish; the report says how many cells
  that adds over the cell-centre rule.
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
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ecoflight_companion.errors import InputError, MapError
from ecoflight_companion.maps.local_grid import (
    check_resolutions,
    grid_shape,
    local_frame_proj,
    north_up_transform,
    require_geo,
)
from ecoflight_companion.maps.model import DEFAULT_CEILING_AGL_M, ObstacleMap
from ecoflight_companion.maps.osm_buildings import collect_buildings, geojson_features
from ecoflight_companion.maps.osm_heights import (
    DEFAULT_LEVEL_HEIGHT_M,
    Building,
    HeightGuess,
    guess_heights,
)

DEFAULT_MARGIN_M = 10.0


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
    transform = north_up_transform(rasterio, ny, resolution_m)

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
        Parsed GeoJSON (see `osm_buildings.read_geojson`), WGS84 longitude/latitude.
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
        `osm_heights.guess_heights`).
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
    rasterio, shapely, pyproj = require_geo("from-geojson")
    vres = check_resolutions(resolution_m, vertical_resolution_m, ceiling_agl_m)
    for key, value in (("--default-height", default_height_m), ("--level-height", level_height_m)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError(f"{key} is {value!r}; expected a number of metres > 0.")
    if not (math.isfinite(margin_m) and margin_m >= 0):
        raise InputError(f"--margin is {margin_m!r}; expected a number of metres >= 0.")
    features = geojson_features(data, name)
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
    ny, nx = grid_shape(name, width, depth, resolution_m, vres, ceiling_agl_m)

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

