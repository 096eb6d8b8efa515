"""How fast the planner is: median A* time, expansions, cost against a reference, peak memory.

    .venv/bin/python benchmarks/plan_speed.py            # random cities, then the real maps
    .venv/bin/python benchmarks/plan_speed.py --quick    # the 400 cities only
    .venv/bin/python benchmarks/plan_speed.py --baseline /tmp/astar_old.py   # side by side

The maps: random cities (`maps.random_city`, seed 7) of 400 x 400 x 60 and
1000 x 1000 x 120 at 30/50/75 %; the bundled downtown `missions/city.npz`
(600 x 600 x 120 at 1 m); and the Malmö Möllevången OSM extract of
tests/data (ODbL, see tests/data/README.md) imported at 1 m, 1449 x 1808 x 120
(needs the `geo` extra; skipped without it). Each map and each variant runs in
its own process so that its peak RSS is its own. On the random cities start
and goal are the lowest free voxels near opposite corners (the 1000 city:
corner to corner); on the real maps the free voxels nearest (5, 5, 10 m) and
the far corner at 30 m, and from the north-west corner at 12 m to the
south-east at 40 m. The core search runs at the max-range speed of the
default rotorcraft model, and the full `plan()` (speed "auto",
simplification, baselines not included) is timed apart. The variants:

- ``new``: `planning.astar.lattice_search`, the core in the tree;
- ``ref``: the reference of issue 16, written here independently of the core:
  a textbook A* (binary heap with lazy deletion, dense voxel index, the move
  rule spelled out) with the same LP heuristic in float64 (`heuristic.heuristic_vertices`),
  breaking ties towards larger g. f is compared after quantising it to
  REF_TIE_TOLERANCE of h(start), since float f along an optimal plateau is
  not exactly constant; so this reference may be a hair off optimal, and its
  cost is the one "cost vs ref" is measured against;
- ``old`` (with ``--baseline FILE``): a copy of an earlier astar.py, loaded
  from FILE, for before/after figures in one run (its `plan()` time patches
  `problem.lattice_search`).

The replan (on the real maps): the daemon's plan from S, then its replan from
the point REPLAN_AFTER_M along the flight it planned ("along": the vehicle on
its track, which flies the kept flight on) and from REPLAN_ASIDE_M beside that
point ("aside": off the track, a search from the kept tree), each against a
fresh plan from the same point (`run_replan`).

Expansions per second are given by wall time and by the process's CPU time
(the fairer figure on a shared machine); the plan's CPU time beside its wall time shows
how much of it ran on a second core (EcoFlight's two first searches run on two threads).
The one-off numba compile is
measured in a process with an empty cache. Quote medians.
"""

from __future__ import annotations

import argparse
import heapq
import importlib.util
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
from numba import njit

CASES = [(400, 400, 60, 0.30), (400, 400, 60, 0.50), (400, 400, 60, 0.75),
         (1000, 1000, 120, 0.30), (1000, 1000, 120, 0.50), (1000, 1000, 120, 0.75),
         "city", "city2k", "malmo"]
REAL_MAPS = ("city", "city2k", "malmo")
#: How far along its planned flight the vehicle has flown when the replan is asked, m.
REPLAN_AFTER_M = 50.0
#: How far beside that point the vehicle is for the off-track replan, m.
REPLAN_ASIDE_M = 10.0
#: The kept-search budget of the replan measurement (`planning.keep_searches`), MB.
KEEP_MB = 1500.0
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: The reference's f quantum, relative to h(start): far above the float noise of f and the
#: 1e-9 shrink of the heuristic, far below any real difference in cost.
REF_TIE_TOLERANCE = 1e-8


