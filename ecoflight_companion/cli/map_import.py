"""ecoflight-map from-geojson / from-geotiff: obstacle maps from OpenStreetMap and elevation rasters.

Registered into `ecoflight_companion.cli.map` (listed in its
`EXTENSION_MODULES`); the conversions themselves are in `maps.geojson_import`
and `maps.raster_import`.
"""

from __future__ import annotations

import argparse

from ecoflight_companion import maps
from ecoflight_companion.checks import check_range
from ecoflight_companion.cli.common import parse_floats
from ecoflight_companion.cli.map import Handler, check_grid_options, subcommand
from ecoflight_companion.maps import DEFAULT_CEILING_AGL_M, geojson_import, raster_import
from ecoflight_companion.maps.osm_buildings import read_geojson
from ecoflight_companion.maps.osm_heights import DEFAULT_LEVEL_HEIGHT_M

#: Largest building height, metres (the tallest, Burj Khalifa, is 828 m), and level height
#: (a storey is 2-10 m; a hall 20 m): larger values are typos.
MAX_BUILDING_M = 1000.0
MAX_LEVEL_M = 20.0
#: Largest --margin of open ground around the buildings, metres.
MAX_MARGIN_M = 10_000.0


def _add_grid_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--resolution", type=float, default=1.0, help="metres per cell (default 1)")
    parser.add_argument("--vertical-resolution", type=float,
                        help="metres per voxel layer (default: --resolution)")
    parser.add_argument("--ceiling-agl", type=float, default=DEFAULT_CEILING_AGL_M,
                        help=f"highest allowed flight, m above ground (default {DEFAULT_CEILING_AGL_M:g})")
    parser.add_argument("-o", "--output", required=True, help="the .npz map to write")


def _wrote(args: argparse.Namespace, city: maps.ObstacleMap, summary: str) -> int:
    maps.save(city, args.output)
    width_m, depth_m, _ = city.extent_m
    lat, lon, alt = city.origin
    print(f"wrote {args.output}: {city.nx} x {city.ny} cells ({width_m:g} x {depth_m:g} m) at "
          f"{city.resolution:g} m, origin {lat:.7f}, {lon:.7f}, {alt:.2f} m AMSL")
    print(summary)
    return 0


@subcommand("from-geojson", "rasterise OpenStreetMap building footprints (GeoJSON) into a map")
def _configure_geojson(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("file", help="GeoJSON of buildings (Overpass turbo, osmium, osmtogeojson export)")
    parser.add_argument("--bbox", help="lat0,lon0,lat1,lon1: keep only this box (the map covers it)")
    parser.add_argument("--default-height", type=float,
                        help="one fixed height for every building without height or levels "
                             "tags, m (default: guessed from the file's tagged buildings)")
    parser.add_argument("--level-height", type=float, default=DEFAULT_LEVEL_HEIGHT_M,
                        help=f"metres per building level (default {DEFAULT_LEVEL_HEIGHT_M:g})")
    parser.add_argument("--margin", type=float, default=geojson_import.DEFAULT_MARGIN_M,
                        help="open metres kept around the buildings without --bbox "
                             f"(default {geojson_import.DEFAULT_MARGIN_M:g})")
    parser.add_argument("--datum-alt", type=float, default=0.0,
                        help="ground altitude, m AMSL, written to the origin (default 0)")
    _add_grid_options(parser)
    return _from_geojson


def _from_geojson(args: argparse.Namespace) -> int:
    check_grid_options(args.resolution, args.vertical_resolution, args.ceiling_agl)
    if args.default_height is not None:
        check_range(args.default_height, "--default-height", "metres", 0.0, MAX_BUILDING_M,
                    low_open=True)
    check_range(args.level_height, "--level-height", "metres", 0.0, MAX_LEVEL_M, low_open=True)
    check_range(args.margin, "--margin", "metres", 0.0, MAX_MARGIN_M)
    check_range(args.datum_alt, "--datum-alt", "metres AMSL", *maps.ORIGIN_ALT_RANGE_M)
    bbox = tuple(parse_floats(args.bbox, "--bbox", 4)) if args.bbox else None
    city, report = geojson_import.geojson_to_map(
        read_geojson(args.file),
        name=args.file,
        resolution_m=args.resolution,
        bbox=bbox,
        default_height_m=args.default_height,
        level_height_m=args.level_height,
        margin_m=args.margin,
        datum_alt_amsl_m=args.datum_alt,
        vertical_resolution_m=args.vertical_resolution,
        ceiling_agl_m=args.ceiling_agl,
    )
    summary = report.summary()
    if report.guessed:  # say which heights are guesses, and on what they rest
        summary += f"\n{report.guess_summary()}; their cells are marked in the map's 'guessed' layer"
    return _wrote(args, city, summary)


@subcommand("from-geotiff", "resample a surface model GeoTIFF (and a terrain model) into a map")
def _configure_geotiff(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("dsm", help="digital surface model GeoTIFF (metres, any CRS)")
    parser.add_argument("--dtm", help="digital terrain model GeoTIFF, gives the ground (optional)")
    _add_grid_options(parser)
    return _from_geotiff


def _from_geotiff(args: argparse.Namespace) -> int:
    check_grid_options(args.resolution, args.vertical_resolution, args.ceiling_agl)
    city, report = raster_import.geotiff_to_map(
        args.dsm,
        args.dtm,
        resolution_m=args.resolution,
        vertical_resolution_m=args.vertical_resolution,
        ceiling_agl_m=args.ceiling_agl,
    )
    return _wrote(args, city, report.summary())
