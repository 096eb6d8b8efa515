"""ecoflight-upload: from a map and a goal to a verified mission on the vehicle.

The program only parses its options, runs `upload_flow.upload` and reports:
progress on stderr, the summary (or one JSON object) on stdout, errors as one
sentence on stderr with the exit code below.
"""

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from ecoflight_companion import maps

from ecoflight_companion.service import upload_flow
from ecoflight_companion.service.upload_request import DEFAULT_OUT_DIR, Step, UploadRequest
from ecoflight_companion.checks import (
    TIMEOUT_RANGE_S,
    check_keepout,
    check_reserve,
    check_timeout,
    check_url,
    check_wind,
)
from ecoflight_companion.cli.common import (
    PROFILE_HELP,
    ArgumentParser,
    add_keepout_options,
    parse_floats,
    parse_speed,
    parse_triple,
    run,
)
from ecoflight_companion.energy import energy_model
from ecoflight_companion.energy.profile import load_profile_or_default
from ecoflight_companion.errors import MapError, MissionError, PlanInputError
from ecoflight_companion.vehicle.link import DEFAULT_URL
from ecoflight_companion.vehicle.mission import ENDINGS
from ecoflight_companion.vehicle.mission_paths import mission_file_names
from ecoflight_companion.planning import check_speed, make_problem

#: The worst case of one run, in units of --timeout plus fixed seconds: the connection
#: (1), reading the vehicle (home, position and battery each waited for twice, then the
#: landed state: 3, plus 2 s of rate requests and up to 5 s of parameters), the backup
#: download, the upload and the read-back (3 tries of one --timeout each: 9) and, after
#: a failed upload, putting the previous mission back (30 s of tries, then one last
#: download, upload and read-back of at most 5 s each: 15 s).
WORST_CASE_TIMEOUTS = 13
WORST_CASE_EXTRA_S = 2.0 + 5.0 + UploadRequest.restore_timeout_s + 15.0
#: With --start-mission, the flight is followed for at most this (link.follow_mission).
FLIGHT_HELP = "--timeout + 3 x the mission's planned duration + 120 s"


def worst_case_s(timeout_s: float) -> float:
    """The longest a run without --start-mission can take, in seconds (see --help)."""
    return WORST_CASE_TIMEOUTS * timeout_s + WORST_CASE_EXTRA_S


