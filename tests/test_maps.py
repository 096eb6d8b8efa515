"""The map layer: files and their refusals, the blocked-voxel rule, frames, random cities."""

import io
import importlib.util
import math
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ecoflight_companion import maps
from ecoflight_companion.errors import MapError, PlanInputError

ROOT = Path(__file__).resolve().parents[1]
CITY = ROOT / "missions" / "city.npz"


def write_npz(path: Path, **arrays) -> Path:
    np.savez(path, **arrays)
    return path


def good_arrays(**changes) -> dict:
    arrays = {"heights": np.zeros((4, 5), np.float32), "resolution": np.float64(1.0)}
    arrays.update(changes)
    return {k: v for k, v in arrays.items() if v is not None}


def refusal(tmp_path: Path, **changes) -> str:
    path = write_npz(tmp_path / "bad.npz", **good_arrays(**changes))
    with pytest.raises(MapError) as caught:
        maps.load(path)
    message = str(caught.value)
    assert str(path) in message
    return message


# --------------------------------------------------------------------------- the dataclass


def test_defaults_and_sizes():
    m = maps.ObstacleMap(np.full((3, 4), 2, np.int64), 2.0)
    assert (m.nx, m.ny, m.nz) == (4, 3, 60)
    assert m.extent_m == (8.0, 6.0, 120.0)
    assert m.heights.dtype == np.float32 and m.ground.dtype == np.float32
    assert not m.ground.any()
    assert m.vertical_resolution == 2.0 and m.ceiling_agl == 120.0 and m.origin is None


def test_grids_are_private_read_only_copies():
    heights = np.zeros((2, 2), np.float32)
    m = maps.ObstacleMap(heights, 1.0)
    heights[0, 0] = 50.0
    assert m.heights[0, 0] == 0.0
    with pytest.raises(ValueError):
        m.heights[0, 0] = 1.0


def test_nz_counts_layers_above_the_highest_ground():
    ground = np.array([[0.0, 7.0]], np.float32)
    m = maps.ObstacleMap(ground, 1.0, ground=ground, vertical_resolution=2.0, ceiling_agl=10.0)
    assert m.nz == math.ceil((7.0 + 10.0) / 2.0) == 9


# --------------------------------------------------------------------------- files


def test_save_load_is_exact(tmp_path):
    rng = np.random.default_rng(5)
    ground = rng.uniform(0, 3, (30, 40)).astype(np.float32)
    heights = ground + rng.uniform(0, 40, (30, 40)).astype(np.float32)
    m = maps.ObstacleMap(heights, 0.5, ground, 0.25, 60.0, (48.8566, 2.3522, 35.0))
    path = tmp_path / "city"  # no suffix: save writes exactly this name
    maps.save(m, path)
    back = maps.load(path)
    assert np.array_equal(back.heights, m.heights) and np.array_equal(back.ground, m.ground)
    assert (back.resolution, back.vertical_resolution, back.ceiling_agl, back.origin) == (
        0.5, 0.25, 60.0, (48.8566, 2.3522, 35.0))


def test_minimal_file_takes_the_defaults(tmp_path):
    m = maps.load(write_npz(tmp_path / "min.npz", **good_arrays()))
    assert (m.nx, m.ny, m.vertical_resolution, m.ceiling_agl, m.origin) == (5, 4, 1.0, 120.0, None)


def test_save_into_missing_directory_is_a_map_error(tmp_path):
    with pytest.raises(MapError, match="cannot write"):
        maps.save(maps.ObstacleMap(np.zeros((2, 2)), 1.0), tmp_path / "no" / "such.npz")


def test_refuses_missing_file(tmp_path):
    with pytest.raises(MapError, match="no such map file"):
        maps.load(tmp_path / "absent.npz")


def test_refuses_text_file(tmp_path):
    path = tmp_path / "city.npz"
    path.write_text("heights,resolution\n1,2\n")
    with pytest.raises(MapError, match=r"city\.npz: not an \.npz map"):
        maps.load(path)


def test_refuses_directory(tmp_path):
    with pytest.raises(MapError, match="not an .npz map"):
        maps.load(tmp_path)


def test_refuses_truncated_npz(tmp_path):
    whole = write_npz(tmp_path / "whole.npz", **good_arrays(heights=np.ones((50, 50), np.float32)))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    with pytest.raises(MapError, match="cut.npz: not an .npz map"):
        maps.load(cut)


