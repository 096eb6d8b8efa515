"""Planning time on the bundled city against an earlier tree, side by side (issue 14).

    git worktree add /tmp/base 2ab3cd3
    .venv/bin/python benchmarks/plan_time_ratio.py --base /tmp/base              # 7 plans x 3
    .venv/bin/python benchmarks/plan_time_ratio.py --base /tmp/base --profile    # + cProfile
    .venv/bin/python benchmarks/plan_time_ratio.py --base /tmp/base --tree before=/tmp/head \
        --tree after=.                           # several trees against the base, interleaved

Times the end-to-end `planning.plan(city, start, goal, energy.energy_model(),
speed="auto")` on missions/city.npz with the demo's start and goal: home on the
building-free cell nearest the south-west corner, lifted to its lowest free
layer (where the vehicle takes off to, `vehicle_position.start_from_vehicle`), and the
goal on the free cell nearest 25 m in from the north-east corner, 30 m above
the ground (scripts/demo.py). Each tree runs in its own process (PYTHONPATH set
to its root), plans once to warm up (numba compile and caches), then times
`--repeats` plans; the rounds alternate the trees so that a busy neighbour on the
shared cores hurts all alike. Wall and process CPU medians are printed with
their ratios to the base; quote the CPU one on a busy machine.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CITY = os.path.join(REPO, "missions", "city.npz")
GOAL_HEIGHT_AGL_M = 30.0

#: The child: plans on the city and prints one JSON line (times, the plan's figures).
CHILD = r"""
import cProfile, json, pstats, sys, time
import numpy as np
from ecoflight_companion import energy, maps, planning

city = maps.load(sys.argv[1])
repeats, profile = int(sys.argv[2]), sys.argv[3] == "1"

def open_cell_near(x_m, y_m):
    iy, ix = np.nonzero(city.heights <= city.ground)
    cx, cy = (ix + 0.5) * city.resolution, (iy + 0.5) * city.resolution
    k = int(np.argmin((cx - x_m) ** 2 + (cy - y_m) ** 2))
    return float(cx[k]), float(cy[k])

width_m, depth_m, _ = city.extent_m
home_x, home_y = open_cell_near(0.0, 0.0)
goal_x, goal_y = open_cell_near(width_m - 25.0, depth_m - 25.0)
goal = (goal_x, goal_y, float(maps.ground_at(city, goal_x, goal_y)) + %(agl)r)
occ = maps.occupancy(city)
ix, iy, _ = maps.enu_to_cell(city, home_x, home_y, 0.0)
start = (home_x, home_y, float(maps.cell_to_enu(city, ix, iy, int(occ.min_free_iz[iy, ix]))[2]))
model = energy.energy_model()

def once():
    return planning.plan(city, start, goal, model, speed="auto")

once()  # warm-up: numba compile, cached tables
wall, cpu = [], []
for _ in range(repeats):
    w, c = time.perf_counter(), time.process_time()
    result = once()
    wall.append(time.perf_counter() - w)
    cpu.append(time.process_time() - c)
if profile:
    profiler = cProfile.Profile()
    profiler.runcall(once)
    stats = pstats.Stats(profiler, stream=sys.stderr).sort_stats("tottime")
    stats.print_stats(30)
    stats.sort_stats("cumulative").print_stats(40)
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "energy_j": float(result.energy_j),
                  "speed_mps": float(result.cruise_speed_mps), "waypoints": len(result.waypoints_m),
                  "start": start, "goal": goal}))
""" % {"agl": GOAL_HEIGHT_AGL_M}


def run_tree(root: str, repeats: int, profile: bool) -> dict:
    """One child process planning on the city with `root` first on the path."""
    env = dict(os.environ, PYTHONPATH=root)
    command = [sys.executable, "-c", CHILD, CITY, str(repeats), "1" if profile else "0"]
    done = subprocess.run(command, env=env, cwd=root, capture_output=True, text=True, check=False)
    if done.returncode:
        sys.exit(f"{root}: {done.stderr}")
    if profile:
        print(done.stderr, file=sys.stderr)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True, help="root of the earlier tree (a git worktree)")
    parser.add_argument("--tree", action="append", metavar="NAME=ROOT",
                        help="a tree to hold against the base (repeatable; default ours=this one)")
    parser.add_argument("--repeats", type=int, default=7, help="timed plans per process")
    parser.add_argument("--rounds", type=int, default=3, help="processes per tree, interleaved")
    parser.add_argument("--profile", action="store_true", help="cProfile one plan of each tree")
    args = parser.parse_args()
    trees = {"base": os.path.abspath(args.base)}
    trees.update((name, os.path.abspath(root))
                 for name, root in (t.split("=", 1) for t in args.tree or [f"ours={REPO}"]))
    pooled = {name: {"wall_s": [], "cpu_s": []} for name in trees}
    last = {}
    for round_ in range(args.rounds):
        for name, root in trees.items():
            got = run_tree(root, args.repeats, args.profile and name != "base" and round_ == 0)
            for key in ("wall_s", "cpu_s"):
                pooled[name][key] += got[key]
            last[name] = got
    medians = {name: {key: statistics.median(values) for key, values in figures.items()}
               for name, figures in pooled.items()}
    for name, got in last.items():
        print(f"{name:>8}: wall median {medians[name]['wall_s']:.3f} s, cpu median "
              f"{medians[name]['cpu_s']:.3f} s (n={len(pooled[name]['wall_s'])}); energy "
              f"{got['energy_j']:.1f} J at {got['speed_mps']:.2f} m/s, "
              f"{got['waypoints']} waypoints")
    base = medians["base"]
    for name in trees:
        if name != "base":
            print(f"{name:>8} / base: wall {medians[name]['wall_s'] / base['wall_s']:.2f}, "
                  f"cpu {medians[name]['cpu_s'] / base['cpu_s']:.2f}")
    print(f"start {last['base']['start']}, goal {last['base']['goal']}")


if __name__ == "__main__":
    main()
