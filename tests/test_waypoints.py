"""Exact voxel traversal, the distance rule, and waypoints that keep clearance and energy."""

from fractions import Fraction

import numpy as np

from ecoflight_companion import energy, maps
from ecoflight_companion.planning.lattice import MOVES
from ecoflight_companion.planning import make_problem
from ecoflight_companion.planning.astar import lattice_search
from ecoflight_companion.planning.clearance import keepout, segment_is_clear, supercover
from ecoflight_companion.planning.corners import corner_chord, is_collinear
from ecoflight_companion.planning.refine import refine_waypoints
from ecoflight_companion.planning.waypoints import flight_cells, simplify


def touches(a, b, voxel):
    """Whether the closed voxel box meets the segment between centres a and b (exact slabs)."""
    low, high = Fraction(0), Fraction(1)
    for i in range(3):
        d = int(b[i]) - int(a[i])
        lo_edge = Fraction(2 * int(voxel[i]) - 1, 2) - int(a[i])
        hi_edge = Fraction(2 * int(voxel[i]) + 1, 2) - int(a[i])
        if d == 0:
            if not lo_edge <= 0 <= hi_edge:
                return False
            continue
        t1, t2 = sorted((lo_edge / d, hi_edge / d))
        low, high = max(low, t1), min(high, t2)
    return low <= high


def test_supercover_is_exactly_the_voxels_the_segment_touches():
    rng = np.random.default_rng(0)
    for _ in range(250):
        a, b = rng.integers(-5, 6, 3), rng.integers(-5, 6, 3)
        walk = supercover(a, b)
        found = {tuple(v) for v in walk}
        assert len(found) == len(walk)  # each voxel once
        assert tuple(walk[0]) == tuple(a) and tuple(walk[-1]) == tuple(b)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        expected = {
            (x, y, z)
            for x in range(lo[0], hi[0] + 1)
            for y in range(lo[1], hi[1] + 1)
            for z in range(lo[2], hi[2] + 1)
            if touches(a, b, (x, y, z))
        }
        assert found == expected


def test_a_lattice_move_touches_exactly_the_box_it_spans():
    # the planner's move rule: all of {0, dx} x {0, dy} x {0, dz} must be free
    for move in MOVES.astype(int):
        box = {(x, y, z) for x in {0, move[0]} for y in {0, move[1]} for z in {0, move[2]}}
        assert {tuple(v) for v in supercover((0, 0, 0), move)} == box


def test_segment_is_clear_against_a_real_occupancy():
    heights = np.zeros((10, 20), np.float32)
    heights[4:6, 8:10] = 6.0  # a block; free above z = 6 + clearance 1
    city = maps.ObstacleMap(heights, 1.0, ceiling_agl=15.0)
    occ = maps.occupancy(city, clearance_m=1.0, margin_m=0.0)
    assert not segment_is_clear(occ, (1, 5, 3), (18, 5, 3))  # through the block
    assert segment_is_clear(occ, (1, 5, 8), (18, 5, 8))  # over it
    assert segment_is_clear(occ, (1, 3, 3), (18, 3, 3))  # beside it
    assert not segment_is_clear(occ, (7, 3, 3), (10, 6, 3))  # across its corner, diagonally
    assert not segment_is_clear(occ, (1, 5, 8), (18, 5, 15))  # ends above the ceiling
    assert not segment_is_clear(occ, (1, 5, 8), (25, 5, 8))  # leaves the grid


