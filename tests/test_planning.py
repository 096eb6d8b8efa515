"""The planner: optimality against an independent Dijkstra, legality, refusals, speeds."""

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from ecoflight_companion import energy, maps
from ecoflight_companion.errors import NoPathError, PlanInputError
from ecoflight_companion.planning.lattice import MOVES
from ecoflight_companion.planning import ALGORITHMS, plan
from ecoflight_companion.planning.astar import lattice_search
from ecoflight_companion.planning.heuristic import heuristic_vertices, octant_vertices
from ecoflight_companion.planning.baselines import lattice_line
from ecoflight_companion.planning.ecoflight import GAP_TOLERANCE, speed_gap_bound
from ecoflight_companion.planning.problem import make_problem, path_cost
from ecoflight_companion.planning.result import flown
from ecoflight_companion.planning.clearance import keepout, segment_is_clear
from ecoflight_companion.planning.costs import edge_cost_table

MODELS = {name: energy.energy_model(name) for name in ("rotorcraft", "paper")}
WINDS = [None, (3.0, -2.0), energy.Wind(4.0, 1.5, reference_height_m=5.0, shear_exponent=0.3)]
AWARE = [a for a in ALGORITHMS if a != "direct"]


# ----------------------------------------------------------------- an independent reference


def reference_cost(occ, table, start, goal):
    """scipy Dijkstra over every legal edge, built from the move rule as written.

    A move (dx, dy, dz) from a voxel is legal iff every voxel of
    {ix, ix+dx} x {iy, iy+dy} x {iz, iz+dz} is free; it costs table[iz, k].
    """
    nx, ny, nz = occ.nx, occ.ny, occ.nz
    iz, iy, ix = (a.ravel() for a in np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx),
                                                  indexing="ij"))

    def index(x, y, z):
        return (y * nx + x) * nz + z

    table = np.asarray(table).reshape(-1, 26)
    rows, cols, weights = [], [], []
    for k, (dx, dy, dz) in enumerate(MOVES.astype(int)):
        legal = np.ones(ix.shape, bool)
        for a in {0, dx}:
            for b in {0, dy}:
                for c in {0, dz}:
                    legal &= occ.is_free(ix + a, iy + b, iz + c)
        rows.append(index(ix[legal], iy[legal], iz[legal]))
        cols.append(index(ix[legal] + dx, iy[legal] + dy, iz[legal] + dz))
        layer = iz[legal] if table.shape[0] > 1 else np.zeros(legal.sum(), int)
        weights.append(table[layer, k])
    n = nx * ny * nz
    graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(n, n)).tocsr()
    return dijkstra(graph, indices=index(*start))[index(*goal)]


def free_voxels(occ):
    """All free voxels as (ix, iy, iz) rows."""
    iz, iy, ix = np.meshgrid(np.arange(occ.nz), np.arange(occ.ny), np.arange(occ.nx),
                             indexing="ij")
    free = occ.is_free(ix, iy, iz)
    return np.column_stack([ix[free], iy[free], iz[free]])


def centre(city, cell):
    return maps.cell_to_enu(city, *(int(c) for c in cell))


def open_sky(city):
    """The same city with room above its tallest block (so start and goal connect)."""
    return maps.ObstacleMap(city.heights, city.resolution, ceiling_agl=city.ceiling_agl + 8)


def low_point(city, occ, x0, x1, y0, y1):
    """The centre of the lowest free voxel among columns [x0, x1) x [y0, y1)."""
    window = np.where(occ.max_free_iz >= occ.min_free_iz, occ.min_free_iz, 10**6)[y0:y1, x0:x1]
    iy, ix = np.unravel_index(np.argmin(window), window.shape)
    return centre(city, (ix + x0, iy + y0, window[iy, ix]))


