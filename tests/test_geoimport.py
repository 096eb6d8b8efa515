"""Maps from real data: GeoJSON buildings and GeoTIFF elevation models (issue 10)."""

import json
import sys
from pathlib import Path

import numpy as np
import pymap3d
import pyproj
import pytest
import rasterio
import shapely
import shapely.geometry

from ecoflight_companion import maps
from ecoflight_companion.maps import geojson_import, osm_buildings, osm_heights, raster_import
from ecoflight_companion.cli.map import main as map_main
from ecoflight_companion.errors import InputError, MapError, PlanInputError

DATA = Path(__file__).parent / "data"
LAT0, LON0 = 56.84, 60.64  # datum of the hand-made city (Ekaterinburg)
W, D = 30, 24  # its extent, metres east and north


def geo(x_m: float, y_m: float, lat0: float = LAT0, lon0: float = LON0) -> list[float]:
    """[lon, lat] of local ENU metres, through pymap3d as maps.frames does."""
    lat, lon, _ = pymap3d.enu2geodetic(x_m, y_m, 0.0, lat0, lon0, 0.0)
    return [float(lon), float(lat)]


def rect(x0, y0, x1, y1, inset=0.0) -> list[list[float]]:
    """A closed ring (counter-clockwise) of the rectangle x0..x1, y0..y1 metres, each side
    moved in by `inset` (negative: out)."""
    x0, y0, x1, y1 = x0 + inset, y0 + inset, x1 - inset, y1 - inset
    return [geo(x0, y0), geo(x1, y0), geo(x1, y1), geo(x0, y1), geo(x0, y0)]


IN = 0.25  # footprints end a quarter metre inside whole metres: no edge on a cell edge


def feature(tags: dict, kind: str, coordinates) -> dict:
    return {"type": "Feature", "properties": tags, "geometry": {"type": kind, "coordinates": coordinates}}


def city_features() -> list[dict]:
    """The hand-made city. Its footprints end a quarter metre inside whole metres (holes a
    quarter metre outside), so the cells a footprint touches are the whole metres around
    it and no edge lies on a cell edge, where touching would be a matter of rounding."""
    a, b = 10 + IN, 2 + IN
    l_shape = [geo(a, b), geo(16 - IN, b), geo(16 - IN, 4 - IN), geo(12 - IN, 4 - IN),
               geo(12 - IN, 8 - IN), geo(a, 8 - IN), geo(a, b)]
    return [
        feature({"building": "yes", "height": "12"}, "Polygon", [rect(2, 2, 6, 5, IN)]),
        feature({"building": "house", "height": "12.5m"}, "Polygon", [l_shape]),
        # A courtyard block (outer ring with a hole) and an annex, as one MultiPolygon.
        feature({"building": "apartments", "height": "20 m"}, "MultiPolygon",
                [[rect(19, 2, 27, 10, IN), list(reversed(rect(22, 5, 24, 7, -IN)))],
                 [rect(27, 2, 29, 4, IN)]]),
        # A podium with a tower (OSM simple 3D buildings): the outline carries the
        # whole building's height, the parts say what stands where.
        feature({"building": "yes", "height": "30"}, "Polygon", [rect(2, 12, 10, 20, IN)]),
        feature({"building:part": "yes", "height": "10"}, "Polygon", [rect(2, 12, 10, 20, IN)]),
        feature({"building:part": "yes", "height": "30", "min_height": "10"}, "Polygon",
                [rect(4, 14, 7, 17, IN)]),
        feature({"building": "yes", "building:levels": "4", "roof:levels": "1"}, "Polygon",
                [rect(13, 12, 17, 16, IN)]),
        # osmtogeojson style: tags nested under properties.tags.
        feature({"id": "way/1", "tags": {"building": "yes", "height": "40 ft"}}, "Polygon",
                [rect(19, 12, 23, 16, IN)]),
        feature({"building": "shed"}, "Polygon", [rect(25, 12, 28, 15, IN)]),
        feature({"landuse": "grass"}, "Polygon", [rect(12, 18, 28, 22, IN)]),
        feature({"building": "yes", "height": "9"}, "Point", geo(1, 1)),
        feature({"building": "no", "height": "50"}, "Polygon", [rect(0, 21, 3, 23, IN)]),
    ]


def expected_heights() -> np.ndarray:
    """heights[iy, ix] the hand-made city must rasterise to, by hand."""
    h = np.zeros((D, W), np.float32)
    h[2:5, 2:6] = 12.0  # square: cells 2..5 east, 2..4 north
    h[2:4, 10:16] = 12.5  # L-shape: the foot ...
    h[4:8, 10:12] = 12.5  # ... and the upright
    h[2:10, 19:27] = 20.0  # courtyard block ...
    h[5:7, 22:24] = 0.0  # ... with its open courtyard
    h[2:4, 27:29] = 20.0  # annex
    h[12:20, 2:10] = 10.0  # podium (the part, not the outline's 30 m)
    h[14:17, 4:7] = 30.0  # tower
    h[12:16, 13:17] = (4 + 1) * 3.2  # levels + roof levels
    h[12:16, 19:23] = 40 * 0.3048  # 40 ft
    h[12:15, 25:28] = 9.0  # no height tags: the default given
    return h


def city(tmp_path: Path) -> Path:
    path = tmp_path / "city.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": city_features()}))
    return path


def bbox_of_city() -> tuple[float, float, float, float]:
    lon1, lat1 = geo(W, D)
    return (LAT0, LON0, lat1, lon1)


# --------------------------------------------------------------------------- tags


@pytest.mark.parametrize(
    ("text", "metres"),
    [("12", 12.0), ("12 m", 12.0), ("12.5m", 12.5), ("40 ft", 12.192), ("40'", 12.192),
     ("6'6\"", 1.9812), (" 7.5 ", 7.5), (15, 15.0), ("tall", None), ("12,5", None), ("", None),
     (None, None)],
)
def test_height_tags_with_units(text, metres):
    value = osm_heights.parse_height_m(text)
    assert value == (None if metres is None else pytest.approx(metres))


