"""ecoflight-plan: plan a flight through a city map offline and report its energy.

    ecoflight-plan --map city.npz --start 5,5,10 --goal 180,150,20 [--algorithm NAME | --compare]
                   [--model rotorcraft|paper] [--profile FILE] [--wind E,N] [--speed auto|M]
                   [--clearance M] [--margin M] [--plot out.png] [--json]
                   [--out missions/NAME.plan|NAME.waypoints|DIR [--overwrite]
                    [--flavour px4|ardupilot] [--end land|loiter|rtl]]

No vehicle, no origin needed: a map with just `heights` and `resolution` plans.
Every option is checked against the map and the profile before planning.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path

from ecoflight_companion import energy, maps
from ecoflight_companion.checks import check_keepout, check_wind
from ecoflight_companion.cli.common import (
    PROFILE_HELP,
    ArgumentParser,
    add_keepout_options,
    parse_floats,
    parse_speed,
    parse_triple,
    require_extra,
    run,
)
from ecoflight_companion.errors import InputError, MissionError
from ecoflight_companion.vehicle.mission import ENDINGS, FLAVOURS
from ecoflight_companion.vehicle.mission_files import write_mission_file
from ecoflight_companion.vehicle.mission_paths import reserve_mission_path
from ecoflight_companion.planning import ALGORITHMS, PlanResult, check_speed, plan

EXIT_CODES = """exit status:
  0  planned
  2  bad input (map, profile, options, start or goal outside, in an obstacle, above the ceiling)
  3  no path joins start and goal (the message says why)"""


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(
        prog="ecoflight-plan",
        description="Plan the least-energy path (EcoFlight) or a baseline through a city map "
        "and print its energy, length, duration, cruise speed and waypoints.",
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add = parser.add_argument
    add("--map", required=True, metavar="FILE", help="obstacle map (.npz)")
    add("--start", required=True, metavar="X,Y,Z", help="start in the map's ENU metres")
    add("--goal", required=True, metavar="X,Y,Z", help="goal in the map's ENU metres")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--algorithm", default="ecoflight", choices=ALGORITHMS,
                       help="planner (default ecoflight)")
    which.add_argument("--compare", action="store_true",
                       help="run every algorithm and print one table")
    add("--model", default="rotorcraft", choices=tuple(energy.MODELS),
        help="energy model (default rotorcraft)")
    add("--profile", metavar="FILE|NAME", help=PROFILE_HELP)
    add("--wind", default="0,0", metavar="E,N", help="wind (east, north) in m/s, blowing to")
    add("--speed", default="auto", metavar="auto|M",
        help="cruise speed in m/s, or auto to choose it with the path (default)")
    add_keepout_options(parser)
    add("--plot", metavar="PNG", help="draw the city (top view, side profile) with the paths")
    add("--json", action="store_true",
        help="print a JSON object (a list with --compare) instead of text")
    add("--out", metavar="PATH",
        help="also write the (first) plan's mission: NAME.plan (QGroundControl), "
        "NAME.waypoints (WPL 110), or a directory for a fresh name from map, goal and time; "
        "an existing file is refused unless --overwrite (needs a map with an origin)")
    add("--overwrite", action="store_true", help="replace an existing --out NAME.plan file")
    add("--flavour", default="px4", choices=FLAVOURS,
        help="autopilot the --out mission is for (default px4)")
    add("--end", default="land", choices=ENDINGS,
        help="how the --out mission ends (default land)")
    return parser


def write_mission(city: maps.ObstacleMap, map_path: str, model: energy.EnergyModel,
                  result: PlanResult, args: argparse.Namespace,
                  wind: tuple[float, float], goal: tuple[float, float, float]) -> Path:
    """Write `result` as a mission taking off from the ground under its start; a
    directory --out gets a fresh name from the map and `goal` as given."""
    # service.prepare pulls in MAVSDK (through the link): only when a mission is asked for.
    from ecoflight_companion.service.prepare import mission_for_plan

    if result.is_bound:
        raise InputError("--out: the direct path ignores obstacles and is never a mission; "
                         "choose another --algorithm.")
    x, y, _ = result.waypoints_m[0]
    home = tuple(float(v) for v in maps.enu_to_geodetic(city, x, y, maps.ground_at(city, x, y)))
    mission = mission_for_plan(city, model, result, home, on_ground=True, end=args.end,
                               flavour=args.flavour, wind=wind)
    out = Path(args.out)
    if out.suffix not in (".plan", ".waypoints"):
        # Created empty at once: the name is this run's, and it is written over below.
        out = reserve_mission_path(out, map_path, goal, datetime.now(timezone.utc))
        return write_mission_file(mission, out, overwrite=True)
    return write_mission_file(mission, out, overwrite=args.overwrite)


def check_options(city: maps.ObstacleMap, profile: energy.DroneProfile, model,
                  args: argparse.Namespace, wind: tuple[float, float],
                  speed: str | float) -> None:
    """The options against the map and the profile, before any planning (InputError)."""
    check_wind(wind, profile)
    check_speed(speed, model)
    check_keepout(city, args.clearance, args.margin)
    if args.out:
        out = Path(args.out)
        if out.suffix in (".plan", ".waypoints"):
            if out.exists() and not args.overwrite:
                raise MissionError(f"--out {out} exists already and is not overwritten; give "
                                   "another name, a directory (for a fresh name) or --overwrite.")
            if out.is_dir():
                raise MissionError(f"--out {out} is a directory; expected a file name or a "
                                   "directory without the .plan/.waypoints ending.")
        elif out.exists() and not out.is_dir():
            raise MissionError(f"--out {out} is a file but neither .plan nor .waypoints; "
                               "expected a directory or NAME.plan or NAME.waypoints.")
        if args.algorithm == "direct" and not args.compare:
            raise InputError("--out: the direct path ignores obstacles and is never a mission; "
                             "choose another --algorithm.")
        if city.origin is None:
            raise InputError(f"--out: the map {args.map} has no 'origin' (lat_deg, lon_deg, "
                             "alt_amsl_m), so its plan cannot become a mission; add one.")
    if args.plot:
        require_extra("plot", "matplotlib")
        from ecoflight_companion.cli.plan_plot import check_plot_path  # matplotlib only when asked

        check_plot_path(args.plot)


def battery_pct(result: PlanResult, profile: energy.DroneProfile) -> float:
    """The flight's energy as a share of the full battery, in %."""
    return 100.0 * result.energy_j / 3600.0 / profile.battery_capacity_wh


