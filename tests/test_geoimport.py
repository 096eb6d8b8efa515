"""Maps from real data: GeoJSON buildings and GeoTIFF elevation models (issue 10)."""

import json
import sys
from pathlib import Path

import numpy as np
import pymap3d
import pyproj
import pytest
import rasterio
import shapely.geometry

from ecoflight_companion import geoimport, maps
from ecoflight_companion.cli.map import main as map_main
from ecoflight_companion.errors import InputError, MapError

DATA = Path(__file__).parent / "data"
LAT0, LON0 = 56.84, 60.64  # datum of the hand-made city (Ekaterinburg)
W, D = 30, 24  # its extent, metres east and north


def geo(x_m: float, y_m: float, lat0: float = LAT0, lon0: float = LON0) -> list[float]:
    """[lon, lat] of local ENU metres, through pymap3d as maps.py does."""
    lat, lon, _ = pymap3d.enu2geodetic(x_m, y_m, 0.0, lat0, lon0, 0.0)
    return [float(lon), float(lat)]


def rect(x0, y0, x1, y1) -> list[list[float]]:
    """A closed ring (counter-clockwise) of the rectangle x0..x1, y0..y1 metres."""
    return [geo(x0, y0), geo(x1, y0), geo(x1, y1), geo(x0, y1), geo(x0, y0)]


def feature(tags: dict, kind: str, coordinates) -> dict:
    return {"type": "Feature", "properties": tags, "geometry": {"type": kind, "coordinates": coordinates}}


