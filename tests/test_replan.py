"""Kept searches (issue 16): a goal-rooted tree answers new starts at the cost of a fresh search.

Checked here: from random starts (resumed searches), from cells of an earlier
path (traced, no expansion) and next to it, the tree's path is legal, joins
the start to the goal and costs what an independent Dijkstra says, with and
without wind; on the bundled city a replan 50 m along the route and one off
it cost what a fresh A* costs, with far fewer expansions; `plan` with
`keep_searches` gives the lattice costs of a fresh plan and keeps its trees
within the budget. Reused flights (`reuse`): replans 50 m along the flight fly
the kept one on without a search; replans 8 m beside it rebuild only its head
from a search, their lattice paths cost what a fresh search finds; every rule
holds by the independent judge of test_clearance and the flown energy is within
ENERGY_RTOL of a fresh plan's either way; a path that does not join gets its
flight made whole; a widened plan is not reused; a kept flight goes with its
occupancy.
"""

import dataclasses

import numpy as np
import pytest

from ecoflight_companion import energy, maps, planning
from ecoflight_companion.planning.lattice import MOVES
from ecoflight_companion.planning import replan, reuse
from ecoflight_companion.planning.astar import integer_costs, lattice_search
from ecoflight_companion.planning.clearance import lattice_steps, lattice_walk
from ecoflight_companion.planning.corners import is_collinear
from ecoflight_companion.planning.problem import make_problem, path_cost
from ecoflight_companion.planning.replan import GoalTree, reversed_costs
from ecoflight_companion.planning.costs import edge_cost_table
from test_clearance import assert_flight_keeps, columns, least_gap
from test_planning import free_voxels, low_point, reference_cost

SHEARED = energy.Wind(4.0, 1.5, reference_height_m=5.0, shear_exponent=0.3)


@pytest.fixture(autouse=True)
def nothing_kept_after():
    yield
    planning.keep_searches(0)


def assert_legal(occ, cells, start, goal):
    cells = np.asarray(cells, dtype=np.int64)
    assert tuple(cells[0]) == tuple(start) and tuple(cells[-1]) == tuple(goal)
    steps = np.diff(cells, axis=0)
    assert np.abs(steps).max(initial=0) <= 1 and not np.any(np.all(steps == 0, axis=1))
    for a, b in zip(cells[:-1], cells[1:], strict=True):  # the whole box of every move is free
        xs, ys, zs = np.meshgrid([a[0], b[0]], [a[1], b[1]], [a[2], b[2]], indexing="ij")
        assert np.all(occ.is_free(xs, ys, zs))


def test_reversed_costs_look_up_the_forward_move_at_the_layer_it_leaves():
    table = edge_cost_table(energy.energy_model("paper"), 1.0, 1.0, 6.0, SHEARED, nz=9)
    forward = integer_costs(table)
    back = reversed_costs(forward)
    for iz in range(1, 8):
        for j, (_, _, dz) in enumerate(MOVES):
            assert back[iz, j] == forward[iz + dz, 25 - j]
            assert np.array_equal(MOVES[25 - j], -MOVES[j])


@pytest.mark.parametrize("seed", [3, 4])
def test_tree_costs_what_dijkstra_says_from_any_start(seed):
    rng = np.random.default_rng(seed)
    models = [energy.energy_model("rotorcraft"), energy.energy_model("paper")]
    resumed = 0  # searches that went on from a tree's earlier state
    for case in range(6):
        city = maps.random_city(12, 11, 9, (0.2, 0.4, 0.55)[case % 3],
                                seed=int(rng.integers(1 << 30)), footprint_cells=(1, 3))
        occ = maps.occupancy(city, clearance_m=1.0, margin_m=0.0)
        free = free_voxels(occ)
        wind = (None, (3.0, -2.0), SHEARED)[case % 3]
        table = edge_cost_table(models[case % 2], 1.0, 1.0, float(rng.uniform(3.0, 11.0)), wind,
                                                 nz=occ.nz)
        goal = tuple(free[rng.integers(len(free))])
        tree = GoalTree(occ, goal, table)
        answered = 0
        for _ in range(6):
            start = tuple(free[rng.integers(len(free))])
            expected = reference_cost(occ, table, start, goal)
            found = tree.path_from(start)
            if not np.isfinite(expected):
                assert not found.found
                continue
            assert found.cost == pytest.approx(expected, rel=1e-9)
            assert_legal(occ, found.cells, start, goal)
            resumed += answered > 0 and found.expansions > 0
            answered += 1
            for cell in found.cells[1:-1:3]:  # cells of the path: traced, the suffix
                again = tree.path_from(tuple(cell))
                assert again.expansions == 0
                assert again.cost == pytest.approx(reference_cost(occ, table, cell, goal),
                                                   rel=1e-9)
                assert_legal(occ, again.cells, cell, goal)
    assert resumed >= 3