def test_refuses_corrupted_member(tmp_path):
    path = tmp_path / "flip.npz"
    np.savez_compressed(path, **good_arrays(heights=np.arange(4000, dtype=np.float32).reshape(40, 100)))
    data = bytearray(path.read_bytes())
    middle = len(data) // 3
    data[middle : middle + 40] = bytes(40)  # inside the deflate stream of 'heights'
    path.write_bytes(bytes(data))
    with pytest.raises(MapError, match="flip.npz: the .npz archive is damaged"):
        maps.load(path)


def test_never_runs_a_pickle(tmp_path):
    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return (Path.touch, (marker,))

    path = tmp_path / "evil.npz"
    path.write_bytes(pickle.dumps({"heights": Exploit()}))
    with pytest.raises(MapError, match="not an .npz map"):
        maps.load(path)
    # The same payload inside an npz, as an object array.
    np.savez(tmp_path / "evil2.npz", heights=np.array([Exploit()], dtype=object), resolution=1.0)
    with pytest.raises(MapError, match="key 'heights' holds Python objects"):
        maps.load(tmp_path / "evil2.npz")
    assert not marker.exists()


@pytest.mark.parametrize("key", ["heights", "resolution"])
def test_refuses_missing_key(tmp_path, key):
    assert f"key '{key}' is missing" in refusal(tmp_path, **{key: None})


@pytest.mark.parametrize(
    "changes, expected",
    [
        ({"heights": np.array([[0.0, np.nan]], np.float32)}, "key 'heights' is nan at cell (ix=1, iy=0)"),
        ({"ground": np.array([[0, 0, np.inf, 0, 0]] * 4, np.float32)}, "key 'ground' is inf at cell (ix=2, iy=0)"),
        ({"resolution": np.float64(0.0)}, "key 'resolution' is 0.0; expected a finite number > 0"),
        ({"resolution": np.float64(-1.0)}, "key 'resolution' is -1.0"),
        ({"resolution": np.float64(np.nan)}, "key 'resolution' is nan"),
        ({"resolution": np.array(["one"])}, "key 'resolution' is ['one']"),
        ({"resolution": np.array([1.0, 2.0])}, "key 'resolution' is [1.0, 2.0]"),
        ({"vertical_resolution": np.float64(-0.5)}, "key 'vertical_resolution' is -0.5"),
        ({"ceiling_agl": np.float64(0.0)}, "key 'ceiling_agl' is 0.0"),
        ({"heights": np.zeros(5, np.float32)}, "key 'heights' has shape (5,); expected a non-empty 2-D"),
        ({"heights": np.zeros((0, 5), np.float32)}, "key 'heights' has shape (0, 5)"),
        ({"heights": np.array([["a", "b"]])}, "key 'heights' has dtype <U1; expected numbers"),
        ({"ground": np.zeros((5, 4), np.float32)}, "key 'ground' has shape (5, 4) but 'heights' has (4, 5)"),
        ({"ground": np.ones((4, 5), np.float32)}, "key 'heights' is 0 at cell (ix=0, iy=0), below the ground there (1)"),
        ({"origin": np.array([41.0, -87.0])}, "key 'origin' is [41.0, -87.0]; expected three finite numbers"),
        ({"origin": np.array([41.0, -87.0, np.nan])}, "key 'origin' is [41.0, -87.0, nan]"),
        ({"origin": np.array([91.0, -87.0, 0.0])}, "key 'origin' has latitude 91; expected -90 to 90"),
        ({"origin": np.array([41.0, -181.0, 0.0])}, "key 'origin' has longitude -181; expected -180 to 180"),
    ],
)
def test_refuses_malformed_keys(tmp_path, changes, expected):
    assert expected in refusal(tmp_path, **changes)


def test_refuses_absurd_shape_from_the_header_alone(tmp_path):
    # A 100k x 100k float32 grid would be 40 GB: only its .npy header is written,
    # so reading any data would fail differently from the size check.
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f4", "fortran_order": False, "shape": (100_000, 100_000)})
    resolution = io.BytesIO()
    np.save(resolution, np.float64(1.0))
    path = tmp_path / "huge.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("heights.npy", header.getvalue())
        archive.writestr("resolution.npy", resolution.getvalue())
    with pytest.raises(MapError, match=r"huge.npz: key 'heights' has shape \(100000, 100000\).*1\.2e\+12 voxels"):
        maps.load(path)


