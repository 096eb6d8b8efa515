"""Exact voxel traversal and the simplification that keeps clearance and energy."""

from fractions import Fraction

import numpy as np

from ecoflight_companion import energy, maps
from ecoflight_companion.lattice import MOVES
from ecoflight_companion.planning import make_problem
from ecoflight_companion.planning.astar import lattice_search
from ecoflight_companion.waypoints import segment_is_clear, simplify, supercover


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


def test_simplify_keeps_clearance_and_never_raises_energy():
    city = maps.ObstacleMap(maps.random_city(60, 60, 20, 0.35, seed=3).heights, 1.0,
                            ceiling_agl=28.0)
    for name, wind in (("rotorcraft", (3.0, -1.0)), ("paper", None)):
        model = energy.energy_model(name)
        problem = make_problem(city, (1.5, 1.5, 24.5), (58.5, 57.5, 24.5), model, wind=wind)
        for speed in (3.0, 10.0):
            cells = lattice_search(problem.occ, problem.start_cell, problem.goal_cell,
                                   problem.energy_table(speed)).cells

            def energy_j(points):
                return model.path_energy_j(points, speed, wind)

            pinned = (len(cells) // 3,)
            keep = simplify(cells, problem.occ, energy_j, problem.to_metres, pinned=pinned)
            assert keep[0] == 0 and keep[-1] == len(cells) - 1
            assert np.all(np.diff(keep) > 0) and pinned[0] in keep
            assert len(keep) < len(cells)
            for a, b in zip(cells[keep[:-1]], cells[keep[1:]]):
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