@pytest.fixture(scope="module")
def city():
    return maps.load("missions/city.npz")


def test_on_the_city_a_replan_costs_a_fresh_search_with_far_fewer_expansions(city):
    occ = maps.occupancy(city)
    model = energy.energy_model()
    table = edge_cost_table(model, 1.0, 1.0, 11.4, (2.0, -1.0), nz=occ.nz)
    start, goal = (5, 5, 10), (590, 590, 30)
    tree = GoalTree(occ, goal, table)
    first = tree.path_from(start)
    assert first.cost == pytest.approx(lattice_search(occ, start, goal, table).cost, rel=1e-9)
    along = tuple(first.cells[np.searchsorted(np.cumsum(np.linalg.norm(
        np.diff(first.cells, axis=0), axis=1)), 50.0)])
    x, y, z = along
    aside = next((x + d, y, z) for d in range(40, 90) if occ.is_free(x + d, y, z))
    for new_start in (along, aside):
        fresh = lattice_search(occ, new_start, goal, table)
        kept = tree.path_from(new_start)
        assert kept.cost == pytest.approx(fresh.cost, rel=1e-9)
        assert_legal(occ, kept.cells, new_start, goal)
        assert kept.expansions < 0.2 * fresh.expansions


def test_plan_keeping_searches_costs_what_a_fresh_plan_costs():
    city = maps.random_city(70, 60, 30, 0.35, seed=11)
    city = maps.ObstacleMap(city.heights, 1.0, ceiling_agl=city.ceiling_agl + 8)
    model = energy.energy_model()
    occ = maps.occupancy(city)
    goal_m = low_point(city, occ, 62, 70, 52, 60)
    starts = [low_point(city, occ, x, x + 6, y, y + 6) for x, y in ((0, 0), (10, 8), (30, 2))]
    fresh = [make_problem(city, s, goal_m, model) for s in starts]
    planning.keep_searches(200)
    first = planning.plan(city, starts[0], goal_m, model, speed=9.0)
    assert planning.kept_searches()["trees"] >= 1
    for s, problem in zip(starts, fresh, strict=True):
        table = problem.energy_table(9.0)
        kept = make_problem(city, s, goal_m, model)
        assert kept.occ is make_problem(city, s, goal_m, model).occ  # the kept occupancy
        assert kept.full_search(table).cost == pytest.approx(
            problem.full_search(table).cost, rel=1e-9)
    again = planning.plan(city, starts[0], goal_m, model, speed=9.0)
    assert again.expansions == 0  # the same request again: the kept flight, flown on
    assert np.array_equal(again.waypoints_m, first.waypoints_m)
    assert again.energy_j == first.energy_j


def test_kept_trees_stay_within_the_budget_and_zero_frees_them():
    city = maps.random_city(60, 50, 20, 0.3, seed=5)
    city = maps.ObstacleMap(city.heights, 1.0, ceiling_agl=city.ceiling_agl + 8)
    occ = maps.occupancy(city)
    model = energy.energy_model()
    budget_mb = 5.0  # two or three of these trees; six plans make more than that
    planning.keep_searches(budget_mb)
    sizes = []
    start_m = low_point(city, occ, 0, 5, 0, 5)
    for k in range(6):
        goal_m = low_point(city, occ, 50 - 4 * k, 54 - 4 * k, 44, 50)
        planning.plan(city, start_m, goal_m, model, speed=8.0)
        sizes.append(planning.kept_searches()["tree_bytes"])
    assert max(sizes) <= budget_mb * 1e6
    assert planning.kept_searches()["trees"] >= 1
    assert planning.kept_searches()["occupancies"] == 1
    planning.keep_searches(0)
    assert planning.kept_searches() == {"trees": 0, "tree_bytes": 0, "occupancies": 0}
    assert replan._KEPT is None