EXIT_CODES = f"""exit codes:
  0  verified: the vehicle holds the planned mission (or --dry-run done)
  2  bad input (map, profile, options, goal or start outside the map, in a building, above
     the ceiling, an existing --out file without --overwrite); refused before connecting
  3  no path joins start and goal, or the plan has a corner cut or leg it could not keep
     --margin beside and --clearance over the buildings (never uploaded)
  4  battery insufficient for the plan (both figures given; nothing uploaded)
  5  link or autopilot error (no autopilot, upload refused or abandoned; the previous
     mission is put back and the message says whether that worked)
  6  the mission read back differs from the one uploaded (previous mission put back)
A mission that was planned is always written to disk first; errors name its file.

run time: every wait for the vehicle lasts at most --timeout, so a run takes at most
  about {WORST_CASE_TIMEOUTS} x --timeout + {WORST_CASE_EXTRA_S:.0f} s (the {WORST_CASE_EXTRA_S:.0f} s: rate and parameter requests, and
  putting the previous mission back after a failed upload; --timeout 10: about
  {worst_case_s(10.0) / 60:.0f} min), plus with --start-mission the flight, followed for at most
  {FLIGHT_HELP}."""


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(
        prog="ecoflight-upload",
        description="Plan the least-energy path from the vehicle to a goal through a city map, "
        "upload it as a mission through MAVSDK and read it back to verify it. Every option, "
        "the map and the profile are checked before the vehicle is contacted.",
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add = parser.add_argument
    add("--map", required=True, metavar="FILE", help="obstacle map (.npz) with an origin")
    add("--goal", required=True, metavar="X,Y,Z", help="goal in the map's ENU metres")
    add("--connect", default=DEFAULT_URL, metavar="URL",
        help=f"MAVSDK connection URL (default {DEFAULT_URL}; e.g. tcpout://127.0.0.1:5760, "
        "serial:///dev/ttyAMA0:921600)")
    add("--start", metavar="X,Y,Z", help="start in ENU metres (default: the vehicle's position)")
    add("--profile", metavar="FILE|NAME", help=PROFILE_HELP)
    add("--speed", default="auto", metavar="auto|M",
        help="cruise speed in m/s within the profile's speed range, or auto for the "
        "energy-best speed (default)")
    add("--wind", default="0,0", metavar="E,N",
        help="wind (east, north) in m/s, blowing to; below the profile's top speed")
    add("--end", default="land", choices=ENDINGS, help="what to do at the goal")
    add_keepout_options(parser)
    add("--reserve", type=float, default=20.0, metavar="PCT",
        help="battery reserve in %% of capacity, 0 to below 100 (default 20)")
    add("--force", action="store_true",
        help="upload even if the battery check fails (files: see --overwrite)")
    add("--out", default=str(DEFAULT_OUT_DIR), metavar="PATH",
        help="directory for the mission files, each run under a fresh name from map, goal "
        "and time (default missions/), or NAME.plan: NAME.plan, NAME.waypoints and "
        "NAME.backup.plan, refused if one exists unless --overwrite")
    add("--overwrite", action="store_true",
        help="replace the --out NAME.plan files if they exist (never needed for a directory)")
    add("--dry-run", action="store_true", help="do everything but upload")
    add("--start-mission", action="store_true",
        help="after verifying, arm, start and follow the mission to its end")
    add("--json", action="store_true", help="print one JSON object instead of the summary")
    add("--timeout", type=float, default=10.0, metavar="S",
        help=f"seconds to wait for the autopilot and for each answer, {TIMEOUT_RANGE_S[0]:g} "
        f"to {TIMEOUT_RANGE_S[1]:g} (default 10); see 'run time' below")
    return parser


def request_from_args(args) -> UploadRequest:
    """The upload request for parsed options (InputError on a malformed value).

    Only the options themselves are checked here; `check_request` checks
    them against the map and the profile.
    """
    check_timeout(args.timeout)
    check_reserve(args.reserve)
    return UploadRequest(
        map_path=args.map,
        goal_m=parse_triple(args.goal, "--goal"),
        url=check_url(args.connect),
        start_m=None if args.start is None else parse_triple(args.start, "--start"),
        profile_path=args.profile,
        speed=parse_speed(args.speed),
        wind=tuple(parse_floats(args.wind, "--wind", 2)),
        end=args.end,
        reserve_pct=args.reserve,
        out=args.out,
        dry_run=args.dry_run,
        start_mission=args.start_mission,
        force=args.force,
        timeout_s=args.timeout,
        clearance_m=args.clearance,
        margin_m=args.margin,
    )


def check_request(request: UploadRequest, *, overwrite: bool = False) -> None:
    """Every check that needs no vehicle, so a bad input never costs a connection.

    Loads the map (with an origin) and the profile, holds the speed to the
    profile's range, the wind below its top speed and the clearance and margin
    to the map (`check_keepout`), checks the goal (named
    "goal") and any --start against the map as the planner does, and the
    --out files (an existing NAME.plan, .waypoints or .backup.plan is refused
    unless `overwrite`; a directory must be one).

    Raises
    ------
    MapError, ProfileError, PlanInputError, MissionError, InputError
        One sentence naming the file or option, the value and what was expected.
    """
    obstacle_map = maps.load(request.map_path)
    if obstacle_map.origin is None:
        raise MapError(f"{request.map_path}: the map has no 'origin' (lat_deg, lon_deg, "
                       "alt_amsl_m), so it can be planned on but not flown; add one.")
    profile = load_profile_or_default(request.profile_path)
    check_wind(request.wind, profile)
    model = energy_model("rotorcraft", profile)
    check_speed(request.speed, model)
    check_keepout(obstacle_map, request.clearance_m, request.margin_m)
    keep = dict(clearance_m=request.clearance_m, margin_m=request.margin_m)
    # Without --start the vehicle's position is the start, unknown until connected:
    # a free voxel stands in for it, so a bad goal is reported as the goal.
    start = (request.start_m if request.start_m is not None
             else _free_voxel_m(obstacle_map, **keep))
    try:
        make_problem(obstacle_map, request.goal_m if start is None else start, request.goal_m,
                     model, **keep)
    except PlanInputError as error:
        if start is not None:
            raise
        # No voxel of the map is free: the goal, checked as both ends, is at fault.
        raise PlanInputError(str(error).replace("The start", "The goal", 1)) from None
    check_out(request.out, overwrite=overwrite)


def _free_voxel_m(obstacle_map: maps.ObstacleMap, *, clearance_m: float,
                  margin_m: float) -> tuple[float, float, float] | None:
    """The centre of some voxel a drone may occupy (None if the map has none)."""
    occ = maps.occupancy(obstacle_map, clearance_m=clearance_m, margin_m=margin_m)
    open_columns = (occ.min_free_iz <= occ.max_free_iz).nonzero()
    if not len(open_columns[0]):
        return None
    iy, ix = int(open_columns[0][0]), int(open_columns[1][0])
    return maps.cell_to_enu(obstacle_map, ix, iy, int(occ.min_free_iz[iy, ix]))


def check_out(out: str | Path, *, overwrite: bool = False) -> None:
    """Refuse an --out whose files exist (unless `overwrite`), or a file that is no directory.

    Raises
    ------
    MissionError
        ``--out m.plan: m.backup.plan exists already; ...`` and the like.
    """
    out = Path(out)
    if out.suffix in (".plan", ".waypoints"):
        existing = [p for p in mission_file_names(out) if p.exists()]
        if existing and not overwrite:
            raise MissionError(
                f"--out {out}: {existing[0]} exists already and is not overwritten; give "
                "another name, a directory (for a fresh name) or --overwrite."
            )
        if any(p.is_dir() for p in existing):
            raise MissionError(f"--out {out}: {next(p for p in existing if p.is_dir())} is a "
                               "directory; expected a file name.")
    elif out.exists() and not out.is_dir():
        raise MissionError(f"--out {out} is a file but neither .plan nor .waypoints; expected "
                           "a directory or NAME.plan.")


class _ProgressLines:
    """Progress on stderr: one line per step, upload progress by quarters."""

    def __init__(self) -> None:
        self._last_quarter = -1

    def __call__(self, step: Step) -> None:
        if step.name == "upload" and step.fraction is not None:
            quarter = int(step.fraction * 4)
            if quarter == self._last_quarter:
                return
            self._last_quarter = quarter
        print(f"  {step.detail}", file=sys.stderr, flush=True)


def format_summary(summary: dict) -> str:
    """The summary for people, from `UploadResult.summary()`."""
    if summary["verified"]:
        head = (f"verified: the vehicle at {summary['url']} ({summary['flavour']}) holds the "
                f"{summary['mission_items']}-item mission")
    else:
        head = (f"dry run: mission planned for {summary['flavour']} at {summary['url']}, "
                "not uploaded")
    battery = ("battery check skipped" if summary["battery_pct"] is None else
               f"{summary['battery_pct']:.1f} % of the battery, "
               f"{100 * summary['battery_share_of_usable']:.0f} % of the usable charge")
    lines = [
        head,
        f"  energy     {summary['energy_wh']:.2f} Wh ({battery})",
        f"  distance   {summary['distance_m']:.0f} m, {summary['duration_s']:.0f} s "
        f"at {summary['cruise_speed_mps']:.1f} m/s, {summary['waypoints']} waypoints",
        *_limits_lines(summary["vehicle_limits"]),
        f"  timing     planning {summary['planning_ms']:.0f} ms, connect "
        f"{summary['connect_ms']:.0f} ms, upload {summary['upload_ms']:.0f} ms",
        f"  files      {summary['plan_file']}, {summary['waypoints_file']}",
    ]
    if summary["backup_file"]:
        lines.append(f"  backup     {summary['backup_file']} (the vehicle's previous mission)")
    flight = summary["flight"]
    if flight:
        energy = ("not reported" if flight["energy_j"] is None
                  else f"{flight['energy_j'] / 3600:.2f} Wh")
        lines.append(f"  flight     {len(flight['items_reached'])} items reached in "
                     f"{flight['duration_s']:.0f} s, cruised at "
                     f"{flight['cruise_speed_mps']:.1f} m/s, battery used {energy}")
    lines += [f"  warning    {warning}" for warning in summary["warnings"]]
    return "\n".join(lines)


def _limits_lines(limits: dict | None) -> list[str]:
    """Which vehicle limits the plan kept within, and where each came from."""
    if limits is None:
        return []
    return [f"  limits     speed {limits['max_speed_mps']:.1f} m/s ({limits['speed_limited_by']}), "
            f"climb {limits['max_climb_mps']:.1f} m/s ({limits['climb_limited_by']}), "
            f"descent {limits['max_descent_mps']:.1f} m/s ({limits['descent_limited_by']})"]


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    request = request_from_args(args)
    check_request(request, overwrite=args.overwrite)  # before any connection
    result = upload_flow.run(request, _ProgressLines())
    summary = result.summary()
    print(json.dumps(summary) if args.json else format_summary(summary))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: exit status as in EXIT_CODES."""
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
