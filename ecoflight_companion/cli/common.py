"""What every program shares: one-sentence errors and their exit codes."""

import argparse
import sys
from collections.abc import Callable, Sequence

from ecoflight_companion.errors import EcoFlightError, InputError


class ArgumentParser(argparse.ArgumentParser):
    """argparse that reports a bad option as one sentence and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: {message}\n")


def parse_triple(text: str, name: str) -> tuple[float, float, float]:
    """Parse "x,y,z" (metres) for option `name`, or raise InputError."""
    return tuple(parse_floats(text, name, 3))  # type: ignore[return-value]


def parse_floats(text: str, name: str, count: int) -> list[float]:
    """Parse `count` comma-separated numbers for option `name`, or raise InputError."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != count:
        raise InputError(f"{name} takes {count} comma-separated numbers, got {text!r}.")
    return values


def parse_speed(text: str) -> str | float:
    """Parse --speed: "auto" (chosen with the path) or a cruise speed in m/s above 0."""
    if text == "auto":
        return "auto"
    try:
        speed = float(text)
    except ValueError:
        speed = float("nan")
    if not speed > 0:
        raise InputError(f"--speed takes 1 number in m/s above 0, or 'auto', got {text!r}.")
    return speed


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
           "InputError"]


#: --profile's help, the same in every program.
PROFILE_HELP = ("drone profile TOML, or a shipped one by name: iris (default), "
                "arducopter-sitl (ArduPilot SITL's default quad)")
