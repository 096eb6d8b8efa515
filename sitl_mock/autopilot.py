"""MockAutopilot: the clock, the loop and the parts it ties together, and the API for tests.

One thread owns the socket (sitl_mock.endpoint): it reads datagrams through
the faulty link, dispatches messages (the mission protocol to MissionServer,
the parameter protocol to ParamServer, commands and mode changes to the
Commander, stream requests to Streams), steps the vehicle in simulated time,
reports what it did (sitl_mock.reports) and streams telemetry in wall time.

Start-up, arming, mode changes and the end of a mission follow the real
autopilots (see flavours.py for what was seen on each): readiness.py (when
it may arm), commands.py (commands, arming and its refusals), modes.py (mode
changes, the mission's start). Parameters (params.py) are served over the
parameter protocol and read live by the flight rules (rules.py).
"""

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.cli import MockInputError
from sitl_mock.commands import Commander
from sitl_mock.endpoint import Endpoint
from sitl_mock.faults import Address, Faults, LinkStats
from sitl_mock.flavours import FLAVOURS
from sitl_mock.missions import MissionServer
from sitl_mock.params import ParamServer, ParamStore
from sitl_mock.plans import Item
from sitl_mock.power import AIRFRAMES, Airframe
from sitl_mock.readiness import Readiness
from sitl_mock.reports import Reporter
from sitl_mock.rules import rules_for
from sitl_mock.telemetry import Streams, Telemetry, degE7
from sitl_mock.track import Track
from sitl_mock.vehicle import Vehicle

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's Zurich home
MAX_STEP_S = 0.05  # simulated time per physics step
_TICK_S = 0.01  # wall-clock loop period
_MISSION_MESSAGES = {
    "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_ACK",
}
_PARAM_MESSAGES = {"PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET"}
_COMMAND_MESSAGES = {"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "MISSION_SET_CURRENT"}


@dataclass(frozen=True)
class Snapshot:
    """The mock's true state, for tests to compare telemetry against.

    mode is one of "HOLD", "MISSION", "TAKEOFF", "LAND", "RTL", "MANUAL", "GUIDED"
    (sitl_mock.flavours), whatever the flavour's own numbers are (ArduCopter's
    STABILIZE is "MANUAL"). landed_state is the MAV_LANDED_STATE sent; ready says the
    EKF is ready (any mode may be armed, AUTO entered); cruise_mps is the horizontal
    speed a mission leg is flown at now.
    """

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_m: float
    home: tuple[float, float, float]
    battery_pct: int
    armed: bool
    landed: bool
    mode: str
    energy_used_j: float
    time_s: float
    mission_current: int
    landed_state: int = 0
    ready: bool = True
    cruise_mps: float = 0.0


class _Fanout:
    """The file-like object pymavlink writes packed messages to: one datagram per message."""

    def __init__(self, transmit: Callable[[bytes], None]) -> None:
        self.transmit = transmit

    def write(self, data: bytes) -> None:
        self.transmit(bytes(data))


class MockAutopilot:
    """A scripted PX4 or ArduPilot that MAVSDK talks to over real UDP.

    Parameters
    ----------
    out : (host, port)
        Where to send MAVLink (where MAVSDK listens, e.g. 14540).
    flavour : "px4" or "ardupilot"
    home : (lat_deg, lon_deg, alt_amsl_m)
    sysid, compid : int
        The mock's MAVLink system and component ids.
    speedup : float
        Simulated seconds per wall-clock second (flight, battery, start-up). Telemetry
        rates and mission-protocol timeouts stay in wall-clock time, as MAVSDK's do.
    seed : int
        Seeds the fault draws.
    faults : Faults
        Initial faults; change them later with `set_faults`.
    track_path : path or None
        Write the flown track as JSON Lines there.
    params : mapping name -> value, optional
        Vehicle parameters at boot instead of the flavour's defaults (sitl_mock.params),
        in the autopilot's own units (ArduPilot: cm, cm/s, centidegrees).
    ekf_ready_after_s : float, optional
        Simulated seconds from boot until the vehicle may be armed in any mode and
        fly AUTO (default: the flavour's, 41 s ArduPilot, 4.5 s PX4); 0 makes it ready
        at once. ArduPilot's STABILIZE arms at 58 % of it.
    airframe : sitl_mock.power.Airframe, optional
        The frame and its power model (default: ArduPilot SITL's quad, or an Iris-class
        quad for PX4).
    battery_wh : float, optional
        The battery's energy (default: from the battery parameter and the airframe).
    profile : object with battery_capacity_wh, optional
        Kept for older callers (a planner's drone profile): only its battery
        capacity is used, as battery_wh.

    Example
    -------
    >>> with MockAutopilot(("127.0.0.1", 14540), speedup=10) as mock:  # doctest: +SKIP
    ...     ...  # connect MAVSDK to udpin://0.0.0.0:14540
    """

    def __init__(
        self,
        out: Address,
        *,
        flavour: str = "px4",
        home: tuple[float, float, float] = DEFAULT_HOME,
        sysid: int = 1,
        compid: int = 1,
        speedup: float = 1.0,
        seed: int = 0,
        faults: Faults | None = None,
        track_path: str | Path | None = None,
        params: Mapping[str, float] | None = None,
        ekf_ready_after_s: float | None = None,
        airframe: Airframe | None = None,
        battery_wh: float | None = None,
        profile: object | None = None,
    ) -> None:
        if profile is not None and battery_wh is None:
            battery_wh = getattr(profile, "battery_capacity_wh", None)
        _check(flavour, home, sysid, compid, speedup, ekf_ready_after_s, battery_wh)
        self.out = out
        self.flavour = FLAVOURS[flavour]
        self.speedup = float(speedup)
        self.sysid, self.compid = sysid, compid
        self.params = ParamStore(flavour, sysid, params)
        self.airframe = airframe or AIRFRAMES[flavour]
        self.rules = rules_for(flavour, self.params, self.airframe)
        self.vehicle = Vehicle(tuple(map(float, home)), self.rules, self.airframe,
                               None if battery_wh is None else battery_wh * 3600.0)
        self.vehicle.mode = self.flavour.boot_mode  # ArduCopter boots in STABILIZE
        self.mav = mavlink.MAVLink(_Fanout(self._transmit), srcSystem=sysid, srcComponent=compid)
        self.telemetry = Telemetry(self.mav, self.flavour, self.vehicle)
        self.missions = MissionServer(
            self.flavour, self.mav, self.mav.send, self._home_item, lambda: self.vehicle.executing,
            lambda event, seq: self.reporter.on_plan_change(event, seq))
        self.param_server = ParamServer(self.params, self.mav, self.mav.send)
        self.endpoint = Endpoint(out, seed, sysid)
        self.streams = Streams(self.telemetry, self.mav.send)
        self.track = Track(track_path, self.vehicle, self.telemetry, self.missions)
        self.reporter = Reporter(self.flavour, self.mav, self.vehicle, self.missions, self.params,
                                 self.telemetry, self.track)
        self.telemetry.mission_status = self.reporter.mission_status
        self.readiness = Readiness(
            self.flavour, self.vehicle, self.telemetry, self.endpoint.link, self.reporter.say,
            float(self.flavour.ekf_ready_after_s if ekf_ready_after_s is None
                  else ekf_ready_after_s))
        self.commander = Commander(self.flavour, self.mav, self.vehicle, self.params,
                                   self.missions, self.telemetry, self.streams, self.readiness,
                                   self.reporter, self.endpoint.link)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.set_faults(**vars(faults or Faults()))

    # ---- life cycle -----------------------------------------------------------------------

    def start(self) -> "MockAutopilot":
        """Start the autopilot thread (returns self)."""
        self.track.open()
        self._thread = threading.Thread(target=self._run, name="sitl-mock", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread, close the socket and the track file."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.endpoint.close()
        self.track.close()

    def __enter__(self) -> "MockAutopilot":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def request_stop(self) -> None:
        """Ask `run_forever` to return; safe to call from a signal handler."""
        self._stop.set()

    def run_forever(self) -> None:
        """Run in the calling thread until `stop` is called (by a signal handler)."""
        self.start()
        self._stop.wait()
        self.stop()

    # ---- API for tests --------------------------------------------------------------------

    @property
    def local_address(self) -> Address:
        """The (host, port) the mock sends from and listens on."""
        return self.endpoint.local_address

    @property
    def mavsdk_url(self) -> str:
        """The MAVSDK connection URL that receives what the mock sends."""
        return f"udpin://127.0.0.1:{self.out[1]}"

    @property
    def ekf_ready_after_s(self) -> float:
        """Simulated seconds from boot until it may be armed in any mode and fly AUTO."""
        return self.readiness.ekf_ready_after_s

    @property
    def texts(self) -> list[tuple[float, int, str]]:
        """Its STATUSTEXTs so far: (simulated time s, severity, text)."""
        return self.reporter.texts

    @property
    def reached(self) -> list[int]:
        """The mission items the vehicle completed, in order."""
        return self.reporter.reached

    @property
    def reached_sent(self) -> list[int]:
        """The MISSION_ITEM_REACHED it sent (not counting PX4's repeats)."""
        return self.reporter.reached_sent

    @property
    def faults(self) -> Faults:
        """The faults now in force."""
        with self._lock:
            receiver = self.missions.receiver
            return self.endpoint.link.faults.updated(
                reject_upload=receiver.reject_next_upload,
                stall_after_items=receiver.stall_after_items,
                alter_upload_z_m=receiver.alter_next_upload_z_m)

    @property
    def stats(self) -> LinkStats:
        """Datagrams sent, received, dropped and duplicated so far."""
        return self.endpoint.link.stats

    def set_faults(self, **changes: object) -> Faults:
        """Change some faults (see `Faults`); clearing `stall_after_items` revives a dead link."""
        with self._lock:
            faults = self.faults.updated(**changes)
            self.endpoint.link.faults = faults
            receiver = self.missions.receiver
            receiver.reject_next_upload = faults.reject_upload
            receiver.stall_after_items = faults.stall_after_items
            receiver.alter_next_upload_z_m = faults.alter_upload_z_m
            if faults.stall_after_items is None:
                receiver.stalled = False
            self.readiness.update()
            return faults

    def set_param(self, name: str, value: float) -> float:
        """Set a vehicle parameter as a PARAM_SET would; returns the value stored."""
        with self._lock:
            return self.params.set(name, value).value

    def snapshot(self) -> Snapshot:
        """The vehicle's true state now."""
        with self._lock:
            v = self.vehicle
            lat, lon, alt = v.geodetic
            return Snapshot(lat, lon, alt, alt - v.home[2], v.home, self.telemetry.battery_pct,
                            v.armed, v.landed, v.mode, v.energy_used_j, v.time_s,
                            self.missions.current_seq, self.telemetry.landed_state,
                            self.readiness.ekf_ready(), v.cruise_mps)

    def mission_items(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> list[Item]:
        """What a download of `mission_type` would return now."""
        with self._lock:
            return self.missions.items(mission_type)

    @property
    def upload_in_progress(self) -> bool:
        """True while the vehicle still expects items of an upload."""
        with self._lock:
            return self.missions.receiver.upload is not None

    # ---- the loop -------------------------------------------------------------------------

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                for data, address in self.endpoint.link.receive():
                    self._on_datagram(data, address, now)
                self.missions.tick(now)
                self.param_server.tick()
                self._simulate((now - last) * self.speedup)
                self.readiness.update()
                self.streams.tick(now)
                self.reporter.tick(now)
                self.endpoint.link.flush()
            last = now
            self._stop.wait(_TICK_S)

    def _transmit(self, data: bytes) -> None:
        if self.missions.receiver.stalled:
            return  # the link is dead until the fault is cleared
        self.endpoint.send(data)

    def _on_datagram(self, data: bytes, address: Address, now_s: float) -> None:
        if self.missions.receiver.stalled:
            return
        for msg in self.endpoint.messages(data, address):
            kind = msg.get_type()
            if kind in _MISSION_MESSAGES:
                self.missions.handle(msg, now_s)
            elif kind in _PARAM_MESSAGES:
                self.param_server.handle(msg)
            elif kind in _COMMAND_MESSAGES:
                self.commander.handle(msg, now_s)
            elif kind == "REQUEST_DATA_STREAM":
                self.streams.request_data_stream(msg)

    def _simulate(self, dt_s: float) -> None:
        steps = max(1, math.ceil(dt_s / MAX_STEP_S))
        for _ in range(steps):
            self.reporter.report(self.vehicle.step(dt_s / steps))
            if self.track.due():
                self.track.write()

    def _home_item(self) -> Item | None:
        if not self.telemetry.has_home:
            return None
        lat, lon, alt = self.vehicle.home
        return Item(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1,
                    0.0, 0.0, 0.0, 0.0, degE7(lat), degE7(lon), alt)


def _check(flavour: str, home: tuple[float, float, float], sysid: int, compid: int,
           speedup: float, ekf_ready_after_s: float | None, battery_wh: float | None) -> None:
    """Raise MockInputError, in one sentence, on the first argument out of range."""
    if flavour not in FLAVOURS:
        raise MockInputError(f"flavour must be one of {sorted(FLAVOURS)}, got {flavour!r}.")
    if not 1 <= sysid <= 255 or not 1 <= compid <= 255:
        raise MockInputError(f"sysid and compid must be 1..255, got {sysid} and {compid}.")
    if not speedup > 0:
        raise MockInputError(f"speedup must be > 0, got {speedup}.")
    if not (-90 <= home[0] <= 90 and -180 <= home[1] <= 180):
        raise MockInputError(f"home must be lat,lon,alt in degrees and metres, got {home}.")
    if ekf_ready_after_s is not None and not 0 <= ekf_ready_after_s < math.inf:
        raise MockInputError(
            f"ekf_ready_after_s must be >= 0 simulated seconds, got {ekf_ready_after_s}.")
    if battery_wh is not None and not 0 < battery_wh < math.inf:
        raise MockInputError(f"battery_wh must be > 0 Wh, got {battery_wh}.")


__all__ = ["MockAutopilot", "Snapshot", "DEFAULT_HOME"]
