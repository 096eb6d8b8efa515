"""Kept searches (issue 16): a goal-rooted tree answers new starts at the cost of a fresh search.

Checked here: from random starts (resumed searches), from cells of an earlier
path (traced, no expansion) and next to it, the tree's path is legal, joins
the start to the goal and costs what an independent Dijkstra says, with and
without wind; on the bundled city a replan 50 m along the route and one off
it cost what a fresh A* costs, with far fewer expansions; `plan` with
`keep_searches` gives the lattice costs of a fresh plan and keeps its trees
within the budget.
"""

import numpy as np
import pytest

from ecoflight_companion import energy, maps, planning
from ecoflight_companion.planning.lattice import MOVES
from ecoflight_companion.planning import replan
from ecoflight_companion.planning.astar import integer_costs, lattice_search
from ecoflight_companion.planning.problem import make_problem
from ecoflight_companion.planning.replan import GoalTree, reversed_costs
from ecoflight_companion.planning.costs import edge_cost_table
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
    for a, b in zip(cells[:-1], cells[1:]):  # the whole box of every move is free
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
    for s, problem in zip(starts, fresh):
        table = problem.energy_table(9.0)
        kept = make_problem(city, s, goal_m, model)
        assert kept.occ is make_problem(city, s, goal_m, model).occ  # the kept occupancy
        assert kept.full_search(table).cost == pytest.approx(
            problem.full_search(table).cost, rel=1e-9)
    again = planning.plan(city, starts[0], goal_m, model, speed=9.0)
    assert again.expansions < first.expansions
    assert again.lattice_energy_j == pytest.approx(first.lattice_energy_j, rel=1e-9)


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
        for _ in range(5):
            start = tuple(free[rng.integers(len(free))])
            expected = reference_cost(occ, table, start, goal)
            found = replan.race(tree, start)
            assert found.found == np.isfinite(expected)
            if found.found:
                assert found.cost == pytest.approx(expected, rel=1e-9)
                assert_legal(occ, found.cells, start, goal)
