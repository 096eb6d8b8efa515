"""Record a telemetry log (.tlog) to fit a drone profile from: one ArduCopter SITL flight.

Boots ArduCopter SITL (tests/sitl/autopilots.py, 5x simulated time) and flies
it in GUIDED mode with pymavlink velocity set-points through the regimes
`ecoflight-profile fit` separates: hover, level cruise at 2, 4, 6, 8 and
10 m/s, climbs at 1 and 2.5 m/s, descents at 0.5 and 1.5 m/s, a climb at
6 m/s forward, then LAND. pymavlink writes every message it receives to the
log (`mavutil.setup_logfile`: the standard tlog, an 8-byte microsecond
stamp before each raw MAVLink packet); only the messages the fit reads are
asked for (GLOBAL_POSITION_INT, SYS_STATUS, BATTERY_STATUS, VFR_HUD at 5 Hz
of simulated time), which keeps the log small (about 0.3 MB for the
4.5 simulated minutes).

    .venv/bin/python benchmarks/fit_flight.py tests/data/arducopter-sitl-fit.tlog
    .venv/bin/ecoflight-profile fit tests/data/arducopter-sitl-fit.tlog \
        --like arducopter-sitl -o ecoflight_companion/profiles/arducopter-sitl.toml

Exit 0 when the flight ended landed and disarmed, 1 otherwise.
"""

import argparse
import struct
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "sitl"))

from autopilots import home_of, missing, start_arducopter  # noqa: E402
from pymavlink import mavutil  # noqa: E402

mav = mavutil.mavlink
RATE_HZ = 5.0
STREAMS = (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_SYS_STATUS,
           mav.MAVLINK_MSG_ID_BATTERY_STATUS, mav.MAVLINK_MSG_ID_VFR_HUD)
#: (north, east, up) velocity m/s, simulated seconds: the regimes flown after take-off.
SCHEDULE = (
    ((0.0, 0.0, 0.0), 20.0),  # hover
    *(step for speed, sign in ((2.0, 1), (4.0, -1), (6.0, 1), (8.0, -1), (10.0, 1))
      for step in (((sign * speed, 0.0, 0.0), 16.0), ((0.0, 0.0, 0.0), 6.0))),
    ((0.0, 0.0, 1.0), 10.0), ((0.0, 0.0, 0.0), 6.0),
    ((0.0, 0.0, 2.5), 8.0), ((0.0, 0.0, 0.0), 6.0),
    ((0.0, 0.0, -0.5), 10.0), ((0.0, 0.0, 0.0), 6.0),
    ((0.0, 0.0, -1.5), 10.0), ((0.0, 0.0, 0.0), 6.0),
    ((0.0, 6.0, 1.5), 10.0), ((0.0, 0.0, 0.0), 6.0),
)
TAKEOFF_M = 20.0


class Flight:
    """One pymavlink connection to the SITL, on the vehicle's clock."""

    def __init__(self, url: str, log_path: Path) -> None:
        self.link = mavutil.mavlink_connection(url.replace("udpin://", "udpin:"))
        self.log = log_path.open("wb")
        if self.link.wait_heartbeat(timeout=60) is None:
            raise RuntimeError("no heartbeat from the SITL in 60 s")
        self.boot_s = 0.0
        self.alt_m = 0.0
        self.armed = False

    def pump(self, wall_s: float) -> None:
        """Read messages for `wall_s` seconds, keeping the clock, height and arming state."""
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            msg = self.link.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind != "BAD_DATA":  # the tlog record: receipt time (us, big-endian), packet
                self.log.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())
            if kind == "GLOBAL_POSITION_INT":
                self.boot_s = msg.time_boot_ms / 1000.0
                self.alt_m = msg.relative_alt / 1000.0
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    def command(self, command: int, *params: float) -> None:
        values = (*params, 0, 0, 0, 0, 0, 0, 0)[:7]
        self.link.mav.command_long_send(self.link.target_system, self.link.target_component,
                                        command, 0, *values)

    def wait_sim(self, seconds: float, velocity=None) -> None:
        """Let `seconds` of simulated time pass, re-sending a velocity set-point if given."""
        until = self.boot_s + seconds
        while self.boot_s < until:
            if velocity is not None:
                north, east, up = velocity
                self.link.mav.set_position_target_local_ned_send(
                    0, self.link.target_system, self.link.target_component,
                    mav.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0, north, east, -up,
                    0, 0, 0, 0, 0)
            self.pump(0.1)


def fly(log_path: Path, workdir: Path) -> bool:
    with start_arducopter(workdir, home_of()) as sitl:
        flight = Flight(sitl.url, log_path)
        for message_id in STREAMS:
            flight.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 1e6 / RATE_HZ)
        flight.pump(1.0)
        flight.link.set_mode("GUIDED")
        deadline = time.monotonic() + 120.0
        while not flight.armed:  # refused until the EKF uses GPS (30-40 s after boot)
            if time.monotonic() > deadline:
                return False
            flight.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            flight.pump(1.0)
        flight.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M)
        while flight.alt_m < TAKEOFF_M - 0.3:
            flight.pump(0.1)
        for velocity, seconds in SCHEDULE:
            flight.wait_sim(seconds, velocity)
        flight.link.set_mode("LAND")
        deadline = time.monotonic() + 120.0
        while flight.armed and time.monotonic() < deadline:
            flight.pump(0.5)
        flight.pump(1.0)
        flight.link.close()
        flight.log.close()
        return not flight.armed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", help="the .tlog to write")
    args = parser.parse_args()
    if missing("ardupilot"):
        parser.exit(2, f"fit_flight: {missing('ardupilot')}.\n")
    with tempfile.TemporaryDirectory(prefix="fit-flight-") as scratch:
        landed = fly(Path(args.log), Path(scratch))
    size_kb = Path(args.log).stat().st_size / 1024
    print(f"{args.log}: {size_kb:.0f} KiB, {'landed' if landed else 'NOT landed'}")
    return 0 if landed else 1


if __name__ == "__main__":
    sys.exit(main())
