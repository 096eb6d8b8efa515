"""The MAVLink link to one autopilot, through MAVSDK 4.x (native binding).

`connect(url)` opens any connection URL MAVSDK takes (``udpin://0.0.0.0:14540``,
``udpout://HOST:PORT``, ``tcpout://HOST:PORT``, ``serial:///dev/ttyAMA0:921600``),
waits for an autopilot's heartbeat and returns a `Link`. The link reads the
vehicle: telemetry streams and their rates, home, position, battery, landed
and flight state, parameters. Its parts do the rest:

- ``link.missions`` (`mission_transfer.MissionTransfer`): download, upload, clear;
- ``link.flight`` (`flight_control.FlightControl`): arm, start, RTL, follow a mission;
- ``link.session`` (`mavsdk_session.MavsdkSession`): the MAVSDK requests under them.

Every wait has a timeout, and a wait that runs out raises `LinkError` naming
the URL and what did not arrive.

This module is an edge: it does I/O and holds no physics.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from mavsdk.asyncio.plugins.telemetry import LandedState

from ecoflight_companion.energy.vehicle_limits import PARAMS
from ecoflight_companion.errors import LinkError
from ecoflight_companion.vehicle.flight_control import FlightControl
from ecoflight_companion.vehicle.mavsdk_session import MavsdkSession, open_session
from ecoflight_companion.vehicle.mission_transfer import MissionTransfer

#: The connection PX4 SITL (and a PX4 companion link) offers the offboard API on.
DEFAULT_URL = "udpin://0.0.0.0:14540"

#: Longest wait for the limiting parameters at the first `state` of a link (seconds).
PARAM_BUDGET_S = 5.0

#: While a telemetry stream a wait needs does not come, it is asked for again this often
#: (a lost SET_MESSAGE_INTERVAL leaves ArduPilot silent: it streams only what is asked).
STREAM_REREQUEST_S = 2.0

#: Telemetry rates this program needs; ArduPilot streams only what a link asks for.
TELEMETRY_RATES_HZ = {"position": 4.0, "home": 1.0, "battery": 1.0, "in_air": 1.0,
                      "landed_state": 2.0, "velocity_ned": 4.0, "gps_info": 1.0}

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
_SET_MESSAGE_INTERVAL = 511
# EXTENDED_SYS_STATE landed_state: True on the ground, False in the air, None unknown.
_LANDED = {LandedState.ON_GROUND: True, LandedState.IN_AIR: False,
           LandedState.TAKING_OFF: False, LandedState.LANDING: False}
_log = logging.getLogger(__name__)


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


def _on_ground(landed: bool | None, relative_alt_m: float) -> bool:
    """The vehicle's landed state where it reports one, else its height above home < 1 m."""
    return relative_alt_m < 1.0 if landed is None else landed


def _valid_fix(lat_deg: float, lon_deg: float) -> bool:
    """A position worth reading: ArduPilot sends 0, 0 until its EKF has an origin."""
    return not (math.isnan(lat_deg) or (lat_deg == 0.0 and lon_deg == 0.0))


def _reported(value: float) -> float | None:
    """A reported figure, or None where the vehicle sent NaN (unknown)."""
    return None if value is None or math.isnan(value) else float(value)