def test_a_search_stopped_and_resumed_pops_as_one_never_stopped():
    for seed in (1, 2, 3):
        city = maps.random_city(40, 36, 16, 0.45, seed=seed)
        occ = maps.occupancy(city, clearance_m=1.0, margin_m=0.0)
        free = free_voxels(occ)
        start, goal = tuple(free[0]), tuple(free[-1])
        table = edge_cost_table(energy.energy_model(), 1.0, 1.0, 9.0, (2.0, 1.0), nz=occ.nz)
        whole = lattice_search(occ, start, goal, table)
        if not whole.found:
            continue
        chunks = replan.ResumableSearch(occ, start, table, backward=False)
        rounds, spent = 0, 0
        while True:
            code, used = chunks.advance(goal, 7)
            rounds, spent = rounds + 1, spent + used
            if code != replan.STOPPED:
                break
        assert code == replan.FOUND and rounds > 3
        assert np.array_equal(chunks.result(goal, spent).cells, whole.cells)
        assert spent == whole.expansions


@pytest.mark.parametrize("seed", [5])
def test_the_race_costs_what_dijkstra_says(seed):
    rng = np.random.default_rng(seed)
    for _ in range(4):
        city = maps.random_city(12, 11, 9, 0.4, seed=int(rng.integers(1 << 30)),
                                footprint_cells=(1, 3))
        occ = maps.occupancy(city, clearance_m=1.0, margin_m=0.0)
        free = free_voxels(occ)
        table = edge_cost_table(energy.energy_model(), 1.0, 1.0, 7.0, SHEARED, nz=occ.nz)
        goal = tuple(free[rng.integers(len(free))])
        tree = GoalTree(occ, goal, table)
        for k in range(6):
            start = tuple(free[rng.integers(len(free))])
            expected = reference_cost(occ, table, start, goal)
            tree.forward_won = bool(k % 2)  # either search first
            found = replan.race(tree, start)
            assert found.found == np.isfinite(expected)
            if found.found:
                assert found.cost == pytest.approx(expected, rel=1e-9)
                assert_legal(occ, found.cells, start, goal)


# ----------------------------------------------------------------- reused flights (`reuse`)

#: How far along its flight the vehicle has got at each replan, m (the daemon's case).
FLOWN_M = 50.0
#: A replan's flown energy against a fresh plan's from the same point (measured: within
#: 1 % on the bundled city and the Malmö map, docs/results).
ENERGY_RTOL = 0.01


def point_along(waypoints_m, distance_m):
    """The point `distance_m` along the polyline (not past its last leg)."""
    legs = np.linalg.norm(np.diff(waypoints_m, axis=0), axis=1)
    done = np.concatenate([[0.0], np.cumsum(legs)])
    i = min(int(np.searchsorted(done, distance_m, side="right")) - 1, len(legs) - 1)
    share = (distance_m - done[i]) / legs[i]
    return waypoints_m[i] + (waypoints_m[i + 1] - waypoints_m[i]) * share


def assert_keeps_every_rule(result, city, boxes):
    """Independently of the planner: legs and corner cuts clear by distance, no two
    waypoints nearer than the radius, none collinear; nothing left unresolved."""
    w = result.waypoints_m
    assert_flight_keeps(result, city, 1.0, 2.0, boxes=boxes)
    assert np.linalg.norm(np.diff(w, axis=0), axis=1).min() >= result.acceptance_radius_m
    assert not any(is_collinear(w[k - 1], w[k], w[k + 1]) for k in range(1, len(w) - 1))
    assert result.unresolved == {"segments": 0, "chords": 0, "close": 0, "collinear": 0}


@pytest.fixture
def rebuilt(monkeypatch):
    """The flights `reuse.rebuild_flight` made from kept ones (None: it fell back)."""
    made = []
    real = reuse.rebuild_flight

    def spy(*args):
        made.append(real(*args))
        return made[-1]

    monkeypatch.setattr(reuse, "rebuild_flight", spy)
    return made


def fresh_plan(*args, **kwargs):
    """`planning.plan` with nothing kept, leaving what is kept as it was."""
    held, replan._KEPT = replan._KEPT, None
    try:
        return planning.plan(*args, **kwargs)
    finally:
        replan._KEPT = held


