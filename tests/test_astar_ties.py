"""The A* core's order (issue 16): exact integer keys, ties towards larger g, a fixed total order.

Checked here: the cost is the float optimum (an independent scipy Dijkstra) to
1e-9 relative, with and without wind; the search expands no more nodes than a
textbook A* that breaks ties towards larger g; in open space it expands one
node per cell of the path; the same call gives the same path every time; the
path is a function of the order alone (a plain heapq A* on the same keys
expands the same nodes and returns the same path); and the heuristic (the LP
bound with its group corrections) is admissible against the integer program
and exactly consistent.
"""

import heapq

import numpy as np
import pytest
from scipy.optimize import Bounds, LinearConstraint, linprog, milp
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from ecoflight_companion import energy, maps
from ecoflight_companion.planning.lattice import MOVES
from ecoflight_companion.planning import astar
from ecoflight_companion.planning.astar import integer_costs, lattice_search
from ecoflight_companion.planning.heuristic import (
    group_corrections,
    heuristic_vertices,
    integer_octant_vertices,
)
from ecoflight_companion.planning.costs import edge_cost_table

MODELS = {name: energy.energy_model(name) for name in ("rotorcraft", "paper")}
WINDS = [None, (3.0, -2.0), energy.Wind(4.0, 1.5, reference_height_m=5.0, shear_exponent=0.3)]
MOVES64 = MOVES.astype(np.int64)


def legal_moves(occ, cell):
    """(k, next cell) of every legal move from cell: the whole box of the move is free."""
    x, y, z = cell
    for k, (dx, dy, dz) in enumerate(MOVES64):
        xs, ys, zs = np.meshgrid([x, x + dx], [y, y + dy], [z, z + dz], indexing="ij")
        if np.all(occ.is_free(xs, ys, zs)):
            yield k, (x + dx, y + dy, z + dz)


def dijkstra_cost(occ, table, start, goal):
    """scipy Dijkstra over every legal edge (the move rule, written out again)."""
    nx, ny, nz = occ.nx, occ.ny, occ.nz
    iz, iy, ix = (a.ravel() for a in np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx),
                                                  indexing="ij"))

    def index(x, y, z):
        return (y * nx + x) * nz + z

    table = np.asarray(table).reshape(-1, 26)
    rows, cols, weights = [], [], []
    for k, (dx, dy, dz) in enumerate(MOVES64):
        legal = np.ones(ix.shape, bool)
        for a in {0, dx}:
            for b in {0, dy}:
                for c in {0, dz}:
                    legal &= occ.is_free(ix + a, iy + b, iz + c)
        rows.append(index(ix[legal], iy[legal], iz[legal]))
        cols.append(index(ix[legal] + dx, iy[legal] + dy, iz[legal] + dz))
        layer = iz[legal] if table.shape[0] > 1 else np.zeros(int(legal.sum()), np.int64)
        weights.append(table[layer, k])
    n = nx * ny * nz
    graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(n, n)).tocsr()
    return dijkstra(graph, indices=index(*start))[index(*goal)]


def heapq_astar(occ, start, goal, table, key):
    """A plain A* (heapq, lazy deletion, no reopening) ordered by key(f, g, h, cell).

    Returns (cells start..goal, expansions) or (None, expansions). f, g, h come in
    whatever arithmetic `table` and `h_of` use; parents are the first found of equal g.
    """
    start, goal = tuple(int(v) for v in start), tuple(int(v) for v in goal)
    layered = table.shape[0] > 1
    g, parent, closed = {start: 0}, {start: None}, set()
    h0 = key.h(np.subtract(goal, start))
    heap = [(key(h0, 0, h0, start), start)]
    expansions = 0
    while heap:
        _, cell = heapq.heappop(heap)
        if cell in closed:
            continue
        closed.add(cell)
        expansions += 1
        if cell == goal:
            path = [cell]
            while parent[path[-1]] is not None:
                path.append(parent[path[-1]])
            return np.array(path[::-1]), expansions
        for k, nxt in legal_moves(occ, cell):
            if nxt in closed:
                continue
            ng = g[cell] + table[cell[2] if layered else 0, k]
            if nxt in g and ng >= g[nxt]:
                continue
            g[nxt], parent[nxt] = ng, cell
            h = key.h(np.subtract(goal, nxt))
            heapq.heappush(heap, (key(ng + h, ng, h, nxt), nxt))
    return None, expansions