class Link:
    """An open MAVSDK connection to one autopilot; use `connect` to make one.

    Every method takes ``timeout_s`` (default: the one given to `connect`) and
    raises LinkError naming the URL when what it waits for does not arrive.
    ``missions`` and ``flight`` are its mission transfer and flight control.
    Use as ``async with await connect(url) as link:`` or call `close`.
    """

    def __init__(self, session: MavsdkSession):
        self.session = session
        self.url = session.url
        self.flavour = session.flavour
        for name in RAW_RATES_HZ:
            session.watch_message(name)
        self._limit_params: dict[str, float] | None = None
        self.missions = MissionTransfer(session)
        self.flight = FlightControl(self)

    async def __aenter__(self) -> Link:
        return self

    async def __aexit__(self, *exc_info) -> None:
        await self.close()

    async def close(self) -> None:
        """Wait for MAVSDK calls still in flight, then release MAVSDK."""
        await self.session.close()

    async def is_connected(self) -> bool:
        """Whether MAVSDK still hears the autopilot (False after ~3 s without a heartbeat)."""
        return await self.session.system.is_connected()

    # -- telemetry streams -------------------------------------------------

    async def request_rates(self, timeout_s: float = 2.0,
                            names: Sequence[str] | None = None) -> dict[str, bool]:
        """Ask for the telemetry streams this program reads (TELEMETRY_RATES_HZ and
        RAW_RATES_HZ; `names`: only those of them).

        An autopilot that streams them anyway may refuse or ignore the
        request, so a refusal is not an error: the return value says which
        requests were acknowledged, and the reads that follow ask again while
        a stream does not come, and time out if it truly never does.
        """
        session = self.session

        async def ask(name: str, rate_hz: float) -> bool:
            setter = getattr(session.telemetry, f"set_rate_{name}")
            try:
                await session.call(setter(rate_hz), f"the {name} rate request", timeout_s)
            except LinkError:
                return False
            return True

        async def ask_raw(name: str) -> bool:
            message_id, rate_hz = RAW_RATES_HZ[name]
            return await session.send_command(_SET_MESSAGE_INTERVAL, f"the {name} rate request",
                                              timeout_s, message_id, 1e6 / rate_hz)

        wanted = list(TELEMETRY_RATES_HZ) + list(RAW_RATES_HZ) if names is None else names
        asks = [ask(n, TELEMETRY_RATES_HZ[n]) if n in TELEMETRY_RATES_HZ else ask_raw(n)
                for n in wanted]
        return dict(zip(wanted, await asyncio.gather(*asks), strict=True))

    async def _latest_report(self, name: str, what: str, timeout_s: float | None,
                             accept: Callable[[object], bool]):
        """The last `name` report MAVSDK holds if `accept`able, else the next one that is.

        While none comes, its streams (`_STREAMS`) are asked for again every
        STREAM_REREQUEST_S: a lost rate request would otherwise leave ArduPilot
        silent for the whole wait.
        """
        session = self.session
        timeout_s = session.timeout(timeout_s)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        cached = await session.call(getattr(session.telemetry, name)(), f"the {what}", timeout_s)
        if accept(cached):
            return cached
        asked = 0
        while True:
            left = deadline - loop.time()
            try:
                return await session.first_report(
                    getattr(session.telemetry, f"subscribe_{name}")(), what,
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

    # -- what the vehicle reports --------------------------------------------

    def vehicle_time_s(self) -> float | None:
        """The vehicle's clock (GLOBAL_POSITION_INT.time_boot_ms) as last heard, seconds.

        A simulator running faster than real time runs this clock faster too:
        durations of a flight are measured on it, not on the wall.
        """
        fields = self.session.last_message("GLOBAL_POSITION_INT")
        return None if fields is None else fields.get("time_boot_ms", 0) / 1000.0

    async def home(self, timeout_s: float | None = None) -> tuple[float, float, float]:
        """Home position (lat_deg, lon_deg, alt_amsl_m), from HOME_POSITION."""
        home = await self._latest_report("home", "home position (HOME_POSITION)", timeout_s,
                                         lambda h: _valid_fix(h.latitude_deg, h.longitude_deg))
        return (home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)

    async def position(self, timeout_s: float | None = None) -> tuple[float, float, float, float]:
        """Position (lat_deg, lon_deg, alt_amsl_m, relative_alt_m), from GLOBAL_POSITION_INT."""
        position = await self._latest_report(
            "position", "position (GLOBAL_POSITION_INT)", timeout_s,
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
        session = self.session
        what = "battery status (BATTERY_STATUS)"
        asked_s = asyncio.get_running_loop().time()
        if not fresh:
            try:
                battery = await self._latest_report(
                    "battery", what, timeout_s,
                    lambda b: not (math.isnan(b.remaining_percent) and math.isnan(b.voltage_v)))
            except LinkError:
                return Battery(None, None, None)
        else:
            try:
                battery = await session.first_report(
                    session.telemetry.subscribe_battery(), what, timeout_s,
                    lambda b: not math.isnan(b.capacity_consumed_ah))
            except LinkError:
                battery = await session.first_report(session.telemetry.subscribe_battery(),
                                                     what, timeout_s)
            # energy_consumed comes on its own subscription: wait for a report as new.
            for _ in range(40):
                arrived_s = session.last_message_at("BATTERY_STATUS")
                if arrived_s is not None and arrived_s > asked_s:
                    break
                await asyncio.sleep(0.05)
        remaining_pct = _reported(battery.remaining_percent)
        if remaining_pct is not None and remaining_pct < 0.0:
            remaining_pct = None  # MAVLink's -1: the vehicle does not know
        energy_hj = (session.last_message("BATTERY_STATUS") or {}).get("energy_consumed", -1)
        return Battery(
            remaining_fraction=None if remaining_pct is None else remaining_pct / 100.0,
            voltage_v=_reported(battery.voltage_v),
            consumed_ah=_reported(battery.capacity_consumed_ah),
            consumed_j=None if energy_hj < 0 else 100.0 * energy_hj,  # -1: not reported
        )

    async def landed(self, timeout_s: float | None = None) -> bool | None:
        """The vehicle's landed state (EXTENDED_SYS_STATE): True on the ground, False in
        the air, None if it does not say."""
        state = await self.session.call(self.session.telemetry.landed_state(),
                                        "the landed state", timeout_s)
        return _LANDED.get(state)

    async def flight_state(self, timeout_s: float | None = None) -> FlightState:
        """Armed, landed state, position and ground speed, as last reported."""
        session = self.session
        armed, landed, position, velocity = await asyncio.gather(
            session.call(session.telemetry.armed(), "the armed state", timeout_s),
            session.call(session.telemetry.landed_state(), "the landed state", timeout_s),
            self.position(timeout_s),
            session.call(session.telemetry.velocity_ned(), "the velocity", timeout_s))
        return FlightState(
            armed=bool(armed), landed=_LANDED.get(landed), position=position[:3],
            relative_alt_m=position[3],
            ground_speed_mps=math.hypot(velocity.north_m_s, velocity.east_m_s),
            climb_mps=-velocity.down_m_s)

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

    # -- parameters ------------------------------------------------------------

    async def limit_parameters(self, timeout_s: float | None = None) -> dict[str, float]:
        """The parameters that limit a mission (vehicle_limits.PARAMS), read once per link.

        Once: they are set on the ground, not in flight, and a vehicle that
        serves no parameters would cost every read its whole budget (at most
        PARAM_BUDGET_S).
        """
        if self._limit_params is None:
            self._limit_params = await self.parameters(
                PARAMS[self.flavour], min(self.session.timeout(timeout_s), PARAM_BUDGET_S))
        return dict(self._limit_params)

    async def parameters(self, names: Sequence[str],
                         timeout_s: float | None = None) -> dict[str, float]:
        """The values of the named autopilot parameters (PARAM_VALUE), as floats.

        A name the autopilot does not have or does not answer for is left out
        (an older firmware, the other flavour's name, a lossy link), so the
        caller falls back to its own figure (`vehicle_limits` says which);
        reading stops when `timeout_s` is spent, keeping what arrived.
        """
        session = self.session
        values: dict[str, float] = {}
        try:
            async with asyncio.timeout(session.timeout(timeout_s)):
                for name in names:
                    # ArduPilot keeps some as integers (LAND_SPEED): MAVSDK then
                    # answers WRONG_TYPE to the float read.
                    for getter in (session.param.get_param_float, session.param.get_param_int):
                        try:
                            value = await session.call(getter(name), f"the parameter {name}",
                                                       timeout_s)
                        except LinkError:
                            continue
                        values[name] = float(value)
                        break
        except TimeoutError:
            _log.info("parameters: %d of %d read from %s in time", len(values), len(names),
                      self.url)
        return values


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
    ...     await link.missions.upload(mission.items)
    ...     report = await link.flight.follow_mission(mission.items)
    """
    return Link(await open_session(url, timeout_s=timeout_s))


__all__ = [
    "DEFAULT_URL",
    "PARAM_BUDGET_S",
    "TELEMETRY_RATES_HZ",
    "STREAM_REREQUEST_S",
    "Battery",
    "VehicleState",
    "FlightState",
    "Link",
    "connect",
]
