"""Issue 14: EcoFlight's any-angle candidate (Lazy Theta* with legs priced as flown).

Judged without the search's own rules: each leg's clearance by the brute-force
distance judge of test_clearance, its voxels by a supercover written out here
from sampled points, its price by the energy model's own segment energy, and
the lattice path along it by the move rule as written in test_planning.
"""

import types

import numpy as np
import pytest

from ecoflight_companion import energy, maps
from ecoflight_companion.planning import plan
from ecoflight_companion.planning.any_angle import (
    any_angle_route,
    heuristic_weight,
    leg_energy_per_m,
)
from ecoflight_companion.planning.astar import lattice_search
from ecoflight_companion.planning.clearance import lattice_steps
from ecoflight_companion.planning.lattice import MOVES
from ecoflight_companion.planning.problem import make_problem
from ecoflight_companion.planning.result import (
    flight_from_cells,
    flight_from_waypoints,
    flown_energy_j,
    polish_as_flown,
    polish_flight,
)
from test_clearance import assert_flight_keeps, columns, least_gap, metric_city
from test_planning import low_point

MOVE_SET = {tuple(int(v) for v in m) for m in MOVES}
ROTORCRAFT = energy.energy_model("rotorcraft")
PAPER = energy.energy_model("paper")


def open_map(nx=60, ny=40, ceiling_m=12.0):
    return maps.ObstacleMap(np.zeros((ny, nx), np.float32), 1.0, ceiling_agl=ceiling_m)


def assert_lattice_path(occ, cells, start, goal):
    """Every step a lattice move whose box is free (the move rule as written)."""
    cells = np.asarray(cells)
    assert cells[0].tolist() == list(start) and cells[-1].tolist() == list(goal)
    for a, b in zip(cells[:-1], cells[1:]):
        d = tuple(int(v) for v in b - a)
        assert d in MOVE_SET, (a, b)
        for x in {a[0], b[0]}:
            for y in {a[1], b[1]}:
                for z in {a[2], b[2]}:
                    assert occ.is_free(x, y, z), (a, b)


def test_lattice_steps_are_moves_within_the_voxels_the_segment_passes():
    rng = np.random.default_rng(3)
    for _ in range(300):
        a = rng.integers(0, 20, 3)
        b = rng.integers(0, 20, 3)
        steps = lattice_steps(a, b)
        assert steps[0].tolist() == a.tolist() and steps[-1].tolist() == b.tolist()
        # points of the segment, every boundary-plane crossing among them: each voxel a
        # point lies in (or on the border of)
        d = np.abs(b - a)
        crossings = [(k + 0.5) / n for n in d if n for k in range(n)]
        t = np.sort(np.concatenate([np.linspace(0.0, 1.0, 401), crossings]))[:, None]
        points = a + 0.5 + t * (b - a)
        near = set()
        for p in points:
            lo, hi = np.floor(p - 1e-9).astype(int), np.floor(p + 1e-9).astype(int)
            for x in range(lo[0], hi[0] + 1):
                for y in range(lo[1], hi[1] + 1):
                    for z in range(lo[2], hi[2] + 1):
                        near.add((x, y, z))
        for c, n in zip(steps[:-1], steps[1:]):
            d = n - c
            assert tuple(int(v) for v in d) in MOVE_SET
            box = {(x, y, z) for x in {c[0], n[0]} for y in {c[1], n[1]} for z in {c[2], n[2]}}
            assert box <= near, (a, b, c, n)


def test_open_space_is_one_straight_leg_off_the_lattice_headings():
    problem = make_problem(open_map(), (2.5, 2.5, 5.5), (55.5, 30.5, 8.5), ROTORCRAFT)
    route = any_angle_route(problem, 8.0)
    assert route.waypoint_cells.tolist() == [[2, 2, 5], [55, 30, 8]]
    assert_lattice_path(problem.occ, route.cells, problem.start_cell, problem.goal_cell)
    # the lattice prices the same trip up to 8 % dearer (octile runs, 45-degree climbs)
    lattice = lattice_search(problem.occ, problem.start_cell, problem.goal_cell,
                             problem.energy_table(8.0))
    assert route.cost < 0.97 * lattice.cost


@pytest.mark.parametrize("model, wind", [(ROTORCRAFT, (0.0, 0.0)), (PAPER, (0.0, 0.0)),
                                         (ROTORCRAFT, (4.0, -3.0))])
def test_legs_are_priced_as_the_model_prices_a_straight_segment(model, wind):
    city = metric_city(1.0, 1.0, seed=4, size_m=(60.0, 50.0), height_m=20.0)
    occ = maps.occupancy(city, 1.0, 0.0)
    start, goal = low_point(city, occ, 0, 6, 0, 6), low_point(city, occ, 54, 60, 44, 50)
    problem = make_problem(city, start, goal, model, wind=wind, clearance_m=1.0, margin_m=0.0)
    route = any_angle_route(problem, 7.0)
    points = problem.to_metres(route.waypoint_cells)
    delta = np.diff(points, axis=0)
    mid = points[:-1, 2] + 0.5 * delta[:, 2]
    exact = model.segments_energy_j(delta, problem.wind.at(mid), 7.0).sum()
    assert route.cost == pytest.approx(exact, rel=2e-3)  # the table's interpolation only
    table, _ = leg_energy_per_m(problem, 7.0)
    assert table.shape[1] == (1 if wind == (0.0, 0.0) else 72)