def test_refuses_absurd_layers(tmp_path):
    message = refusal(tmp_path, vertical_resolution=np.float64(1e-6))
    assert "key 'heights' has shape (4, 5)" in message and "more than the limit" in message
    high_ground = np.full((4, 5), 1e9, np.float32)
    message = refusal(tmp_path, heights=high_ground, ground=high_ground)
    assert "5 x 4 x 1000000120 = 2e+10 voxels, more than the limit" in message


def test_constructor_names_its_source():
    with pytest.raises(MapError, match="^mine: key 'resolution' is -2; expected a finite number > 0.$"):
        maps.ObstacleMap(np.zeros((2, 2)), -2, source="mine")


# --------------------------------------------------------------------------- the blocked-voxel rule


def tower_map(**kwargs) -> maps.ObstacleMap:
    heights = np.zeros((7, 7), np.float32)
    heights[3, 3] = 10.0
    return maps.ObstacleMap(heights, 1.0, ceiling_agl=30.0, **kwargs)


def test_tower_without_margin():
    occ = maps.occupancy(tower_map(), clearance_m=2.0, margin_m=0.0)
    assert occ.min_free_iz.dtype == np.int32 and occ.max_free_iz.dtype == np.int32
    assert occ.min_free_iz[3, 3] == 12  # centre 12.5 >= 10 + 2; layer 11 (11.5) is not
    assert np.count_nonzero(occ.min_free_iz == 12) == 1
    assert (np.delete(occ.min_free_iz.ravel(), 3 * 7 + 3) == 2).all()
    assert (occ.max_free_iz == 29).all()  # centre 29.5 <= 30
    assert occ.is_free(3, 3, 12) and not occ.is_free(3, 3, 11)
    assert occ.is_free(0, 0, 2) and not occ.is_free(0, 0, 1)


@pytest.mark.parametrize(
    "margin_m, footprint",
    [
        (0.5, ["...", ".#.", "..."]),  # neighbours' squares are exactly 0.5 away: not within
        (1.0, ["###", "###", "###"]),  # the diagonal square's corner is 0.71 away
        (1.6, [".###.", "#####", "#####", "#####", ".###."]),
    ],
)
def test_margin_dilates_by_a_disc(margin_m, footprint):
    occ = maps.occupancy(tower_map(), clearance_m=0.0, margin_m=margin_m)
    reach = len(footprint) // 2
    window = occ.min_free_iz[3 - reach : 4 + reach, 3 - reach : 4 + reach]
    assert ["".join("#" if v == 10 else "." for v in row) for row in window] == footprint
    assert np.count_nonzero(occ.min_free_iz == 10) == "".join(footprint).count("#")


def test_building_above_the_ceiling_blocks_its_column():
    heights = np.array([[0.0, 150.0]], np.float32)
    occ = maps.occupancy(maps.ObstacleMap(heights, 1.0), clearance_m=1.0, margin_m=0.0)
    assert occ.max_free_iz[0, 1] < occ.min_free_iz[0, 1]
    assert not occ.is_free(np.ones(occ.nz, int), 0, np.arange(occ.nz)).any()
    assert occ.is_free(0, 0, np.arange(occ.nz)).sum() == 119  # layers 1..119


def test_ceiling_follows_the_ground():
    ground = np.array([[0.0, 5.0]], np.float32)
    m = maps.ObstacleMap(ground, 1.0, ground=ground, ceiling_agl=10.0)
    occ = maps.occupancy(m, clearance_m=0.0, margin_m=0.0)
    assert occ.nz == 15 and occ.max_free_iz.tolist() == [[9, 14]]
    assert occ.min_free_iz.tolist() == [[0, 5]]


def test_is_free_outside_the_grid_and_vectorised():
    occ = maps.occupancy(tower_map(), clearance_m=0.0, margin_m=0.0)
    assert occ.is_free(-1, 0, 5) is False and occ.is_free(7, 0, 5) is False
    assert occ.is_free(0, 0, 30) is False and occ.is_free(0, 0, -1) is False
    ix = np.array([[-1, 0, 3, 6, 7]])
    assert occ.is_free(ix, 3, np.array([[5], [20]])).tolist() == [
        [False, True, False, True, False], [False, True, True, True, False]]