def _is_energy(model: energy.EnergyModel) -> bool:
    """Whether the model's cost is joules (the paper model's is a score: N*s + J)."""
    return model.cost_unit == "J"


def report(result: PlanResult, profile: energy.DroneProfile, model: energy.EnergyModel) -> dict:
    """The JSON object of one plan: every PlanResult field, the cost's unit, and for an
    energy model (not the paper's score) Wh and % of battery."""
    shares = ({"energy_wh": result.energy_j / 3600.0,
               "battery_pct": battery_pct(result, profile)} if _is_energy(model) else
              {"energy_wh": None, "battery_pct": None})
    return result.to_dict() | {"cost_unit": model.cost_unit} | shares


def format_result(result: PlanResult, profile: energy.DroneProfile,
                  model: energy.EnergyModel) -> str:
    """The text report of one plan."""
    bound = "  (a bound: ignores obstacles, never uploadable)" if result.is_bound else ""
    trials = len(result.speed_trials)
    speed_note = f" (chosen with the path, {trials} costed)" if trials > 1 else ""
    unit = model.cost_unit
    cost = (f"{result.energy_j:.0f} J = {result.energy_j / 3600:.3f} Wh = "
            f"{battery_pct(result, profile):.1f} % of the "
            f"{profile.battery_capacity_wh:g} Wh battery" if _is_energy(model) else
            f"{result.energy_j:.0f} {unit} (not an energy: no Wh, no battery share)")
    lines = [
        ("algorithm", f"{result.algorithm}{bound}"),
        ("energy" if _is_energy(model) else "cost", cost),
        ("  lattice", f"{result.lattice_energy_j:.0f} {unit} along the cells, "
                      f"{result.energy_before_j:.0f} {unit} flown cell by cell"),
        ("length", f"{result.length_m:.1f} m"),
        ("duration", f"{result.duration_s:.1f} s"),
        ("cruise speed", f"{result.cruise_speed_mps:.2f} m/s{speed_note}"),
        ("waypoints", f"{result.waypoints_after} (from {result.waypoints_before} lattice cells)"),
        ("planning", f"{result.planning_s:.3f} s, {result.expansions} expansions"),
    ]
    return "\n".join(f"{name:<14}{value}" for name, value in lines)