def test_the_voxel_rule_passing_blocks_at_once_judges_as_voxel_by_voxel():
    # Low blocks, some towers, room above: long segments pass many 8 x 8 blocks of columns at
    # once (`clearance.voxel_blocks`); each verdict must be that of every voxel it touches.
    rng = np.random.default_rng(4)
    heights = np.where(rng.random((90, 130)) < 0.3, rng.uniform(2.0, 9.0, (90, 130)), 0.0)
    heights[rng.integers(0, 90, 12), rng.integers(0, 130, 12)] = 30.0
    city = maps.ObstacleMap(heights.astype(np.float32), 1.0, ceiling_agl=24.0)
    occ = maps.occupancy(city, clearance_m=1.0, margin_m=0.0)
    verdicts = []
    for _ in range(3000):
        a = rng.integers((0, 0, 0), (occ.nx, occ.ny, occ.nz))
        b = rng.integers((0, 0, 0), (occ.nx, occ.ny, occ.nz))
        if rng.random() < 0.5:
            b[2] = a[2]  # level, as most legs are
        if rng.random() < 0.2:
            b[:2] = a[:2] + (b[0] - a[0]) * np.array([1, 1 if rng.random() < 0.5 else -1])
            if not (0 <= b[1] < occ.ny and 0 <= b[0] < occ.nx):
                continue  # exactly diagonal: crossings at columns' corners
        voxels = supercover(a, b)
        by_voxel = bool(occ.is_free(voxels[:, 0], voxels[:, 1], voxels[:, 2]).all())
        assert segment_is_clear(occ, a, b) == by_voxel, (a, b)
        verdicts.append((by_voxel, max(abs(b[0] - a[0]), abs(b[1] - a[1]))))
    assert sum(clear and reach >= 32 for clear, reach in verdicts) > 200
    assert sum(not clear and reach >= 32 for clear, reach in verdicts) > 200
    # A diagonal crosses its columns' corners where it leaves a block: it touches the
    # column beside the corner, which lies past the part the blocks passed.
    for corner in (7, 15, 23):
        heights = np.zeros((48, 48), np.float32)
        heights[corner + 1, corner] = 20.0
        occ = maps.occupancy(maps.ObstacleMap(heights, 1.0, ceiling_agl=24.0), 1.0, 0.0)
        assert not segment_is_clear(occ, (0, 0, 4), (40, 40, 4))
        assert segment_is_clear(occ, (0, 1, 4), (39, 40, 4)) == bool(
            occ.is_free(*supercover((0, 1, 4), (39, 40, 4)).T).all())


