"""How fast the planner is: median A* time, expansions per second, peak memory, compile time.

    .venv/bin/python benchmarks/plan_speed.py            # 400x400x60 at 30/50/75 %, 1000x1000x120
    .venv/bin/python benchmarks/plan_speed.py --quick    # the 400 cities only

Each city runs in its own process so that its peak RSS is its own. Start and
goal are the lowest free voxels near opposite corners (the 1000 city:
corner to corner); the core search runs at the max-range speed of the default
rotorcraft model, and the full `plan()` (speed "auto", simplification,
baselines not included) is timed apart. Expansions per second are given by
wall time and by the process's CPU time (the fairer figure on a shared
machine). The one-off numba compile is measured in a process with an empty
cache. Quote medians.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

CASES = [(400, 400, 60, 0.30), (400, 400, 60, 0.50), (400, 400, 60, 0.75), (1000, 1000, 120, 0.50)]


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


def run_case(nx: int, ny: int, nz: int, density: float, repeats: int) -> dict:
    from ecoflight_companion import energy, maps
    from ecoflight_companion.planning import plan
    from ecoflight_companion.planning.astar import lattice_search

    city = maps.random_city(nx, ny, nz, density, seed=7)
    occ = maps.occupancy(city)
    model = energy.energy_model()
    table = model.edge_cost_table(city.resolution, city.vertical_resolution,
                                  energy.best_cruise_speed_mps(model))
    lattice_search(occ, (0, 0, nz - 1), (1, 1, nz - 1), table)  # load the compiled core
    searches, plans = [], []
    for start, goal in corner_pairs(occ, repeats * 3, seed=1):
        t0, c0 = time.perf_counter(), time.process_time()
        found = lattice_search(occ, start, goal, table)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        if not found.found:
            continue  # dense cities have pockets; take another pair
        searches.append((seconds, cpu, found.expansions))
        if len(plans) < max(1, repeats // 2):
            t0 = time.perf_counter()
            plan(city, maps.cell_to_enu(city, *start), maps.cell_to_enu(city, *goal), model)
            plans.append(time.perf_counter() - t0)
        if len(searches) == repeats:
            break
    return {
        "city": f"{nx}x{ny}x{nz} @ {density:.0%} (measured {maps.density(city):.0%})",
        "searches": len(searches),
        "median_search_s": statistics.median(s for s, _, _ in searches),
        "median_expansions": statistics.median(e for _, _, e in searches),
        "median_mexp_per_s": statistics.median(e / s / 1e6 for s, _, e in searches),
        "median_mexp_per_cpu_s": statistics.median(e / c / 1e6 for _, c, e in searches),
        "median_plan_auto_s": statistics.median(plans),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def compile_seconds() -> dict:
    """First call in a fresh process with an empty numba cache, minus a warm call."""
    code = (
        "import time, numpy as np\n"
        "t0 = time.perf_counter()\n"
        "from ecoflight_companion import maps, energy\n"
        "from ecoflight_companion.planning.astar import lattice_search\n"
        "from ecoflight_companion.waypoints import segment_is_clear\n"
        "city = maps.ObstacleMap(np.zeros((8, 8), np.float32), 1.0, ceiling_agl=8.0)\n"
        "occ = maps.occupancy(city)\n"
        "table = energy.energy_model().edge_cost_table(1.0, 1.0, 8.0)\n"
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
    parser.add_argument("--case", help=argparse.SUPPRESS)  # internal: run one case, print JSON
    args = parser.parse_args()
    if args.case:
        nx, ny, nz, density = json.loads(args.case)
        print(json.dumps(run_case(nx, ny, nz, density, args.repeats)))
        return
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    for name, seconds in compile_seconds().items():
        print(f"{name:<26}{seconds:8.2f}")
    print(f"{'city':<36}{'n':>3}{'search s':>10}{'expansions':>12}{'M exp/s':>9}"
          f"{'(CPU)':>7}{'plan auto s':>12}{'peak RSS MB':>12}")
    for case in CASES[:3] if args.quick else CASES:
        repeats = args.repeats if case[0] < 1000 else max(1, args.repeats // 2)
        done = subprocess.run(
            [sys.executable, __file__, "--case", json.dumps(case), "--repeats", str(repeats)],
            capture_output=True, text=True, check=True,
        )
        r = json.loads(done.stdout)
        print(f"{r['city']:<36}{r['searches']:>3}{r['median_search_s']:>10.2f}"
              f"{r['median_expansions']:>12.0f}{r['median_mexp_per_s']:>9.2f}"
              f"{r['median_mexp_per_cpu_s']:>7.2f}"
              f"{r['median_plan_auto_s']:>12.2f}{r['peak_rss_mb']:>12.0f}")


if __name__ == "__main__":
    main()