def assert_least_lattice_cost(city, here_m, goal_m, model, speed, result):
    """The replan's lattice path from `here_m` costs what a fresh search of its route's table
    finds; at a fixed speed, on EcoFlight's own route, what a fresh plan's search finds.
    A kept any-angle route (no table, no least cost to meet) is followed on from `here_m`
    by one clear leg (`reuse.any_angle_head`): a legal lattice path from here to the goal."""
    problem = make_problem(city, here_m, goal_m, model)
    kept = replan.kept_flight(reuse.flight_key(problem, speed))
    if kept.table is None:
        assert_legal(problem.occ, result.cells, problem.start_cell, problem.goal_cell)
        assert np.array_equal(kept.cells, lattice_walk(problem.to_cells(result.waypoints_m)))
        return
    assert np.array_equal(kept.cells, result.cells)
    fresh = lattice_search(problem.occ, problem.start_cell, problem.goal_cell, kept.table)
    assert tuple(result.cells[0]) == problem.start_cell
    assert path_cost(result.cells, kept.table) == pytest.approx(fresh.cost, rel=1e-9)
    if speed != "auto" and np.array_equal(kept.table, problem.energy_table(speed)):
        assert result.lattice_energy_j == pytest.approx(fresh.cost, rel=1e-9)


def off_track(city, waypoints_m, distance_m, aside_m):
    """A free point `aside_m` beside the flight (level, square to its leg) `distance_m` along
    it, farther than reuse.TRACK_TOLERANCE_M from every leg."""
    occ = maps.occupancy(city)
    on = point_along(waypoints_m, distance_m)
    i = int(np.searchsorted(np.cumsum(np.linalg.norm(np.diff(waypoints_m, axis=0), axis=1)),
                            distance_m))
    leg = waypoints_m[i + 1] - waypoints_m[i]
    square = np.array([-leg[1], leg[0], 0.0]) / np.hypot(leg[0], leg[1])
    for here in (on + aside_m * square, on - aside_m * square):
        cell = maps.enu_to_cell(city, *here)
        if occ.is_free(*cell) and least_track_distance(here, waypoints_m) > \
                reuse.TRACK_TOLERANCE_M:
            return here
    raise AssertionError("no free point beside the flight there")


def least_track_distance(point, waypoints_m):
    a, b = waypoints_m[:-1], waypoints_m[1:]
    t = np.clip(np.einsum("ij,ij->i", point - a, b - a) / np.einsum("ij,ij->i", b - a, b - a),
                0, 1)
    return float(np.linalg.norm(a + t[:, None] * (b - a) - point, axis=1).min())


@pytest.mark.parametrize("speed", [9.0, "auto"])
def test_a_replan_on_the_track_flies_the_kept_flight_on_keeping_every_rule(city, rebuilt, speed):
    """The daemon's case: 50 m along the flight, twice. No search: the start, then the kept
    waypoints ahead (all but the first two as they were), a legal lattice walk from here to
    the goal, every rule kept, the flown energy within ENERGY_RTOL of a fresh plan's."""
    model = energy.energy_model()
    boxes = columns(city)
    start_m, goal_m = (maps.cell_to_enu(city, *c) for c in ((5, 5, 10), (590, 590, 30)))
    planning.keep_searches(400)
    flight = planning.plan(city, start_m, goal_m, model, speed=speed)
    for _ in range(2):
        here_m = point_along(flight.waypoints_m, FLOWN_M)
        fresh = fresh_plan(city, here_m, goal_m, model, speed=speed)
        again = planning.plan(city, here_m, goal_m, model, speed=speed)
        problem = make_problem(city, here_m, goal_m, model)
        assert rebuilt == [] and again.expansions == 0  # flown on, not searched
        tail = len(again.waypoints_m) - 2
        assert tail >= 1 and np.array_equal(again.waypoints_m[2:], flight.waypoints_m[-tail:])
        assert_legal(problem.occ, again.cells, problem.start_cell, problem.goal_cell)
        assert_keeps_every_rule(again, city, boxes)
        assert again.energy_j == pytest.approx(fresh.energy_j, rel=ENERGY_RTOL)
        flight = again


def test_a_replan_from_a_kept_waypoint_flies_the_rest_as_it_was(city, rebuilt):
    """From one of the kept flight's corners the replan is the kept flight from that corner,
    waypoint for waypoint, unsearched."""
    model = energy.energy_model()
    start_m, goal_m = (maps.cell_to_enu(city, *c) for c in ((5, 5, 10), (590, 590, 30)))
    planning.keep_searches(400)
    flight = planning.plan(city, start_m, goal_m, model, speed=9.0)
    again = planning.plan(city, flight.waypoints_m[1], goal_m, model, speed=9.0)
    assert rebuilt == [] and again.expansions == 0
    assert np.array_equal(again.waypoints_m, flight.waypoints_m[1:])