def test_rule_matches_the_literal_inequality():
    """Brute force: every voxel against the rule as written, with awkward units."""
    rng = np.random.default_rng(11)
    res, vres, clearance_m, margin_m = 0.7, 0.3, 1.1, 1.3
    ground = rng.uniform(0, 2, (9, 11)).astype(np.float32)
    heights = ground + np.where(rng.random((9, 11)) < 0.15, rng.uniform(0, 6, (9, 11)), 0).astype(np.float32)
    m = maps.ObstacleMap(heights, res, ground, vres, ceiling_agl=12.0)
    occ = maps.occupancy(m, clearance_m=clearance_m, margin_m=margin_m)
    iz, iy, ix = np.meshgrid(np.arange(m.nz), np.arange(m.ny), np.arange(m.nx), indexing="ij")
    x, y, z = maps.cell_to_enu(m, ix, iy, iz)
    dilated = np.zeros_like(heights)
    for cy in range(m.ny):
        for cx in range(m.nx):
            near = [heights[oy, ox] for oy in range(m.ny) for ox in range(m.nx)
                    if (ox, oy) == (cx, cy) or math.hypot(
                        max(abs(ox - cx) - 0.5, 0) * res, max(abs(oy - cy) - 0.5, 0) * res) < margin_m]
            dilated[cy, cx] = max(near)
    expected = (z >= dilated[iy, ix] + clearance_m) & (z <= ground[iy, ix] + 12.0)
    assert 0.2 < expected.mean() < 0.9  # the case is not trivial
    assert len(np.unique(occ.min_free_iz)) > 3 and len(np.unique(occ.max_free_iz)) > 3
    assert np.array_equal(occ.is_free(ix, iy, iz), expected)


def test_occupancy_of_a_kilometre_city_is_column_wise():
    city = maps.random_city(1000, 1000, 120, 0.3, seed=2)
    occ = maps.occupancy(city, clearance_m=2.0, margin_m=2.0)
    assert occ.min_free_iz.nbytes + occ.max_free_iz.nbytes == 8_000_000
    assert (occ.nx, occ.ny, occ.nz) == (1000, 1000, 120)


def test_negative_clearance_or_margin_is_refused():
    with pytest.raises(MapError, match="clearance_m is -1"):
        maps.occupancy(tower_map(), clearance_m=-1)
    with pytest.raises(MapError, match="margin_m is nan"):
        maps.occupancy(tower_map(), margin_m=float("nan"))


# --------------------------------------------------------------------------- frames


def test_cells_and_metres():
    m = maps.ObstacleMap(np.zeros((10, 20)), 2.0, vertical_resolution=0.5)
    assert maps.cell_to_enu(m, 0, 0, 0) == (1.0, 1.0, 0.25)
    assert maps.enu_to_cell(m, 2.0, 1.999, 0.5) == (1, 0, 1)
    assert maps.enu_to_cell(m, -0.1, 0.0, 0.0) == (-1, 0, 0)
    ix, iy, iz = np.arange(20), np.arange(20) % 10, np.arange(20) * 3
    back = maps.enu_to_cell(m, *maps.cell_to_enu(m, ix, iy, iz))
    assert all(np.array_equal(a, b) for a, b in zip(back, (ix, iy, iz), strict=True))
    assert back[0].dtype == np.int64
    assert type(maps.cell_to_enu(m, 1, 2, 3)[0]) is float
    assert type(maps.enu_to_cell(m, 1.0, 2.0, 3.0)[0]) is int


def test_geodetic_round_trip_within_a_centimetre_over_5_km():
    m = maps.ObstacleMap(np.zeros((2, 2)), 1.0, origin=(41.8765, -87.6340, 181.0))
    rng = np.random.default_rng(3)
    x, y, z = rng.uniform(-5000, 5000, 500), rng.uniform(-5000, 5000, 500), rng.uniform(-10, 500, 500)
    lat, lon, alt = maps.enu_to_geodetic(m, x, y, z)
    back = maps.geodetic_to_enu(m, lat, lon, alt)
    assert max(np.max(np.abs(b - a)) for a, b in zip((x, y, z), back, strict=True)) < 0.01
    assert maps.enu_to_geodetic(m, 0.0, 0.0, 0.0) == pytest.approx((41.8765, -87.6340, 181.0))
    north_lat, north_lon, _ = maps.enu_to_geodetic(m, 0.0, 1000.0, 0.0)
    assert north_lat - 41.8765 == pytest.approx(1000 / 111_090, rel=2e-3)  # metres per degree at 42 N
    assert north_lon == pytest.approx(-87.6340, abs=1e-9)


