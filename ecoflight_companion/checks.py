"""Values an operator gives, checked the same way by every program and the daemon's API.

Each check returns the value or raises `InputError` with one sentence that
names the option (or request key), the value and what was expected. The
command-line plumbing (argparse, exit codes) is `cli.common`'s.
"""

import math
import re
from collections.abc import Sequence

from ecoflight_companion.errors import InputError

#: --timeout, seconds: below 0.1 s no autopilot can answer (a MAVLink round trip over a
#: 57600-baud radio takes tens of milliseconds); after an hour no battery still flies.
TIMEOUT_RANGE_S = (0.1, 3600.0)


#: MAVSDK's connection URL schemes (mavsdk.mavsdk.io, "Connecting to Systems").
URL_SCHEMES = ("udpin", "udpout", "tcpin", "tcpout", "serial", "serial_flowcontrol",
               "udp", "tcp")


def clip(text: str) -> str:
    """`text` for a one-sentence message: as it is up to 60 characters, else its first 40
    and its length.

    Example
    -------
    >>> clip("x" * 60) == "x" * 60, clip("1" * 61)
    (True, '1111111111111111111111111111111111111111... (61 characters)')
    """
    return text if len(text) <= 60 else f"{text[:40]}... ({len(text)} characters)"


def shown(value: object) -> str:
    """A value for a one-sentence message: its repr, cut short (a 400-digit argument)."""
    return clip(repr(value))


def is_number(value: object) -> bool:
    """A JSON number (not a boolean) that is finite and has a float.

    Example
    -------
    >>> is_number(1), is_number(True), is_number(float("inf")), is_number(10**400)
    (True, False, False, False)
    """
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an integer too large for a float
        return False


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
