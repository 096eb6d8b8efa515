"""The mock's own command-line helpers: one-sentence errors, exit code 2 on bad input.

sitl_mock stands alone (it imports nothing from ecoflight_companion), so it
carries these few helpers itself.
"""

import argparse
import math
import sys
from collections.abc import Callable, Sequence

Address = tuple[str, int]


class MockInputError(ValueError):
    """Something given to the mock (an option, a constructor argument) is malformed or
    out of range; the message is one sentence naming it."""

    exit_code = 2


class ArgumentParser(argparse.ArgumentParser):
    """argparse that reports a bad option as one sentence and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: {message}\n")


def parse_position(text: str, name: str) -> tuple[float, float, float]:
    """"LAT,LON,ALT" (degrees, degrees, metres AMSL) for option `name`, or MockInputError."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise MockInputError(f"{name} takes LAT,LON,ALT as 3 comma-separated numbers, "
                             f"got {text!r}.")
    lat, lon, alt = values
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise MockInputError(f"{name} takes a latitude in [-90, 90] and a longitude in "
                             f"[-180, 180] degrees, got {text!r}.")
    return lat, lon, alt


def parse_endpoint(text: str, name: str = "--out") -> Address:
    """'udp:HOST:PORT' (or 'udpout:HOST:PORT', 'HOST:PORT') -> (host, port)."""
    parts = text.split(":")
    if parts[0] in ("udp", "udpout"):
        parts = parts[1:]
    try:
        host, port_text = parts
        port = int(port_text)
    except ValueError:
        host, port = "", -1
    if not 0 < port < 65536 or not host:
        raise MockInputError(f"{name} takes udp:HOST:PORT with a port 1..65535, got {text!r}.")
    return host, port


def parse_assignment(text: str, name: str) -> tuple[str, float]:
    """'NAME=VALUE' (a parameter and a number) for option `name`, or MockInputError."""
    key, sep, value_text = text.partition("=")
    try:
        value = float(value_text)
    except ValueError:
        value = math.nan
    if not sep or not key or not math.isfinite(value):
        raise MockInputError(f"{name} takes NAME=VALUE with a number, got {text!r}.")
    return key.strip().upper(), value


def run(main: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None = None) -> int:
    """Run a program's `main`, turning a MockInputError into one line on stderr, exit 2."""
    try:
        return main(argv)
    except MockInputError as error:
        print(f"error: {error}", file=sys.stderr)
        return error.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


__all__ = ["MockInputError", "ArgumentParser", "parse_position", "parse_endpoint",
           "parse_assignment", "run", "Address"]