def small_cases(count, seed=0):
    """(city, start cell, goal cell, model, wind, speed) with start and goal connected."""
    rng = np.random.default_rng(seed)
    made = 0
    while made < count:
        density = (0.15, 0.3, 0.45, 0.6)[made % 4]
        size = int(rng.integers(8, 14))
        city = maps.random_city(size, size - 1, 9, density, seed=int(rng.integers(1 << 30)),
                                footprint_cells=(1, 3))
        occ = maps.occupancy(city, clearance_m=1.0, margin_m=0.0)
        free = free_voxels(occ)
        if len(free) < 2:
            continue
        start, goal = free[rng.choice(len(free), 2, replace=False)]
        model = MODELS[("rotorcraft", "paper")[made % 2]]
        wind = WINDS[(made // 2) % 3]
        speed = float(rng.uniform(2.0, 12.0))
        table = edge_cost_table(model, 1.0, 1.0, speed, wind, nz=occ.nz)
        expected = reference_cost(occ, table, start, goal)
        if not np.isfinite(expected):
            continue
        made += 1
        yield city, occ, start, goal, model, wind, speed, table, expected


# ----------------------------------------------------------------- the heuristic


def test_heuristic_equals_the_lp_bound_for_asymmetric_costs():
    rng = np.random.default_rng(3)
    for _ in range(6):
        costs = rng.uniform(0.3, 4.0, 26)
        vertices = heuristic_vertices(costs)
        by_octant = octant_vertices(costs)
        for _ in range(25):
            d = rng.integers(-7, 8, 3).astype(float)
            lp = linprog(costs, A_eq=MOVES.T.astype(float), b_eq=d, bounds=(0, None)).fun
            h = max(0.0, float((vertices @ d).max()))
            o = 4 * (d[0] < 0) + 2 * (d[1] < 0) + (d[2] < 0)
            h_octant = max(0.0, float((by_octant[o] @ d).max()))
            assert h <= lp
            assert h == pytest.approx(lp, rel=1e-7, abs=1e-9)
            assert h_octant == pytest.approx(h, rel=1e-12, abs=1e-12)


def test_heuristic_refuses_non_positive_costs():
    with pytest.raises(ValueError):
        heuristic_vertices(np.r_[np.ones(25), 0.0])


# ----------------------------------------------------------------- optimality


def test_ecoflight_equals_independent_dijkstra_on_60_maps():
    for city, occ, start, goal, model, wind, speed, table, expected in small_cases(60):
        core = lattice_search(occ, start, goal, table)
        assert core.cost == pytest.approx(expected, rel=1e-9)
        plain = lattice_search(occ, start, goal, table, heuristic=False)
        assert plain.cost == pytest.approx(expected, rel=1e-9)
        assert core.expansions <= plain.expansions
        results = {
            name: plan(city, centre(city, start), centre(city, goal), model, algorithm=name,
                       speed=speed, clearance_m=1.0, margin_m=0.0, wind=wind)
            for name in AWARE
        }
        eco = results["ecoflight"]
        # EcoFlight flies the cheaper as flown of its least-energy lattice path and its
        # flown-legs route, so its lattice energy is the least or above it; whether its
        # flight beats the baselines' is measured by the paper experiment (docs/results).
        assert eco.lattice_energy_j >= expected * (1 - 1e-9)
        for name in AWARE:
            assert expected <= results[name].lattice_energy_j * (1 + 1e-9), name


# ----------------------------------------------------------------- legality


def assert_legal(result, occ, city):
    cells = result.cells.astype(int)
    steps = np.abs(np.diff(cells, axis=0))
    assert steps.max() <= 1 and np.all(steps.sum(axis=1) > 0)
    assert np.all(occ.is_free(cells[:, 0], cells[:, 1], cells[:, 2]))
    for a, b in zip(cells[:-1], cells[1:], strict=True):
        assert segment_is_clear(occ, a, b)
    back = np.column_stack(maps.enu_to_cell(city, *result.waypoints_m.T))
    assert np.array_equal(back[0], cells[0]) and np.array_equal(back[-1], cells[-1])
    for a, b in zip(back[:-1], back[1:], strict=True):
        assert segment_is_clear(occ, a, b)
    # and by distance (issue 15; tests/test_clearance.py judges it independently)
    rule = keepout(city, result.clearance_m, result.margin_m)
    assert rule.path_is_clear(result.waypoints_m)
    assert result.unresolved["segments"] == 0
    assert result.energy_j <= result.energy_before_j * (1 + 1e-12)
    assert result.waypoints_after == len(result.waypoints_m) <= result.waypoints_before


@pytest.mark.parametrize("density", [0.3, 0.5])
def test_every_algorithm_returns_a_legal_path(density):
    city = open_sky(maps.random_city(50, 44, 24, density, seed=11))
    occ = maps.occupancy(city)
    start, goal = low_point(city, occ, 0, 6, 0, 6), low_point(city, occ, 44, 50, 38, 44)
    for name in ALGORITHMS:
        result = plan(city, start, goal, MODELS["rotorcraft"], algorithm=name, wind=(2.0, 1.0),
                      cost_cells=True)
        assert result.algorithm == name
        assert result.is_bound == (name == "direct")
        assert result.energy_j > 0 and result.length_m > 0 and result.duration_s > 0
        assert result.planning_s > 0
        if name == "direct":
            assert len(result.waypoints_m) == 2
            assert np.array_equal(result.cells, lattice_line(result.cells[0], result.cells[-1]))
        else:
            assert_legal(result, occ, city)


def test_rise_traverse_climbs_vertically_first():
    city = open_sky(maps.random_city(40, 40, 30, 0.4, seed=5))
    occ = maps.occupancy(city)
    start = low_point(city, occ, 0, 15, 0, 15)
    goal = (38.5, 38.5, 33.5)
    assert start[2] < 20
    result = plan(city, start, goal, MODELS["paper"], algorithm="rise_traverse", speed=5.0)
    first, second = result.waypoints_m[:2]
    assert first[:2].tolist() == second[:2].tolist() and second[2] == 33.5


def test_a_box_keeps_the_search_inside():
    city = maps.random_city(30, 30, 12, 0.3, seed=4)
    occ = maps.occupancy(city, clearance_m=1.0, margin_m=0.0)
    table = edge_cost_table(MODELS["paper"], 1.0, 1.0, 3.0)
    free = free_voxels(occ)
    inside = free[(free[:, 0] >= 5) & (free[:, 0] < 20) & (free[:, 1] >= 5) & (free[:, 1] < 20)]
    box = (5, 20, 5, 20, 0, 12)
    found = lattice_search(occ, inside[0], inside[-1], table, box=box)
    if found.found:
        assert found.cells[:, 0].min() >= 5 and found.cells[:, 0].max() < 20
        assert found.cells[:, 1].min() >= 5 and found.cells[:, 1].max() < 20
    limited = lattice_search(occ, inside[0], inside[-1], table, max_expansions=1)
    assert not limited.found and not limited.complete


# ----------------------------------------------------------------- speed


def test_auto_speed_is_chosen_with_the_path_and_never_worse_than_max_range():
    city = open_sky(maps.random_city(60, 50, 25, 0.4, seed=8))
    occ = maps.occupancy(city)
    start, goal = low_point(city, occ, 0, 6, 0, 6), low_point(city, occ, 54, 60, 44, 50)
    model = MODELS["rotorcraft"]
    auto = plan(city, start, goal, model, wind=(-3.0, 2.0))
    p = model.profile
    assert p.min_speed_mps <= auto.cruise_speed_mps <= p.max_speed_mps
    assert len(auto.speed_trials) >= 2
    assert auto.energy_j == min(e for _, e in auto.speed_trials)
    first_speed = auto.speed_trials[0][0]
    fixed = plan(city, start, goal, model, speed=first_speed, wind=(-3.0, 2.0))
    # within 1 %: at "auto" the candidate routes are simplified at their own best speeds,
    # so a fixed plan at the first speed can come out a hair cheaper (issue 14)
    assert auto.energy_j <= fixed.energy_j * 1.01
    energy_j, _ = flown(model, auto.waypoints_m, auto.cruise_speed_mps,
                        acceptance_radius_m=auto.acceptance_radius_m, wind=(-3.0, 2.0))
    assert energy_j == pytest.approx(auto.energy_j, rel=1e-12)
    # the reported speed is (nearly) the best for the returned waypoints as flown
    scan = [flown(model, auto.waypoints_m, v, acceptance_radius_m=auto.acceptance_radius_m,
                  wind=(-3.0, 2.0))[0] for v in np.linspace(p.min_speed_mps, p.max_speed_mps, 60)]
    assert min(scan) >= auto.energy_j * (1 - 1e-3)


# ----------------------------------------------------------------- refusals


@pytest.fixture(scope="module")
def walled():
    """30 x 20 cells, ceiling 20 m; a tall block; and a wall at x = 15 reaching the ceiling."""
    heights = np.zeros((20, 30), np.float32)
    heights[2:6, 2:6] = 10.0
    return maps.ObstacleMap(heights, 1.0, ceiling_agl=20.0)


def test_refuses_points_outside_inside_and_above(walled):
    model = MODELS["paper"]
    cases = [
        ((-1.0, 5.0, 5.0), "outside the map"),
        ((5.0, 25.0, 5.0), "outside the map"),
        ((3.5, 3.5, 11.0), "inside an obstacle"),
        ((15.5, 15.5, 20.5), "above the ceiling"),
    ]
    for point, words in cases:
        with pytest.raises(PlanInputError, match=words):
            plan(walled, point, (25.5, 15.5, 5.5), model)
        with pytest.raises(PlanInputError, match="goal"):
            plan(walled, (25.5, 15.5, 5.5), point, model)
    with pytest.raises(PlanInputError, match="algorithm"):
        plan(walled, (20.5, 10.5, 5.5), (25.5, 15.5, 5.5), model, algorithm="teleport")
    with pytest.raises(PlanInputError, match="cruise speed"):
        plan(walled, (20.5, 10.5, 5.5), (25.5, 15.5, 5.5), model, speed=99.0)
    for radius in (-1.0, float("nan"), "wide"):
        with pytest.raises(PlanInputError, match="acceptance radius"):
            plan(walled, (20.5, 10.5, 5.5), (25.5, 15.5, 5.5), model, acceptance_radius_m=radius)


def test_the_result_says_what_it_keeps(walled):
    result = plan(walled, (20.5, 3.5, 5.5), (25.5, 15.5, 5.5), MODELS["rotorcraft"],
                  clearance_m=3.0, margin_m=1.5, acceptance_radius_m=1.0)
    assert (result.clearance_m, result.margin_m, result.acceptance_radius_m) == (3.0, 1.5, 1.0)
    assert result.unresolved == {"segments": 0, "chords": 0, "close": 0, "collinear": 0}
    assert not result.widened
    record = result.to_dict()
    assert record["acceptance_radius_m"] == 1.0 and record["unresolved"]["chords"] == 0


def _city_with(heights, ceiling):
    return maps.ObstacleMap(np.asarray(heights, np.float32), 1.0, ceiling_agl=ceiling)


def test_no_path_says_why():
    model = MODELS["paper"]
    ring = np.zeros((20, 30), np.float32)
    ring[3:10, 3:10] = 40.0
    ring[5:8, 5:8] = 0.0  # a courtyard shut by walls above the ceiling
    city = _city_with(ring, 20.0)
    with pytest.raises(NoPathError, match="start .* enclosed"):
        plan(city, (6.5, 6.5, 3.5), (25.5, 15.5, 3.5), model)
    with pytest.raises(NoPathError, match="goal .* enclosed"):
        plan(city, (25.5, 15.5, 3.5), (6.5, 6.5, 3.5), model, algorithm="shortest")
    wall = np.zeros((20, 30), np.float32)
    wall[:, 14:16] = 19.0  # 19 m + 2 m clearance > the 20 m ceiling
    with pytest.raises(NoPathError, match="ceiling .* too low"):
        plan(_city_with(wall, 20.0), (3.5, 3.5, 3.5), (25.5, 15.5, 3.5), model,
             algorithm="direct_astar")
    assert plan(_city_with(wall, 30.0), (3.5, 3.5, 3.5), (25.5, 15.5, 3.5), model,
                speed=4.0).energy_j > 0


def test_same_start_and_goal_is_a_zero_flight(walled):
    result = plan(walled, (20.5, 10.5, 5.5), (20.5, 10.5, 5.5), MODELS["rotorcraft"])
    assert result.energy_j == 0.0 and len(result.cells) == 1


def test_a_map_file_with_only_heights_and_resolution_plans(tmp_path):
    heights = np.zeros((24, 24), np.float32)
    heights[8:16, 8:16] = 12.0
    path = tmp_path / "bare.npz"
    np.savez(path, heights=heights, resolution=np.float64(2.0))
    city = maps.load(path)
    result = plan(city, (3.0, 3.0, 5.0), (45.0, 45.0, 5.0), MODELS["rotorcraft"])
    assert result.energy_j > 0
    assert np.all(result.waypoints_m[:, :2] >= 0) and np.all(result.waypoints_m[:, :2] < 48)


def test_the_speed_gap_bound_is_certified_and_small_without_wind():
    checked = 0
    for city, occ, start, goal, model, wind, speed, _table, _expected in small_cases(12, seed=4):
        problem = make_problem(city, centre(city, start), centre(city, goal), model,
                               clearance_m=1.0, margin_m=0.0, wind=wind)
        found = problem.full_search(problem.energy_table(speed))
        if len(found.cells) < 2:
            continue
        for other in (speed - 0.4, speed + 0.15):
            after = problem.energy_table(other)
            bound = speed_gap_bound(problem, found.cells, speed, found.cost, other)
            least = reference_cost(occ, after, start, goal)
            assert path_cost(found.cells, after) / least - 1 <= bound + 1e-12
        if wind is None:  # near the max-range speed, where automatic plans search
            cruise = energy.best_cruise_speed_mps(model)
            near = make_problem(city, centre(city, start), centre(city, goal), model,
                                clearance_m=1.0, margin_m=0.0)
            first = near.full_search(near.energy_table(cruise))
            assert speed_gap_bound(near, first.cells, cruise, first.cost,
                                   cruise + 0.15) < GAP_TOLERANCE
        checked += 1
    assert checked >= 8


# ----------------------------------------------------------------- candidate routes


def test_leg_table_prices_a_climb_as_spread_over_a_leg():
    from ecoflight_companion.planning.lattice import MOVES
    from ecoflight_companion.planning.candidates import leg_table

    city = open_sky(maps.random_city(20, 20, 12, 0.3, seed=3))
    occ = maps.occupancy(city)
    start, goal = low_point(city, occ, 0, 4, 0, 4), low_point(city, occ, 16, 20, 16, 20)
    problem = make_problem(city, start, goal, MODELS["rotorcraft"])
    legs, lattice = leg_table(problem, 8.0), problem.energy_table(8.0)
    assert np.all(legs > 0)
    moves = [tuple(int(v) for v in m) for m in MOVES]
    level, vertical = moves.index((1, 0, 0)), moves.index((0, 0, 1))
    climb = moves.index((1, 0, 1))
    assert legs[level] == lattice[level] and legs[vertical] == lattice[vertical]
    # one move up 45 degrees is flown at the climb limit: dearer than its share of a long leg
    assert legs[level] < legs[climb] < lattice[climb]
    weight_j = MODELS["rotorcraft"].profile.weight_n * city.vertical_resolution
    assert legs[climb] - legs[level] >= 0.5 * weight_j  # at least most of the work against g


# ----------------------------------------------------------------- concurrent searches


def test_searches_on_threads_equal_searches_one_after_the_other():
    import functools
    from concurrent.futures import ThreadPoolExecutor

    from ecoflight_companion.planning import astar
    from ecoflight_companion.planning.candidates import flown_legs_route, leg_table
    from ecoflight_companion.planning.ecoflight import _first_searches

    # the kernels release the GIL, or threads would only take turns
    assert all(f.targetoptions.get("nogil") for f in
               (astar._search_box, astar._trace_back, astar._path_cost))
    city = open_sky(maps.random_city(40, 36, 14, 0.45, seed=11))
    occ = maps.occupancy(city)
    start, goal = low_point(city, occ, 0, 6, 0, 6), low_point(city, occ, 34, 40, 30, 36)
    for wind in (None, (3.0, -2.0)):
        problem = make_problem(city, start, goal, MODELS["rotorcraft"], wind=wind)
        tables = [problem.energy_table(s) for s in (7.0, 9.5, 12.0)] + [leg_table(problem, 9.5)]
        alone = [lattice_search(problem.occ, problem.start_cell, problem.goal_cell, t)
                 for t in tables]
        with ThreadPoolExecutor(max_workers=4) as pool:
            together = list(pool.map(functools.partial(
                lattice_search, problem.occ, problem.start_cell, problem.goal_cell), tables))
        for a, b in zip(alone, together, strict=True):
            assert np.array_equal(a.cells, b.cells) and a.cost == b.cost
            assert a.expansions == b.expansions
        search, pending = _first_searches(problem, 9.5)
        legs, own = pending.result(), problem.full_search(problem.energy_table(9.5))
        sequential = flown_legs_route(problem, 9.5)
        assert np.array_equal(search.cells, own.cells) and search.cost == own.cost
        assert np.array_equal(legs.cells, sequential.cells) and legs.cost == sequential.cost
        assert legs.expansions == sequential.expansions
        # and a whole plan twice gives the same flight
        first, again = (plan(city, start, goal, MODELS["rotorcraft"], wind=wind)
                        for _ in range(2))
        assert np.array_equal(first.waypoints_m, again.waypoints_m)
        assert first.energy_j == again.energy_j and first.expansions == again.expansions


def test_a_kept_flown_legs_route_is_certified_near_least_at_the_new_speed():
    from ecoflight_companion.planning.candidates import flown_legs_route, leg_table, legs_route_at

    kept = searched = 0
    for city, occ, start, goal, model, wind, speed, _table, _expected in small_cases(12, seed=9):
        problem = make_problem(city, centre(city, start), centre(city, goal), model,
                               clearance_m=1.0, margin_m=0.0, wind=wind)
        first = flown_legs_route(problem, speed)
        for other in (speed + 0.05, speed + 0.5):
            route, spent = legs_route_at(problem, other, first)
            least = reference_cost(occ, leg_table(problem, other), start, goal)
            if spent == 0:  # kept: within the tolerance of the least at `other`
                assert route is first
                assert path_cost(route.cells, leg_table(problem, other)) <= (
                    least * (1 + GAP_TOLERANCE) * (1 + 1e-12))
                kept += 1
            else:  # searched again: the least itself
                assert route.cost == pytest.approx(least, rel=1e-9)
                searched += 1
        assert legs_route_at(problem, speed, first) == (first, 0)
    assert kept >= 1 and searched >= 1


def test_every_candidate_is_refined_as_flown_so_a_later_one_can_win():
    """Issue 14, a trial of the paper's experiment (rotorcraft, 30 %, 3 m/s, trial 2):
    the candidate the constant-speed polish preferred flew 2686 J once refined as flown,
    1.4 % dearer than Direct Path Distance A*'s 2649 J; another candidate refines to
    2599 J. Refining every candidate as flown, EcoFlight flies the cheaper."""
    from ecoflight_companion.bench.trial import RunConfig, draw_endpoints, make_city

    run = RunConfig()
    city = make_city(run, 0.3, 2)
    occupancy = maps.occupancy(city, clearance_m=run.clearance_m, margin_m=run.margin_m)
    start, goal, _ = draw_endpoints(city, occupancy, run, 0.3, 2)
    model = energy.energy_model("rotorcraft")
    energies = {}
    for algorithm in ("ecoflight", "direct_astar"):
        result = plan(city, start, goal, model, algorithm=algorithm, speed=3.0,
                      clearance_m=run.clearance_m, margin_m=run.margin_m)
        energies[algorithm] = flown(model, result.waypoints_m, 3.0,
                                    acceptance_radius_m=result.acceptance_radius_m)[0]
    assert energies["ecoflight"] < 0.99 * energies["direct_astar"], energies


def test_two_corners_merge_into_one_where_a_leg_fewer_flies_cheaper():
    """Issue 14, a trial of the paper's experiment (rotorcraft, 50 %, auto speed, trial 29):
    EcoFlight flew 4 waypoints for 2720 J where shortest-distance A* flew 3 for 2371 J, its
    one corner a voxel from EcoFlight's second (every ArduPilot leg ends at rest, so the
    leg fewer pays). No single move of a corner finds it: the leg that skips the first
    clips a building unless the second moves too. Merging the two into one voxel near
    either (`refine._Refiner.merge`), EcoFlight flies 3 waypoints, no dearer than shortest
    A*'s, and every leg and corner cut keeps clear by the independent judge."""
    from ecoflight_companion.bench.judge import flown_track_clear
    from ecoflight_companion.bench.trial import RunConfig, draw_endpoints, make_city

    run = RunConfig()
    city = make_city(run, 0.5, 29)
    occupancy = maps.occupancy(city, clearance_m=run.clearance_m, margin_m=run.margin_m)
    start, goal, _ = draw_endpoints(city, occupancy, run, 0.5, 29)
    model = energy.energy_model("rotorcraft")
    results = {algorithm: plan(city, start, goal, model, algorithm=algorithm, speed="auto",
                               clearance_m=run.clearance_m, margin_m=run.margin_m)
               for algorithm in ("ecoflight", "shortest")}
    ours = results["ecoflight"]
    assert len(ours.waypoints_m) == 3
    assert ours.energy_j <= results["shortest"].energy_j
    assert flown_track_clear(city.heights, city.resolution, ours.waypoints_m,
                             acceptance_radius_m=ours.acceptance_radius_m,
                             clearance_m=run.clearance_m, margin_m=run.margin_m)