def test_simplify_keeps_clearance_and_never_raises_energy():
    city = maps.ObstacleMap(maps.random_city(60, 60, 20, 0.35, seed=3).heights, 1.0,
                            ceiling_agl=28.0)
    for name, wind in (("rotorcraft", (3.0, -1.0)), ("paper", None)):
        model = energy.energy_model(name)
        problem = make_problem(city, (1.5, 1.5, 24.5), (58.5, 57.5, 24.5), model, wind=wind)
        for speed in (3.0, 10.0):
            cells = lattice_search(problem.occ, problem.start_cell, problem.goal_cell,
                                   problem.energy_table(speed)).cells

            def energy_j(points, model=model, speed=speed, wind=wind):
                return model.path_energy_j(points, speed, wind)

            pinned = (len(cells) // 3,)
            keep = simplify(cells, problem.occ, energy_j, problem.to_metres, pinned=pinned)
            assert keep[0] == 0 and keep[-1] == len(cells) - 1
            assert np.all(np.diff(keep) > 0) and pinned[0] in keep
            assert len(keep) < len(cells)
            for a, b in zip(cells[keep[:-1]], cells[keep[1:]], strict=False):
                assert segment_is_clear(problem.occ, a, b)
            before = energy_j(problem.to_metres(cells))
            after = energy_j(problem.to_metres(cells[keep]))
            assert after <= before


def test_a_straight_lattice_path_becomes_two_waypoints():
    city = maps.ObstacleMap(np.zeros((8, 30), np.float32), 1.0, ceiling_agl=10.0)
    occ = maps.occupancy(city)
    cells = np.array([(x, 3, 4) for x in range(1, 29)])
    model = energy.energy_model("paper")

    def to_metres(c):
        return np.column_stack(maps.cell_to_enu(city, *np.asarray(c).T))

    keep = simplify(cells, occ, lambda p: model.path_energy_j(p, 5.0), to_metres)
    assert keep.tolist() == [0, len(cells) - 1]


# ----------------------------------------------------------------- the distance rule (issue 15)


def test_keepout_is_exact_at_the_margin_and_the_clearance():
    heights = np.zeros((10, 10), np.float32)
    heights[4, 4] = 10.0  # the column [4, 5] x [4, 5], 10 m tall
    city = maps.ObstacleMap(heights, 1.0, ceiling_agl=30.0)
    rule = keepout(city, clearance_m=2.0, margin_m=1.0)
    assert rule.segment_is_clear((0, 6.0, 5), (9, 6.0, 5))  # exactly 1 m beside it
    assert not rule.segment_is_clear((0, 5.99, 5), (9, 5.99, 5))  # 0.99 m
    assert rule.segment_is_clear((0, 4.5, 12.0), (9, 4.5, 12.0))  # exactly 2 m above
    assert not rule.segment_is_clear((0, 4.5, 11.99), (9, 4.5, 11.99))
    # diagonal past the corner (5, 5): 1/sqrt(2) from the line x + y = 11
    assert not rule.segment_is_clear((7, 4, 5), (4, 7, 5))
    assert rule.segment_is_clear((7.5, 4, 5), (4, 7.5, 5))  # 1.06 m
    # climbing past it: low while near, high enough by the time it is over it
    assert not rule.segment_is_clear((2.0, 4.5, 8.0), (7.0, 4.5, 14.0))
    assert rule.segment_is_clear((3.0, 4.5, 12.0), (7.0, 4.5, 16.0))
    # no margin: only the column itself (its interior, up to top + clearance) counts
    bare = keepout(city, clearance_m=2.0, margin_m=0.0)
    assert bare.segment_is_clear((0, 5.0, 5), (9, 5.0, 5))  # along its face
    assert not bare.segment_is_clear((0, 4.9, 5), (9, 4.9, 5))
    assert keepout(city, 0.0, 0.0).segment_is_clear((0, 4.5, 10.0), (9, 4.5, 10.0))  # on the roof


def test_keepout_refuses_bad_figures():
    city = maps.ObstacleMap(np.zeros((4, 4), np.float32), 1.0)
    for clearance, margin in ((-1.0, 1.0), (1.0, float("nan"))):
        try:
            keepout(city, clearance, margin)
        except ValueError as error:
            assert "expected a finite number >= 0" in str(error)
        else:
            raise AssertionError("accepted a bad figure")


# ----------------------------------------------------------------- waypoints that fly (issue 14)

# The EcoFlight lattice path across missions/city.npz from (4.5, 4.5, 2.5) to
# (125.5, 331.5, 25) at 8 m/s with the arducopter-sitl profile (the A* of commit
# ecd3075), as run-length lattice moves (letter k = lattice.MOVES[k]). Its greedy string
# pulling kept 14 waypoints, six of them lattice neighbours 1.41 m apart on one straight
# diagonal: each shortcut over them was refused because the flight "cost" 2-6e-16 more,
# float rounding of the same sum (at 10 m/s the rounding went the other way: 7 waypoints).
CITY_PATH = "z3pzizizizip26ziziziz4p22y36p140y7z2y19p3y50"
CITY_PATH_START = (4, 4, 2)


def decode_path(code, start):
    import re
    letters = "abcdefghijklmnopqrstuvwxyz"
    cells = [np.array(start)]
    for letter, count in re.findall(r"([a-z])(\d*)", code):
        for _ in range(int(count or 1)):
            cells.append(cells[-1] + MOVES[letters.index(letter)].astype(int))
    return np.array(cells)


def test_string_pulling_is_not_undone_by_float_rounding():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    city = maps.load(root / "missions" / "city.npz")
    model = energy.energy_model("rotorcraft", energy.load_profile(
        root / "ecoflight_companion" / "profiles" / "arducopter-sitl.toml"))
    cells = decode_path(CITY_PATH, CITY_PATH_START)
    problem = make_problem(city, (4.5, 4.5, 2.5), (125.5, 331.5, 25.0), model)
    assert np.array_equal(cells[-1], problem.goal_cell)
    counts = []
    for speed in (4.0, 6.0, 8.0, 10.0, 12.0):
        def energy_j(points, speed=speed):
            return model.path_energy_j(points, speed)

        keep = simplify(cells, problem.occ, energy_j, problem.to_metres)
        legs = np.linalg.norm(np.diff(problem.to_metres(cells[keep]), axis=0), axis=1)
        assert legs.min() > 2.0, (speed, legs.round(2))
        counts.append(len(keep))
        made = flight_cells(cells, problem.occ, problem.keepout, energy_j, problem.to_metres)
        counts.append(len(made.cells))
        assert made.unresolved == {"segments": 0, "chords": 0, "close": 0, "collinear": 0}
    assert max(counts) <= 8 and max(counts) - min(counts) <= 2, counts


def _random_problem(seed=3, res=1.0, clearance=2.0, margin=1.0):
    city = maps.random_city(int(80 / res), int(70 / res), 30, 0.3, resolution=res, seed=seed,
                            footprint_cells=(max(1, int(6 / res)), max(1, int(20 / res))))
    city = maps.ObstacleMap(city.heights, res, ceiling_agl=city.ceiling_agl + 8)
    occ = maps.occupancy(city, clearance, margin)
    low = np.where(occ.max_free_iz >= occ.min_free_iz, occ.min_free_iz, 10**6)
    ends = []
    for x0, y0 in ((0, 0), (city.nx - 8, city.ny - 8)):
        window = low[y0:y0 + 8, x0:x0 + 8]
        iy, ix = np.unravel_index(np.argmin(window), window.shape)
        ends.append(maps.cell_to_enu(city, ix + x0, iy + y0, int(window[iy, ix])))
    return make_problem(city, ends[0], ends[1], energy.energy_model(),
                        clearance_m=clearance, margin_m=margin)


def test_flight_cells_keeps_every_rule_at_little_energy():
    model = energy.energy_model()
    for seed, res in ((3, 1.0), (4, 2.0), (5, 0.5)):
        problem = _random_problem(seed, res)
        for speed in (4.0, 11.0):
            cells = lattice_search(problem.occ, problem.start_cell, problem.goal_cell,
                                   problem.energy_table(speed)).cells

            def energy_j(points, speed=speed):
                return model.path_energy_j(points, speed)

            pinned = (len(cells) // 2,)
            made = flight_cells(cells, problem.occ, problem.keepout, energy_j,
                                problem.to_metres, pinned=pinned)
            w = made.cells
            assert tuple(w[0]) == tuple(cells[0]) and tuple(w[-1]) == tuple(cells[-1])
            assert tuple(cells[pinned[0]]) in {tuple(c) for c in w}
            points = problem.to_metres(w)
            for a, b, pa, pb in zip(w[:-1], w[1:], points[:-1], points[1:], strict=False):
                assert segment_is_clear(problem.occ, a, b)
                assert problem.keepout.segment_is_clear(pa, pb)
            for k in range(1, len(w) - 1):
                assert problem.keepout.segment_is_clear(
                    *corner_chord(points[k - 1], points[k], points[k + 1], 2.0))
                assert not is_collinear(points[k - 1], points[k], points[k + 1]) or \
                    made.unresolved["collinear"]
            legs = np.linalg.norm(np.diff(points, axis=0), axis=1)
            assert legs.min() >= 2.0
            assert made.unresolved["segments"] == made.unresolved["chords"] == 0
            # moving corners out for their cuts may cost a little over the string pulling
            simplified = simplify(cells, problem.occ, energy_j, problem.to_metres,
                                  keepout=problem.keepout)
            assert energy_j(points) <= energy_j(problem.to_metres(cells[simplified])) * 1.03
            assert energy_j(points) <= energy_j(problem.to_metres(cells))


def test_refine_drops_close_and_collinear_waypoints_only_where_the_rules_allow():
    heights = np.zeros((30, 60), np.float32)
    heights[12:18, 28:32] = 20.0  # a block in the middle
    city = maps.ObstacleMap(heights, 1.0, ceiling_agl=40.0)
    occ = maps.occupancy(city, 2.0, 1.0)
    rule = keepout(city, 2.0, 1.0)
    model = energy.energy_model()

    def energy_j(points):
        return model.path_energy_j(points, 8.0)

    def to_metres(c):
        return np.column_stack(maps.cell_to_enu(city, *np.asarray(c).T))

    # in the open: a collinear waypoint and one 1 m from its neighbour both go, and so does
    # the slight corner left, which is redundant (the straight leg is clear and cheaper)
    open_path = np.array([(2, 5, 4), (20, 5, 4), (21, 5, 4), (40, 5, 4), (55, 8, 4)])
    made = refine_waypoints(open_path, occ, rule, energy_j, to_metres, polish=False)
    assert [tuple(map(int, c)) for c in made.cells] == [(2, 5, 4), (55, 8, 4)]
    # around the block: the corners that keep it clear stay (dropping one would cut it)
    around = np.array([(2, 15, 4), (25, 10, 4), (35, 10, 4), (57, 15, 4)])
    made = refine_waypoints(around, occ, rule, energy_j, to_metres, polish=False)
    points = to_metres(made.cells)
    assert rule.path_is_clear(points) and len(made.cells) >= 3
    # the polish only ever lowers the energy, and keeps the rules
    polished = refine_waypoints(around, occ, rule, energy_j, to_metres, polish=True)
    assert energy_j(to_metres(polished.cells)) <= energy_j(points)
    assert rule.path_is_clear(to_metres(polished.cells))