def test_height_prefers_the_tag_then_levels_then_the_default():
    h = osm_heights.building_height_m
    assert h({"height": "20", "building:levels": "3"}) == (20.0, "height", False)
    assert h({"building:height": "14"}) == (14.0, "height", False)
    assert h({"building:levels": "3"}, level_height_m=3.0) == (9.0, "levels", False)
    assert h({"height": "about ten", "building:levels": "2"}, level_height_m=3.0) == (6.0, "levels", True)
    assert h({"height": "9000"}, default_height_m=7.0) == (7.0, "default", True)
    assert h({}, default_height_m=7.0) == (7.0, "default", False)


# --------------------------------------------------------------------------- GeoJSON


def test_hand_made_city_rasterises_cell_by_cell(tmp_path):
    data = osm_buildings.read_geojson(city(tmp_path))
    m, report = geojson_import.geojson_to_map(data, bbox=bbox_of_city(), level_height_m=3.2,
                                              default_height_m=9.0)
    assert (m.ny, m.nx) == (D, W)
    expected = expected_heights()
    wrong = np.argwhere(m.heights != expected)
    assert wrong.size == 0, f"cells (iy, ix) differ: {wrong[:10].tolist()}"
    assert not m.ground.any()
    assert m.origin == (LAT0, LON0, 0.0)
    assert (report.used, report.from_height, report.from_levels, report.guessed, report.parts) == (
        9, 7, 1, 1, 2)
    assert report.skipped == {"not a building": 2, "Point geometry": 1}
    assert "used 9 buildings" in report.summary() and "skipped 3" in report.summary()
    # The shed's cells, and only they, carry a guessed height.
    assert np.array_equal(np.argwhere(m.guessed), np.argwhere(expected == 9.0))
    assert report.guess_summary() == (
        "1 buildings got a guessed height: 1 buildings at 9 m (--default-height: shed 1)")


def test_map_frame_round_trips_with_maps_geodesy(tmp_path):
    """Without a bbox the datum moves to the data's SW corner less the margin; maps agrees."""
    m, _ = geojson_import.geojson_to_map(osm_buildings.read_geojson(city(tmp_path)),
                                         margin_m=5.25, default_height_m=9.0)
    # The buildings start at (2.25, 2.25) in the hand-made frame (the point at (1, 1) is
    # skipped), so that corner lands at (5.25, 5.25) and every cell moves by 3.
    x, y, _ = maps.geodetic_to_enu(m, geo(2 + IN, 2 + IN)[1], geo(2 + IN, 2 + IN)[0], 0.0)
    assert (x, y) == (pytest.approx(5.25, abs=1e-3), pytest.approx(5.25, abs=1e-3))
    assert (m.nx, m.ny) == (37, 28)  # 26.5 x 17.5 m of buildings, 5.25 m around
    shifted = np.zeros((m.ny, m.nx), np.float32)
    shifted[5:5 + 18, 5:5 + 27] = expected_heights()[2:20, 2:29]
    assert np.array_equal(m.heights, shifted)
    lat, lon, _ = maps.enu_to_geodetic(m, 5.25, 5.25, 0.0)
    assert (lon, lat) == (pytest.approx(geo(2 + IN, 2 + IN)[0], abs=1e-9),
                          pytest.approx(geo(2 + IN, 2 + IN)[1], abs=1e-9))


def test_bbox_keeps_only_what_it_touches(tmp_path):
    lon1, lat1 = geo(9, 9)
    m, report = geojson_import.geojson_to_map(osm_buildings.read_geojson(city(tmp_path)),
                                              bbox=(lat1, lon1, LAT0, LON0),  # corners in any order
                                              default_height_m=9.0)
    assert (m.ny, m.nx) == (9, 9)
    assert np.array_equal(m.heights, expected_heights()[:9, :9])
    assert report.used == 1  # the square; the L-shape starts at x = 10
    assert report.skipped["outside the bbox"] == 8