def city_features() -> list[dict]:
    """The hand-made city; edges on whole metres, so cell centres are 0.5 m from any edge."""
    l_shape = [geo(10, 2), geo(16, 2), geo(16, 4), geo(12, 4), geo(12, 8), geo(10, 8), geo(10, 2)]
    return [
        feature({"building": "yes", "height": "12"}, "Polygon", [rect(2, 2, 6, 5)]),
        feature({"building": "house", "height": "12.5m"}, "Polygon", [l_shape]),
        # A courtyard block (outer ring with a hole) and an annex, as one MultiPolygon.
        feature({"building": "apartments", "height": "20 m"}, "MultiPolygon",
                [[rect(19, 2, 27, 10), list(reversed(rect(22, 5, 24, 7)))], [rect(27, 2, 29, 4)]]),
        # A podium with a tower (OSM simple 3D buildings): the outline carries the
        # whole building's height, the parts say what stands where.
        feature({"building": "yes", "height": "30"}, "Polygon", [rect(2, 12, 10, 20)]),
        feature({"building:part": "yes", "height": "10"}, "Polygon", [rect(2, 12, 10, 20)]),
        feature({"building:part": "yes", "height": "30", "min_height": "10"}, "Polygon",
                [rect(4, 14, 7, 17)]),
        feature({"building": "yes", "building:levels": "4", "roof:levels": "1"}, "Polygon",
                [rect(13, 12, 17, 16)]),
        # osmtogeojson style: tags nested under properties.tags.
        feature({"id": "way/1", "tags": {"building": "yes", "height": "40 ft"}}, "Polygon",
                [rect(19, 12, 23, 16)]),
        feature({"building": "shed"}, "Polygon", [rect(25, 12, 28, 15)]),
        feature({"landuse": "grass"}, "Polygon", [rect(12, 18, 28, 22)]),
        feature({"building": "yes", "height": "9"}, "Point", geo(1, 1)),
        feature({"building": "no", "height": "50"}, "Polygon", [rect(0, 21, 3, 23)]),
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
    h[12:15, 25:28] = 9.0  # no height tags: the default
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
    value = geoimport.parse_height_m(text)
    assert value == (None if metres is None else pytest.approx(metres))


def test_height_prefers_the_tag_then_levels_then_the_default():
    h = geoimport.building_height_m
    assert h({"height": "20", "building:levels": "3"}) == (20.0, "height", False)
    assert h({"building:height": "14"}) == (14.0, "height", False)
    assert h({"building:levels": "3"}, level_height_m=3.0) == (9.0, "levels", False)
    assert h({"height": "about ten", "building:levels": "2"}, level_height_m=3.0) == (6.0, "levels", True)
    assert h({"height": "9000"}, default_height_m=7.0) == (7.0, "default", True)
    assert h({}, default_height_m=7.0) == (7.0, "default", False)


# --------------------------------------------------------------------------- GeoJSON


def test_hand_made_city_rasterises_cell_by_cell(tmp_path):
    data = geoimport.read_geojson(city(tmp_path))
    m, report = geoimport.geojson_to_map(data, bbox=bbox_of_city(), level_height_m=3.2,
                                         default_height_m=9.0)
    assert (m.ny, m.nx) == (D, W)
    expected = expected_heights()
    wrong = np.argwhere(m.heights != expected)
    assert wrong.size == 0, f"cells (iy, ix) differ: {wrong[:10].tolist()}"
    assert not m.ground.any()
    assert m.origin == (LAT0, LON0, 0.0)
    assert (report.used, report.from_height, report.from_levels, report.defaulted, report.parts) == (
        9, 7, 1, 1, 2)
    assert report.skipped == {"not a building": 2, "Point geometry": 1}
    assert "used 9 buildings" in report.summary() and "skipped 3" in report.summary()


def test_map_frame_round_trips_with_maps_geodesy(tmp_path):
    """Without a bbox the datum moves to the data's SW corner less the margin; maps.py agrees."""
    m, _ = geoimport.geojson_to_map(geoimport.read_geojson(city(tmp_path)), margin_m=5.0)
    # The buildings start at (2, 2) in the hand-made frame (the point at (1, 1) is
    # skipped), so that corner lands at (5, 5) and every cell moves by 3.
    x, y, _ = maps.geodetic_to_enu(m, geo(2, 2)[1], geo(2, 2)[0], 0.0)
    assert (x, y) == (pytest.approx(5.0, abs=1e-3), pytest.approx(5.0, abs=1e-3))
    assert (m.nx, m.ny) == (29 - 2 + 10, 20 - 2 + 10)
    shifted = np.zeros((m.ny, m.nx), np.float32)
    shifted[5:5 + 18, 5:5 + 27] = expected_heights()[2:20, 2:29]
    assert np.array_equal(m.heights, shifted)
    lat, lon, _ = maps.enu_to_geodetic(m, 5.0, 5.0, 0.0)
    assert (lon, lat) == (pytest.approx(geo(2, 2)[0], abs=1e-9), pytest.approx(geo(2, 2)[1], abs=1e-9))


def test_bbox_keeps_only_what_it_touches(tmp_path):
    lon1, lat1 = geo(9, 9)
    m, report = geoimport.geojson_to_map(geoimport.read_geojson(city(tmp_path)),
                                         bbox=(lat1, lon1, LAT0, LON0))  # corners in any order
    assert (m.ny, m.nx) == (9, 9)
    assert np.array_equal(m.heights, expected_heights()[:9, :9])
    assert report.used == 1  # the square; the L-shape starts at x = 10
    assert report.skipped["outside the bbox"] == 8


def test_refusals_of_geojson(tmp_path):
    def refused(content, **kwargs) -> str:
        path = tmp_path / "x.geojson"
        path.write_text(content if isinstance(content, str) else json.dumps(content))
        with pytest.raises(MapError) as error:
            geoimport.geojson_to_map(geoimport.read_geojson(path), name=str(path), **kwargs)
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
        geoimport.geojson_to_map({"type": "FeatureCollection", "features": city_features()})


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
    m, report = geoimport.geotiff_to_map(utm_dsm(tmp_path), resolution_m=1.0)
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
    m, report = geoimport.geotiff_to_map(dsm_path, dtm_path, resolution_m=2.0)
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
        geoimport.geotiff_to_map(bare)
    text = tmp_path / "notes.tif"
    text.write_text("not a raster")
    with pytest.raises(MapError, match="not a readable GeoTIFF"):
        geoimport.geotiff_to_map(text)
    with pytest.raises(MapError, match="no such DSM"):
        geoimport.geotiff_to_map(tmp_path / "missing.tif")
    empty = write_tif(tmp_path / "empty.tif", np.full((10, 10), -1.0, np.float32), "EPSG:32641",
                      from_origin(E0, N0 + 10, 1, 1), -1.0)
    with pytest.raises(MapError, match="no valid"):
        geoimport.geotiff_to_map(empty)
    with pytest.raises(MapError, match="cells, more than the limit"):
        geoimport.geotiff_to_map(utm_dsm(tmp_path), resolution_m=0.001)
    with pytest.raises(InputError, match="--resolution"):
        geoimport.geotiff_to_map(utm_dsm(tmp_path), resolution_m=-1.0)
    far = write_tif(tmp_path / "far.tif", np.zeros((10, 10), np.float32), "EPSG:32641",
                    from_origin(E0 + 5000, N0 + 10, 1, 1))
    with pytest.raises(MapError, match="DTM has no valid cells over the area of the DSM"):
        geoimport.geotiff_to_map(utm_dsm(tmp_path), far)
    world = write_tif(tmp_path / "world.tif", np.zeros((10, 20), np.float32), "EPSG:4326",
                      from_origin(-180, 90, 18, 18))
    with pytest.raises(MapError, match="too much of the Earth"):
        geoimport.geotiff_to_map(world, resolution_m=1000.0)


# --------------------------------------------------------------------------- CLI and real data


def test_cli_from_geojson_writes_the_map_and_reports(tmp_path, capsys):
    out = tmp_path / "city.npz"
    bbox = ",".join(str(v) for v in bbox_of_city())
    assert map_main(["from-geojson", str(city(tmp_path)), "--bbox", bbox, "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "used 9 buildings" in printed and "skipped 3" in printed
    assert np.array_equal(maps.load(out).heights, expected_heights())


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
    data = geoimport.read_geojson(path)
    m, report = geoimport.geojson_to_map(data, name=str(path), resolution_m=1.0)
    assert (report.used, report.from_height, report.from_levels, report.defaulted) == (41, 19, 16, 6)
    assert report.skipped == {}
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
    from ecoflight_companion import link, pipeline
    from ecoflight_companion.missionfiles import read_plan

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
    result = pipeline.run(pipeline.UploadRequest(map_path=out, goal_m=goal_m, url=mock.mavsdk_url,
                                                 out=tmp_path))
    assert result.verified and result.uploaded and result.flavour == "px4"
    assert abs(result.start_m[0] - home_x) <= 1.0 and abs(result.start_m[1] - home_y) <= 1.0
    assert result.plan.length_m >= np.hypot(goal_m[0] - home_x, goal_m[1] - home_y)

    planned = read_plan(result.plan_path)
    stored = mock.mission_items()
    assert len(planned.items) == len(stored) == len(result.mission.items) > 3
    assert link.compare_missions(planned.items, stored, "px4") == []
    assert [(i.command, i.frame, i.x, i.y) for i in planned.items] == \
        [(i.command, i.frame, i.x, i.y) for i in stored]
    # The last waypoint is the goal, at its height above home (relative altitude).
    last = [i for i in stored if i.command == 16][-1]
    lat, lon, _ = maps.enu_to_geodetic(m, *goal_m)
    assert abs(last.x / 1e7 - lat) < 1e-6 and abs(last.y / 1e7 - lon) < 1e-6
    assert last.z == pytest.approx(goal_m[2] - maps.ground_at(m, home_x, home_y), abs=0.01)
