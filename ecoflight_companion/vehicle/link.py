"""The MAVLink link to one autopilot, through MAVSDK 4.x (native binding).

`connect(url)` opens any connection URL MAVSDK takes (``udpin://0.0.0.0:14540``,
``udpout://HOST:PORT``, ``tcpout://HOST:PORT``, ``serial:///dev/ttyAMA0:921600``),
waits for an autopilot's heartbeat and returns a `Link`: telemetry (home,
position, battery, flavour), the mission (download, upload with progress,
clear) and flight (position fix, arm, start, follow progress). Every wait has a
timeout, and a wait that runs out raises `LinkError` naming the URL and what
did not arrive.

`compare_missions` says whether a mission read back means the same as the one
sent: autopilots echo frames in their non-INT form, drop the ``current`` flag,
round through float32 (or centimetres), and ArduPilot replaces item 0 with its
own home.

This module is an edge: it does I/O and holds no physics.
"""

from __future__ import annotations

import asyncio
import ctypes
import json
import logging
import math
import re
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import dataclass, field

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.cmavsdk_loader import _cmavsdk_lib
from mavsdk.asyncio.exceptions import MavsdkConnectionError, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionItem as MavsdkItem
from mavsdk.asyncio.plugins.mission_raw import MissionPlan, MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import LandedState, TelemetryAsync
from mavsdk.logging import LogLevel, log_subscribe
from mavsdk.plugins.mavlink_direct import MavlinkMessage

from ecoflight_companion.errors import LinkError
from ecoflight_companion.vehicle.mission import MISSION_ITEM_FIELDS, MissionItem
from ecoflight_companion.energy.vehicle_limits import PARAMS

#: The connection PX4 SITL (and a PX4 companion link) offers the offboard API on.
DEFAULT_URL = "udpin://0.0.0.0:14540"

#: Longest wait for the limiting parameters at the first `state` of a link (seconds).
PARAM_BUDGET_S = 5.0

#: A mission transfer (download or upload) that fails for want of an answer is started
#: again while it has taken less than this many timeouts in all: MAVSDK retries each
#: message a few times, which 20-30 % packet loss can exhaust.
TRANSFER_ATTEMPTS = 3

#: MAVSDK's wait for each answer before it sends again (its default is 0.5 s). The
#: MAVLink mission protocol's default is 1.5 s; ArduPilot re-requests a missing upload
#: item only once a second, so MAVSDK's five waits must span several of those.
MESSAGE_TIMEOUT_S = 1.0

#: While a telemetry stream a wait needs does not come, it is asked for again this often
#: (a lost SET_MESSAGE_INTERVAL leaves ArduPilot silent: it streams only what is asked).
STREAM_REREQUEST_S = 2.0

# MAVSDK results of a transfer cut short by the link, not refused by the vehicle: a lost
# answer (TIMEOUT), the vehicle still busy with an earlier try (ArduPilot DENIED to a
# download, PX4 ERROR to a new MISSION_COUNT), its timeout of that try (CANCELLED), an
# item repeated after a lost request (INVALID_SEQUENCE), or MAVSDK's own BUSY.
_TRANSIENT_DOWNLOAD = {"TIMEOUT", "DENIED", "PROTOCOL_ERROR", "TRANSFER_CANCELLED",
                       "INVALID_SEQUENCE", "BUSY", "UNKNOWN"}
_TRANSIENT_UPLOAD = {"TIMEOUT", "PROTOCOL_ERROR", "TRANSFER_CANCELLED", "INVALID_SEQUENCE",
                     "BUSY", "UNKNOWN"}
_MAV_MISSION_OPERATION_CANCELLED = 15

#: Telemetry rates this program needs; ArduPilot streams only what a link asks for.
TELEMETRY_RATES_HZ = {"position": 4.0, "home": 1.0, "battery": 1.0, "in_air": 1.0,
                      "landed_state": 2.0, "velocity_ned": 4.0, "gps_info": 1.0}

# MAV_FRAME pairs that mean the same position: the non-INT and INT form.
_SAME_FRAME = {0: 0, 5: 0, 3: 3, 6: 3, 10: 10, 11: 10}
# Commands whose x, y, z are a position; for the others (DO_CHANGE_SPEED, RTL, ...)
# frame and x, y, z carry nothing, and autopilots echo whatever frame they like.
_POSITIONAL_COMMANDS = {16, 17, 18, 19, 21, 22, 31, 82, 84, 85}
# Params ArduCopter stores per command (AP_Mission::mavlink_int_to_mission_cmd packs
# each command into a few bytes); the rest come back 0. Unlisted commands keep all four.
_ARDUPILOT_KEPT_PARAMS = {16: (1,), 17: (3,), 19: (1, 3), 20: (), 21: (1,), 22: (1,),
                          177: (1, 2), 178: (1, 2, 3)}
_ALT_TOLERANCE_M = 0.01  # ArduPilot stores altitudes in centimetres
# Messages read as the vehicle sent them (MAVSDK's telemetry lacks these fields):
# SYS_STATUS's pre-arm bit, GLOBAL_POSITION_INT's time_boot_ms (the vehicle's own
# clock, which a SITL runs faster than the wall's), BATTERY_STATUS's energy_consumed.
# Each is asked for at the rate given (SET_MESSAGE_INTERVAL): ArduPilot sends only
# what a link asks for.
RAW_RATES_HZ = {"SYS_STATUS": (1, 2.0), "GLOBAL_POSITION_INT": (33, 4.0),
                "BATTERY_STATUS": (147, 1.0), "EKF_STATUS_REPORT": (193, 1.0)}
# The streams a wait for one of MAVSDK's telemetry values asks for again while it waits.
_STREAMS = {"home": ("home",), "position": ("position", "GLOBAL_POSITION_INT"),
            "battery": ("battery", "SYS_STATUS", "BATTERY_STATUS")}
