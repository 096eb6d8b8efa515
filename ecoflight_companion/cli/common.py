"""What every program shares: argparse that exits 2, option text parsed, errors as one line.

The checks of the values themselves (ranges, keep-out, timeouts, URLs) are in
`ecoflight_companion.checks`, shared with the daemon's API.
"""

import argparse
import importlib.util
import math
import sys
from collections.abc import Callable, Sequence

from ecoflight_companion.checks import DEFAULT_CLEARANCE_M, DEFAULT_MARGIN_M, MAX_MARGIN_M, shown
from ecoflight_companion.errors import EcoFlightError, InputError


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


def require_extra(extra: str, *modules: str) -> None:
    """Refuse (InputError) when an optional extra's modules are not installed.

    Example
    -------
    >>> require_extra("plot", "math")
    >>> require_extra("plot", "no_such_module_here")
    Traceback (most recent call last):
    ...
    ecoflight_companion.errors.InputError: This needs no_such_module_here, which is not installed: pip install 'ecoflight-companion[plot]'.
    """
    missing = [name for name in modules if importlib.util.find_spec(name) is None]
    if missing:
        raise InputError(
            f"This needs {', '.join(missing)}, which is not installed: "
            f"pip install 'ecoflight-companion[{extra}]'."
        )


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
           "InputError", "add_keepout_options", "require_extra", "PROFILE_HELP"]


#: --profile's help, the same in every program.
PROFILE_HELP = ("drone profile TOML, or a shipped one by name: iris (default), "
                "arducopter-sitl (ArduPilot SITL's default quad), px4-sih (PX4 SITL's SIH quad)")
