"""sitl-mock: run the mock autopilot until SIGTERM or SIGINT."""

import signal
import sys
from collections.abc import Sequence

from ecoflight_companion.cli.common import ArgumentParser, parse_triple, run
from ecoflight_companion.errors import InputError
from sitl_mock.autopilot import DEFAULT_HOME, MockAutopilot
from sitl_mock.faults import Address, Faults
from sitl_mock.flavours import FLAVOURS


def parse_endpoint(text: str) -> Address:
    """'udp:HOST:PORT' (or 'udpout:HOST:PORT', 'HOST:PORT') -> (host, port)."""
    parts = text.split(":")
    if parts[0] in ("udp", "udpout"):
        parts = parts[1:]
    try:
        host, port_text = parts
        port = int(port_text)
    except ValueError:
        port = -1
    if not 0 < port < 65536 or not host:
        raise InputError(f"--out takes udp:HOST:PORT with a port 1..65535, got {text!r}.")
    return host, port


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(
        prog="sitl-mock",
        description="A mock PX4/ArduPilot autopilot on UDP: it sends MAVLink 2 to --out "
        "(where MAVSDK or a ground station listens, e.g. udpin://0.0.0.0:14540) and answers "
        "whoever talks back, until killed (SIGTERM/SIGINT).",
    )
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
    parser.add_argument("--track", metavar="FILE",
                        help="write the flown track as JSON Lines (t_s, lat_deg, lon_deg, "
                        "alt_amsl_m, alt_rel_m, speed_mps, energy_used_j, ...)")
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
    faults.add_argument("--refuse-arm", action="store_true", help="deny every arm command")
    faults.add_argument("--no-position", action="store_true",
                        help="no GPS fix: no home, no arming, no AUTO")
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
    mock = MockAutopilot(
        parse_endpoint(args.out), flavour=args.flavour, home=parse_triple(args.home, "--home"),
        sysid=args.sysid, compid=args.compid, speedup=args.speedup, seed=args.seed,
        faults=faults, track_path=args.track,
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
