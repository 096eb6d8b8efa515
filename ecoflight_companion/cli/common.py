"""What every program shares: one-sentence errors and their exit codes."""

import argparse
import math
import re
import sys
from collections.abc import Callable, Sequence

from ecoflight_companion.errors import EcoFlightError, InputError

#: --timeout, seconds: below 0.1 s no autopilot can answer (a MAVLink round trip over a
#: 57600-baud radio takes tens of milliseconds); after an hour no battery still flies.
TIMEOUT_RANGE_S = (0.1, 3600.0)
#: MAVSDK's connection URL schemes (mavsdk.mavsdk.io, "Connecting to Systems").
URL_SCHEMES = ("udpin", "udpout", "tcpin", "tcpout", "serial", "serial_flowcontrol",
               "udp", "tcp")


class ArgumentParser(argparse.ArgumentParser):
    """argparse that reports a bad option as one sentence and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: {message}\n")


#: Largest |coordinate| of a point, metres: the Earth's circumference. No map is wider,
#: and larger numbers overflow the voxel indices (int64) the planner computes.
MAX_COORDINATE_M = 4.0e7


def parse_triple(text: str, name: str) -> tuple[float, float, float]:
    """Parse "x,y,z" (metres, each within MAX_COORDINATE_M) for option `name`, or raise
    InputError."""
    values = parse_floats(text, name, 3)
    if not all(abs(v) <= MAX_COORDINATE_M for v in values):
        raise InputError(f"{name} takes 3 comma-separated numbers of metres, each within "
                         f"{MAX_COORDINATE_M:g} m (the Earth's circumference), got "
                         f"{shown(text)}.")
    return tuple(values)  # type: ignore[return-value]


def shown(value: object) -> str:
    """A value for a one-sentence message: its repr, cut short (a 400-digit argument)."""
    text = repr(value)
    return text if len(text) <= 60 else f"{text[:40]}... ({len(text)} characters)"


def parse_floats(text: str, name: str, count: int) -> list[float]:
    """Parse `count` comma-separated finite numbers for option `name`, or raise InputError."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != count:
        raise InputError(f"{name} takes {count} comma-separated numbers, got {shown(text)}.")
    if not all(math.isfinite(v) for v in values):
        # float() reads "nan", "inf", "1e400" and 400 digits (as inf) without complaint.
        raise InputError(f"{name} takes {count} comma-separated finite numbers, got "
                         f"{shown(text)}.")
    return values


def parse_speed(text: str) -> str | float:
    """Parse --speed: "auto" (chosen with the path) or a finite cruise speed in m/s above 0
    (the planner then holds it to the profile's speed range)."""
    if text == "auto":
        return "auto"
    try:
        speed = float(text)
    except ValueError:
        speed = float("nan")
    if not (speed > 0 and math.isfinite(speed)):
        raise InputError(f"--speed takes 1 number in m/s above 0, or 'auto', got {shown(text)}.")
    return speed


def check_range(value: float, option: str, what: str, low: float, high: float, *,
                low_open: bool = False, high_open: bool = False) -> float:
    """`value` if it lies in [low, high] (open ends where asked), else InputError naming
    the option: ``--timeout takes seconds from 0.1 to 3600, got inf.``"""
    above = low < value if low_open else low <= value
    below = value < high if high_open else value <= high
    if not (above and below):
        span = (f"{'above' if low_open else 'from'} {low:g} "
                f"{'to below' if high_open else 'to'} {high:g}")
        given = f"{value:g}" if isinstance(value, float) else shown(value)
        raise InputError(f"{option} takes {what} {span}, got {given}.")
    return value


def check_timeout(value: float, option: str = "--timeout") -> float:
    """A --timeout within TIMEOUT_RANGE_S (inf, nan, 0, negative and 1e300 are refused)."""
    return check_range(value, option, "seconds", *TIMEOUT_RANGE_S)


def check_reserve(value: float, option: str = "--reserve") -> float:
    """A battery reserve in % of capacity, 0 to below 100."""
    return check_range(value, option, "a percentage", 0.0, 100.0, high_open=True)


#: Largest --margin, metres: a horizontal margin covers the position error (a few metres
#: of GNSS, 10-20 m in an urban canyon) and the drone's size; 50 m is past any of them,
#: and the dilation's cost grows with the square of the margin in cells.
MAX_MARGIN_M = 50.0
#: The planner's defaults: 2 m over roofs, 1 m beside walls.
DEFAULT_CLEARANCE_M = 2.0
DEFAULT_MARGIN_M = 1.0