@pytest.mark.parametrize("speed", [9.0, "auto"])
def test_a_replan_off_the_track_searches_the_least_lattice_cost_keeping_every_rule(
        city, rebuilt, speed):
    """A vehicle 8 m beside its flight: the kept search answers, its lattice path costs what
    a fresh search finds, and the flight made of it keeps every rule and flies within
    ENERGY_RTOL of a fresh plan's."""
    model = energy.energy_model()
    boxes = columns(city)
    start_m, goal_m = (maps.cell_to_enu(city, *c) for c in ((5, 5, 10), (590, 590, 30)))
    planning.keep_searches(400)
    flight = planning.plan(city, start_m, goal_m, model, speed=speed)
    here_m = off_track(city, flight.waypoints_m, FLOWN_M, 8.0)
    fresh = fresh_plan(city, here_m, goal_m, model, speed=speed)
    again = planning.plan(city, here_m, goal_m, model, speed=speed)
    assert len(rebuilt) == 1  # searched and joined, or made whole
    assert_least_lattice_cost(city, here_m, goal_m, model, speed, again)
    assert_keeps_every_rule(again, city, boxes)
    assert again.energy_j == pytest.approx(fresh.energy_j, rel=ENERGY_RTOL)


def test_a_path_that_does_not_join_the_kept_one_gets_its_flight_made_whole(city, rebuilt):
    model = energy.energy_model()
    boxes = columns(city)
    start_m, goal_m = (maps.cell_to_enu(city, *c) for c in ((5, 5, 10), (590, 590, 30)))
    planning.keep_searches(400)
    flight = planning.plan(city, start_m, goal_m, model, speed=9.0)
    here_m = off_track(city, flight.waypoints_m, FLOWN_M, 8.0)
    key = reuse.flight_key(make_problem(city, here_m, goal_m, model), 9.0)
    # the kept paths moved off the map but for their goal: no new path can join them
    off = np.array([10_000, 0, 0])
    kept = replan.kept_flight(key)
    replan.keep_flight(key, dataclasses.replace(
        kept, cells=np.concatenate([kept.cells[:-1] + off, kept.cells[-1:]])))
    again = planning.plan(city, here_m, goal_m, model, speed=9.0)
    fresh = fresh_plan(city, here_m, goal_m, model, speed=9.0)
    assert rebuilt == [None]  # not reused: the flight made whole
    assert_least_lattice_cost(city, here_m, goal_m, model, 9.0, again)
    assert_keeps_every_rule(again, city, boxes)
    assert again.energy_j == pytest.approx(fresh.energy_j, rel=ENERGY_RTOL)


def test_join_is_the_first_shared_cell_and_nothing_but_the_goal_is_no_join():
    old = np.array([(0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 1, 0), (4, 1, 0)])
    assert reuse.join(np.array([(1, 2, 0), (2, 1, 0), (3, 1, 0), (4, 1, 0)]), old) == (2, 3)
    assert reuse.join(np.array([(0, 0, 0), (1, 1, 0), (2, 0, 0)]), old) == (0, 0)
    assert reuse.join(np.array([(4, 3, 0), (4, 2, 0), (4, 1, 0)]), old) is None


def test_nothing_kept_means_no_replan_and_a_plain_plan():
    city = maps.random_city(40, 36, 16, 0.3, seed=2)
    occ = maps.occupancy(city)
    model = energy.energy_model()
    start_m, goal_m = low_point(city, occ, 0, 4, 0, 4), low_point(city, occ, 34, 40, 30, 36)
    assert reuse.replan_flight(make_problem(city, start_m, goal_m, model), "auto") is None
    planning.keep_searches(50)
    problem = make_problem(city, start_m, goal_m, model)  # on the kept occupancy
    assert reuse.replan_flight(problem, "auto") is None  # keeping, nothing kept yet
    first = planning.plan(city, start_m, goal_m, model)
    assert replan.kept_flight(reuse.flight_key(problem, "auto"))
    assert replan.kept_flight(reuse.flight_key(problem, 7.0)) is None  # another speed asked
    assert first.energy_j == pytest.approx(fresh_plan(city, start_m, goal_m, model).energy_j,
                                           rel=1e-9)