@pytest.mark.parametrize("seed, margin, clearance", [(0, 0.0, 1.0), (1, 1.0, 2.0),
                                                     (2, 2.0, 3.0)])
def test_every_leg_keeps_the_margin_by_distance_and_the_lattice_path_is_legal(
        seed, margin, clearance):
    city = metric_city(1.0, 1.0, seed, size_m=(80.0, 70.0), height_m=30.0, density=0.4)
    occ = maps.occupancy(city, clearance, margin)
    boxes = columns(city)
    start, goal = low_point(city, occ, 0, 8, 0, 8), low_point(city, occ, 72, 80, 62, 70)
    problem = make_problem(city, start, goal, ROTORCRAFT, clearance_m=clearance,
                           margin_m=margin)
    route = any_angle_route(problem, 9.0)
    assert len(route.waypoint_cells) >= 3  # the buildings are in the way
    points = problem.to_metres(route.waypoint_cells)
    for a, b in zip(points[:-1], points[1:]):
        assert least_gap(a, b, boxes, margin, clearance) >= margin - 1e-6
    assert_lattice_path(occ, route.cells, problem.start_cell, problem.goal_cell)
    # near the least: within the search's weight (1 on a grid this small) of the
    # least-energy lattice path
    lattice = lattice_search(occ, problem.start_cell, problem.goal_cell,
                             problem.energy_table(9.0))
    assert route.cost <= heuristic_weight(occ) * lattice.cost


def test_the_flight_of_a_route_s_own_corners_keeps_every_rule_and_counts_a_blocked_leg():
    """`result.flight_from_waypoints`: an any-angle route's corners as waypoints, tidied
    and repaired; every leg and corner cut clear by the independent judge, nothing
    unresolved; a leg through a building (start to goal straight) counted, not hidden."""
    city = metric_city(1.0, 1.0, 3, size_m=(80.0, 70.0), height_m=30.0, density=0.4)
    occ = maps.occupancy(city, 2.0, 1.0)
    start, goal = low_point(city, occ, 0, 8, 0, 8), low_point(city, occ, 72, 80, 62, 70)
    problem = make_problem(city, start, goal, ROTORCRAFT)
    route = any_angle_route(problem, 9.0)
    flight = flight_from_waypoints(problem, route.cells, route.waypoint_cells, 9.0)
    assert sum(flight.unresolved.values()) == 0
    assert flight.energy_j == flown_energy_j(problem, flight.waypoints_m, 9.0)
    assert_flight_keeps(types.SimpleNamespace(algorithm="ecoflight",
                                              waypoints_m=flight.waypoints_m),
                        city, problem.margin_m, problem.clearance_m)
    straight = route.waypoint_cells[[0, -1]]
    blocked = flight_from_waypoints(problem, route.cells, straight, 9.0)
    assert blocked.unresolved["segments"] > 0


def test_no_candidate_on_a_grid_above_the_limit_or_without_a_path():
    problem = make_problem(open_map(), (2.5, 2.5, 5.5), (55.5, 30.5, 5.5), ROTORCRAFT)
    assert any_angle_route(problem, 8.0, max_voxels=1000) is None
    heights = np.zeros((20, 30), np.float32)
    heights[:, 14:16] = 50.0  # a wall to the ceiling between start and goal
    walled = maps.ObstacleMap(heights, 1.0, ceiling_agl=12.0)
    problem = make_problem(walled, (2.5, 2.5, 5.5), (27.5, 17.5, 5.5), ROTORCRAFT,
                           margin_m=0.0)
    assert any_angle_route(problem, 8.0) is None


def test_ecoflight_flies_the_any_angle_route_when_it_is_cheapest():
    """An open square crossed at a heading the lattice cannot fly: EcoFlight's mission is
    the one straight leg, not a lattice path's octile dog-leg."""
    result = plan(open_map(), (2.5, 2.5, 5.5), (55.5, 30.5, 5.5), ROTORCRAFT, speed=8.0)
    assert len(result.waypoints_m) == 2
    np.testing.assert_allclose(result.waypoints_m, [[2.5, 2.5, 5.5], [55.5, 30.5, 5.5]])


def test_the_flight_refined_as_flown_is_cheaper_as_flown_and_keeps_every_rule():
    """`result.polish_as_flown` on the bundled city's docstring route at 12 m/s: the
    constant-speed polish's flight made 1 % or more cheaper as flown (4.4 % measured: a
    corner dropped, one moved), every leg and corner cut clear by the independent judge;
    the paper model, flown as the constant-speed sum the polish minimised, unchanged."""
    city = maps.load("missions/city.npz")
    for model in (ROTORCRAFT, PAPER):
        problem = make_problem(city, (4.5, 4.5, 10.5), (126.5, 102.5, 20.5), model)
        cells = problem.full_search(problem.energy_table(12.0)).cells
        flight = polish_flight(problem, flight_from_cells(problem, cells, 12.0))
        refined = polish_as_flown(problem, flight)
        if model is PAPER:
            assert refined is flight
            continue
        assert refined.energy_j < 0.99 * flight.energy_j
        assert refined.energy_j == flown_energy_j(problem, refined.waypoints_m, 12.0)
        assert sum(refined.unresolved.values()) == 0
        # the judge reads a result's waypoints and name
        assert_flight_keeps(types.SimpleNamespace(algorithm="ecoflight",
                                                  waypoints_m=refined.waypoints_m),
                            city, problem.margin_m, problem.clearance_m)
