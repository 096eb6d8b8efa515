"""Wall time of `ecoflight-upload` on the demo map, split into its parts.

Runs the real program (a subprocess, as a person would) against `sitl-mock`
over UDP with the demo's home and goal (scripts/demo.py), and prints one row
per run:

- start-up: interpreter, imports, argument parsing (wall time minus the rest);
- load: map, profile and the planner's checks of the goal;
- connect: MAVSDK start, heartbeat, telemetry rates, home/position/battery;
- planning: EcoFlight with the speed search, and the mission build;
- upload: backup download, upload, read-back and comparison.

The first ("cold") run imitates a fresh machine: empty bytecode cache
(PYTHONPYCACHEPREFIX) and empty numba cache (NUMBA_CACHE_DIR), so imports
compile and the planner's core is JIT-compiled. The warm runs use the
caches as they are after one priming run.

    .venv/bin/python benchmarks/upload_timing.py [--warm-runs 3] [--flavour px4]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import demo  # noqa: E402  (the demo's home, goal and program lookup: one definition)

from ecoflight_companion import maps  # noqa: E402

PARTS = ("load", "connect", "planning", "upload")


def run_once(command: list[str], env: dict[str, str]) -> dict[str, float]:
    started = time.perf_counter()
    done = subprocess.run(command, env=env, capture_output=True, text=True)
    wall_s = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"ecoflight-upload exited {done.returncode}: {done.stderr.strip()}")
    summary = json.loads(done.stdout)
    parts = {name: summary[f"{name}_ms"] / 1000.0 for name in PARTS}
    return {"wall": wall_s, "start-up": wall_s - sum(parts.values()), **parts}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warm-runs", type=int, default=3)
    parser.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4")
    args = parser.parse_args()

    city = maps.load(demo.CITY)
    width_m, depth_m, _ = city.extent_m
    home_x, home_y = demo.open_cell_near(city, 0.0, 0.0)
    goal_x, goal_y = demo.open_cell_near(city, width_m - 25.0, depth_m - 25.0)
    goal_z = maps.ground_at(city, goal_x, goal_y) + demo.GOAL_HEIGHT_AGL_M
    lat, lon, alt = maps.enu_to_geodetic(city, home_x, home_y, maps.ground_at(city, home_x, home_y))
    port = demo.free_udp_port()

    with tempfile.TemporaryDirectory() as scratch:
        mock = subprocess.Popen(
            [*demo.program("sitl-mock", "sitl_mock"), "--out", f"udp:127.0.0.1:{port}",
             "--flavour", args.flavour, "--home", f"{lat:.7f},{lon:.7f},{alt:.2f}"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        try:
            command = [*demo.program("ecoflight-upload", "ecoflight_companion.cli.upload"),
                       "--map", str(demo.CITY), "--goal", f"{goal_x:g},{goal_y:g},{goal_z:g}",
                       "--connect", f"udpin://127.0.0.1:{port}", "--json",
                       "--out", str(Path(scratch) / "missions")]
            cold_env = dict(os.environ, PYTHONPYCACHEPREFIX=str(Path(scratch) / "pycache"),
                            NUMBA_CACHE_DIR=str(Path(scratch) / "numba"))
            rows = [("cold", run_once(command, cold_env))]
            run_once(command, dict(os.environ))  # primes the project's own caches
            rows += [(f"warm {i + 1}", run_once(command, dict(os.environ)))
                     for i in range(args.warm_runs)]
        finally:
            mock.terminate()
            mock.wait(timeout=10)

    columns = ("wall", "start-up", *PARTS)
    print(f"ecoflight-upload on {demo.CITY.name} ({city.nx} x {city.ny} cells), "
          f"{args.flavour} mock, seconds")
    print(f"{'run':8}" + "".join(f"{c:>10}" for c in columns))
    for name, row in rows:
        print(f"{name:8}" + "".join(f"{row[c]:10.2f}" for c in columns))


if __name__ == "__main__":
    main()