def test_geodesy_needs_an_origin():
    with pytest.raises(MapError, match="no 'origin'"):
        maps.enu_to_geodetic(maps.ObstacleMap(np.zeros((2, 2)), 1.0), 0, 0, 0)


def test_ground_at():
    ground = np.array([[1.0, 2.0], [3.0, 4.0]], np.float32)
    m = maps.ObstacleMap(ground, 5.0, ground=ground)
    assert maps.ground_at(m, 7.0, 2.0) == 2.0
    assert maps.ground_at(m, np.array([0.0, 9.9]), np.array([9.9, 9.9])).tolist() == [3.0, 4.0]
    with pytest.raises(PlanInputError, match="outside the map, which spans x 0..10"):
        maps.ground_at(m, 10.0, 0.0)


# --------------------------------------------------------------------------- density and cities


def test_density_is_the_share_of_the_volume_below_the_ceiling():
    heights = np.array([[60.0, 0.0], [0.0, 0.0]], np.float32)
    assert maps.density(maps.ObstacleMap(heights, 1.0)) == 0.125
    tall = np.array([[300.0, 0.0], [0.0, 0.0]], np.float32)
    assert maps.density(maps.ObstacleMap(tall, 1.0)) == 0.25  # clipped at the ceiling
    on_hill = np.full((2, 2), 50.0, np.float32)
    assert maps.density(maps.ObstacleMap(on_hill, 1.0, ground=on_hill)) == 0.0


@pytest.mark.parametrize("target", [0.3, 0.5, 0.75])
def test_random_city_hits_the_density(target):
    city = maps.random_city(200, 150, 40, target, seed=7, resolution=2.0, vertical_resolution=1.5)
    assert abs(maps.density(city) - target) < 0.02
    assert city.ceiling_agl == 60.0 and city.nz == 40 and (city.nx, city.ny) == (200, 150)
    layers = city.heights / 1.5
    assert np.array_equal(layers, np.round(layers)) and layers.max() <= 40


def test_random_city_is_reproducible_by_seed():
    a, b = (maps.random_city(120, 80, 30, 0.5, seed=4) for _ in range(2))
    assert np.array_equal(a.heights, b.heights)
    assert not np.array_equal(a.heights, maps.random_city(120, 80, 30, 0.5, seed=5).heights)


def test_random_city_covers_the_edges():
    city = maps.random_city(200, 200, 30, 0.5, seed=1)
    assert city.heights[0].mean() > 0.5 * city.heights.mean()
    assert city.heights[:, -1].mean() > 0.5 * city.heights.mean()


def test_random_city_refuses_bad_arguments():
    with pytest.raises(MapError, match="density is 1.0; expected 0 to 0.95"):
        maps.random_city(10, 10, 10, 1.0)
    with pytest.raises(MapError, match="nx is 0"):
        maps.random_city(0, 10, 10, 0.3)
    with pytest.raises(MapError, match="more than"):
        maps.random_city(100_000, 100_000, 100, 0.3)
    with pytest.raises(MapError, match="footprint_cells"):
        maps.random_city(10, 10, 10, 0.3, footprint_cells=(5, 2))


# --------------------------------------------------------------------------- the sample city


def test_sample_city_is_the_documented_one():
    city = maps.load(CITY)
    assert (city.nx, city.ny, city.resolution) == (600, 600, 1.0)
    built = city.heights[city.heights > 0]
    assert built.min() >= 5.0 and 75.0 <= built.max() <= 80.0
    assert 0.3 < built.size / city.heights.size < 0.8  # streets between blocks
    lat, lon, _ = city.origin
    assert 41.8 < lat < 42.0 and -87.7 < lon < -87.6  # the Chicago Loop
    assert CITY.stat().st_size < 1_500_000
    assert city.heights.dtype == np.float32 and not city.ground.any()


def test_sample_city_is_reproducible_from_its_script():
    spec = importlib.util.spec_from_file_location("make_city", ROOT / "scripts" / "make_city.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    made = script.make_city(2026)
    assert np.array_equal(made.heights, maps.load(CITY).heights)
