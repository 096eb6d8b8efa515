"""sitl-mock: run the mock autopilot until SIGTERM or SIGINT."""

import argparse
import signal
import sys
from collections.abc import Sequence

from sitl_mock.autopilot import DEFAULT_HOME, MockAutopilot
from sitl_mock.cli import ArgumentParser, parse_assignment, parse_endpoint, parse_position, run
from sitl_mock.faults import Faults
from sitl_mock.flavours import FLAVOURS

_DESCRIPTION = """\
A mock PX4/ArduPilot autopilot on UDP: it sends MAVLink 2 to --out (where MAVSDK
or a ground station listens, e.g. udpin://0.0.0.0:14540) and answers whoever talks
back, until killed (SIGTERM/SIGINT). It stands alone (no ecoflight_companion code).

What it does as the real autopilots do (checked against ArduCopter V4.7.0-dev SITL
and PX4 v1.17.0-alpha1 SITL with SIH, through pymavlink and MAVSDK 4.1):
  parameters   PARAM_REQUEST_READ/LIST, PARAM_SET + PARAM_VALUE echo, with the real
               defaults, units and types (ArduPilot WPNAV_SPEED 1000 cm/s REAL32,
               LAND_SPEED 50 cm/s INT16, ...; PX4 MPC_XY_VEL_MAX 12, MPC_Z_VEL_MAX_DN
               1.5, ...); the flight uses them, so a PARAM_SET changes it
  flight       cruise = DO_CHANGE_SPEED capped by the vehicle (ArduPilot: its lean
               limit ANGLE_MAX, 10.3 m/s; PX4: MPC_XY_VEL_MAX), climb, descent and
               landing rates and accelerations from the parameters, slowing at
               waypoints where the path turns (none straight on)
  start-up     armable only after --ekf-ready-after simulated seconds (ArduPilot 41,
               PX4 4.5): pre-arm bit clear, arm refused (ArduPilot FAILED with
               "Arm: Need Position Estimate" and "PreArm: ..." every 30 s; PX4
               TEMPORARILY_REJECTED, no text); ArduPilot boots in STABILIZE, which
               arms after 58 % of that time but refuses AUTO until the EKF is ready;
               AUTO is not armable, and on the ground waits for MAV_CMD_MISSION_START
  end          EXTENDED_SYS_STATE landed_state; ArduPilot lands and disarms on its
               last LAND without reporting it reached, then its mission resets to
               item 1; PX4 reports the LAND reached, lands, disarms, mission COMPLETE
  missions     a plan uploaded in flight keeps the current item (both); MISSION_SET_CURRENT
               jumps (both); MAV_CMD_DO_SET_MISSION_CURRENT too on ArduPilot, UNSUPPORTED
               on PX4; MISSION_CURRENT.total counts home out on ArduPilot
  lossy links  --loss drops whole datagrams both ways; mission uploads run on the real
               timers: the missing item re-requested every 1 s (ArduPilot) / 250 ms
               (PX4), the upload given up 8 s after the last item (ArduPilot, MISSION_ACK
               CANCELLED) / 5 s after the last mission message (PX4, no ACK); while it
               receives, ArduPilot answers downloads DENIED and PX4 ignores them; a
               repeated last item after the final ACK is lost: PX4 ACCEPTED, ArduPilot
               ERROR (its mission is in place); ArduPilot writes items as they arrive, so
               an upload cut short leaves a mix of the new and the old mission
  battery      its own momentum-theory power model (not the planner's): ArduPilot
               SITL's 3 kg quad ~350 W hovering at a fixed 12.6 V, BATT_CAPACITY
               3300 mAh; PX4 an Iris-class 1.5 kg quad ~170 W, 4S; SYS_STATUS and
               BATTERY_STATUS with energy_consumed (hJ) and current_consumed (mAh)
"""


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(prog="sitl-mock", description=_DESCRIPTION,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="udp:127.0.0.1:14540",
                        help="where to send MAVLink, udp:HOST:PORT (default %(default)s)")
    parser.add_argument("--flavour", choices=sorted(FLAVOURS), default="px4",
                        help="which autopilot to behave like (default %(default)s)")
    parser.add_argument("--home", default=",".join(map(str, DEFAULT_HOME)),
                        help="home as LAT,LON,ALT_AMSL in degrees and metres "
                        "(default %(default)s)")
    parser.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    parser.add_argument("--compid", type=int, default=1,
                        help="MAVLink component id (default 1)")
    parser.add_argument("--speedup", type=float, default=1.0,
                        help="simulated seconds per wall-clock second (default 1)")
    parser.add_argument("--ekf-ready-after", type=float, metavar="S",
                        help="simulated seconds from boot until it may be armed (default: "
                        "41 for ardupilot, 4.5 for px4, as their SITLs took; 0: at once)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="a vehicle parameter at boot, in the autopilot's units "
                        "(repeatable; e.g. --param WPNAV_SPEED=500 or MPC_XY_CRUISE=8)")
    parser.add_argument("--battery-wh", type=float, metavar="WH",
                        help="battery energy (default: the battery parameter and the "
                        "airframe's pack: 41.6 Wh ardupilot, 56.6 Wh px4)")
    parser.add_argument("--track", metavar="FILE",
                        help="write the flown track as JSON Lines (t_s, lat_deg, lon_deg, "
                        "alt_amsl_m, alt_rel_m, speed_mps, climb_mps, energy_used_j, "
                        "power_w, landed_state, ...)")
    faults = parser.add_argument_group("faults")
    faults.add_argument("--loss", type=float, default=0.0,
                        help="drop each datagram with this probability, both directions")
    faults.add_argument("--seed", type=int, default=0, help="seed of the loss draws (default 0)")
    faults.add_argument("--latency", type=float, default=0.0, metavar="S",
                        help="add S seconds of delay to each datagram, both directions")
    faults.add_argument("--duplicate", type=float, default=0.0, metavar="P",
                        help="deliver each datagram twice with probability P")
    faults.add_argument("--reject-upload", type=int, metavar="CODE",
                        help="answer the next upload with this MAV_MISSION_RESULT "
                        "(e.g. 4 NO_SPACE, 14 DENIED)")
    faults.add_argument("--stall-after", type=int, metavar="K",
                        help="go silent after receiving K items of an upload")
    faults.add_argument("--alter-upload-z", type=float, metavar="M",
                        help="store the next completed upload with every z raised by M metres "
                        "(a read-back mismatch)")
    faults.add_argument("--refuse-arm", action="store_true",
                        help="refuse every arm command (ardupilot: FAILED, 'Arm: Safety "
                        "switch'; px4: TEMPORARILY_REJECTED)")
    faults.add_argument("--no-position", action="store_true",
                        help="no GPS fix: no position, no home, no arming in a mode that "
                        "needs one ('Arm: Need Position Estimate'; ardupilot still arms in "
                        "STABILIZE), no AUTO")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point."""
    return run(_main, argv)


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    faults = Faults(loss=args.loss, latency_s=args.latency, duplicate=args.duplicate,
                    reject_upload=args.reject_upload, stall_after_items=args.stall_after,
                    alter_upload_z_m=args.alter_upload_z, refuse_arm=args.refuse_arm,
                    no_position=args.no_position)
    params = dict(parse_assignment(text, "--param") for text in args.param)
    mock = MockAutopilot(
        parse_endpoint(args.out), flavour=args.flavour, home=parse_position(args.home, "--home"),
        sysid=args.sysid, compid=args.compid, speedup=args.speedup, seed=args.seed,
        faults=faults, track_path=args.track, params=params,
        ekf_ready_after_s=args.ekf_ready_after, battery_wh=args.battery_wh,
    )

    def finish(signum: int, _frame: object) -> None:
        mock.request_stop()

    signal.signal(signal.SIGTERM, finish)
    signal.signal(signal.SIGINT, finish)
    host, port = mock.local_address
    print(f"sitl-mock: {args.flavour} sysid {args.sysid} sending to {args.out}, "
          f"listening on {host}:{port}", file=sys.stderr, flush=True)
    mock.run_forever()
    return 0


if __name__ == "__main__":
    sys.exit(main())
