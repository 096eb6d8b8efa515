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
import logging
import math
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import dataclass

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.exceptions import MavsdkConnectionError, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionItem as MavsdkItem
from mavsdk.asyncio.plugins.mission_raw import MissionPlan, MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import FixType, TelemetryAsync
from mavsdk.logging import LogLevel, log_subscribe

from ecoflight_companion.errors import LinkError
from ecoflight_companion.mission import MISSION_ITEM_FIELDS, MissionItem

#: The connection PX4 SITL (and a PX4 companion link) offers the offboard API on.
DEFAULT_URL = "udpin://0.0.0.0:14540"

#: Tries of a mission transfer before a timeout is final (MAVSDK retries each message
#: a few times, which 20 % packet loss can exhaust).
TRANSFER_ATTEMPTS = 3

#: Telemetry rates this program needs; ArduPilot streams only what a link asks for.
TELEMETRY_RATES_HZ = {"position": 2.0, "home": 1.0, "battery": 1.0, "in_air": 1.0,
                      "gps_info": 1.0}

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
_log = logging.getLogger(__name__)


def _log_mavsdk(level: LogLevel, message: str, file: str | None, line: int) -> bool:
    # MAVSDK prints to the console by default; a program here speaks in one
    # sentence, so its chatter goes to logging, below WARNING (silent unless asked).
    _log.log(logging.DEBUG if level <= LogLevel.INFO else logging.INFO, "mavsdk: %s", message)
    return True


@dataclass(frozen=True)
class Battery:
    """What the vehicle reports about its battery (None: not reported).

    remaining_fraction is 0..1; consumed_ah is the charge drawn since boot.
    """

    remaining_fraction: float | None
    voltage_v: float | None
    consumed_ah: float | None


@dataclass(frozen=True)
class VehicleState:
    """A snapshot of the vehicle: flavour, home, position, battery.

    home and position are (lat_deg, lon_deg, alt_amsl_m).
    """

    url: str
    flavour: str
    home: tuple[float, float, float]
    position: tuple[float, float, float]
    relative_alt_m: float
    battery: Battery


