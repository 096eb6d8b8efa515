"""Predicted against flown: missions across the bundled city on the real SITL autopilots.

Each mission boots a fresh SITL (ArduCopter SITL or PX4 SIH, from ../shared, at
5x simulated time) with its home at the city's south-west corner, runs the
real ecoflight-upload --start-mission to a goal on a street crossing, and
compares what the planner predicted (mission duration and energy, take-off
and landing included) with what the vehicle did: the flight's duration on
the vehicle's own clock (time_boot_ms) and, for ArduCopter, the energy its
battery model counted (BATTERY_STATUS.energy_consumed). PX4's simulated
battery does not follow the flight's power, so it checks durations only.

    .venv/bin/python benchmarks/sitl_flights.py [--flavour ardupilot|px4|both]
                                                [--out docs/results/sitl_flights]

writes OUT.jsonl (one object per flight), OUT.md (the table) and OUT.png
(predicted against flown duration and energy), and prints the table.
"""

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "sitl"))

from autopilots import CITY, STARTERS, home_of, missing  # noqa: E402

from ecoflight_companion.service import upload_flow, upload_request, upload_result  # noqa: E402
from ecoflight_companion.errors import EcoFlightError  # noqa: E402

PROFILES = {"ardupilot": "arducopter-sitl", "px4": "px4-sih"}
# Street crossings of missions/city.npz (open ground to land on), near and far,
# at the energy-best speed and at two fixed ones.
MISSIONS = (
    ((125.5, 101.5, 20.0), "auto"),
    ((230.5, 212.5, 30.0), "auto"),
    ((330.5, 331.5, 30.0), "auto"),
    ((330.5, 331.5, 30.0), 6.0),
    ((330.5, 331.5, 30.0), 9.0),
    ((230.5, 101.5, 45.0), "auto"),
    ((125.5, 331.5, 25.0), 8.0),
    ((450.5, 442.5, 35.0), "auto"),
    ((560.5, 567.5, 40.0), 6.0),
)


def fly(flavour: str, goal_m, speed, workdir: Path) -> dict:
    """One fresh SITL, one mission; the figures of the flight."""
    with STARTERS[flavour](workdir, home_of()) as sitl:
        request = upload_request.UploadRequest(
            map_path=CITY, goal_m=goal_m, url=sitl.url, profile_path=PROFILES[flavour],
            speed=speed, out=workdir / "mission.plan", start_mission=True, timeout_s=60.0)
        started = time.monotonic()
        result = upload_flow.run(request)
    flight = result.flight
    return {
        "flavour": flavour, "goal_m": list(goal_m), "speed": speed,
        "items": len(result.mission.items), "waypoints": int(len(result.plan.waypoints_m)),
        "distance_m": round(float(result.plan.length_m), 1),
        "cruise_planned_mps": round(float(result.plan.cruise_speed_mps), 2),
        "cruise_flown_mps": round(upload_result.cruise_speed_mps(flight), 2),
        "speed_limited_by": result.limits.speed_limited_by,
        "duration_predicted_s": round(result.duration_s, 1),
        "duration_flown_s": round(flight.duration_s, 1),
        "energy_predicted_j": round(result.energy_j, 1),
        "energy_flown_j": None if result.flight_energy_j is None or flavour == "px4"
        else round(result.flight_energy_j, 1),
        "wall_s": round(time.monotonic() - started, 1),
    }


def _error_pct(predicted: float, flown: float | None) -> str:
    return "" if not flown else f"{100.0 * (predicted - flown) / flown:+.0f} %"