def test_a_widened_plan_is_not_reused(rebuilt):
    """The narrow-streets case of test_clearance (a turn the corner cut cannot keep clear,
    planned over the blocks on the widened lattice): from above the blocks a fresh plan
    needs no widening, so a replan plans afresh, as a fresh plan does."""
    heights = np.full((60, 60), 25.0, np.float32)
    heights[10:13, 5:30] = 0.0
    heights[10:50, 27:30] = 0.0
    city = maps.ObstacleMap(heights, 1.0, ceiling_agl=45.0)
    start_m, goal_m = (6.5, 11.5, 2.5), (28.5, 48.5, 2.5)
    model, boxes = energy.energy_model(), columns(city)
    planning.keep_searches(50)
    flight = planning.plan(city, start_m, goal_m, model)
    assert flight.widened
    here_m = point_along(flight.waypoints_m, 30.0)
    fresh = fresh_plan(city, here_m, goal_m, model)
    again = planning.plan(city, here_m, goal_m, model)
    assert rebuilt == [] and again.widened == fresh.widened
    assert_keeps_every_rule(again, city, boxes)
    assert again.energy_j == pytest.approx(fresh.energy_j, rel=ENERGY_RTOL)


def test_a_flight_goes_with_its_occupancy():
    """An evicted occupancy's id may be reused by the next one made: its flights go too."""
    model = energy.energy_model()
    planning.keep_searches(50)
    cities = [maps.random_city(30, 30, 12, 0.2, seed=s) for s in range(6)]
    ends = []
    for city in cities:
        occ = maps.occupancy(city)
        ends.append((low_point(city, occ, 0, 4, 0, 4), low_point(city, occ, 26, 30, 26, 30)))
    planning.plan(cities[0], *ends[0], model)
    key = reuse.flight_key(make_problem(cities[0], *ends[0], model), "auto")
    assert replan.kept_flight(key) is not None
    for city, (start_m, goal_m) in zip(cities[1:], ends[1:], strict=True):
        planning.plan(city, start_m, goal_m, model)
    live = {id(occ) for occ, _ in replan._KEPT.occupancies.values()}
    assert len(live) < len(cities) and replan._KEPT.flights
    assert all(k[0] in live for k in replan._KEPT.flights)


def test_anchors_place_off_path_waypoints_at_the_nearest_cell_after_the_one_before():
    cells = np.array([(0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 0, 0)])

    def anchors(waypoints):
        return reuse._anchors(reuse.KeptFlight(np.zeros(26), cells, np.array(waypoints),
                                               8.0, {}))

    assert anchors([(0, 0, 0), (2, 0, 0), (3, 0, 0)]) == [0, 2, 3]
    assert anchors([(0, 0, 0), (1, 1, 0), (2, -1, 0), (3, 0, 0)]) == [0, 1, 2, 3]
    assert anchors([(0, 0, 0), (3, 1, 0), (1, 1, 0), (3, 0, 0)]) == [0, 3, 3, 3]


def test_a_kept_any_angle_flight_is_joined_by_one_clear_leg(city):
    """The city route flies EcoFlight's any-angle candidate (kept with no search tree): from
    50 m along it, the replan's head is one straight leg to a cell of the kept path, clear by
    the independent distance judge with the search's 0.5 m slack above roofs, then the kept
    path to the goal."""
    model = energy.energy_model()
    start_m, goal_m = (maps.cell_to_enu(city, *c) for c in ((5, 5, 10), (590, 590, 30)))
    planning.keep_searches(400)
    flight = planning.plan(city, start_m, goal_m, model, speed=9.0)
    here_m = point_along(flight.waypoints_m, FLOWN_M)
    problem = make_problem(city, here_m, goal_m, model)
    kept = replan.kept_flight(reuse.flight_key(problem, 9.0))
    assert kept.table is None  # the any-angle route was flown
    head = reuse.any_angle_head(problem, kept)
    assert_legal(problem.occ, head, problem.start_cell, problem.goal_cell)
    on_kept = {tuple(c) for c in kept.cells.tolist()}
    off = [i for i, c in enumerate(head.tolist()) if tuple(c) not in on_kept]
    # the leg's end: from there on the kept path; up to it the walk of one straight segment
    end = next((t for t in range(off[-1] + 1 if off else 1, len(head))
                if np.array_equal(head[:t + 1], lattice_steps(head[0], head[t]))), None)
    assert end is not None, "the head is not one straight leg on to the kept path"
    leg = problem.to_metres(head[[0, end]])
    assert least_gap(leg[0], leg[1], columns(city), 1.0, 2.5) >= 1.0 - 1e-6
