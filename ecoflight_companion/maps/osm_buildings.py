"""Building footprints in an OpenStreetMap GeoJSON export, with the tags that give their height.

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
  rings, the inner rings cut out, and the relation's tags give the height
  (`osm_heights`).
- A ring left open (a way missing from the export) is closed with a straight
  edge. Holes (courtyards) stay open.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ecoflight_companion.errors import MapError
from ecoflight_companion.maps.local_grid import require_geo
from ecoflight_companion.maps.osm_heights import (
    DEFAULT_LEVEL_HEIGHT_M,
    Building,
    base_height_m,
    tagged_height_m,
)

_WGS84_CRS_NAMES = {"urn:ogc:def:crs:OGC:1.3:CRS84", "urn:ogc:def:crs:EPSG::4326", "EPSG:4326"}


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
    geojson_features(data, name)
    return data


def geojson_features(data: object, name: str) -> list:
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


@dataclass
class Collected:
    """What `collect_buildings` found: the buildings, and the counts for the report."""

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


def collect_buildings(data: Mapping[str, Any], *, name: str = "GeoJSON",
                      level_height_m: float = DEFAULT_LEVEL_HEIGHT_M) -> tuple[list[Building], Collected]:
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
    _, shapely, _ = require_geo("from-geojson")
    features = geojson_features(data, name)
    found = Collected([])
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
        height, source, unreadable = tagged_height_m(tags, level_height_m)
        found.buildings.append(Building(shape, height, is_part, source, building_kind, osm_id,
                                        unreadable, base_height_m(tags, level_height_m)))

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
        height, source, unreadable = tagged_height_m(tags, level_height_m)
        found.buildings.append(Building(shape, height, is_part, source, building_kind, rel_id,
                                        unreadable, base_height_m(tags, level_height_m)))
        found.assembled.add(rel_id)
        found.open_rings += open_outer + open_inner
    return found.buildings, found