def format_table(results: Sequence[PlanResult], profile: energy.DroneProfile,
                 model: energy.EnergyModel) -> str:
    """One row per algorithm; Wh and battery share only for an energy model."""
    joules = _is_energy(model)
    cost_head = f"{'energy J':>10}{'Wh':>8}{'batt %':>8}" if joules else f"{'cost':>10}"
    head = (f"{'algorithm':<15}{cost_head}{'length m':>10}"
            f"{'time s':>8}{'speed m/s':>10}{'wps':>6}{'plan s':>8}")
    rows = [head, "-" * len(head)]
    for r in results:
        name = r.algorithm + ("*" if r.is_bound else "")
        cost = (f"{r.energy_j:>10.0f}{r.energy_j / 3600:>8.3f}{battery_pct(r, profile):>8.1f}"
                if joules else f"{r.energy_j:>10.0f}")
        rows.append(
            f"{name:<15}{cost}"
            f"{r.length_m:>10.1f}{r.duration_s:>8.1f}{r.cruise_speed_mps:>10.2f}"
            f"{r.waypoints_after:>6d}{r.planning_s:>8.3f}"
        )
    if not joules:
        rows.append(f"cost in {model.cost_unit}: the paper model's score, not an energy")
    if any(r.is_bound for r in results):
        rows.append("* a bound: ignores obstacles, never uploadable")
    return "\n".join(rows)


def guessed_report(city: maps.ObstacleMap, result: PlanResult) -> tuple[str, dict] | None:
    """What the plan passes over whose height was guessed (a line and JSON fields), or None
    for a map without guessed heights."""
    if not city.guessed.any():
        return None
    crossed = maps.guessed_under(city, result.waypoints_m)
    line = ("passes over no buildings of guessed height" if not crossed.buildings else
            f"passes over {crossed.buildings} buildings of guessed height, lowest clearance "
            f"{crossed.lowest_clearance_m:.1f} m")
    return line, {"guessed_buildings": crossed.buildings,
                  "guessed_lowest_clearance_m": crossed.lowest_clearance_m}


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    start = parse_triple(args.start, "--start")
    goal = parse_triple(args.goal, "--goal")
    wind = tuple(parse_floats(args.wind, "--wind", 2))
    speed = parse_speed(args.speed)
    for option, value in (("--clearance", args.clearance), ("--margin", args.margin)):
        if not value >= 0:
            raise InputError(f"{option} takes metres >= 0, got {value!r}.")
    profile = energy.load_profile(args.profile) if args.profile else energy.default_profile()
    model = energy.energy_model(args.model, profile)
    city = maps.load(args.map)
    check_options(city, profile, model, args, wind, speed)
    algorithms = ALGORITHMS if args.compare else (args.algorithm,)
    results = [
        plan(city, start, goal, model, algorithm=name, speed=speed,
             clearance_m=args.clearance, margin_m=args.margin, wind=wind, cost_cells=True)
        for name in algorithms
    ]
    mission_path = (write_mission(city, args.map, model, results[0], args, wind, goal)
                    if args.out else None)
    if args.plot:
        from ecoflight_companion.cli.plan_plot import plot_paths

        plot_paths(city, results, args.plot)
    guessed = [guessed_report(city, r) for r in results]
    if args.json:
        objects = [report(r, profile, model) | (g[1] if g else {}) for r, g in zip(results, guessed)]
        print(json.dumps(objects if args.compare else objects[0]))
    elif args.compare:
        print(format_table(results, profile, model))
        for r, g in zip(results, guessed):
            if g:
                print(f"{r.algorithm} {g[0]}")
    else:
        print(format_result(results[0], profile, model))
        if guessed[0]:
            print(guessed[0][0])
    if args.plot and not args.json:
        print(f"plot written to {args.plot}")
    if mission_path and not args.json:
        print(f"mission written to {mission_path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: exit status as in EXIT_CODES."""
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