def corner_pairs(occ, count: int, seed: int):
    """(start, goal) cells: the lowest free voxel in random windows near opposite corners."""
    rng = np.random.default_rng(seed)
    low = np.where(occ.max_free_iz >= occ.min_free_iz, occ.min_free_iz, 10**6)
    w = max(4, occ.nx // 20)
    pairs = []
    for _ in range(count):
        ox, oy = rng.integers(0, w, 2)
        a = low[oy:oy + w, ox:ox + w]
        b = low[occ.ny - oy - w:occ.ny - oy, occ.nx - ox - w:occ.nx - ox]
        ay, ax = np.unravel_index(np.argmin(a), a.shape)
        by, bx = np.unravel_index(np.argmin(b), b.shape)
        pairs.append(((int(ox + ax), int(oy + ay), int(a[ay, ax])),
                      (int(occ.nx - ox - w + bx), int(occ.ny - oy - w + by), int(b[by, bx]))))
    return pairs


# ----------------------------------------------------------------- the reference A*


@njit(cache=True)
def _ref_h(dx, dy, dz, vertices):
    best = 0.0
    for i in range(vertices.shape[0]):
        best = max(best, dx * vertices[i, 0] + dy * vertices[i, 1] + dz * vertices[i, 2])
    return best


@njit(cache=True)
def _ref_free(min_free, max_free, nz, x, y, z):
    ny, nx = min_free.shape
    if x < 0 or y < 0 or z < 0 or x >= nx or y >= ny or z >= nz:
        return False
    return min_free[y, x] <= z <= max_free[y, x]


@njit(cache=True)
def _ref_search(min_free, max_free, nz, table, moves, vertices, start, goal, g, state, quantum):
    """Textbook A*, ties towards larger g: heap of (round(f / quantum), -g, node), lazy deletion.

    state: 0 unseen, 1 open, 2 closed; parents are not kept (the cost is g at the goal).
    Returns (cost or inf, expansions).
    """
    ny, nx = min_free.shape
    layered = table.shape[0] > 1

    def index(x, y, z):
        return (z * ny + y) * nx + x

    s = index(start[0], start[1], start[2])
    t = index(goal[0], goal[1], goal[2])
    g[s] = 0.0
    state[s] = 1
    h0 = _ref_h(goal[0] - start[0], goal[1] - start[1], goal[2] - start[2], vertices)
    heap = [(np.int64(np.rint(h0 / quantum)), -0.0, np.int64(s))]
    expansions = 0
    while len(heap) > 0:
        _, neg_g, node = heapq.heappop(heap)
        if state[node] == 2 or -neg_g != g[node]:
            continue  # stale entry
        state[node] = 2
        expansions += 1
        if node == t:
            return g[node], expansions
        x = node % nx
        y = (node // nx) % ny
        z = node // (nx * ny)
        for k in range(26):
            dx, dy, dz = moves[k, 0], moves[k, 1], moves[k, 2]
            legal = True  # every voxel of {x, x+dx} x {y, y+dy} x {z, z+dz} free
            for a in range(2):
                for b in range(2):
                    for c in range(2):
                        if not _ref_free(min_free, max_free, nz, x + a * dx, y + b * dy,
                                         z + c * dz):
                            legal = False
            if not legal:
                continue
            n = index(x + dx, y + dy, z + dz)
            if state[n] == 2:
                continue
            ng = g[node] + table[z if layered else 0, k]
            if state[n] == 1 and ng >= g[n]:
                continue
            g[n] = ng
            state[n] = 1
            f = ng + _ref_h(goal[0] - x - dx, goal[1] - y - dy, goal[2] - z - dz, vertices)
            heapq.heappush(heap, (np.int64(np.rint(f / quantum)), -ng, np.int64(n)))
    return np.inf, expansions


def reference_search(occ, start, goal, table):
    """(cost, expansions) of the reference A* (see the module docstring)."""
    from ecoflight_companion.planning.lattice import MOVES
    from ecoflight_companion.planning.astar import _fresh_pages
    from ecoflight_companion.planning.heuristic import heuristic_vertices

    table = np.ascontiguousarray(np.asarray(table, dtype=np.float64).reshape(-1, 26))
    vertices = heuristic_vertices(table)
    h0 = float(max(0.0, (vertices @ (np.subtract(goal, start))).max()))
    quantum = max(h0, float(table.min())) * REF_TIE_TOLERANCE
    count = occ.nx * occ.ny * occ.nz
    g = _fresh_pages(count, np.float64)
    state = _fresh_pages(count, np.uint8)
    return _ref_search(occ.min_free_iz, occ.max_free_iz, occ.nz, table, MOVES.astype(np.int64),
                       vertices, np.asarray(start, np.int64), np.asarray(goal, np.int64), g,
                       state, quantum)


# ----------------------------------------------------------------- one case, one variant


def _load_baseline(path: str):
    name = os.path.splitext(os.path.basename(path))[0]  # numba's cache knows it by this name
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def real_map(name: str):
    """(map, label, [(start, goal) cells]) of a real map, or None if it cannot be loaded."""
    from ecoflight_companion import maps

    if name == "city":
        city = maps.load(os.path.join(REPO, "missions", "city.npz"))
        label = "missions/city.npz"
    elif name == "city2k":
        spec = importlib.util.spec_from_file_location(
            "make_city", os.path.join(REPO, "scripts", "make_city.py"))
        make_city = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(make_city)
        city = make_city.make_city(2026, size_m=2000, tower_max_m=150.0)
        label = "make_city 2 km, towers 150 m"
    else:
        try:
            from ecoflight_companion.maps.geojson_import import geojson_to_map
            from ecoflight_companion.maps.osm_buildings import read_geojson
            data = read_geojson(
                os.path.join(REPO, "tests", "data", "malmo_mollan_buildings.geojson"))
            city, _ = geojson_to_map(data, name="malmo")
        except Exception:  # noqa: BLE001 - no geo extra: skip the map
            return None
        label = "Malmö Möllevången OSM"
    occ = maps.occupancy(city)

    def free_near(x: int, y: int, z_m: float):
        iz = int(z_m / city.vertical_resolution)
        for r in range(100):
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    ix, iy = x + dx, y + dy
                    if 0 <= ix < occ.nx and 0 <= iy < occ.ny and occ.is_free(ix, iy, iz):
                        return (ix, iy, iz)
        raise RuntimeError("no free voxel near the corner")

    pairs = [(free_near(5, 5, 10), free_near(occ.nx - 9, occ.ny - 8, 30)),
             (free_near(5, occ.ny - 8, 12), free_near(occ.nx - 9, 5, 40))]
    return city, occ, f"{label} {occ.nx}x{occ.ny}x{occ.nz}", pairs


def run_case(case, repeats: int, variant: str, baseline: str | None) -> dict | None:
    from ecoflight_companion import energy, maps
    from ecoflight_companion.planning import plan, problem
    from ecoflight_companion.planning.costs import edge_cost_table
    from ecoflight_companion.planning.astar import lattice_search

    if variant == "old":
        lattice_search = _load_baseline(baseline).lattice_search
        problem.lattice_search = lattice_search  # plan() then runs the old core too
    if isinstance(case, str):
        loaded = real_map(case)
        if loaded is None:
            return None
        city, occ, label, pairs = loaded
        pairs = pairs * repeats  # each route again: the median of its repeats
    else:
        nx, ny, nz, density = case
        city = maps.random_city(nx, ny, nz, density, seed=7)
        occ = maps.occupancy(city)
        label = f"{nx}x{ny}x{nz} @ {density:.0%} (measured {maps.density(city):.0%})"
        pairs = corner_pairs(occ, repeats * 3, seed=1)
    nz = occ.nz
    model = energy.energy_model()
    table = edge_cost_table(model, city.resolution, city.vertical_resolution,
                                  energy.best_cruise_speed_mps(model))
    lattice_search(occ, (0, 0, nz - 1), (1, 1, nz - 1), table)  # load the compiled core
    if variant != "ref":  # and everything plan() compiles (waypoints, energy), on a small map
        block = np.zeros((12, 12), np.float32)
        block[4:8, 4:8] = 6.0
        plan(maps.ObstacleMap(block, 1.0, ceiling_agl=12.0), (1.5, 1.5, 3.5), (10.5, 10.5, 3.5),
             model)
    if variant == "ref":
        reference_search(occ, (0, 0, nz - 1), (1, 1, nz - 1), table)
    searches, plans, plan_cpu, same = [], [], [], True
    wanted = len(pairs) if isinstance(case, str) else repeats
    # real maps: every route, each repeat (the median is over both routes' plans)
    plan_count = len(pairs) if isinstance(case, str) else max(1, repeats // 2)
    for start, goal in pairs:
        t0, c0 = time.perf_counter(), time.process_time()
        if variant == "ref":
            cost, expansions = reference_search(occ, start, goal, table)
            found = np.isfinite(cost)
        else:
            result = lattice_search(occ, start, goal, table)
            cost, expansions, found = result.cost, result.expansions, result.found
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        if not found:
            continue  # dense cities have pockets; take another pair
        if variant != "ref" and len(searches) == 0:  # the same search again: the same path?
            again = lattice_search(occ, start, goal, table)
            same = bool(np.array_equal(again.cells, result.cells)) and again.cost == cost
        searches.append((seconds, cpu, int(expansions), float(cost)))
        if variant != "ref" and len(plans) < plan_count:
            t0, c0 = time.perf_counter(), time.process_time()
            plan(city, maps.cell_to_enu(city, *start), maps.cell_to_enu(city, *goal), model)
            plans.append(time.perf_counter() - t0)
            plan_cpu.append(time.process_time() - c0)
        if len(searches) == wanted:
            break
    return {
        "city": label,
        "variant": variant,
        "searches": len(searches),
        "expansions": [e for _, _, e, _ in searches],
        "costs": [c for _, _, _, c in searches],
        "median_search_s": statistics.median(s for s, _, _, _ in searches),
        "median_expansions": statistics.median(e for _, _, e, _ in searches),
        "median_mexp_per_s": statistics.median(e / s / 1e6 for s, _, e, _ in searches),
        "median_mexp_per_cpu_s": statistics.median(e / c / 1e6 for _, c, e, _ in searches),
        "median_plan_auto_s": statistics.median(plans) if plans else float("nan"),
        "median_plan_auto_cpu_s": statistics.median(plan_cpu) if plan_cpu else float("nan"),
        "same_path_twice": same,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def point_along(waypoints_m: np.ndarray, distance_m: float) -> np.ndarray:
    """The point `distance_m` along the polyline (its end if shorter)."""
    legs = np.linalg.norm(np.diff(waypoints_m, axis=0), axis=1)
    done = np.concatenate([[0.0], np.cumsum(legs)])
    if distance_m >= done[-1]:
        return waypoints_m[-1].copy()
    i = int(np.searchsorted(done, distance_m, side="right")) - 1
    return waypoints_m[i] + (waypoints_m[i + 1] - waypoints_m[i]) * (distance_m - done[i]) / legs[i]


def point_aside(occ, city, waypoints_m: np.ndarray, distance_m: float) -> np.ndarray:
    """A free point REPLAN_ASIDE_M beside the flight (level, square to its leg) `distance_m`
    along it: a vehicle blown off its track."""
    from ecoflight_companion import maps

    on = point_along(waypoints_m, distance_m)
    done = np.cumsum(np.linalg.norm(np.diff(waypoints_m, axis=0), axis=1))
    i = min(int(np.searchsorted(done, distance_m)), len(done) - 1)
    leg = waypoints_m[i + 1] - waypoints_m[i]
    square = np.array([-leg[1], leg[0], 0.0]) / max(float(np.hypot(leg[0], leg[1])), 1e-9)
    for side in (1.0, -1.0, 1.5, -1.5, 2.0, -2.0):
        here = on + side * REPLAN_ASIDE_M * square
        if occ.is_free(*maps.enu_to_cell(city, *here)):
            return here
    raise RuntimeError("no free point beside the flight")


def run_replan(case: str, repeats: int) -> dict | None:
    """The daemon's replan after REPLAN_AFTER_M of flight, fresh against kept searches.

    For each route: the daemon's plan S -> G (in a process keeping searches,
    `planning.keep_searches`, as the daemon's worker does: the flight its vehicle flies).
    Two replan points: A, REPLAN_AFTER_M along that flight ("along": on its track), and
    B, REPLAN_ASIDE_M beside A ("aside": off the track, the replan searches). Each repeat
    times plan(X -> G) with nothing kept (fresh), then, keeping searches, plan(S -> G)
    and the timed replan plan(X -> G). Search level: the first search of an automatic
    plan from X (its table at the rounded max-range speed), by a fresh `lattice_search`
    and as a kept search answers it (`replan.race`: the goal tree kept from S, or a
    forward search that beats it), with both costs. (The plans' flown energies differ a
    little: the replan keeps the last plan's route, the fresh plan chooses again.)
    """
    from ecoflight_companion import energy, maps, planning
    from ecoflight_companion.planning import plan
    from ecoflight_companion.planning.astar import lattice_search
    from ecoflight_companion.planning.problem import make_problem
    from ecoflight_companion.planning.replan import GoalTree, race, search_speed_mps

    loaded = real_map(case)
    if loaded is None:
        return None
    city, occ, label, pairs = loaded
    model = energy.energy_model()
    rows = []
    for route, (start, goal) in enumerate(pairs):
        s_m, g_m = maps.cell_to_enu(city, *start), maps.cell_to_enu(city, *goal)
        planning.keep_searches(KEEP_MB)
        flown = plan(city, s_m, g_m, model)
        along = point_along(flown.waypoints_m, REPLAN_AFTER_M)
        for where, x_m in (("along", along),
                           ("aside", point_aside(occ, city, flown.waypoints_m, REPLAN_AFTER_M))):
            fresh_s, kept_s, same_cost = [], [], []
            for _ in range(repeats):
                planning.keep_searches(0)
                t0 = time.perf_counter()
                fresh = plan(city, x_m, g_m, model)
                fresh_s.append(time.perf_counter() - t0)
                planning.keep_searches(KEEP_MB)
                plan(city, s_m, g_m, model)
                t0 = time.perf_counter()
                kept = plan(city, x_m, g_m, model)
                kept_s.append(time.perf_counter() - t0)
                same_cost.append((kept.energy_j - fresh.energy_j) / fresh.energy_j)
            held = planning.kept_searches()
            planning.keep_searches(0)
            problem = make_problem(city, x_m, g_m, model)
            (sx, sy, _), (gx, gy, _) = problem.start_cell, problem.goal_cell
            heading = float(np.degrees(np.arctan2(gx - sx, gy - sy)))
            table = problem.energy_table(search_speed_mps(
                energy.best_cruise_speed_mps(model, problem.wind, heading), model))
            t0 = time.perf_counter()
            direct = lattice_search(problem.occ, problem.start_cell, problem.goal_cell, table)
            direct_s = time.perf_counter() - t0
            tree = GoalTree(problem.occ, problem.goal_cell, table)
            race(tree, make_problem(city, s_m, g_m, model).start_cell)  # as the first plan does
            t0 = time.perf_counter()
            again = race(tree, problem.start_cell)
            again_s = time.perf_counter() - t0
            rows.append({
                "route": route + 1, "where": where,
                "fresh_plan_s": statistics.median(fresh_s),
                "replan_s": statistics.median(kept_s),
                "plan_energy_gap": max(same_cost, key=abs), "search_s": direct_s,
                "kept_search_s": again_s, "replan_expansions": kept.expansions,
                "search_expansions": direct.expansions, "kept_expansions": again.expansions,
                "search_cost_gap": abs(again.cost - direct.cost) / direct.cost,
                "kept_mb": held["tree_bytes"] / 1e6, "kept_trees": held["trees"],
            })
    return {"city": label, "variant": "replan", "routes": rows, "repeats": repeats,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def compile_seconds() -> dict:
    """First call in a fresh process with an empty numba cache, minus a warm call."""
    code = (
        "import time, numpy as np\n"
        "t0 = time.perf_counter()\n"
        "from ecoflight_companion import maps, energy\n"
        "from ecoflight_companion.planning.astar import lattice_search\n"
        "from ecoflight_companion.planning.costs import edge_cost_table\n"
        "from ecoflight_companion.planning.clearance import segment_is_clear\n"
        "city = maps.ObstacleMap(np.zeros((8, 8), np.float32), 1.0, ceiling_agl=8.0)\n"
        "occ = maps.occupancy(city)\n"
        "table = edge_cost_table(energy.energy_model(), 1.0, 1.0, 8.0)\n"
        "t1 = time.perf_counter(); lattice_search(occ, (0, 0, 3), (7, 7, 3), table)\n"
        "segment_is_clear(occ, (0, 0, 3), (7, 7, 3)); t2 = time.perf_counter()\n"
        "lattice_search(occ, (0, 0, 3), (7, 7, 3), table); t3 = time.perf_counter()\n"
        "print(t2 - t1 - (t3 - t2))\n"
    )
    out = {}
    with tempfile.TemporaryDirectory() as empty:
        for name, env in (("compile_s (empty cache)", {"NUMBA_CACHE_DIR": empty}),
                          ("load_s (warm cache)", {"NUMBA_CACHE_DIR": empty})):
            done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                  env=os.environ | env, check=True)
            out[name] = float(done.stdout.strip())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the 400 x 400 x 60 cities")
    parser.add_argument("--repeats", type=int, default=5, help="searches per city (median)")
    parser.add_argument("--baseline", metavar="ASTAR_PY",
                        help="a copy of an earlier planning/astar.py to run side by side")
    parser.add_argument("--no-reference", action="store_true",
                        help="skip the reference A* (ties towards larger g)")
    parser.add_argument("--no-compile", action="store_true", help="skip the compile timing")
    parser.add_argument("--no-replan", action="store_true",
                        help="skip the replan measurement on the real maps")
    parser.add_argument("--only", metavar="CASE", action="append",
                        help="only this case (e.g. city2k; repeatable); of the real maps, "
                        "only these are replanned")
    parser.add_argument("--json", metavar="FILE", help="also write every record to FILE")
    parser.add_argument("--case", help=argparse.SUPPRESS)  # internal: run one case, print JSON
    parser.add_argument("--variant", default="new", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        case = json.loads(args.case)
        print(json.dumps(run_replan(case, args.repeats) if args.variant == "replan"
                         else run_case(case, args.repeats, args.variant, args.baseline)))
        return
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    if not args.no_compile:
        for name, seconds in compile_seconds().items():
            print(f"{name:<26}{seconds:8.2f}")
    variants = (["old"] if args.baseline else []) + ["new"] + ([] if args.no_reference else ["ref"])
    print(f"{'city':<36}{'variant':>8}{'n':>3}{'search s':>10}{'expansions':>12}{'M exp/s':>9}"
          f"{'(CPU)':>7}{'plan auto s':>12}{'(CPU)':>7}{'peak RSS MB':>12}{'cost vs ref':>12}"
          f"{'exp/ref max':>12}{'repeat':>7}")
    records = []
    cases = CASES[:3] if args.quick else CASES
    if args.only:
        cases = [c for c in cases if (c if isinstance(c, str) else "x".join(map(str, c[:3]))
                                      + f"@{c[3]:g}") in args.only]
    for case in cases:
        small = isinstance(case, str) or case[0] < 1000
        repeats = args.repeats if small else max(1, args.repeats // 2)
        if isinstance(case, str):
            repeats = max(1, args.repeats // 2)  # two routes, each this many times
        rows = {}
        for variant in variants:
            command = [sys.executable, __file__, "--case", json.dumps(case), "--repeats",
                       str(repeats), "--variant", variant]
            if args.baseline:
                command += ["--baseline", args.baseline]
            done = subprocess.run(command, capture_output=True, text=True, check=True)
            rows[variant] = json.loads(done.stdout)
        if any(r is None for r in rows.values()):
            print(f"{case}: skipped (cannot load the map)")
            continue
        ref = rows.get("ref")
        for variant, r in rows.items():
            records.append(r)
            if ref and ref["searches"] == r["searches"]:
                gap = max(abs(c - rc) / rc for c, rc in zip(r["costs"], ref["costs"], strict=True))
                ratio = max(e / re for e, re in
                            zip(r["expansions"], ref["expansions"], strict=True))
                vs_ref, exp_ref = f"{gap:12.1e}", f"{ratio:12.3f}"
            else:
                vs_ref = exp_ref = f"{'-':>12}"
            repeat = "-" if variant == "ref" else ("same" if r["same_path_twice"] else "DIFF")
            print(f"{r['city']:<36.36}{variant:>8}{r['searches']:>3}{r['median_search_s']:>10.3f}"
                  f"{r['median_expansions']:>12.0f}{r['median_mexp_per_s']:>9.2f}"
                  f"{r['median_mexp_per_cpu_s']:>7.2f}{r['median_plan_auto_s']:>12.2f}"
                  f"{r['median_plan_auto_cpu_s']:>7.2f}"
                  f"{r['peak_rss_mb']:>12.0f}{vs_ref}{exp_ref}{repeat:>7}", flush=True)
    if not (args.quick or args.no_replan):
        print(f"\nreplan after {REPLAN_AFTER_M:g} m along the daemon's flight, and "
              f"{REPLAN_ASIDE_M:g} m aside of there (plans: medians of {args.repeats // 2 or 1}"
              "; searches: the first search of a fresh plan from there)")
        print(f"{'city':<36}{'route':>6}{'where':>6}{'fresh plan s':>13}{'replan s':>9}"
              f"{'ratio':>7}{'E gap':>9}{'its exp':>8}{'search s':>9}{'kept s':>8}"
              f"{'expansions':>11}{'kept':>7}{'cost gap':>9}{'kept MB':>8}{'RSS MB':>7}")
        for case in [c for c in REAL_MAPS if not args.only or c in args.only]:
            command = [sys.executable, __file__, "--case", json.dumps(case), "--repeats",
                       str(max(1, args.repeats // 2)), "--variant", "replan"]
            r = json.loads(subprocess.run(command, capture_output=True, text=True,
                                          check=True).stdout)
            if r is None:
                print(f"{case}: skipped (cannot load the map)")
                continue
            records.append(r)
            for row in r["routes"]:
                print(f"{r['city']:<36.36}{row['route']:>6}{row['where']:>6}"
                      f"{row['fresh_plan_s']:>13.3f}"
                      f"{row['replan_s']:>9.3f}{row['replan_s'] / row['fresh_plan_s']:>7.2f}"
                      f"{row['plan_energy_gap']:>9.1e}{row['replan_expansions']:>8}"
                      f"{row['search_s']:>9.3f}{row['kept_search_s']:>8.4f}"
                      f"{row['search_expansions']:>11}{row['kept_expansions']:>7}"
                      f"{row['search_cost_gap']:>9.1e}{row['kept_mb']:>8.0f}"
                      f"{r['peak_rss_mb']:>7.0f}", flush=True)
    if args.json:
        with open(args.json, "w") as out:
            json.dump(records, out, indent=1)


if __name__ == "__main__":
    main()