def integer_heuristic(int_table):
    """The core's h(d) in Python ints, from its tables: LP rows of d's octant, group terms."""
    rows = [v.astype(object) for v in integer_octant_vertices(int_table)]
    q, w, corr = group_corrections(int_table)
    w, corr = w.astype(object), corr.astype(object)

    def h(d):
        d = [int(v) for v in d]
        o = 4 * (d[0] < 0) + 2 * (d[1] < 0) + (d[2] < 0)
        best = max(0, max(d[0] * y[0] + d[1] * y[1] + d[2] * y[2] for y in rows[o]))
        e = ((d[0] % q) * q + d[1] % q) * q + d[2] % q
        for y, c in zip(w, corr, strict=True):
            best = max(best, d[0] * y[0] + d[1] * y[1] + d[2] * y[2] + c[e])
        return best

    return h


class CoreOrder:
    """The core's own key, in its integers: (f, h to 2**-30 of h(start), brick-order index)."""

    def __init__(self, occ, int_table, start, goal):
        self.h = integer_heuristic(int_table)
        self.shift = max(0, self.h(np.subtract(goal, start)).bit_length() - 30)
        box = astar.full_box(occ)
        bricks = [-(-(box[2 * i + 1] - box[2 * i]) // 8) for i in range(3)]
        self.sbx, self.sby = (bricks[0] - 1).bit_length(), (bricks[1] - 1).bit_length()

    def __call__(self, f, g, h, cell):
        node = int(astar._flat(cell[0], cell[1], cell[2], self.sbx, self.sby))
        return (int(f), min(h >> self.shift, 2**32 - 1), node)


class LargerG:
    """A textbook float A* key: f quantised to 1e-8 of h(start), then larger g."""

    def __init__(self, table, start, goal):
        self.vertices = heuristic_vertices(table)
        self.quantum = max(self.h(np.subtract(goal, start)), table.min()) * 1e-8

    def h(self, d):
        return max(0.0, float((self.vertices @ d).max()))

    def __call__(self, f, g, h, cell):
        return (round(f / self.quantum), -g, cell)


def random_cases(count, seed):
    """(occ, start, goal, table) with start and goal connected, winds and models mixed."""
    rng = np.random.default_rng(seed)
    made = 0
    while made < count:
        density = (0.15, 0.3, 0.45, 0.6)[made % 4]
        size = int(rng.integers(10, 18))
        city = maps.random_city(size, size + 2, 10, density, seed=int(rng.integers(1 << 30)),
                                footprint_cells=(1, 3))
        occ = maps.occupancy(city, clearance_m=1.0, margin_m=0.0)
        iz, iy, ix = np.meshgrid(np.arange(occ.nz), np.arange(occ.ny), np.arange(occ.nx),
                                 indexing="ij")
        free = occ.is_free(ix, iy, iz)
        cells = np.column_stack([ix[free], iy[free], iz[free]])
        if len(cells) < 2:
            continue
        start, goal = cells[rng.choice(len(cells), 2, replace=False)]
        model = MODELS[("rotorcraft", "paper")[made % 2]]
        wind = WINDS[(made // 2) % 3]
        table = edge_cost_table(model, 1.0, 1.0, float(rng.uniform(2.0, 12.0)), wind, nz=occ.nz)
        table = np.asarray(table).reshape(-1, 26)
        if not np.isfinite(dijkstra_cost(occ, table, start, goal)):
            continue
        made += 1
        yield occ, start, goal, table


# ----------------------------------------------------------------- cost


@pytest.mark.parametrize("seed", [1, 2])
def test_cost_is_the_float_optimum_with_and_without_wind(seed):
    for occ, start, goal, table in random_cases(24, seed):
        expected = dijkstra_cost(occ, table, start, goal)
        core = lattice_search(occ, start, goal, table)
        assert core.cost == pytest.approx(expected, rel=1e-9)
        assert np.array_equal(core.cells[0], start) and np.array_equal(core.cells[-1], goal)
        layers = core.cells[:-1, 2] if table.shape[0] > 1 else 0
        steps = np.diff(core.cells.astype(np.int64), axis=0)
        k = (steps[:, 0] + 1) * 9 + (steps[:, 1] + 1) * 3 + (steps[:, 2] + 1)
        k = np.where(k > 13, k - 1, k)
        assert core.cost == pytest.approx(float(table[layers, k].sum()), rel=1e-12)
        plain = lattice_search(occ, start, goal, table, heuristic=False)
        assert plain.cost == pytest.approx(expected, rel=1e-9)
        assert core.expansions <= plain.expansions


def test_a_city_of_random_blocks_costs_what_dijkstra_says():
    city = maps.random_city(40, 36, 16, 0.35, seed=21)
    occ = maps.occupancy(city, clearance_m=1.0, margin_m=0.0)
    low = np.where(occ.max_free_iz >= occ.min_free_iz, occ.min_free_iz, 10**6)
    start = (1, 1, int(low[1, 1]) + 1)
    goal = (38, 34, int(low[34, 38]) + 1)
    for wind in WINDS:
        table = edge_cost_table(MODELS["rotorcraft"], 1.0, 1.0, 9.0, wind, nz=occ.nz)
        expected = dijkstra_cost(occ, table, start, goal)
        assert np.isfinite(expected)
        assert lattice_search(occ, start, goal, table).cost == pytest.approx(expected, rel=1e-9)


# ----------------------------------------------------------------- expansions


def test_no_more_expansions_than_a_star_with_ties_towards_larger_g():
    for occ, start, goal, table in random_cases(16, seed=3):
        core = lattice_search(occ, start, goal, table)
        key = LargerG(table, start, goal)
        cells, expansions = heapq_astar(occ, start, goal, table, key)
        assert core.expansions <= expansions
        steps = [_move(a, b) for a, b in zip(cells[:-1], cells[1:], strict=True)]
        reference = float(table[cells[:-1, 2] if table.shape[0] > 1 else 0, steps].sum())
        assert core.cost <= reference * (1 + 1e-9)


def _move(a, b):
    d = np.subtract(b, a)
    return int(np.flatnonzero(np.all(MOVES64 == d, axis=1))[0])


def open_map():
    """60 x 40 cells, nothing standing, 12 layers free."""
    city = maps.ObstacleMap(np.zeros((40, 60), np.float32), 1.0, ceiling_agl=12.0)
    return maps.occupancy(city, clearance_m=0.0, margin_m=0.0)


def test_open_map_expands_one_node_per_cell():
    """No wind or a constant wind: the heuristic is the open-space cost, every pair."""
    occ = open_map()
    rng = np.random.default_rng(5)
    lp_short = 0
    for name in ("rotorcraft", "paper"):
        for wind in (None, (3.0, -2.0)):
            for speed in (3.0, 8.0, 12.0):
                table = edge_cost_table(MODELS[name], 1.0, 1.0, speed, wind)
                vertices = heuristic_vertices(table)
                for _ in range(12):
                    start = (int(rng.integers(60)), int(rng.integers(40)), int(rng.integers(12)))
                    goal = (int(rng.integers(60)), int(rng.integers(40)), int(rng.integers(12)))
                    found = lattice_search(occ, start, goal, table)
                    assert found.expansions == len(found.cells)
                    bound = max(0.0, float((vertices @ np.subtract(goal, start)).max()))
                    lp_short += found.cost > bound * (1 + 2e-9)
    assert lp_short >= 5  # pairs where the LP bound alone falls short: the corrections work


def test_the_issue_open_map_58_cells():
    occ = open_map()
    table = edge_cost_table(MODELS["rotorcraft"], 
        1.0, 1.0, energy.best_cruise_speed_mps(MODELS["rotorcraft"]))
    found = lattice_search(occ, (0, 0, 5), (57, 39, 6), table)
    assert len(found.cells) == 58 and found.expansions == 58


# ----------------------------------------------------------------- determinism


def test_same_path_every_call():
    for occ, start, goal, table in random_cases(6, seed=4):
        first = lattice_search(occ, start, goal, table)
        for _ in range(3):
            again = lattice_search(occ, start, goal, table)
            assert np.array_equal(again.cells, first.cells)
            assert again.cost == first.cost and again.expansions == first.expansions


def test_the_path_is_a_function_of_the_order_not_of_the_heap():
    """A heapq A* with the core's keys (f, h, index) expands the same nodes, same path."""
    for occ, start, goal, table in random_cases(8, seed=6):
        core = lattice_search(occ, start, goal, table)
        int_table = integer_costs(table)
        cells, expansions = heapq_astar(occ, start, goal, int_table,
                                        CoreOrder(occ, int_table, start, goal))
        assert expansions == core.expansions
        assert np.array_equal(cells, core.cells)


def test_open_map_ties_pick_one_path_among_many():
    """Level flight along a diagonal band: many equal-cost paths, always the same one."""
    occ = open_map()
    table = edge_cost_table(MODELS["paper"], 1.0, 1.0, 6.0)
    paths = {lattice_search(occ, (2, 3, 4), (50, 20, 4), table).cells.tobytes() for _ in range(3)}
    assert len(paths) == 1


# ----------------------------------------------------------------- the integer heuristic


def test_integer_heuristic_is_the_lp_bound_and_exactly_consistent():
    rng = np.random.default_rng(7)
    for _ in range(5):
        costs = integer_costs(rng.uniform(0.3, 4.0, 26), bits=30)
        vertices = integer_octant_vertices(costs)

        def h(d, vertices=vertices):
            o = 4 * (d[0] < 0) + 2 * (d[1] < 0) + (d[2] < 0)
            return max(0, int((vertices[o] @ d).max()))

        for _ in range(25):
            d = rng.integers(-9, 10, 3)
            lp = linprog(costs.astype(float), A_eq=MOVES.T.astype(float), b_eq=d,
                         bounds=(0, None)).fun
            assert h(d) <= lp * (1 + 1e-12)
            assert h(d) == pytest.approx(lp, rel=1e-9, abs=1)
            for k in range(26):  # h(n) <= c_k + h(n') for the move n -> n' = n + m_k
                assert h(d) <= costs[k] + h(d - MOVES64[k])
        assert h(np.zeros(3, np.int64)) == 0


def test_quantised_costs_are_exact_and_monotone():
    table = edge_cost_table(MODELS["rotorcraft"], 1.0, 1.0, 7.0, WINDS[2], nz=10)
    q = integer_costs(table)
    assert q.dtype == np.int64 and np.all(q % 12 == 0) and q.max() == 12 * 2**astar.COST_BITS
    order = np.argsort(table, axis=None, kind="stable")
    assert np.all(np.diff(q.ravel()[order]) >= 0)
    assert np.allclose(q / 12 / 2**astar.COST_BITS * table.max(), table, rtol=1e-11, atol=0)
    with pytest.raises(ValueError):
        integer_costs(np.r_[np.ones(25), 0.0])


def test_a_g_score_near_overflow_reruns_at_lower_precision(monkeypatch):
    occ = open_map()
    table = edge_cost_table(MODELS["paper"], 1.0, 1.0, 6.0, (2.0, 1.0))
    normal = lattice_search(occ, (1, 2, 3), (55, 37, 9), table)
    calls = []
    search_box = astar._search_box

    def counted(*args):
        calls.append(args[-2])  # g_limit
        return search_box(*args)

    monkeypatch.setattr(astar, "_search_box", counted)
    monkeypatch.setattr(astar, "_G_LIMIT", 10**6)  # far below any g here
    rerun = lattice_search(occ, (1, 2, 3), (55, 37, 9), table)
    assert calls == [10**6, 1 << 62]  # stopped, then searched again at lower precision
    assert rerun.found and rerun.cost == pytest.approx(normal.cost, rel=1e-7)


def test_group_corrections_are_admissible_and_exactly_consistent():
    rng = np.random.default_rng(8)
    tables = [edge_cost_table(MODELS["rotorcraft"], 1.0, 1.0, 8.0),
              edge_cost_table(MODELS["rotorcraft"], 1.0, 1.0, 3.0, (3.0, -2.0)),
              edge_cost_table(MODELS["paper"], 1.0, 1.0, 10.0, WINDS[2], nz=10),
              rng.uniform(0.3, 4.0, 26)]
    corrected = 0
    for table in tables:
        costs = integer_costs(table, bits=30)
        cmin = costs.reshape(-1, 26).min(axis=0)
        h = integer_heuristic(costs)
        q, w, corr = group_corrections(costs)
        assert q in (1, 2, 3, 4, 6, 12) and np.all(corr >= 0)
        lp_rows = integer_octant_vertices(costs)
        for _ in range(30):
            d = rng.integers(-8, 9, 3)
            ilp = milp(cmin.astype(float), integrality=np.ones(26), bounds=Bounds(0, np.inf),
                       constraints=LinearConstraint(MOVES.T.astype(float), d, d)).fun
            assert h(d) <= round(ilp)  # the open-space lattice cost, an integer here
            o = 4 * (d[0] < 0) + 2 * (d[1] < 0) + (d[2] < 0)
            corrected += h(d) > max(0, int((lp_rows[o] @ d).max()))
            for k in range(26):
                assert h(d) <= cmin[k] + h(d - MOVES64[k])
        assert h(np.zeros(3, np.int64)) == 0
    assert corrected > 0