def add_keepout_options(parser: argparse.ArgumentParser) -> None:
    """--clearance and --margin, the same in every program that plans (check them against
    the map with `check_keepout`)."""
    parser.add_argument(
        "--clearance", type=float, default=DEFAULT_CLEARANCE_M, metavar="M",
        help="vertical clearance above obstacles in m, from 0 to below the map's ceiling "
        f"(default {DEFAULT_CLEARANCE_M:g})")
    parser.add_argument(
        "--margin", type=float, default=DEFAULT_MARGIN_M, metavar="M",
        help=f"horizontal safety margin around obstacles in m, from 0 to {MAX_MARGIN_M:g} and "
        f"at most half the map's narrower side (default {DEFAULT_MARGIN_M:g})")


def check_keepout(obstacle_map, clearance_m: float, margin_m: float, *,
                  names: tuple[str, str] = ("--clearance", "--margin")) -> tuple[float, float]:
    """A clearance from 0 to below the map's ceiling and a margin from 0 to MAX_MARGIN_M
    and half the map's narrower side, else InputError naming `names` (the options, or
    a request's keys).

    Example
    -------
    >>> from ecoflight_companion import maps
    >>> check_keepout(maps.load("missions/city.npz"), 2.0, 60.0)
    Traceback (most recent call last):
    ecoflight_companion.errors.InputError: --margin takes metres from 0 to 50, got 60.
    """
    check_range(clearance_m, names[0], "metres", 0.0, obstacle_map.ceiling_agl, high_open=True)
    width_m, depth_m, _ = obstacle_map.extent_m
    check_range(margin_m, names[1], "metres", 0.0, min(MAX_MARGIN_M, min(width_m, depth_m) / 2.0))
    return clearance_m, margin_m


def check_wind(wind: Sequence[float], profile, option: str = "--wind") -> tuple[float, float]:
    """A wind (east, north) m/s below the profile's top speed, else InputError.

    A vehicle holds its course by flying through the air faster than the air
    moves: in a wind at or above its top speed it is blown backwards, so no
    plan in it can be flown (and the energy model has no answer there).
    """
    east, north = (float(v) for v in wind)
    speed = math.hypot(east, north)
    if not speed < profile.max_speed_mps:
        raise InputError(
            f"{option} {east:g},{north:g} is a {speed:g} m/s wind, at or above the "
            f"{profile.max_speed_mps:g} m/s top speed of drone profile {profile.name!r}; "
            "expected a wind below it, in which the drone can hold its course."
        )
    return east, north


_HOST_PORT = re.compile(r"^(\[[0-9A-Fa-f:.]*\]|[^:/\s\[\]]*)(?::(\d{1,5}))?$")
_DEVICE = re.compile(r"^(/[^\s:]+|[A-Za-z]:?[^\s:]*|COM\d+)(?::(\d{1,8}))?$")


def check_url(url: str, option: str = "--connect") -> str:
    """A MAVSDK connection URL (scheme://host:port or serial://device:baud), else
    InputError: a malformed URL is bad input (exit 2), refused before any connection."""
    scheme, sep, rest = url.partition("://")
    if not sep or scheme not in URL_SCHEMES:
        raise InputError(
            f"{option} {shown(url)} is not a MAVSDK connection URL; expected one of "
            f"{', '.join(s + '://' for s in URL_SCHEMES[:6])} such as udpin://0.0.0.0:14540, "
            "tcpout://127.0.0.1:5760 or serial:///dev/ttyAMA0:921600."
        )
    serial = scheme.startswith("serial")
    match = (_DEVICE if serial else _HOST_PORT).match(rest)
    number = int(match.group(2)) if match and match.group(2) else None
    if serial and (match is None or not rest or (number is not None and not 0 < number)):
        raise InputError(f"{option} {shown(url)}: expected {scheme}://DEVICE[:BAUD] such as "
                         "serial:///dev/ttyAMA0:921600.")
    if not serial and (match is None or (number is not None and number > 65535)):
        raise InputError(f"{option} {shown(url)}: expected {scheme}://HOST:PORT with a port "
                         "0 to 65535, such as udpin://0.0.0.0:14540.")
    return url


def run(main: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None = None) -> int:
    """Run a program's `main`, turning any EcoFlightError into one line on stderr."""
    try:
        return main(argv)
    except EcoFlightError as error:
        print(f"error: {error}", file=sys.stderr)
        return error.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


__all__ = ["ArgumentParser", "parse_triple", "parse_floats", "parse_speed", "run",
           "InputError", "shown", "check_range", "check_timeout", "check_reserve",
           "check_wind", "check_url", "TIMEOUT_RANGE_S", "MAX_MARGIN_M", "add_keepout_options",
           "check_keepout", "DEFAULT_CLEARANCE_M", "DEFAULT_MARGIN_M"]


#: --profile's help, the same in every program.
PROFILE_HELP = ("drone profile TOML, or a shipped one by name: iris (default), "
                "arducopter-sitl (ArduPilot SITL's default quad), px4-sih (PX4 SITL's SIH quad)")