@dataclass(frozen=True)
class FlightReport:
    """How a flown mission went: the items the vehicle passed, in order."""

    items_reached: tuple[int, ...]
    duration_s: float
    battery_start: Battery
    battery_end: Battery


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
        if self._running:
            await asyncio.wait(self._running, timeout=15.0)
        self._mavsdk.destroy()

    # -- helpers ---------------------------------------------------------

    def _timeout(self, timeout_s: float | None) -> float:
        return self.timeout_s if timeout_s is None else timeout_s

    async def _call(self, call: Awaitable, what: str, timeout_s: float | None,
                    cancel: Callable[[], Awaitable] | None = None):
        """Await one MAVSDK request, as LinkError on refusal or timeout.

        On a timeout the request runs on in MAVSDK (its own retries end it);
        `cancel`, if given, asks MAVSDK to stop it at once.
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
            if _reason(error) == "TIMEOUT":
                raise _NoAnswer(
                    f"the autopilot at {self.url} did not answer {what} (TIMEOUT)."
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
        """The last `name` report MAVSDK holds if `accept`able, else the next one that is."""
        cached = await self._call(getattr(self._telemetry, name)(), f"the {what}", timeout_s)
        if accept(cached):
            return cached
        return await self._first(getattr(self._telemetry, f"subscribe_{name}")(), what,
                                 timeout_s, accept)

    # -- telemetry -------------------------------------------------------

    async def request_rates(self, timeout_s: float = 2.0) -> dict[str, bool]:
        """Ask for the telemetry streams this program reads (TELEMETRY_RATES_HZ).

        An autopilot that streams them anyway may refuse or ignore the
        request, so a refusal is not an error: the return value says which
        requests were acknowledged, and the reads that follow time out if a
        stream truly never comes.
        """
        async def ask(name: str, rate_hz: float) -> bool:
            setter = getattr(self._telemetry, f"set_rate_{name}")
            try:
                await self._call(setter(rate_hz), f"the {name} rate request", timeout_s)
            except LinkError:
                return False
            return True

        names = list(TELEMETRY_RATES_HZ)
        answers = await asyncio.gather(*(ask(n, TELEMETRY_RATES_HZ[n]) for n in names))
        return dict(zip(names, answers))

    async def home(self, timeout_s: float | None = None) -> tuple[float, float, float]:
        """Home position (lat_deg, lon_deg, alt_amsl_m), from HOME_POSITION."""
        home = await self._latest("home", "home position (HOME_POSITION)", timeout_s,
                                  lambda h: not math.isnan(h.latitude_deg))
        return (home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)

    async def position(self, timeout_s: float | None = None) -> tuple[float, float, float, float]:
        """Position (lat_deg, lon_deg, alt_amsl_m, relative_alt_m), from GLOBAL_POSITION_INT."""
        position = await self._latest("position", "position (GLOBAL_POSITION_INT)", timeout_s,
                                      lambda p: not math.isnan(p.latitude_deg))
        return (position.latitude_deg, position.longitude_deg,
                position.absolute_altitude_m, position.relative_altitude_m)

    async def battery(self, timeout_s: float | None = None, *, fresh: bool = False) -> Battery:
        """The battery as reported (SYS_STATUS / BATTERY_STATUS).

        fresh: not the last report but the next one, and preferably one with
        the charge drawn (BATTERY_STATUS), as a flight's energy needs; it falls
        back to any report if none with it comes in time.
        """
        what = "battery status (BATTERY_STATUS)"
        if not fresh:
            battery = await self._latest("battery", what, timeout_s,
                                         lambda b: not math.isnan(b.remaining_percent))
        else:
            try:
                battery = await self._first(self._telemetry.subscribe_battery(), what, timeout_s,
                                            lambda b: not math.isnan(b.capacity_consumed_ah))
            except LinkError:
                battery = await self._first(self._telemetry.subscribe_battery(), what, timeout_s)
        remaining_pct = _number(battery.remaining_percent)
        return Battery(
            remaining_fraction=None if remaining_pct is None else remaining_pct / 100.0,
            voltage_v=_number(battery.voltage_v),
            consumed_ah=_number(battery.capacity_consumed_ah),
        )

    async def state(self, timeout_s: float | None = None) -> VehicleState:
        """Home, position and battery, read together (rates requested first)."""
        await self.request_rates()
        home, position, battery = await asyncio.gather(
            self.home(timeout_s), self.position(timeout_s), self.battery(timeout_s)
        )
        return VehicleState(
            url=self.url, flavour=self.flavour, home=home, position=position[:3],
            relative_alt_m=position[3], battery=battery,
        )

    async def wait_position_fix(self, timeout_s: float | None = None) -> None:
        """Wait until the GPS reports a 3-D fix (GPS_RAW_INT).

        The GPS report rather than MAVSDK's health flags: ArduPilot derives
        those from EKF messages a link may not get, while every autopilot
        sends GPS_RAW_INT; an arming check still has the last word.
        """
        await self._first(
            self._telemetry.subscribe_gps_info(), "3-D GPS fix (GPS_RAW_INT)", timeout_s,
            lambda gps: gps.fix_type >= FixType.FIX_3D,
        )

    # -- mission ---------------------------------------------------------

    async def download_mission(self, timeout_s: float | None = None, *,
                               attempts: int = TRANSFER_ATTEMPTS) -> list[MissionItem]:
        """The mission the vehicle holds now (for ArduPilot, item 0 is its home).

        A transfer MAVSDK gives up as TIMEOUT (a lossy link) is tried again,
        up to `attempts` times in all; silence for timeout_s is final.
        """
        async def once() -> list[MissionItem]:
            try:
                items = await self._call(
                    self._mission.download_mission(), "the mission download", timeout_s,
                    self._mission.cancel_mission_download,
                )
            except LinkError as error:
                if "NO_MISSION_AVAILABLE" in str(error):
                    return []
                raise
            return [from_mavsdk(item) for item in items]

        return await _retried(once, attempts)

    async def upload_mission(
        self,
        items: Sequence[MissionItem],
        progress: Callable[[float], None] | None = None,
        timeout_s: float | None = None,
        *,
        attempts: int = TRANSFER_ATTEMPTS,
    ) -> None:
        """Upload `items`, calling progress(fraction 0..1) as the vehicle takes them.

        `timeout_s` bounds each step: the upload fails if the vehicle takes
        no item for that long (a silent link). A transfer MAVSDK gives up
        as TIMEOUT (its own per-message retries exhausted: a lossy link) is
        started again, up to `attempts` times in all; a refusal (DENIED, no
        space, ...) is final at once.
        """
        timeout_s = self._timeout(timeout_s)
        plan = MissionPlan([to_mavsdk(item) for item in items])

        async def once() -> None:
            stream = self._mission.upload_mission_with_progress(plan)
            try:
                while True:
                    try:
                        result, data = await asyncio.wait_for(anext(stream), timeout_s)
                    except StopAsyncIteration:
                        return
                    if progress is not None and not math.isnan(data.progress):
                        progress(float(data.progress))
            except TimeoutError:
                await self._cancel(self._mission.cancel_mission_upload)
                raise LinkError(
                    f"the autopilot at {self.url} stopped taking mission items "
                    f"(nothing for {timeout_s:g} s)."
                ) from None
            except MavsdkError as error:
                kind = _NoAnswer if _reason(error) == "TIMEOUT" else LinkError
                raise kind(
                    f"the autopilot at {self.url} did not take the mission ({_reason(error)})."
                ) from None
            finally:
                await stream.aclose()

        await _retried(once, attempts)

    async def clear_mission(self, timeout_s: float | None = None) -> None:
        """Remove every mission item from the vehicle."""
        await self._call(self._mission.clear_mission(), "the mission clear", timeout_s)

    # -- flight ----------------------------------------------------------

    async def arm_and_start(self, timeout_s: float | None = None) -> None:
        """Arm, then start the uploaded mission from its first item."""
        await self._call(self._action.arm(), "the arm command", timeout_s)
        await self.start_mission(timeout_s)

    async def start_mission(self, timeout_s: float | None = None) -> None:
        """Switch to mission mode (an armed, flying vehicle flies the uploaded mission now)."""
        await self._call(self._mission.start_mission(), "the mission start", timeout_s)

    async def return_to_launch(self, timeout_s: float | None = None) -> None:
        """Command RTL."""
        await self._call(self._action.return_to_launch(), "the return-to-launch command",
                         timeout_s)

    async def mission_progress(self, timeout_s: float | None = None) -> tuple[int, int]:
        """(current item, item count) as MAVSDK last heard it (MISSION_CURRENT).

        The count is 0 until MAVSDK has transferred or been told of a mission.
        """
        progress = await self._call(self._mission.mission_progress(), "the mission progress",
                                    timeout_s)
        return (int(progress.current), int(progress.total))

    # Added for ecoflight-daemon (issue 8), which follows and redirects a flight.

    async def is_connected(self) -> bool:
        """Whether MAVSDK still hears the autopilot (False after ~3 s without a heartbeat)."""
        return await self._system.is_connected()

    async def start_mission(self, timeout_s: float | None = None) -> None:
        """(Re)start the uploaded mission without arming: for a mission replaced in flight."""
        await self._call(self._mission.start_mission(), "the mission start", timeout_s)

    async def mission_progress(self, timeout_s: float | None = None) -> tuple[int, int]:
        """(current item, item count) as last reported; current == count when finished."""
        progress = await self._call(self._mission.mission_progress(), "the mission progress",
                                    timeout_s)
        return int(progress.current), int(progress.total)

    async def return_to_launch(self, timeout_s: float | None = None) -> None:
        """Command RTL (the vehicle flies home and lands by its own rules)."""
        await self._call(self._action.return_to_launch(), "the return-to-launch command",
                         timeout_s)

    async def fly_mission(
        self,
        item_count: int,
        on_item: Callable[[int, int], None] | None = None,
        *,
        until_disarmed: bool = True,
        timeout_s: float = 600.0,
    ) -> FlightReport:
        """Arm, start the uploaded mission and follow it to its end.

        Parameters
        ----------
        item_count : int
            Items in the uploaded mission (MAVSDK does not always know it).
        on_item : callable(current, total), optional
            Called each time the vehicle moves on to another item.
        until_disarmed : bool
            Also wait for the vehicle to disarm (a mission that lands).
        timeout_s : float
            For the whole flight.

        Returns
        -------
        FlightReport
            The items passed, in order, and the battery just before arming
            and just after the end (fresh reports, not cached ones).

        Raises
        ------
        LinkError
            Arming or starting refused, or the mission not over within timeout_s.
        """
        loop = asyncio.get_running_loop()
        battery_start = await self.battery(fresh=True)
        # Subscribed before the start, so no item change is missed.
        stream = self._mission.subscribe_mission_progress()
        # MAVSDK counts an item as reached with current = seq + 1; ArduPilot's item 0
        # is home and is never flown.
        first_seq = 1 if self.flavour == "ardupilot" else 0
        current = first_seq
        started = loop.time()
        try:
            await self.arm_and_start()
            async with asyncio.timeout(timeout_s):
                async for progress in stream:
                    if progress.current != current:
                        current = progress.current
                        if on_item is not None:
                            on_item(current, item_count)
                    if current >= item_count:
                        break
                if until_disarmed:
                    await self._first(self._telemetry.subscribe_armed(), "disarm after landing",
                                      timeout_s, lambda armed: not armed)
        except TimeoutError:
            raise LinkError(
                f"the mission at {self.url} did not end within {timeout_s:g} s "
                f"(at item {current} of {item_count})."
            ) from None
        finally:
            await stream.aclose()
        return FlightReport(
            items_reached=tuple(range(first_seq, current)), duration_s=loop.time() - started,
            battery_start=battery_start, battery_end=await self.battery(fresh=True),
        )


class _NoAnswer(LinkError):
    """MAVSDK gave a request up as TIMEOUT after its own retries (a lossy link): worth
    trying again, where silence for the caller's whole timeout is not."""


async def _retried(attempt: Callable[[], Awaitable], attempts: int):
    """`attempt()`, again after a timeout, `attempts` times in all; a refusal ends it at once."""
    for number in range(1, attempts + 1):
        try:
            return await attempt()
        except _NoAnswer as error:
            if number == attempts:
                message = str(error).rstrip(".")
                raise LinkError(f"{message}, {attempts} attempts." if attempts > 1
                                else f"{message}.") from None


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
    >>> async with await connect("udpin://127.0.0.1:14540", timeout_s=5) as link:
    ...     print(link.flavour, await link.home())
    """
    log_subscribe(_log_mavsdk)
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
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
    "Battery",
    "VehicleState",
    "FlightReport",
    "Link",
    "connect",
    "compare_missions",
    "item_differences",
    "to_mavsdk",
    "from_mavsdk",
]
