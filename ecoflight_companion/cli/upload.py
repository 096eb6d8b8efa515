"""ecoflight-upload: from a map and a goal to a verified mission on the vehicle.

The program only parses its options, runs `pipeline.upload` and reports:
progress on stderr, the summary (or one JSON object) on stdout, errors as one
sentence on stderr with the exit code below.
"""

import argparse
import json
import sys
from collections.abc import Sequence

from ecoflight_companion import pipeline
from ecoflight_companion.cli.common import (
    PROFILE_HELP,
    ArgumentParser,
    parse_floats,
    parse_speed,
    parse_triple,
    run,
)
from ecoflight_companion.errors import InputError
from ecoflight_companion.link import DEFAULT_URL
from ecoflight_companion.mission import ENDINGS

EXIT_CODES = """exit codes:
  0  verified: the vehicle holds the planned mission (or --dry-run done)
  2  bad input (map, profile, goal or start outside the map, in a building, above the ceiling)
  3  no path joins start and goal
  4  battery insufficient for the plan (both figures given; nothing uploaded)
  5  link or autopilot error (no autopilot, upload refused or abandoned; the previous
     mission is put back and the message says whether that worked)
  6  the mission read back differs from the one uploaded (previous mission put back)
A mission that was planned is always written to disk first; errors name its file."""


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(
        prog="ecoflight-upload",
        description="Plan the least-energy path from the vehicle to a goal through a city map, "
        "upload it as a mission through MAVSDK and read it back to verify it.",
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
        help="cruise speed in m/s, or auto for the energy-best speed (default)")
    add("--wind", default="0,0", metavar="E,N", help="wind (east, north) in m/s, blowing to")
    add("--end", default="land", choices=ENDINGS, help="what to do at the goal")
    add("--reserve", type=float, default=20.0, metavar="PCT",
        help="battery reserve in %% of capacity (default 20)")
    add("--force", action="store_true", help="upload even if the battery check fails")
    add("--out", default=str(pipeline.DEFAULT_OUT_DIR), metavar="PATH",
        help="directory (or NAME.plan) for the mission files (default missions/)")
    add("--dry-run", action="store_true", help="do everything but upload")
    add("--start-mission", action="store_true",
        help="after verifying, arm, start and follow the mission to its end")
    add("--json", action="store_true", help="print one JSON object instead of the summary")
    add("--timeout", type=float, default=10.0, metavar="S",
        help="seconds to wait for the autopilot and for each answer (default 10)")
    return parser


def request_from_args(args) -> pipeline.UploadRequest:
    """The pipeline request for parsed options (InputError on a malformed value)."""
    if not args.timeout > 0:
        raise InputError(f"--timeout takes seconds above 0, got {args.timeout!r}.")
    if not 0 <= args.reserve < 100:
        raise InputError(f"--reserve takes a percentage from 0 to below 100, got {args.reserve!r}.")
    return pipeline.UploadRequest(
        map_path=args.map,
        goal_m=parse_triple(args.goal, "--goal"),
        url=args.connect,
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
    )


class _ProgressLines:
    """Progress on stderr: one line per step, upload progress by quarters."""

    def __init__(self) -> None:
        self._last_quarter = -1

    def __call__(self, step: pipeline.Step) -> None:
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
    result = pipeline.run(request, _ProgressLines())
    summary = result.summary()
    print(json.dumps(summary) if args.json else format_summary(summary))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: exit status as in EXIT_CODES."""
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