_PREARM_CHECK = 1 << 28  # MAV_SYS_STATUS_PREARM_CHECK
# EKF_STATUS_REPORT flags (ArduPilot): an absolute horizontal position, and not the
# constant-position mode it holds before GPS is in use. Its pre-arm bit is healthy
# seconds before that, and AUTO is refused until then.
_EKF_POS_HORIZ_ABS, _EKF_CONST_POS_MODE = 16, 128
_SET_MESSAGE_INTERVAL = 511
# EXTENDED_SYS_STATE landed_state: True on the ground, False in the air, None unknown.
_LANDED = {LandedState.ON_GROUND: True, LandedState.IN_AIR: False,
           LandedState.TAKING_OFF: False, LandedState.LANDING: False}
# STATUSTEXTs that give a reason for a refusal (ArduPilot "PreArm: ...", "Arm: ...";
# PX4 "Preflight Fail: ...", "Arming denied: ...").
_REFUSAL = re.compile(r"prearm|pre-arm|preflight|arm(ing)?\b.*(denied|fail|refus)|^arm:",
                      re.IGNORECASE)
_log = logging.getLogger(__name__)


def _log_mavsdk(level: LogLevel, message: str, file: str | None, line: int) -> bool:
    # MAVSDK prints to the console by default; a program here speaks in one
    # sentence, so its chatter goes to logging, below WARNING (silent unless asked).
    _log.log(logging.DEBUG if level <= LogLevel.INFO else logging.INFO, "mavsdk: %s", message)
    return True


@dataclass(frozen=True)
class Battery:
    """What the vehicle reports about its battery (None: not reported).

    remaining_fraction is 0..1; consumed_ah is the charge drawn since boot;
    consumed_j the energy drawn since boot (BATTERY_STATUS.energy_consumed).
    """

    remaining_fraction: float | None
    voltage_v: float | None
    consumed_ah: float | None
    consumed_j: float | None = None


@dataclass(frozen=True)
class VehicleState:
    """A snapshot of the vehicle: flavour, home, position, battery, whether it flies.

    home and position are (lat_deg, lon_deg, alt_amsl_m). landed is the
    vehicle's own landed state (EXTENDED_SYS_STATE): True on the ground,
    False in the air, None where it does not say (then `on_ground` falls
    back to the height above home).
    """

    url: str
    flavour: str
    home: tuple[float, float, float]
    position: tuple[float, float, float]
    relative_alt_m: float
    battery: Battery
    landed: bool | None = None
    #: The autopilot's parameters that limit a mission (vehicle_limits.PARAMS), as read.
    params: dict[str, float] = field(default_factory=dict)

    @property
    def on_ground(self) -> bool:
        """Landed by the vehicle's word, or (it does not say) less than 1 m above home."""
        return _on_ground(self.landed, self.relative_alt_m)


@dataclass(frozen=True)
class FlightState:
    """Armed, landed (None: unknown), position (lat_deg, lon_deg, alt_amsl_m), speeds."""

    armed: bool
    landed: bool | None
    position: tuple[float, float, float]
    relative_alt_m: float
    ground_speed_mps: float
    climb_mps: float

    @property
    def on_ground(self) -> bool:
        """Landed by the vehicle's word, or (it does not say) less than 1 m above home."""
        return _on_ground(self.landed, self.relative_alt_m)


@dataclass(frozen=True)
class TrackPoint:
    """One sample of a flown track: seconds since the arm command, where, how fast."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_m: float
    ground_speed_mps: float
    climb_mps: float


@dataclass(frozen=True)
class FlightReport:
    """How a flown mission went: the items the vehicle passed, in order, and its track.

    duration_s and the track's t_s are on the vehicle's clock where it sends
    one (GLOBAL_POSITION_INT.time_boot_ms), else the wall's; wall_s is the
    wall-clock time the flight took.
    """

    items_reached: tuple[int, ...]
    duration_s: float
    battery_start: Battery
    battery_end: Battery
    track: tuple[TrackPoint, ...] = ()
    wall_s: float | None = None


def _on_ground(landed: bool | None, relative_alt_m: float) -> bool:
    """The vehicle's landed state where it reports one, else its height above home < 1 m."""
    return relative_alt_m < 1.0 if landed is None else landed


def _distance_m(item: MissionItem, state: FlightState) -> float:
    """Horizontal distance from the vehicle to a positional item (equirectangular: metres
    apart, not kilometres, so the flat-earth error is far below a GPS's)."""
    lat_deg = item.x / 1e7
    north_m = (state.position[0] - lat_deg) * 111_320.0
    east_m = (state.position[1] - item.y / 1e7) * 111_320.0 * math.cos(math.radians(lat_deg))
    return math.hypot(north_m, east_m)


def _valid_fix(lat_deg: float, lon_deg: float) -> bool:
    """A position worth reading: ArduPilot sends 0, 0 until its EKF has an origin."""
    return not (math.isnan(lat_deg) or (lat_deg == 0.0 and lon_deg == 0.0))


def _number(value: float) -> float | None:
    """A reported figure, or None where the vehicle sent NaN (unknown)."""
    return None if value is None or math.isnan(value) else float(value)


def to_mavsdk(item: MissionItem) -> MavsdkItem:
    """Our MissionItem as a MAVSDK mission_raw item (same fields, MISSION_ITEM_INT)."""
    return MavsdkItem(**{name: getattr(item, name) for name in MISSION_ITEM_FIELDS})


def from_mavsdk(item: MavsdkItem) -> MissionItem:
    """A MAVSDK mission_raw item as our MissionItem."""
    return MissionItem(**{name: getattr(item, name) for name in MISSION_ITEM_FIELDS})


