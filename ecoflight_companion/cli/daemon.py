"""ecoflight-daemon: the planner as a service on the drone's companion computer.

    ecoflight-daemon --connect URL --map FILE [--profile FILE] [--listen 127.0.0.1:8750]
                     [--state-dir DIR] [--token-file FILE] [--reserve PCT]
                     [--clearance M] [--margin M] [--on-low-battery return|rtl|warn]
                     [--keep-searches MB]

The program checks every option, the map, the profile and the wind before
anything starts, then runs `service.daemon.Service` and its HTTP API
(`service.api`) until SIGTERM or SIGINT; SIGHUP reloads the map. A
non-loopback --listen needs --token-file. Bad options are one sentence on
stderr and exit 2 (`cli.common.run`). Also ``python -m ecoflight_companion.cli.daemon``.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import os
import signal
import stat
import sys
from collections.abc import Sequence
from pathlib import Path

from aiohttp import web

from ecoflight_companion.checks import (

    TIMEOUT_RANGE_S,

    check_range,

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

    run,

)
from ecoflight_companion.energy.profile import load_profile_or_default
from ecoflight_companion.errors import InputError
from ecoflight_companion.service.api import make_app
from ecoflight_companion.service.context import (
    DEFAULT_KEEP_SEARCHES_MB,
    LOW_BATTERY_ACTIONS,
    MAX_KEEP_SEARCHES_MB,
    Config,
)
from ecoflight_companion.service.daemon import Service
from ecoflight_companion.vehicle.link import DEFAULT_URL

DEFAULT_LISTEN = "127.0.0.1:8750"
_log = logging.getLogger("ecoflight.daemon")


def parse_listen(text: str) -> tuple[str, int]:
    """HOST:PORT (IPv4, [IPv6] or localhost) for --listen, or InputError.

    Example
    -------
    >>> parse_listen("[::1]:8750")
    ('::1', 8750)
    >>> try:
    ...     parse_listen("nowhere")
    ... except InputError as error:
    ...     print(error)
    --listen takes HOST:PORT with an IP address (or localhost) and a port 0..65535, got 'nowhere'.
    """
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    try:
        number = int(port)
        if host != "localhost":
            ipaddress.ip_address(host)
    except ValueError:
        sep = ""
    if not sep or not 0 <= number <= 65535:
        raise InputError(f"--listen takes HOST:PORT with an IP address (or localhost) and a "
                         f"port 0..65535, got {text!r}.")
    return host, number


def is_loopback(host: str) -> bool:
    """True for localhost and loopback addresses (127.0.0.0/8, ::1)."""
    return host == "localhost" or ipaddress.ip_address(host).is_loopback


def read_token(path: str) -> str:
    """The bearer token in `path` (one line), or InputError; warns when others may
    read the file."""
    try:
        info = os.stat(path)
        token = Path(path).read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"--token-file {path} cannot be read "
                         f"({getattr(error, 'strerror', None) or error}).") from None
    if len(token) < 16 or any(c.isspace() for c in token):
        raise InputError(f"--token-file {path} must hold one token of at least 16 characters "
                         "without spaces.")
    if info.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        _log.warning("token file %s is readable by others; chmod 600 it", path)
    return token


def build_parser() -> ArgumentParser:
    """The options of ecoflight-daemon."""
    parser = ArgumentParser(
        prog="ecoflight-daemon",
        description="Serve least-energy missions for the vehicle on this companion computer: "
                    "an HTTP JSON API (see /v1/openapi.json) that plans, uploads and verifies.")
    add = parser.add_argument
    add("--connect", default=DEFAULT_URL, metavar="URL",
        help=f"MAVSDK connection URL (default {DEFAULT_URL}; e.g. "
             "udpin://127.0.0.1:14541 behind mavlink-router, serial:///dev/ttyAMA0:921600)")
    add("--map", required=True, metavar="FILE", help="obstacle map (.npz) with an origin")
    add("--profile", metavar="FILE|NAME", help=PROFILE_HELP)
    add("--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
        help=f"address of the HTTP API (default {DEFAULT_LISTEN}; a non-loopback address "
             "needs --token-file)")
    add("--state-dir", metavar="DIR",
        default=os.environ.get("STATE_DIRECTORY", "~/.local/state/ecoflight-daemon"),
        help="where goals and missions are kept (default $STATE_DIRECTORY, set by systemd, "
             "else ~/.local/state/ecoflight-daemon)")
    add("--token-file", metavar="FILE",
        help="file holding the bearer token every request must carry")
    add("--reserve", type=float, default=20.0, metavar="PCT",
        help="battery reserve in %% of capacity, 0 to below 100 (default 20)")
    add("--on-low-battery", choices=LOW_BATTERY_ACTIONS, default="return",
        help="when the rest of a flight no longer fits the battery above the reserve: "
             "return (default: plan, upload and fly the least-energy way home; the "
             "autopilot's RTL only if none fits or it fails), rtl (the autopilot's RTL at "
             "once) or warn (status and log only)")
    add_keepout_options(parser)
    add("--wind", default="0,0", metavar="E,N",
        help="wind (east, north) in m/s, blowing to, below the profile's top speed; planned "
             "with (default 0,0)")
    add("--timeout", type=float, default=10.0, metavar="S",
        help="seconds to wait for the autopilot and for each answer, "
             f"{TIMEOUT_RANGE_S[0]:g} to {TIMEOUT_RANGE_S[1]:g} (default 10)")
    add("--keep-searches", type=float, default=DEFAULT_KEEP_SEARCHES_MB, metavar="MB",
        help="memory for the search trees the planner keeps so that replans reuse them, "
             f"0 to {MAX_KEEP_SEARCHES_MB:g} MB (default {DEFAULT_KEEP_SEARCHES_MB:g}; the "
             "bundled city's take about 70 MB, a 2 km city's about 600 MB)")
    add("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return parser


async def serve(config: Config, host: str, port: int, token: str | None) -> None:
    """Run the service and its API until SIGTERM or SIGINT; SIGHUP reloads the map.

    Raises
    ------
    InputError
        The address cannot be listened on (in use, not this machine's).
    """
    service = Service(config)
    await service.start()
    runner = web.AppRunner(make_app(service, token=token), access_log=None)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port)
        try:
            await site.start()
        except OSError as error:
            raise InputError(f"cannot listen on {host}:{port} ({error.strerror}).") from None
        _log.info("listening on http://%s:%d (state dir %s)", host, port, config.state_dir)
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        loop.add_signal_handler(signal.SIGTERM, stop.set)
        loop.add_signal_handler(signal.SIGINT, stop.set)
        loop.add_signal_handler(signal.SIGHUP, service.reload_map)
        await stop.wait()
    finally:
        await runner.cleanup()
        await service.stop()


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    host, port = parse_listen(args.listen)
    token = None if args.token_file is None else read_token(args.token_file)
    if token is None and not is_loopback(host):
        raise InputError(f"refusing to listen on {host}, which is not loopback, without "
                         "--token-file: anyone on that network could fly the vehicle.")
    # Every option, the profile and the wind against it, before the service starts.
    check_timeout(args.timeout)
    check_reserve(args.reserve)
    check_range(args.keep_searches, "--keep-searches", "MB", 0.0, MAX_KEEP_SEARCHES_MB)
    check_url(args.connect)
    wind = tuple(parse_floats(args.wind, "--wind", 2))
    check_wind(wind, load_profile_or_default(args.profile))
    config = Config(url=args.connect, map_path=Path(args.map),
                    state_dir=Path(args.state_dir).expanduser(),
                    profile_path=None if args.profile is None else Path(args.profile),
                    reserve_pct=args.reserve, on_low_battery=args.on_low_battery,
                    timeout_s=args.timeout, wind_mps=wind, clearance_m=args.clearance,
                    margin_m=args.margin, keep_searches_mb=args.keep_searches)
    asyncio.run(serve(config, host, port, token))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: 0 after SIGTERM, 2 on bad options, map or state dir."""
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