def test_refusals_of_geojson(tmp_path):
    def refused(content, **kwargs) -> str:
        path = tmp_path / "x.geojson"
        path.write_text(content if isinstance(content, str) else json.dumps(content))
        with pytest.raises(MapError) as error:
            geojson_import.geojson_to_map(osm_buildings.read_geojson(path), name=str(path),
                                          **kwargs)
        message = str(error.value)
        assert "\n" not in message and str(path) in message
        return message

    assert "is not GeoJSON" in refused("{not json")
    assert "is not GeoJSON" in refused([1, 2, 3])
    assert "'Topology'" in refused({"type": "Topology", "objects": {}})
    points = [feature({"building": "yes"}, "Point", geo(1, 1))]
    assert "no Polygon or MultiPolygon" in refused({"type": "FeatureCollection", "features": points})
    grass = [feature({"landuse": "grass"}, "Polygon", [rect(0, 0, 5, 5)])]
    assert "none of its 1 polygon features" in refused(
        {"type": "FeatureCollection", "features": grass})
    crs = {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::32641"}}
    assert "expected WGS84" in refused({"type": "FeatureCollection", "crs": crs, "features": []})
    projected = [feature({"building": "yes"}, "Polygon", [[[400000, 6300000], [400010, 6300000],
                                                           [400010, 6300010], [400000, 6300000]]])]
    assert "not longitude/latitude" in refused({"type": "FeatureCollection", "features": projected})
    city_fc = {"type": "FeatureCollection", "features": city_features()}
    lon1, lat1 = geo(-100, -100)
    lon2, lat2 = geo(-50, -50)
    assert "selects none of the 9 buildings" in refused(city_fc, bbox=(lat1, lon1, lat2, lon2))
    assert "cells, more than the limit" in refused(city_fc, resolution_m=0.001)
    assert "voxels, more than the limit" in refused(city_fc, resolution_m=0.005,
                                                    vertical_resolution_m=0.01)


def test_missing_geo_extra_is_named(monkeypatch):
    monkeypatch.setitem(sys.modules, "rasterio", None)  # what an install without [geo] looks like
    with pytest.raises(InputError, match=r"pip install 'ecoflight-companion\[geo\]'"):
        geojson_import.geojson_to_map({"type": "FeatureCollection", "features": city_features()})


# --------------------------------------------------------------------------- GeoTIFF

E0, N0 = 400000.0, 6300000.0  # SW corner of the test rasters, UTM zone 41N (EPSG:32641)


def from_origin(west, north, x_size, y_size) -> rasterio.Affine:
    """A north-up geotransform (rasterio's own helper warns about Affine's `*`)."""
    return rasterio.Affine(x_size, 0.0, west, 0.0, -y_size, north)


def write_tif(path: Path, values: np.ndarray, crs: str | None, transform, nodata=None) -> Path:
    with rasterio.open(path, "w", driver="GTiff", height=values.shape[0], width=values.shape[1],
                       count=1, dtype=values.dtype, crs=crs, transform=transform, nodata=nodata) as out:
        out.write(values, 1)
    return path


def utm_dsm(tmp_path: Path) -> Path:
    """80 x 60 m at 1 m, ground 250 m AMSL, a 10 x 10 m tower 30 m tall, a nodata corner."""
    dsm = np.full((60, 80), 250.0, np.float32)  # rows run north to south
    dsm[20:30, 40:50] = 280.0  # tower: east 40..50, north 30..40 m from the SW corner
    dsm[57:60, 0:3] = -9999.0  # the SW corner has no data
    return write_tif(tmp_path / "dsm.tif", dsm, "EPSG:32641", from_origin(E0, N0 + 60, 1, 1), -9999.0)


def utm_to_geo(east, north):
    lon, lat = pyproj.Transformer.from_crs("EPSG:32641", "EPSG:4326", always_xy=True).transform(east, north)
    return lat, lon


def test_utm_geotiff_converts_with_the_right_origin_and_heights(tmp_path):
    m, report = raster_import.geotiff_to_map(utm_dsm(tmp_path), resolution_m=1.0)
    # Origin: the SW corner of the raster's latitude/longitude bounds, from a dense edge walk.
    t = np.linspace(0, 1, 201)
    edge_e = np.concatenate([E0 + 80 * t, E0 + 80 + 0 * t, E0 + 80 * t, E0 + 0 * t])
    edge_n = np.concatenate([N0 + 0 * t, N0 + 60 * t, N0 + 60 + 0 * t, N0 + 60 * t])
    lats, lons = utm_to_geo(edge_e, edge_n)
    north_m = (m.origin[0] - lats.min()) * 111_320
    east_m = (m.origin[1] - lons.min()) * 111_320 * np.cos(np.radians(m.origin[0]))
    assert abs(north_m) < 1.0 and abs(east_m) < 1.0
    assert m.origin[2] == 250.0  # the lowest ground is the datum
    # Heights: the tower's centre, found through maps' geodesy, stands 30 m above the datum.
    lat, lon = utm_to_geo(E0 + 45, N0 + 35)
    x, y, _ = maps.geodetic_to_enu(m, lat, lon, 250.0)
    ix, iy, _ = maps.enu_to_cell(m, x, y, 0.0)
    assert m.heights[iy, ix] == 30.0
    tower = m.heights == 30.0
    assert 100 <= tower.sum() <= 144  # 10 x 10 m, grown by at most a cell on each side
    assert set(np.unique(m.heights)) == {0.0, 30.0}  # nodata filled with the nearest (ground)
    assert report.dsm_filled_nearest >= 9 and report.dsm_filled_from_dtm == 0
    # The grid covers the raster (80 x 60 m, rotated by the meridian convergence).
    assert 80 <= m.nx <= 84 and 60 <= m.ny <= 64


def test_dtm_in_another_crs_gives_the_ground(tmp_path):
    dsm_path = utm_dsm(tmp_path)
    # DTM in geographic degrees, covering the DSM with margin, sloping 240 -> 250 m west to east.
    lat_s, lon_w = utm_to_geo(E0 - 50, N0 - 50)
    lat_n, lon_e = utm_to_geo(E0 + 150, N0 + 150)
    cols, rows = 100, 100
    slope = np.tile(np.linspace(240, 250, cols, dtype=np.float32), (rows, 1))
    dtm_path = write_tif(tmp_path / "dtm.tif", slope, "EPSG:4326",
                         from_origin(lon_w, lat_n, (lon_e - lon_w) / cols, (lat_n - lat_s) / rows))
    m, report = raster_import.geotiff_to_map(dsm_path, dtm_path, resolution_m=2.0)
    assert m.resolution == 2.0
    datum = m.origin[2]
    assert 240 < datum < 250 and m.ground.min() == 0.0
    assert m.ground[:, -1].mean() > m.ground[:, 0].mean()  # the slope rises to the east
    assert np.all(m.heights >= m.ground)
    assert m.heights.max() == pytest.approx(280.0 - datum)
    assert report.dsm_filled_from_dtm > 0 and report.dsm_filled_nearest == 0
    sw = (0, 0)  # the SW corner had no DSM data: it stands on the DTM's ground
    assert m.heights[sw] == m.ground[sw]


def test_refusals_of_geotiff(tmp_path):
    values = np.zeros((10, 10), np.float32)
    bare = write_tif(tmp_path / "bare.tif", values, None, from_origin(E0, N0 + 10, 1, 1))
    with pytest.raises(MapError, match="has no CRS"):
        raster_import.geotiff_to_map(bare)
    text = tmp_path / "notes.tif"
    text.write_text("not a raster")
    with pytest.raises(MapError, match="not a readable GeoTIFF"):
        raster_import.geotiff_to_map(text)
    with pytest.raises(MapError, match="no such DSM"):
        raster_import.geotiff_to_map(tmp_path / "missing.tif")
    empty = write_tif(tmp_path / "empty.tif", np.full((10, 10), -1.0, np.float32), "EPSG:32641",
                      from_origin(E0, N0 + 10, 1, 1), -1.0)
    with pytest.raises(MapError, match="no valid"):
        raster_import.geotiff_to_map(empty)
    with pytest.raises(MapError, match="cells, more than the limit"):
        raster_import.geotiff_to_map(utm_dsm(tmp_path), resolution_m=0.001)
    with pytest.raises(InputError, match="--resolution"):
        raster_import.geotiff_to_map(utm_dsm(tmp_path), resolution_m=-1.0)
    far = write_tif(tmp_path / "far.tif", np.zeros((10, 10), np.float32), "EPSG:32641",
                    from_origin(E0 + 5000, N0 + 10, 1, 1))
    with pytest.raises(MapError, match="DTM has no valid cells over the area of the DSM"):
        raster_import.geotiff_to_map(utm_dsm(tmp_path), far)
    world = write_tif(tmp_path / "world.tif", np.zeros((10, 20), np.float32), "EPSG:4326",
                      from_origin(-180, 90, 18, 18))
    with pytest.raises(MapError, match="too much of the Earth"):
        raster_import.geotiff_to_map(world, resolution_m=1000.0)


# --------------------------------------------------------------------------- CLI and real data


def test_cli_from_geojson_writes_the_map_and_reports(tmp_path, capsys):
    out = tmp_path / "city.npz"
    bbox = ",".join(str(v) for v in bbox_of_city())
    assert map_main(["from-geojson", str(city(tmp_path)), "--bbox", bbox, "--default-height", "9",
                     "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "used 9 buildings" in printed and "skipped 3" in printed
    assert "1 buildings got a guessed height" in printed
    written = maps.load(out)
    assert np.array_equal(written.heights, expected_heights())
    assert np.array_equal(written.guessed, expected_heights() == 9.0)
    # Without --default-height, the shed learns from the file: too few sheds, so the
    # median of all eight known heights (12, 12.5, 20, 30, 10, 30, 16, 12.192).
    assert map_main(["from-geojson", str(city(tmp_path)), "--bbox", bbox, "-o", str(out)]) == 0
    assert "1 buildings at 14.2 m (median of all 8 tagged: shed 1)" in capsys.readouterr().out
    assert maps.load(out).heights[13, 26] == pytest.approx(np.median([12, 12.5, 20, 30, 10, 30, 16, 40 * 0.3048]))


def test_cli_refusal_is_one_line_without_traceback(tmp_path, capsys):
    path = tmp_path / "list.geojson"
    path.write_text("[]")
    assert map_main(["from-geojson", str(path), "-o", str(tmp_path / "o.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert map_main(["from-geojson", str(path), "--bbox", "1,2,3", "-o", "o.npz"]) == 2
    assert "--bbox takes 4" in capsys.readouterr().err


def test_cli_from_geotiff(tmp_path, capsys):
    out = tmp_path / "dsm.npz"
    assert map_main(["from-geotiff", str(utm_dsm(tmp_path)), "--resolution", "2", "-o", str(out)]) == 0
    assert "datum 250.00 m" in capsys.readouterr().out
    m = maps.load(out)
    assert m.resolution == 2.0 and m.heights.max() == 30.0 and m.origin[2] == 250.0


def test_real_openstreetmap_extract_converts(tmp_path):
    """A real Overpass export of the Ural Federal University blocks (tests/data/README.md)."""
    path = DATA / "urfu_buildings.geojson"
    data = osm_buildings.read_geojson(path)
    m, report = geojson_import.geojson_to_map(data, name=str(path), resolution_m=1.0)
    assert (report.used, report.from_height, report.from_levels, report.guessed) == (41, 19, 16, 6)
    assert report.skipped == {}
    # The six untagged ones (all building=yes) take the median of the file's 35 known heights.
    assert report.guess_summary() == (
        "6 buildings got a guessed height: 6 buildings at 15 m (median of all 35 tagged: yes 6)")
    assert 800 < m.nx < 1000 and 650 < m.ny < 800  # about 0.9 x 0.7 km of city blocks
    assert m.heights.max() == pytest.approx(15 * 3.2)  # way/44730368: 15 levels, no height tag

    def height_at(lon: float, lat: float) -> float:
        x, y, _ = maps.geodetic_to_enu(m, lat, lon, 0.0)
        ix, iy, _ = maps.enu_to_cell(m, x, y, 0.0)
        return float(m.heights[iy, ix])

    by_id = {f["id"]: shapely.geometry.shape(f["geometry"]) for f in data["features"]}
    block = by_id["relation/1339725"]  # height 15, a courtyard in the middle
    inside = block.representative_point()
    courtyard = shapely.geometry.Polygon(block.interiors[0]).centroid
    assert height_at(inside.x, inside.y) == 15.0
    assert height_at(courtyard.x, courtyard.y) == 0.0
    tower = by_id["way/20955391"].representative_point()  # height 36
    assert height_at(tower.x, tower.y) == 36.0
    # Written and read back through the CLI, it is the same map.
    out = tmp_path / "urfu.npz"
    assert map_main(["from-geojson", str(path), "-o", str(out)]) == 0
    assert np.array_equal(maps.load(out).heights, m.heights)


def open_cell_nearest(m: maps.ObstacleMap, corner: tuple[int, int], keep_off_m: float) -> tuple[int, int]:
    """The cell (ix, iy) nearest to a corner cell with nothing standing within keep_off_m of
    it, and at least two cells in from the map's edges."""
    clear = maps.dilated_tops(m, keep_off_m) <= m.ground
    clear[:2, :] = clear[-2:, :] = clear[:, :2] = clear[:, -2:] = False
    iy, ix = np.nonzero(clear)
    best = np.argmin(np.hypot(ix - corner[0], iy - corner[1]))
    return int(ix[best]), int(iy[best])


def test_real_openstreetmap_extract_plans_and_uploads_to_the_mock_end_to_end(
        tmp_path, capsys, mock_factory):
    """The real extract, through `ecoflight-map from-geojson` and the real pipeline, to the
    mock over MAVSDK: from open ground at the south-west corner across the campus."""
    from ecoflight_companion.vehicle.mission_transfer import compare_missions
    from ecoflight_companion.service import upload_flow, upload_request
    from ecoflight_companion.vehicle.mission_files import read_plan

    out = tmp_path / "urfu.npz"
    assert map_main(["from-geojson", str(DATA / "urfu_buildings.geojson"), "--resolution", "2",
                     "--ceiling-agl", "60", "-o", str(out)]) == 0
    assert "used 41 buildings" in capsys.readouterr().out
    m = maps.load(out)
    occ = maps.occupancy(m)
    assert m.resolution == 2.0 and m.ceiling_agl == 60.0 and m.origin is not None

    # Home on open ground by the south-west corner; the goal by the north-east one, in the
    # middle of the free layers of its column.
    hx_cell, hy_cell = open_cell_nearest(m, (0, 0), 10.0)
    gx_cell, gy_cell = open_cell_nearest(m, (m.nx - 1, m.ny - 1), 10.0)
    gz_cell = (int(occ.min_free_iz[gy_cell, gx_cell]) + int(occ.max_free_iz[gy_cell, gx_cell])) // 2
    assert occ.is_free(gx_cell, gy_cell, gz_cell)
    home_x, home_y, _ = maps.cell_to_enu(m, hx_cell, hy_cell, 0)
    goal_m = maps.cell_to_enu(m, gx_cell, gy_cell, gz_cell)
    # The straight line between them crosses buildings: the goal is across the campus.
    t = np.linspace(0.0, 1.0, 2000)
    line_ix, line_iy, _ = maps.enu_to_cell(m, home_x + t * (goal_m[0] - home_x),
                                          home_y + t * (goal_m[1] - home_y), 0.0)
    assert np.count_nonzero(m.heights[line_iy, line_ix] > m.ground[line_iy, line_ix]) > 20
    home = maps.enu_to_geodetic(m, home_x, home_y, maps.ground_at(m, home_x, home_y))

    mock = mock_factory("px4", home=home)
    result = upload_flow.run(upload_request.UploadRequest(map_path=out, goal_m=goal_m, url=mock.mavsdk_url,
                                                 out=tmp_path))
    assert result.verified and result.uploaded and result.flavour == "px4"
    assert abs(result.start_m[0] - home_x) <= 1.0 and abs(result.start_m[1] - home_y) <= 1.0
    assert result.plan.length_m >= np.hypot(goal_m[0] - home_x, goal_m[1] - home_y)

    planned = read_plan(result.plan_path)
    stored = mock.mission_items()
    assert len(planned.items) == len(stored) == len(result.mission.items) > 3
    assert compare_missions(planned.items, stored, "px4") == []
    assert [(i.command, i.frame, i.x, i.y) for i in planned.items] == \
        [(i.command, i.frame, i.x, i.y) for i in stored]
    # The last waypoint is the goal, at its height above home (relative altitude).
    last = [i for i in stored if i.command == 16][-1]
    lat, lon, _ = maps.enu_to_geodetic(m, *goal_m)
    assert abs(last.x / 1e7 - lat) < 1e-6 and abs(last.y / 1e7 - lon) < 1e-6
    assert last.z == pytest.approx(goal_m[2] - maps.ground_at(m, home_x, home_y), abs=0.01)


# --------------------------------------------------------------------------- issue 15, part 4:
# maps that never lose an obstacle


def cells_under(m: maps.ObstacleMap, footprint) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(ix, iy, area of the footprint in each cell's square) over a window of cells round a
    footprint in map metres, and the footprint's area outside that window."""
    r = m.resolution
    x0, y0, x1, y1 = footprint.bounds
    ix = np.arange(max(int(x0 // r) - 1, 0), min(int(x1 // r) + 2, m.nx))
    iy = np.arange(max(int(y0 // r) - 1, 0), min(int(y1 // r) + 2, m.ny))
    gx, gy = np.meshgrid(ix, iy)
    gx, gy = gx.ravel(), gy.ravel()
    squares = shapely.box(gx * r, gy * r, (gx + 1) * r, (gy + 1) * r)
    inside = shapely.area(shapely.intersection(squares, footprint))
    return gx, gy, inside, float(footprint.area - inside.sum())


def uncovered_m2(m: maps.ObstacleMap, footprint, blocked: np.ndarray) -> float:
    """Area of a footprint (map metres) outside the squares of the `blocked` cells."""
    gx, gy, inside, outside = cells_under(m, footprint)
    return outside + float(inside[~blocked[gy, gx]].sum())


def footprints_in_map(m: maps.ObstacleMap, data: dict) -> list[tuple]:
    """(footprint in the map's metres, building) of every building the importer finds in
    the data, with the heights it gives them, projected through maps.geodetic_to_enu
    (pymap3d), not through the importer's own frame."""
    def to_map(lon_lat: np.ndarray) -> np.ndarray:
        x, y, _ = maps.geodetic_to_enu(m, lon_lat[:, 1], lon_lat[:, 0], m.origin[2])
        return np.column_stack([x, y])

    buildings, _ = osm_heights.guess_heights(osm_buildings.collect_buildings(data)[0])
    return [(shapely.transform(b.shape, to_map), b) for b in buildings]


def assert_every_footprint_covered(m: maps.ObstacleMap, data: dict, expected: int) -> None:
    """Every footprint lies inside the union of its obstacle cells, each as high as it is
    (parts aside: there the highest part decides), to float tolerance (1e-6 m2)."""
    placed = footprints_in_map(m, data)
    assert len(placed) == expected
    lost = []
    for footprint, b in placed:
        gx, gy, inside, outside = cells_under(m, footprint)
        heights = m.heights[gy, gx]
        if outside + inside[heights <= m.ground[gy, gx]].sum() > 1e-6:
            lost.append((b.osm_id, "missing"))
        elif not b.is_part and inside[heights < np.float32(b.height_m)].sum() > 1e-6:
            lost.append((b.osm_id, "lower than its height"))
    assert lost == [], f"{len(lost)} of {len(placed)} buildings shrink or vanish: {lost[:5]}"


def thin_and_odd_features() -> list[dict]:
    """Footprints the cell-centre rule loses or shrinks: a 0.3 m wall on a diagonal, a
    sliver of a triangle, a small rotated kiosk, a tower narrower than a cell, a ring."""
    def ring(*points):
        return [geo(x, y) for x, y in (*points, points[0])]

    wall = ring((1.1, 1.3), (21.3, 15.1), (21.1, 15.4), (0.9, 1.6))
    sliver = ring((3.2, 20.1), (24.7, 20.4), (3.3, 20.9))
    kiosk = ring((27.0, 4.1), (28.4, 5.2), (27.5, 6.4), (26.1, 5.3))
    mast = ring((14.6, 8.55), (14.9, 8.55), (14.9, 8.85), (14.6, 8.85))
    courtyard = [rect(5.3, 8.2, 11.7, 14.6), list(reversed(rect(7.1, 9.9, 9.8, 12.9)))]
    return [
        feature({"building": "wall", "height": "4"}, "Polygon", [wall]),
        feature({"building": "roof", "height": "3"}, "Polygon", [sliver]),
        feature({"building": "kiosk", "height": "2.5"}, "Polygon", [kiosk]),
        feature({"man_made": "mast", "building": "yes", "height": "25"}, "Polygon", [mast]),
        feature({"building": "apartments", "height": "18"}, "Polygon", courtyard),
    ]


@pytest.mark.parametrize("resolution_m", [0.5, 1.0, 2.0, 5.0])
def test_footprints_are_covered_by_their_cells_at_every_resolution(resolution_m):
    data = {"type": "FeatureCollection", "features": thin_and_odd_features()}
    m, report = geojson_import.geojson_to_map(data, resolution_m=resolution_m, margin_m=3.0)
    assert_every_footprint_covered(m, data, 5)
    # The 0.3 x 0.3 m mast stands in at least one cell, at its full height, at any resolution.
    assert m.heights.max() == 25.0
    assert report.cells == np.count_nonzero(m.heights) > report.cells_by_centre


def test_thin_structures_vanish_under_the_old_cell_centre_rule():
    """What the conservative rule buys: at 2 m, the centre rule keeps under half of the
    wall's and none of the mast's area; touched cells keep all of both."""
    import rasterio.features

    data = {"type": "FeatureCollection", "features": thin_and_odd_features()}
    m, report = geojson_import.geojson_to_map(data, resolution_m=2.0, margin_m=3.0)
    (wall, _), _, _, (mast, _), _ = footprints_in_map(m, data)
    transform = rasterio.Affine(2.0, 0, 0, 0, -2.0, m.ny * 2.0)
    by_centre = np.flipud(rasterio.features.rasterize([(wall, 1), (mast, 1)], out_shape=(m.ny, m.nx),
                                                      transform=transform, all_touched=False)) > 0
    assert uncovered_m2(m, mast, by_centre) == pytest.approx(mast.area)
    assert uncovered_m2(m, wall, by_centre) > 0.5 * wall.area
    assert uncovered_m2(m, mast, m.heights > 0) == pytest.approx(0.0, abs=1e-9)
    assert uncovered_m2(m, wall, m.heights > 0) == pytest.approx(0.0, abs=1e-9)
    assert "obstacle cells" in report.summary()


# ---- relations


def member(role: str, rel: int, reltags: dict, kind: str, coordinates, *, nested=False,
           tags=None) -> dict:
    """A relation member way as osmtogeojson writes one it did not assemble: its own tags
    (none) and the relation's under "@relations" (flat) or "relations" (nested)."""
    membership = [{"role": role, "rel": rel, "reltags": reltags}]
    props = ({"type": "way", "id": 9000 + rel, "tags": tags or {}, "relations": membership}
             if nested else {"@id": f"way/{9000 + rel}", **(tags or {}), "@relations": membership})
    return feature(props, kind, coordinates)


def relation_features() -> list[dict]:
    """Three building relations as Overpass exports give them: member ways only."""
    block = {"type": "multipolygon", "building": "apartments", "height": "21"}
    hall = {"type": "multipolygon", "building": "retail", "building:levels": "2"}
    kept = {"type": "building", "building": "office", "height": "14"}
    outer = rect(2, 2, 12, 10, IN)
    return [
        # A courtyard block: its outer ring in two ways (one reversed), an inner ring.
        member("outer", 1, block, "LineString", outer[:3]),
        member("outer", 1, block, "LineString", list(reversed(outer[2:]))),
        member("inner", 1, block, "LineString", list(reversed(rect(5, 4, 9, 8, -IN)))),
        # A hall whose south-east corner way is missing from the export: the ring stays
        # open and is closed with a straight edge; tags nested, osmtogeojson style.
        member("outer", 2, hall, "LineString", [geo(14.25, 6.75), geo(14.25, 2.25), geo(18.75, 2.25)],
               nested=True),
        member("outer", 2, hall, "LineString", [geo(19.75, 3.25), geo(19.75, 9.75), geo(14.25, 9.75),
                                               geo(14.25, 6.75)], nested=True),
        # A type=building relation: its outline, a closed way (a Polygon, as the member
        # carries an area tag of its own).
        member("outline", 3, kept, "Polygon", [rect(22, 2, 28, 8, IN)], tags={"roof:shape": "flat"}),
        # A relation the export did assemble, and one of its member ways: built once.
        feature({"@id": "relation/4", "type": "multipolygon", "building": "yes", "height": "6"},
                "Polygon", [rect(2, 13, 6, 17, IN)]),
        member("outer", 4, {"type": "multipolygon", "building": "yes", "height": "6"},
               "LineString", rect(2, 13, 6, 17, IN)),
        # Not a building relation's members: skipped as before.
        member("outer", 5, {"type": "multipolygon", "landuse": "grass"}, "LineString",
               rect(10, 13, 14, 17, IN)),
    ]


def test_building_relations_are_assembled_from_member_ways():
    data = {"type": "FeatureCollection", "features": relation_features()}
    lon1, lat1 = geo(W, D)
    m, report = geojson_import.geojson_to_map(data, bbox=(LAT0, LON0, lat1, lon1))
    expected = np.zeros((D, W), np.float32)
    expected[2:10, 2:12] = 21.0  # the block ...
    expected[4:8, 5:9] = 0.0  # ... round its courtyard
    expected[2:10, 14:20] = 2 * 3.2  # the hall (its straight edge still touches cell (19, 2))
    expected[2:8, 22:28] = 14.0  # the type=building outline
    expected[13:17, 2:6] = 6.0  # the relation that came assembled
    wrong = np.argwhere(m.heights != expected)
    assert wrong.size == 0, f"cells (iy, ix) differ: {wrong[:10].tolist()}"
    assert (report.used, report.relations, report.open_rings) == (4, 3, 1)
    assert report.skipped == {"LineString geometry": 1}  # the grass, not a building
    assert "3 relations assembled from member ways" in report.summary()
    assert "1 open relation rings closed" in report.summary()
    assert_every_footprint_covered(m, data, 4)


def relations_as_member_ways(data: dict) -> tuple[dict, int]:
    """The export with every relation feature replaced by its rings as member ways, each
    ring in two ways, the relation's tags under "@relations": what Overpass turbo writes
    for the relations it does not assemble itself."""
    features, relations = [], 0
    for f in data["features"]:
        props = f["properties"]
        if not props.get("@id", "").startswith("relation/"):
            features.append(f)
            continue
        relations += 1
        rel = int(props["@id"].split("/")[1])
        reltags = {k: v for k, v in props.items() if not k.startswith("@")}
        polygons = shapely.geometry.shape(f["geometry"])
        for polygon in getattr(polygons, "geoms", [polygons]):
            for role, ring in [("outer", polygon.exterior)] + [("inner", r) for r in polygon.interiors]:
                coords = [list(c) for c in ring.coords]
                half = len(coords) // 2
                for piece in (coords[:half + 1], coords[half:]):
                    features.append(member(role, rel, reltags, "LineString", piece))
    return {**data, "features": features}, relations


def test_real_relations_given_as_member_ways_make_the_same_map():
    """The Malmö extract's 15 building relations, re-written as member ways (two per
    ring): assembled, they block exactly the cells the assembled originals block."""
    data = osm_buildings.read_geojson(DATA / "malmo_mollan_buildings.geojson")
    as_members, relations = relations_as_member_ways(data)
    assert relations == 15
    m, report = geojson_import.geojson_to_map(data, resolution_m=2.0)
    m2, report2 = geojson_import.geojson_to_map(as_members, resolution_m=2.0)
    assert report2.relations == 15 and report.relations == 0
    assert report2.used == report.used == 1014 and report2.skipped == report.skipped == {}
    assert m2.origin == m.origin
    assert np.array_equal(m2.heights, m.heights) and np.array_equal(m2.guessed, m.guessed)


# ---- guessed heights


def test_guessed_heights_come_from_the_same_file():
    b = osm_heights.Building
    known = ([b(None, h, False, "height", "apartments", "") for h in (14, 16, 17, 30)]
             + [b(None, h, False, "levels", "yes", "") for h in (3.2, 3.2, 6.4)]
             + [b(None, 40.0, False, "height", "church", "")])
    unknown = [b(None, np.nan, False, "guessed", kind, "") for kind in
               ("apartments", "apartments", "yes", "church", "house")]
    done, guesses = osm_heights.guess_heights(known + unknown)
    heights = [x.height_m for x in done[len(known):]]
    everything = np.median([14, 16, 17, 30, 3.2, 3.2, 6.4, 40])
    # apartments: their own median; yes names no type and a single church is too few:
    # the median of all eight; house: none known, the median of all.
    assert heights == [16.5, 16.5, everything, everything, everything]
    assert [(g.kind, g.buildings, g.basis, g.samples) for g in guesses] == [
        ("apartments", 2, "type", 4), ("yes", 1, "all", 8), ("church", 1, "all", 8),
        ("house", 1, "all", 8)]
    # Too little to learn from: the documented fallback; or the caller's fixed height.
    done, guesses = osm_heights.guess_heights(known[:2] + unknown[:1])
    assert done[-1].height_m == osm_heights.FALLBACK_HEIGHT_M == 20.0
    assert guesses[0].basis == "fallback"
    done, guesses = osm_heights.guess_heights(known + unknown, default_height_m=9.0)
    assert {x.height_m for x in done[len(known):]} == {9.0} and guesses[0].basis == "given"


def test_malmo_extract_guesses_from_its_tagged_blocks_and_marks_the_cells(tmp_path, capsys):
    """The extract the issue speaks of: 759 of 1014 buildings without a height tag.
    Apartment blocks no longer get a flat 9 m but the median of the 187 tagged ones."""
    path = DATA / "malmo_mollan_buildings.geojson"
    out = tmp_path / "malmo.npz"
    assert map_main(["from-geojson", str(path), "--resolution", "2", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "used 1014 buildings (64 height tag, 191 levels, 759 guessed height" in printed
    assert "759 buildings got a guessed height: apartments 368 at 16 m (median of 187 tagged)" in printed
    assert "367 others at 12.8 m (median of all 255 tagged: yes 228" in printed
    m = maps.load(out)
    guesses = {16.0, 12.8, 6.4, 9.6, 3.5}  # apartments, the pooled rest, retail, office, shed
    assert {round(float(v), 1) for v in np.unique(m.heights[m.guessed])} <= guesses
    assert 0.5 < m.guessed.sum() / np.count_nonzero(m.heights) < 0.9  # most of the city is guessed
    assert not (m.heights[~m.guessed & (m.heights > 0)] == 0).any()


@pytest.mark.parametrize(("name", "resolution_m", "buildings", "relations_present"), [
    ("urfu_buildings.geojson", 1.0, 41, 2),
    ("malmo_mollan_buildings.geojson", 2.0, 1014, 15),
    ("malmo_mollan_buildings.geojson", 5.0, 1014, 15),
    ("hanoi_buildings.geojson", 1.0, 970, 9),
    ("hanoi_buildings.geojson", 3.0, 970, 9),
])
def test_every_building_of_the_real_extracts_is_in_the_map_at_its_footprint_or_larger(
        name, resolution_m, buildings, relations_present):
    data = osm_buildings.read_geojson(DATA / name)
    ids = [f["properties"].get("@id", f.get("id", "")) for f in data["features"]]
    assert sum(str(i).startswith("relation/") for i in ids) == relations_present
    m, report = geojson_import.geojson_to_map(data, name=name, resolution_m=resolution_m)
    assert report.used == buildings
    assert_every_footprint_covered(m, data, buildings)
    if name == "hanoi_buildings.geojson":  # mostly untagged heights, and no building lost
        assert report.guessed > 0.9 * buildings
        assert report.skipped == {"LineString geometry": 322, "Point geometry": 37,
                                  "not a building": 97}


# ---- the guessed layer in the map file, and what a route passes over


def test_guessed_layer_round_trips_and_old_maps_load_without_it(tmp_path):
    h = np.zeros((4, 5), np.float32)
    h[1:3, 1:3] = 12.0
    m = maps.ObstacleMap(h, 1.0, guessed=h > 0)
    assert m.guessed.dtype == bool and not m.guessed.flags.writeable
    maps.save(m, tmp_path / "g.npz")
    assert np.array_equal(maps.load(tmp_path / "g.npz").guessed, h > 0)
    maps.save(maps.ObstacleMap(h, 1.0), tmp_path / "old.npz")  # nothing guessed: no key
    with np.load(tmp_path / "old.npz") as npz:
        assert "guessed" not in npz.files
    old = maps.load(tmp_path / "old.npz")
    assert old.guessed.shape == (4, 5) and not old.guessed.any()
    assert maps.load(DATA.parent.parent / "missions" / "city.npz").guessed.any() == False  # noqa: E712


@pytest.mark.parametrize(("value", "fragment"), [
    (np.zeros((3, 3), bool), "key 'guessed' has shape (3, 3) but 'heights' has (4, 5)"),
    (np.zeros((4, 5), np.float32), "key 'guessed' has dtype float32; expected booleans"),
    (np.full((4, 5), 2, np.int8), "key 'guessed' holds values other than 0 and 1"),
])
def test_malformed_guessed_layer_is_refused_in_one_sentence(tmp_path, value, fragment):
    path = tmp_path / "bad.npz"
    np.savez(path, heights=np.zeros((4, 5), np.float32), resolution=1.0, guessed=value)
    with pytest.raises(MapError) as error:
        maps.load(path)
    assert fragment in str(error.value) and str(path) in str(error.value)
    assert "\n" not in str(error.value)


def test_guessed_under_counts_buildings_and_the_lowest_clearance():
    h = np.zeros((6, 8), np.float32)
    h[1:3, 1:3] = 10.0  # guessed block A (four cells)
    h[1:3, 5:7] = 20.0  # known tower
    h[4, 3:5] = 8.0  # guessed terrace B: two touching houses, one group
    guessed = h > 0
    guessed[1:3, 5:7] = False
    m = maps.ObstacleMap(h, 2.0, guessed=guessed)
    # West to east along y = 4 m (row 2) at 25 m: over A (two cells) and the known tower.
    assert maps.guessed_under(m, [(0.5, 4.5, 25.0), (15.5, 4.5, 25.0)]) == (1, 15.0)
    # Descending from 30 m to 10 m diagonally across A and on over B: the lowest point over
    # a guessed roof is where the path leaves the last guessed cell it crosses.
    path = np.array([(0.1, 0.1, 30.0), (10.0, 10.0, 10.0)])
    crossed = maps.guessed_under(m, path)
    t_leave = (10.0 - 0.1) / 9.9  # leaves row 4 (y < 10) at the end: B's cell (4, 4)
    assert crossed.buildings == 2
    assert crossed.lowest_clearance_m == pytest.approx(30.0 - 20.0 * t_leave - 8.0)
    # A point, a path over nothing guessed, a path off the map.
    assert maps.guessed_under(m, [(3.0, 3.0, 12.5)]) == (1, 2.5)
    assert maps.guessed_under(m, [(0.5, 10.5, 20.0), (15.5, 10.5, 20.0)]) == (0, None)
    assert maps.guessed_under(m, [(-50.0, -50.0, 5.0), (-10.0, -50.0, 5.0)]) == (0, None)
    with pytest.raises(PlanInputError):
        maps.guessed_under(m, [(1.0, 2.0)])
    with pytest.raises(PlanInputError):
        maps.guessed_under(m, [])


def test_ecoflight_plan_says_what_it_passes_over_of_guessed_height(tmp_path, capsys):
    from ecoflight_companion.cli.plan import main as plan_main

    h = np.zeros((20, 40), np.float32)
    h[5:15, 15:25] = 10.0  # a guessed block between start and goal
    m = maps.ObstacleMap(h, 1.0, ceiling_agl=30.0, guessed=h > 0)
    path = tmp_path / "g.npz"
    maps.save(m, path)
    args = ["--map", str(path), "--start", "2,10,14", "--goal", "37,10,14"]
    assert plan_main(args) == 0
    printed = capsys.readouterr().out.splitlines()
    over = [line for line in printed if line.startswith("passes over")]
    assert len(over) == 1 and over[0].startswith("passes over 1 buildings of guessed height, lowest clearance ")
    clearance = float(over[0].split("lowest clearance ")[1].removesuffix(" m"))
    assert clearance > 0
    assert plan_main([*args, "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["guessed_buildings"] == 1
    assert obj["guessed_lowest_clearance_m"] == pytest.approx(clearance, abs=0.05)
    # A map without guessed heights says nothing of them.
    maps.save(maps.ObstacleMap(h, 1.0, ceiling_agl=30.0), path)
    assert plan_main(args) == 0
    assert "guessed" not in capsys.readouterr().out