def table(rows: list[dict]) -> str:
    lines = ["| autopilot | goal | speed | items | cruise planned / flown | duration "
             "predicted / flown | error | energy predicted / flown | error |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        energy = (f"{r['energy_predicted_j'] / 1000:.1f} / {r['energy_flown_j'] / 1000:.1f} kJ"
                  if r["energy_flown_j"] else f"{r['energy_predicted_j'] / 1000:.1f} kJ / -")
        lines.append(
            f"| {r['flavour']} | {r['goal_m'][0]:.0f}, {r['goal_m'][1]:.0f}, "
            f"{r['goal_m'][2]:.0f} | {r['speed']} | {r['items']} | "
            f"{r['cruise_planned_mps']:.1f} / {r['cruise_flown_mps']:.1f} m/s | "
            f"{r['duration_predicted_s']:.0f} / {r['duration_flown_s']:.0f} s | "
            f"{_error_pct(r['duration_predicted_s'], r['duration_flown_s'])} | {energy} | "
            f"{_error_pct(r['energy_predicted_j'], r['energy_flown_j'])} |")
    return "\n".join(lines)


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4.5))
    for flavour, marker in (("ardupilot", "o"), ("px4", "s")):
        mine = [r for r in rows if r["flavour"] == flavour]
        left.scatter([r["duration_flown_s"] for r in mine],
                     [r["duration_predicted_s"] for r in mine], marker=marker, label=flavour,
                     zorder=3)
        with_energy = [r for r in mine if r["energy_flown_j"]]
        right.scatter([r["energy_flown_j"] / 1000 for r in with_energy],
                      [r["energy_predicted_j"] / 1000 for r in with_energy], marker=marker,
                      label=flavour, zorder=3)
    for axis, unit in ((left, "duration (s)"), (right, "energy (kJ)")):
        top = max(axis.get_xlim()[1], axis.get_ylim()[1])
        axis.plot([0, top], [0, top], "k-", lw=0.8, label="predicted = flown", zorder=2)
        axis.fill_between([0, top], [0, 0.9 * top], [0, 1.1 * top], color="0.9",
                          label="within 10 %", zorder=1)
        axis.set_xlim(0, top)
        axis.set_ylim(0, top)
        axis.set_xlabel(f"flown {unit}")
        axis.set_ylabel(f"predicted {unit}")
        axis.legend(loc="upper left", fontsize=8)
    left.set_title("Mission duration (vehicle clock)")
    right.set_title("Mission energy (ArduCopter SITL battery)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flavour", choices=("ardupilot", "px4", "both"), default="both")
    parser.add_argument("--out", default=str(ROOT / "docs" / "results" / "sitl_flights"))
    args = parser.parse_args()
    flavours = ("ardupilot", "px4") if args.flavour == "both" else (args.flavour,)
    for flavour in flavours:
        if missing(flavour):
            parser.exit(2, f"sitl_flights: {missing(flavour)}.\n")
    out = Path(args.out)
    rows = []
    plan = [(f, goal, speed) for f in flavours for goal, speed in MISSIONS]
    scratch = Path(tempfile.mkdtemp(prefix="sitl-flights-"))
    try:
        for number, (flavour, goal, speed) in enumerate(plan, start=1):
            print(f"[{number}/{len(plan)}] {flavour} to {goal} at {speed} ...", file=sys.stderr,
                  flush=True)
            try:
                rows.append(fly(flavour, goal, speed, scratch / f"{number:02d}-{flavour}"))
            except EcoFlightError as error:
                print(f"  failed: {error}", file=sys.stderr, flush=True)
                continue
            r = rows[-1]
            print(f"  {r['duration_predicted_s']:.0f} s predicted, {r['duration_flown_s']:.0f} s "
                  f"flown, {r['wall_s']:.0f} s wall", file=sys.stderr, flush=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    text = table(rows)
    out.with_suffix(".md").write_text(
        "Written by `.venv/bin/python benchmarks/sitl_flights.py`"
        f" (flavours: {', '.join(flavours)}).\n\n" + text + "\n")
    figure(rows, out.with_suffix(".png"))
    print(text)
    return 0 if len(rows) == len(plan) else 1


if __name__ == "__main__":
    sys.exit(main())
