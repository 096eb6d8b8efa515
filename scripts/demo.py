"""The demo (`make demo`): plan across the bundled city and upload to a mock autopilot.

1. starts `sitl-mock` in the background, its home on open ground at the
   south-west corner of missions/city.npz (the map's origin);
2. runs `ecoflight-upload` with a goal across the city, to the north-east,
   which connects, plans, writes missions/demo.plan and .waypoints, backs up
   the mock's mission, uploads and reads back;
3. shows the summary and draws the path over the city into missions/demo.png
   (read back from the written .plan, so the picture is what was uploaded);
4. stops the mock.

Exit status: that of ecoflight-upload (0 when the mission is verified).
"""

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # the demo runs headless (CI, a companion computer over ssh)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ecoflight_companion import maps  # noqa: E402
from ecoflight_companion.vehicle.mission_files import read_plan  # noqa: E402
from sitl_mock import free_udp_port  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CITY = ROOT / "missions" / "city.npz"
OUT = ROOT / "missions" / "demo.plan"
PNG = ROOT / "missions" / "demo.png"
GOAL_HEIGHT_AGL_M = 30.0


def open_cell_near(city: maps.ObstacleMap, x_m: float, y_m: float) -> tuple[float, float]:
    """Centre (x, y) of the building-free cell nearest to (x_m, y_m)."""
    iy, ix = np.nonzero(city.heights <= city.ground)
    centres_x, centres_y = (ix + 0.5) * city.resolution, (iy + 0.5) * city.resolution
    k = int(np.argmin((centres_x - x_m) ** 2 + (centres_y - y_m) ** 2))
    return float(centres_x[k]), float(centres_y[k])


def program(name: str, module: str) -> list[str]:
    """The installed console script, or `python -m module` where it is not on the path."""
    script = Path(sys.executable).with_name(name)
    return [str(script)] if script.exists() else [sys.executable, "-m", module]


def draw(city: maps.ObstacleMap, plan_path: Path, png: Path) -> None:
    """The city's heights seen from above, and the uploaded mission's path."""
    mission = read_plan(plan_path)
    points = [(i.x / 1e7, i.y / 1e7) for i in mission.items if i.frame in (3, 6) and i.x != 0]
    lat, lon = np.array(points).T
    # Only the horizontal position is drawn, so any altitude will do.
    x, y, _ = maps.geodetic_to_enu(city, lat, lon, np.full_like(lat, city.origin[2]))
    width_m, depth_m, _ = city.extent_m
    figure, axes = plt.subplots(figsize=(7, 7))
    image = axes.imshow(city.heights - city.ground, origin="lower", cmap="Greys",
                        extent=(0, width_m, 0, depth_m))
    figure.colorbar(image, ax=axes, shrink=0.8, label="building height (m)")
    axes.plot(x, y, "-o", color="tab:green", markersize=4, label="EcoFlight mission")
    axes.plot(x[:1], y[:1], "^", color="tab:blue", markersize=10, label="home")
    axes.plot(x[-1:], y[-1:], "*", color="tab:red", markersize=14, label="goal")
    axes.set(xlabel="east (m)", ylabel="north (m)",
             title=f"{plan_path.name}: {mission.summary.distance_m:.0f} m, "
                   f"{mission.summary.waypoint_count} waypoints")
    axes.legend(loc="upper left")
    figure.savefig(png, dpi=100, bbox_inches="tight")
    plt.close(figure)


def main() -> int:
    city = maps.load(CITY)
    width_m, depth_m, _ = city.extent_m
    home_x, home_y = open_cell_near(city, 0.0, 0.0)
    goal_x, goal_y = open_cell_near(city, width_m - 25.0, depth_m - 25.0)
    goal_z = maps.ground_at(city, goal_x, goal_y) + GOAL_HEIGHT_AGL_M
    lat, lon, alt = maps.enu_to_geodetic(city, home_x, home_y, maps.ground_at(city, home_x, home_y))
    port = free_udp_port()

    print(f"starting sitl-mock (PX4) at {lat:.6f}, {lon:.6f} on udp 127.0.0.1:{port}")
    mock_log = tempfile.TemporaryFile(mode="w+")  # shown only if something goes wrong
    mock = subprocess.Popen(
        [*program("sitl-mock", "sitl_mock"), "--out", f"udp:127.0.0.1:{port}",
         "--flavour", "px4", "--home", f"{lat:.7f},{lon:.7f},{alt:.2f}"],
        stdout=mock_log, stderr=subprocess.STDOUT,
    )
    try:
        command = [*program("ecoflight-upload", "ecoflight_companion.cli.upload"),
                   "--map", str(CITY), "--goal", f"{goal_x:g},{goal_y:g},{goal_z:g}",
                   "--connect", f"udpin://127.0.0.1:{port}", "--out", str(OUT),
                   "--overwrite"]  # each demo replaces the last one's files
        print("$", " ".join(Path(c).name if i == 0 else c for i, c in enumerate(command)))
        code = subprocess.call(command)
    finally:
        mock.terminate()
        mock.wait(timeout=10)
    if code == 0:
        draw(city, OUT, PNG)
        print(f"path drawn in {PNG.relative_to(ROOT)}")
    else:
        mock_log.seek(0)
        print(f"the mock autopilot said:\n{mock_log.read()}", file=sys.stderr)
    return code


if __name__ == "__main__":
    os.chdir(ROOT)
    sys.exit(main())