def _same_float(a: float, b: float, tolerance: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    # float32 keeps ~7 significant digits: compare at that precision.
    return abs(a - b) <= max(tolerance, 1e-6 * max(abs(a), abs(b)))


def item_differences(sent: MissionItem, received: MissionItem, flavour: str = "px4") -> list[str]:
    """The fields in which `received` means something other than `sent`.

    Equal meaning: the ``current`` flag is ignored (autopilots drop it or set
    it on the item being flown); a frame equals its INT twin (3 == 6, 0 == 5,
    10 == 11); frame, x, y, z count only for commands with a position; floats
    are equal within float32 rounding, and z within a centimetre; NaN equals
    NaN. For ArduPilot, only the params it stores for the command are compared.

    Parameters
    ----------
    sent, received : MissionItem
        The item uploaded and the item read back at the same sequence number.
    flavour : "px4" or "ardupilot"

    Returns
    -------
    list of str
        One "field: sent != received" text per differing field; empty if equal.

    Example
    -------
    >>> a = MissionItem(0, 6, 16, 1, 1, 0.0, 2.0, 0.0, float("nan"), 1, 2, 30.0, 0)
    >>> b = MissionItem(0, 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 1, 2, 30.001, 0)
    >>> item_differences(a, b, "ardupilot")
    []
    """
    differences = []

    def check(name: str, same: bool) -> None:
        if not same:
            differences.append(f"{name}: {getattr(sent, name)!r} != {getattr(received, name)!r}")

    command = int(sent.command)
    check("command", command == int(received.command))
    check("autocontinue", bool(sent.autocontinue) == bool(received.autocontinue))
    check("mission_type", int(sent.mission_type) == int(received.mission_type))
    kept = (1, 2, 3, 4)
    if flavour == "ardupilot":
        kept = _ARDUPILOT_KEPT_PARAMS.get(command, kept)
    for k in kept:
        name = f"param{k}"
        check(name, _same_float(float(getattr(sent, name)), float(getattr(received, name)), 0.0))
    if command in _POSITIONAL_COMMANDS:
        check("frame", _SAME_FRAME.get(int(sent.frame), sent.frame)
              == _SAME_FRAME.get(int(received.frame), received.frame))
        check("x", int(sent.x) == int(received.x))
        check("y", int(sent.y) == int(received.y))
        check("z", _same_float(float(sent.z), float(received.z), _ALT_TOLERANCE_M))
    return differences


def compare_missions(
    sent: Sequence[MissionItem], received: Sequence[MissionItem], flavour: str
) -> list[str]:
    """Every way in which the mission read back differs in meaning from the one sent.

    Parameters
    ----------
    sent, received : sequence of MissionItem
        The mission uploaded and the mission downloaded afterwards.
    flavour : "px4" or "ardupilot"
        ArduPilot overwrites item 0 with its own home position, so item 0 is
        compared only by its presence there.

    Returns
    -------
    list of str
        One sentence fragment per difference ("item 3 z: 30.0 != 31.0"); an
        empty list when the vehicle holds the mission that was sent.

    Example
    -------
    >>> items = [MissionItem(0, 6, 16, 1, 1, 0.0, 2.0, 0.0, float("nan"), 1, 2, 30.0, 0)]
    >>> compare_missions(items, items, "px4")
    []
    """
    if len(sent) != len(received):
        return [f"the vehicle holds {len(received)} items, {len(sent)} were sent"]
    skip = 1 if flavour == "ardupilot" else 0
    return [
        f"item {index} {difference}"
        for index, (a, b) in enumerate(zip(sent, received))
        if index >= skip
        for difference in item_differences(a, b, flavour)
    ]


class Link:
    """An open MAVSDK connection to one autopilot; use `connect` to make one.

    Every method takes ``timeout_s`` (default: the one given to `connect`) and
    raises LinkError naming the URL when what it waits for does not arrive.
    Use as ``async with await connect(url) as link:`` or call `close`.
    """

    def __init__(self, mavsdk: Mavsdk, system, url: str, flavour: str, timeout_s: float):
        self._mavsdk = mavsdk
        self.url = url
        self.flavour = flavour
        self.timeout_s = timeout_s
        self._system = system  # owns the plugins below: kept alive as long as they are
        self._telemetry = TelemetryAsync(system)
        self._mission = MissionRawAsync(system)
        self._action = ActionAsync(system)
        self._param = ParamAsync(system)
        # (loop time, text) of the autopilot's STATUSTEXTs: the reasons it gives for refusals.
        self._texts: deque[tuple[float, str]] = deque(maxlen=50)
        self._direct = MavlinkDirectAsync(system)
        self._limit_params: dict[str, float] | None = None
        self._raw: dict[str, dict] = {}
        self._raw_at: dict[str, float] = {}  # loop time each of them last arrived  # the last of each RAW_RATES_HZ message, its fields
        self._watches = [asyncio.ensure_future(self._watch_texts())] + [
            asyncio.ensure_future(self._watch_raw(name)) for name in RAW_RATES_HZ]
        # MAVSDK calls still running in executor threads: close() lets them
        # finish (MAVSDK's own retries bound them) before destroying the library
        # they run in.
        self._running: set[asyncio.Future] = set()

    async def __aenter__(self) -> Link:
        return self

    async def __aexit__(self, *exc_info) -> None:
        await self.close()

    async def close(self) -> None:
        """Wait for MAVSDK calls still in flight, then release MAVSDK."""
        for watch in self._watches:
            watch.cancel()
        await asyncio.gather(*self._watches, return_exceptions=True)
        if self._running:
            await asyncio.wait(self._running, timeout=15.0)
        self._mavsdk.destroy()

    # -- helpers ---------------------------------------------------------

    def _timeout(self, timeout_s: float | None) -> float:
        return self.timeout_s if timeout_s is None else timeout_s

    async def _call(self, call: Awaitable, what: str, timeout_s: float | None,
                    cancel: Callable[[], Awaitable] | None = None,
                    transient: frozenset[str] | set[str] = frozenset({"TIMEOUT"})):
        """Await one MAVSDK request, as LinkError on refusal or timeout.

        On a timeout the request runs on in MAVSDK (its own retries end it);
        `cancel`, if given, asks MAVSDK to stop it at once. A MAVSDK result in
        `transient` (a lost answer, by default) is raised as `_NoAnswer`: worth
        another try.
        """
        timeout_s = self._timeout(timeout_s)
        future = asyncio.ensure_future(call)
        self._running.add(future)
        future.add_done_callback(_settle)
        future.add_done_callback(self._running.discard)
        try:
            return await asyncio.wait_for(asyncio.shield(future), timeout_s)
        except TimeoutError:
            if cancel is not None:
                await self._cancel(cancel)
            raise LinkError(
                f"the autopilot at {self.url} did not answer {what} within {timeout_s:g} s."
            ) from None
        except MavsdkError as error:
            if _reason(error) in transient:
                raise _NoAnswer(
                    f"the autopilot at {self.url} did not answer {what} ({_reason(error)})."
                ) from None
            raise LinkError(
                f"the autopilot at {self.url} refused {what} ({_reason(error)})."
            ) from None

    async def _cancel(self, cancel: Callable[[], Awaitable]) -> None:
        """Stop a transfer that timed out; it is over for us either way."""
        try:
            await self._call(cancel(), "the cancel", 2.0)
        except LinkError:
            pass

    async def _first(
        self,
        stream: AsyncIterator,
        what: str,
        timeout_s: float | None,
        accept: Callable[[object], bool] = lambda value: True,
    ):
        """The first value of a telemetry stream that `accept`s, within the timeout."""
        timeout_s = self._timeout(timeout_s)
        try:
            async with asyncio.timeout(timeout_s):
                async for value in stream:
                    if accept(value):
                        return value
        except TimeoutError:
            raise LinkError(f"no {what} arrived from {self.url} within {timeout_s:g} s.") from None
        finally:
            await stream.aclose()

    async def _latest(self, name: str, what: str, timeout_s: float | None,
                      accept: Callable[[object], bool]):
        """The last `name` report MAVSDK holds if `accept`able, else the next one that is.

        While none comes, its streams (`_STREAMS`) are asked for again every
        STREAM_REREQUEST_S: a lost rate request would otherwise leave ArduPilot
        silent for the whole wait.
        """
        timeout_s = self._timeout(timeout_s)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        cached = await self._call(getattr(self._telemetry, name)(), f"the {what}", timeout_s)
        if accept(cached):
            return cached
        asked = 0
        while True:
            left = deadline - loop.time()
            try:
                return await self._first(getattr(self._telemetry, f"subscribe_{name}")(), what,
                                         max(min(left, STREAM_REREQUEST_S), 0.0), accept)
            except LinkError:
                if loop.time() >= deadline - 0.05:
                    again = f", though asked for {asked + 1} times" if asked else ""
                    raise LinkError(f"no {what} arrived from {self.url} within "
                                    f"{timeout_s:g} s{again}.") from None
            asked += 1
            # At most 1 s: a request the vehicle does not answer must not eat the wait.
            await self.request_rates(min(1.0, max(deadline - loop.time(), 0.1)),
                                     names=_STREAMS.get(name, ()))

    # -- telemetry -------------------------------------------------------

    async def request_rates(self, timeout_s: float = 2.0,
                            names: Sequence[str] | None = None) -> dict[str, bool]:
        """Ask for the telemetry streams this program reads (TELEMETRY_RATES_HZ and
        RAW_RATES_HZ; `names`: only those of them).

        An autopilot that streams them anyway may refuse or ignore the
        request, so a refusal is not an error: the return value says which
        requests were acknowledged, and the reads that follow ask again while
        a stream does not come, and time out if it truly never does.
        """
        async def ask(name: str, rate_hz: float) -> bool:
            setter = getattr(self._telemetry, f"set_rate_{name}")
            try:
                await self._call(setter(rate_hz), f"the {name} rate request", timeout_s)
            except LinkError:
                return False
            return True

        async def ask_raw(name: str) -> bool:
            message_id, rate_hz = RAW_RATES_HZ[name]
            return await self._command(_SET_MESSAGE_INTERVAL, f"the {name} rate request",
                                       timeout_s, message_id, 1e6 / rate_hz)

        wanted = list(TELEMETRY_RATES_HZ) + list(RAW_RATES_HZ) if names is None else names
        asks = [ask(n, TELEMETRY_RATES_HZ[n]) if n in TELEMETRY_RATES_HZ else ask_raw(n)
                for n in wanted]
        return dict(zip(wanted, await asyncio.gather(*asks)))

    async def _command(self, command: int, what: str, timeout_s: float | None,
                       *params: float) -> bool:
        """Send COMMAND_LONG `command` with `params`; True if the vehicle accepted it."""
        values = {f"param{k}": float(v) for k, v in enumerate((*params, 0, 0, 0, 0, 0, 0, 0)[:7],
                                                              start=1)}
        target = await self._system.get_system_id()
        message = MavlinkMessage(
            message_name="COMMAND_LONG", system_id=0, component_id=0,
            target_system_id=target, target_component_id=1,
            fields_json=json.dumps({"target_system": target, "target_component": 1,
                                    "command": command, "confirmation": 0, **values}))
        try:
            ack = await self._call(self._direct.send_command(message), what, timeout_s)
        except LinkError:
            return False
        try:
            return json.loads(ack.fields_json or "{}").get("result") == 0
        except ValueError:
            return False

    async def _watch_raw(self, name: str) -> None:
        stream = self._direct.subscribe_message(name)
        try:
            async for message in stream:
                try:
                    self._raw[name] = json.loads(message.fields_json)
                except ValueError:
                    continue
                self._raw_at[name] = asyncio.get_running_loop().time()
        finally:
            await stream.aclose()

    def vehicle_time_s(self) -> float | None:
        """The vehicle's clock (GLOBAL_POSITION_INT.time_boot_ms) as last heard, seconds.

        A simulator running faster than real time runs this clock faster too:
        durations of a flight are measured on it, not on the wall.
        """
        fields = self._raw.get("GLOBAL_POSITION_INT")
        return None if fields is None else fields.get("time_boot_ms", 0) / 1000.0

    async def home(self, timeout_s: float | None = None) -> tuple[float, float, float]:
        """Home position (lat_deg, lon_deg, alt_amsl_m), from HOME_POSITION."""
        home = await self._latest("home", "home position (HOME_POSITION)", timeout_s,
                                  lambda h: _valid_fix(h.latitude_deg, h.longitude_deg))
        return (home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)

    async def position(self, timeout_s: float | None = None) -> tuple[float, float, float, float]:
        """Position (lat_deg, lon_deg, alt_amsl_m, relative_alt_m), from GLOBAL_POSITION_INT."""
        position = await self._latest("position", "position (GLOBAL_POSITION_INT)", timeout_s,
                                      lambda p: _valid_fix(p.latitude_deg, p.longitude_deg))
        return (position.latitude_deg, position.longitude_deg,
                position.absolute_altitude_m, position.relative_altitude_m)

    async def battery(self, timeout_s: float | None = None, *, fresh: bool = False) -> Battery:
        """The battery as reported (SYS_STATUS / BATTERY_STATUS).

        A vehicle that sends no battery report within the timeout, or says
        its charge is unknown (battery_remaining -1), gives None figures: an
        unknown charge is not an empty one, nor a full one.

        fresh: not the last report but the next one, and preferably one with
        the charge drawn (BATTERY_STATUS), as a flight's energy needs; it falls
        back to any report if none with it comes in time.
        """
        what = "battery status (BATTERY_STATUS)"
        asked_s = asyncio.get_running_loop().time()
        if not fresh:
            try:
                battery = await self._latest(
                    "battery", what, timeout_s,
                    lambda b: not (math.isnan(b.remaining_percent) and math.isnan(b.voltage_v)))
            except LinkError:
                return Battery(None, None, None)
        else:
            try:
                battery = await self._first(self._telemetry.subscribe_battery(), what, timeout_s,
                                            lambda b: not math.isnan(b.capacity_consumed_ah))
            except LinkError:
                battery = await self._first(self._telemetry.subscribe_battery(), what, timeout_s)
        if fresh:
            # energy_consumed comes on its own subscription: wait for a report as new.
            for _ in range(40):
                if self._raw_at.get("BATTERY_STATUS", -math.inf) > asked_s:
                    break
                await asyncio.sleep(0.05)
        remaining_pct = _number(battery.remaining_percent)
        if remaining_pct is not None and remaining_pct < 0.0:
            remaining_pct = None  # MAVLink's -1: the vehicle does not know
        energy_hj = self._raw.get("BATTERY_STATUS", {}).get("energy_consumed", -1)
        return Battery(
            remaining_fraction=None if remaining_pct is None else remaining_pct / 100.0,
            voltage_v=_number(battery.voltage_v),
            consumed_ah=_number(battery.capacity_consumed_ah),
            consumed_j=None if energy_hj < 0 else 100.0 * energy_hj,  # -1: not reported
        )

    async def landed(self, timeout_s: float | None = None) -> bool | None:
        """The vehicle's landed state (EXTENDED_SYS_STATE): True on the ground, False in
        the air, None if it does not say."""
        state = await self._call(self._telemetry.landed_state(), "the landed state", timeout_s)
        return _LANDED.get(state)

    async def state(self, timeout_s: float | None = None) -> VehicleState:
        """Home, position, battery and landed state, read together (rates requested first).

        Home and position are waited for until they are real fixes: ArduPilot
        sends position 0, 0 and no home until its EKF has an origin.
        """
        await self.request_rates()
        home, position, battery = await asyncio.gather(
            self.home(timeout_s), self.position(timeout_s), self.battery(timeout_s)
        )
        return VehicleState(
            url=self.url, flavour=self.flavour, home=home, position=position[:3],
            relative_alt_m=position[3], battery=battery, landed=await self.landed(timeout_s),
            params=await self.limit_parameters(timeout_s),
        )

    async def limit_parameters(self, timeout_s: float | None = None) -> dict[str, float]:
        """The parameters that limit a mission (vehicle_limits.PARAMS), read once per link.

        Once: they are set on the ground, not in flight, and a vehicle that
        serves no parameters would cost every read its whole budget (at most
        PARAM_BUDGET_S).
        """
        if self._limit_params is None:
            self._limit_params = await self.parameters(
                PARAMS[self.flavour], min(self._timeout(timeout_s), PARAM_BUDGET_S))
        return dict(self._limit_params)

    # -- mission ---------------------------------------------------------

    async def download_mission(self, timeout_s: float | None = None, *,
                               budget_s: float | None = None) -> list[MissionItem]:
        """The mission the vehicle holds now (for ArduPilot, item 0 is its home).

        A transfer cut short by the link (MAVSDK's TIMEOUT after its own
        retries, or the vehicle still busy with an earlier transfer: see
        _TRANSIENT_DOWNLOAD) is started again until `budget_s` (default
        TRANSFER_ATTEMPTS x timeout_s) is spent; a refusal is final.
        """
        async def once(left_s: float) -> list[MissionItem]:
            try:
                items = await self._call(
                    self._mission.download_mission(), "the mission download", left_s,
                    self._mission.cancel_mission_download, _TRANSIENT_DOWNLOAD,
                )
            except LinkError as error:
                if "NO_MISSION_AVAILABLE" in str(error):
                    return []
                raise
            return [from_mavsdk(item) for item in items]

        return await _retried(once, self._budget(timeout_s, budget_s))

    async def upload_mission(
        self,
        items: Sequence[MissionItem],
        progress: Callable[[float], None] | None = None,
        timeout_s: float | None = None,
        *,
        budget_s: float | None = None,
    ) -> None:
        """Upload `items`, calling progress(fraction 0..1) as the vehicle takes them.

        `timeout_s` bounds each step: the upload fails if the vehicle takes
        no item for that long (a silent link). A transfer cut short by the
        link (MAVSDK's TIMEOUT after its own per-message retries, or the
        vehicle answering a restart while still busy with the try before:
        _TRANSIENT_UPLOAD) is cancelled on the vehicle and started again
        until `budget_s` (default TRANSFER_ATTEMPTS x timeout_s) is spent; a
        refusal (DENIED, no space, unsupported, ...) is final at once.

        On ArduPilot, which writes items as they arrive, a failed upload may
        leave a mix of the old and the new mission: the caller puts a known
        one back (`pipeline`).
        """
        timeout_s = self._timeout(timeout_s)
        plan = MissionPlan([to_mavsdk(item) for item in items])

        async def once(left_s: float) -> None:
            stream = self._mission.upload_mission_with_progress(plan)
            step_s = min(timeout_s, left_s)
            try:
                while True:
                    try:
                        result, data = await asyncio.wait_for(anext(stream), step_s)
                    except StopAsyncIteration:
                        return
                    if progress is not None and not math.isnan(data.progress):
                        progress(float(data.progress))
            except TimeoutError:
                await self._cancel(self._mission.cancel_mission_upload)
                raise LinkError(
                    f"the autopilot at {self.url} stopped taking mission items "
                    f"(nothing for {step_s:g} s)."
                ) from None
            except MavsdkError as error:
                if _reason(error) not in _TRANSIENT_UPLOAD:
                    raise LinkError(f"the autopilot at {self.url} did not take the mission "
                                    f"({_reason(error)}).") from None
                # PX4 stays busy with the abandoned try (and refuses a new one) until its
                # partner cancels it or 5 s pass; ArduPilot lets its partner start over.
                await self._send_mission_ack(_MAV_MISSION_OPERATION_CANCELLED)
                raise _NoAnswer(f"the autopilot at {self.url} did not take the mission "
                                f"({_reason(error)}).") from None
            finally:
                await stream.aclose()

        await _retried(once, self._budget(timeout_s, budget_s))

    def _budget(self, timeout_s: float | None, budget_s: float | None) -> float:
        """The time all tries of one transfer may take."""
        return TRANSFER_ATTEMPTS * self._timeout(timeout_s) if budget_s is None else budget_s

    async def _send_mission_ack(self, result: int) -> None:
        """Send MISSION_ACK `result` (MAV_MISSION_RESULT) to the vehicle, unanswered."""
        target = await self._system.get_system_id()
        message = MavlinkMessage(
            message_name="MISSION_ACK", system_id=0, component_id=0, target_system_id=target,
            target_component_id=1, fields_json=json.dumps({
                "target_system": target, "target_component": 1, "type": result,
                "mission_type": 0}))
        try:
            await self._call(self._direct.send_message(message), "the mission cancel", 1.0)
        except LinkError:
            pass  # a lost cancel: the vehicle's own timeout ends its side

    async def clear_mission(self, timeout_s: float | None = None) -> None:
        """Remove every mission item from the vehicle."""
        await self._call(self._mission.clear_mission(), "the mission clear", timeout_s)

    # -- vehicle parameters ------------------------------------------------

    async def parameters(self, names: Sequence[str],
                         timeout_s: float | None = None) -> dict[str, float]:
        """The values of the named autopilot parameters (PARAM_VALUE), as floats.

        A name the autopilot does not have or does not answer for is left out
        (an older firmware, the other flavour's name, a lossy link), so the
        caller falls back to its own figure (`vehicle_limits` says which);
        reading stops when `timeout_s` is spent, keeping what arrived.
        """
        values: dict[str, float] = {}
        try:
            async with asyncio.timeout(self._timeout(timeout_s)):
                for name in names:
                    # ArduPilot keeps some as integers (LAND_SPEED): MAVSDK then
                    # answers WRONG_TYPE to the float read.
                    for getter in (self._param.get_param_float, self._param.get_param_int):
                        try:
                            value = await self._call(getter(name), f"the parameter {name}",
                                                     timeout_s)
                        except LinkError:
                            continue
                        values[name] = float(value)
                        break
        except TimeoutError:
            _log.info("parameters: %d of %d read from %s in time", len(values), len(names),
                      self.url)
        return values

    # -- flight ----------------------------------------------------------

    def status_texts(self, since_s: float = 0.0) -> list[str]:
        """The autopilot's STATUSTEXT messages received since `since_s` (loop time)."""
        return [text for t, text in self._texts if t >= since_s]

    def _why_not(self, since_s: float) -> str:
        """The autopilot's own latest reason since `since_s` ("PreArm: ..."), or ''."""
        texts = self.status_texts(since_s) or self.status_texts()
        reasons = [t for t in texts if _REFUSAL.search(t)]
        return (reasons or texts or [""])[-1]

    async def _watch_texts(self) -> None:
        stream = self._telemetry.subscribe_status_text()
        try:
            async for status in stream:
                self._texts.append((asyncio.get_running_loop().time(), status.text))
        finally:
            await stream.aclose()

    async def wait_ready_to_arm(self, timeout_s: float | None = None,
                                progress: Callable[[str], None] | None = None) -> bool:
        """Wait until the autopilot says it may be armed (SYS_STATUS pre-arm checks, as
        MAVSDK's health.is_armable reads them); True if it did within the timeout.

        `progress` gets a line every few seconds with the autopilot's latest
        reason ("PreArm: EKF3 waiting for GPS config data"). Not ready in
        time is not an error here: the arm command has the last word, and its
        refusal carries the reason.
        """
        timeout_s = self._timeout(timeout_s)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        said = -math.inf
        while True:
            if await self._ready_to_arm(timeout_s):
                return True
            now = loop.time()
            if now >= deadline:
                return False
            if progress is not None and now - said >= 5.0:
                reason = self._why_not(now - 10.0)
                progress("waiting for the vehicle to be ready to arm"
                         + (f" (it says: {reason})" if reason else ""))
                said = now
            await asyncio.sleep(0.5)

    async def _ready_to_arm(self, timeout_s: float | None) -> bool:
        """SYS_STATUS's pre-arm check bit where the vehicle reports it, else MAVSDK's
        health (which for ArduPilot stays False though its checks pass); and,
        where the vehicle reports its EKF (ArduPilot), a position from GPS."""
        ekf = self._raw.get("EKF_STATUS_REPORT")
        if ekf is not None and (not ekf.get("flags", 0) & _EKF_POS_HORIZ_ABS
                                or ekf.get("flags", 0) & _EKF_CONST_POS_MODE):
            return False
        status = self._raw.get("SYS_STATUS")
        if status is not None and status.get("onboard_control_sensors_present", 0) & _PREARM_CHECK:
            return bool(status.get("onboard_control_sensors_health", 0) & _PREARM_CHECK)
        health = await self._call(self._telemetry.health(), "the health report", timeout_s)
        return bool(health.is_armable)

    async def arm_and_start(self, timeout_s: float | None = None,
                            progress: Callable[[str], None] | None = None) -> None:
        """Wait (up to the timeout) until the vehicle is ready, arm, start the mission.

        Raises
        ------
        LinkError
            The arm or the mission start refused; the message quotes the
            autopilot's own reason (its latest STATUSTEXT, "PreArm: ...").
        """
        loop = asyncio.get_running_loop()
        asked_s = loop.time()
        ready = await self.wait_ready_to_arm(timeout_s, progress)
        try:
            await self._call(self._action.arm(), "the arm command", timeout_s)
        except LinkError as error:
            await asyncio.sleep(0.5)  # the reason follows the refusal within a few frames
            reason = self._why_not(asked_s)
            waited = "" if ready else (f" after waiting {self._timeout(timeout_s):g} s for it "
                                       "to be ready")
            raise LinkError(f"{str(error).rstrip('.')}{waited}"
                            + (f"; the autopilot says: {reason!r}." if reason else ".")) from None
        await self.start_mission(timeout_s, first_item=0)

    async def start_mission(self, timeout_s: float | None = None, *,
                            first_item: int | None = None) -> None:
        """Fly the uploaded mission now, from `first_item` if given (MISSION_SET_CURRENT).

        For a mission replaced in flight give the first new leg: ArduPilot
        otherwise resumes at its old index in the new list.
        """
        if first_item is not None:
            await self._call(self._mission.set_current_mission_item(first_item),
                             f"setting the current mission item to {first_item}", timeout_s)
        await self._call(self._mission.start_mission(), "the mission start", timeout_s)

    async def return_to_launch(self, timeout_s: float | None = None) -> None:
        """Command RTL (the vehicle flies home and lands by its own rules)."""
        await self._call(self._action.return_to_launch(), "the return-to-launch command",
                         timeout_s)

    async def mission_progress(self, timeout_s: float | None = None) -> tuple[int, int]:
        """(current item, item count) as MAVSDK last heard it (MISSION_CURRENT).

        The count is 0 until MAVSDK has transferred or been told of a mission.
        MAVSDK reports current == count once the last item is reached, which
        PX4 says and ArduPilot does not: its current item stays on the last
        one (see `flight_phase`).
        """
        progress = await self._call(self._mission.mission_progress(), "the mission progress",
                                    timeout_s)
        return int(progress.current), int(progress.total)

    async def is_connected(self) -> bool:
        """Whether MAVSDK still hears the autopilot (False after ~3 s without a heartbeat)."""
        return await self._system.is_connected()

    async def flight_state(self, timeout_s: float | None = None) -> FlightState:
        """Armed, landed state, position and ground speed, as last reported."""
        armed, landed, position, velocity = await asyncio.gather(
            self._call(self._telemetry.armed(), "the armed state", timeout_s),
            self._call(self._telemetry.landed_state(), "the landed state", timeout_s),
            self.position(timeout_s),
            self._call(self._telemetry.velocity_ned(), "the velocity", timeout_s))
        return FlightState(
            armed=bool(armed), landed=_LANDED.get(landed), position=position[:3],
            relative_alt_m=position[3],
            ground_speed_mps=math.hypot(velocity.north_m_s, velocity.east_m_s),
            climb_mps=-velocity.down_m_s)

    async def follow_mission(
        self,
        items: Sequence[MissionItem],
        on_item: Callable[[int, int], None] | None = None,
        *,
        until_landed: bool = True,
        timeout_s: float = 600.0,
        sample_s: float = 0.25,
        on_wait: Callable[[str], None] | None = None,
    ) -> FlightReport:
        """Arm, start the uploaded `items` and follow them to the end the vehicle reports.

        The end is what the vehicle says, never the item count alone: with
        `until_landed`, the vehicle has been in the air, is on its last item
        (or past it) and reports itself landed (EXTENDED_SYS_STATE) and
        disarmed; otherwise (a mission ending in a loiter) it has reached the
        last item, or holds within 3 m of it. A vehicle that lands and
        disarms before its last item ends the flight with a LinkError.

        Parameters
        ----------
        items : sequence of MissionItem
            The mission the vehicle holds (as uploaded).
        on_item : callable(current, total), optional
            Called each time the vehicle moves on to another item.
        until_landed : bool
            The mission ends on the ground (LAND, RTL).
        timeout_s : float
            For the whole flight, from the arm command.
        sample_s : float
            Period of the recorded track (wall seconds).
        on_wait : callable(str), optional
            Lines while waiting for the vehicle to be ready to arm.

        Returns
        -------
        FlightReport
            The items passed in order, the duration, the battery just before
            arming and just after the end, and the track.

        Raises
        ------
        LinkError
            Arming or starting refused (with the autopilot's reason), the
            vehicle down before the mission's end, or the end not reached
            within timeout_s.
        """
        loop = asyncio.get_running_loop()
        count = len(items)
        last_seq = count - 1
        battery_start = await self.battery(fresh=True)
        await self.request_rates()
        await self.arm_and_start(progress=on_wait)
        # The vehicle's clock where it sends one (a SITL's runs faster than the wall's).
        on_vehicle_clock = self.vehicle_time_s() is not None

        def clock() -> float:
            return self.vehicle_time_s() if on_vehicle_clock else loop.time()

        started, started_wall = clock(), loop.time()
        reached: list[int] = []
        track: list[TrackPoint] = []
        airborne = False
        current = -1
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    progress, total = await self.mission_progress()
                    state = await self.flight_state()
                    now = clock() - started
                    track.append(TrackPoint(now, *state.position, state.relative_alt_m,
                                            state.ground_speed_mps, state.climb_mps))
                    # Only forwards: ArduPilot's current item moves once it has disarmed.
                    if progress > current:
                        reached.extend(range(max(current, 0), min(progress, count)))
                        current = progress
                        if on_item is not None:
                            on_item(current, count)
                    airborne = airborne or not state.on_ground
                    on_last = current >= last_seq
                    if until_landed and airborne and state.on_ground and not state.armed:
                        if not on_last:
                            raise LinkError(
                                f"the vehicle at {self.url} landed and disarmed at item "
                                f"{current} of {count}, before the end of its mission.")
                        break
                    if not until_landed and airborne and (
                            current >= count
                            or (on_last and _distance_m(items[last_seq], state) < 3.0)):
                        break
                    await asyncio.sleep(sample_s)
        except TimeoutError:
            raise LinkError(
                f"the mission at {self.url} did not end within {timeout_s:g} s "
                f"(at item {current} of {count}).") from None
        reached.extend(range(max(current, 0), count))
        first_seq = 1 if self.flavour == "ardupilot" else 0  # ArduPilot's item 0 is home
        return FlightReport(
            items_reached=tuple(seq for seq in dict.fromkeys(reached) if seq >= first_seq),
            duration_s=clock() - started, battery_start=battery_start,
            battery_end=await self.battery(fresh=True), track=tuple(track),
            wall_s=loop.time() - started_wall)


class _NoAnswer(LinkError):
    """MAVSDK gave a request up as TIMEOUT after its own retries (a lossy link): worth
    trying again, where silence for the caller's whole timeout is not."""


async def _retried(attempt: Callable[[float], Awaitable], budget_s: float,
                   pause_s: float = 0.5):
    """`attempt(seconds left)`, again after a `_NoAnswer` while `budget_s` lasts (at least
    once); a refusal ends it at once. The pause lets a lossy link's stragglers land."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + budget_s
    number = 0
    while True:
        number += 1
        try:
            return await attempt(max(deadline - loop.time(), 0.1))
        except _NoAnswer as error:
            if loop.time() + pause_s >= deadline:
                message = str(error).rstrip(".")
                raise LinkError(f"{message}, {number} attempts in {budget_s:g} s." if number > 1
                                else f"{message}.") from None
        await asyncio.sleep(pause_s)


def _settle(future: asyncio.Future) -> None:
    """Retrieve the outcome of a request nobody waits for any more (after a timeout),
    so asyncio does not log it as 'never retrieved'."""
    if not future.cancelled():
        future.exception()


def _reason(error: MavsdkError) -> str:
    """The MAVSDK result name of a failed request (DENIED, TIMEOUT, ...)."""
    result = getattr(error, "result", None)
    return result.name if result is not None else str(error)


_FLAVOURS = {Autopilot.PX4: "px4", Autopilot.ARDUPILOT: "ardupilot"}


def _set_message_timeout(mavsdk: Mavsdk, seconds: float) -> None:
    """Mavsdk::set_timeout_s, which the Python binding does not wrap: MAVSDK's wait for
    each answer (commands, parameters, mission items) before it sends again."""
    try:
        setter = _cmavsdk_lib.mavsdk_set_timeout_s
        setter.argtypes, setter.restype = [ctypes.c_void_p, ctypes.c_double], None
        setter(mavsdk._mavsdk._handle, seconds)
    except AttributeError:  # another binding: keep MAVSDK's default
        _log.info("MAVSDK's message timeout cannot be set; it stays at its default")


async def connect(url: str = DEFAULT_URL, *, timeout_s: float = 10.0) -> Link:
    """Open `url` and wait for an autopilot's heartbeat.

    Parameters
    ----------
    url : str
        Any MAVSDK connection URL: ``udpin://0.0.0.0:14540`` (listen, PX4
        SITL), ``udpout://HOST:PORT`` (send first), ``tcpout://HOST:PORT``
        (ArduPilot SITL's 5760), ``serial:///dev/ttyAMA0:921600``.
    timeout_s : float
        How long to wait for the heartbeat; also the default for every later wait.

    Returns
    -------
    Link
        With ``flavour`` "px4" or "ardupilot" from the heartbeat's autopilot
        type ("px4" for a generic MAVLink autopilot: the standard mission
        protocol without a home item).

    Raises
    ------
    LinkError
        If the URL cannot be opened, or no autopilot answers within timeout_s.

    Example
    -------
    (needs an autopilot, so not run as a doctest)

    >>> async with await connect("udpin://127.0.0.1:14540", timeout_s=5) as link:  # doctest: +SKIP
    ...     print(link.flavour, await link.home())
    """
    log_subscribe(_log_mavsdk)
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    _set_message_timeout(mavsdk, MESSAGE_TIMEOUT_S)
    try:
        await mavsdk.add_any_connection(url)
    except MavsdkConnectionError as error:
        mavsdk.destroy()
        hint = ("expected a MAVSDK URL such as udpin://0.0.0.0:14540, tcpout://HOST:PORT or "
                "serial:///dev/ttyAMA0:921600" if "URL_INVALID" in str(error)
                else "check that the device or port exists and no other program holds it")
        raise LinkError(f"cannot open connection {url!r} ({error}); {hint}.") from None
    system = await mavsdk.first_autopilot(timeout_s=timeout_s)
    if system is None:
        mavsdk.destroy()
        raise LinkError(f"no autopilot answered at {url} within {timeout_s:g} s (no heartbeat).")
    flavour = _FLAVOURS.get(await system.autopilot_type(), "px4")
    return Link(mavsdk, system, url, flavour, timeout_s)


__all__ = [
    "DEFAULT_URL",
    "TELEMETRY_RATES_HZ",
    "TRANSFER_ATTEMPTS",
    "MESSAGE_TIMEOUT_S",
    "STREAM_REREQUEST_S",
    "Battery",
    "VehicleState",
    "FlightState",
    "TrackPoint",
    "FlightReport",
    "Link",
    "connect",
    "compare_missions",
    "item_differences",
    "to_mavsdk",
    "from_mavsdk",
]
