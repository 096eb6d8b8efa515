"""MockAutopilot: the UDP endpoint, the clock, and the command handling that ties it together.

One thread owns the socket: it reads datagrams through the faulty link,
dispatches messages (commands and arming here, the mission protocol to
MissionServer, the parameter protocol to ParamServer), steps the vehicle in
simulated time and streams telemetry in wall time. Everything it sends goes
to the `--out` address and to every address that has talked to it, as a
SITL does.

Start-up, arming, mode changes and the end of a mission follow the real
autopilots (see flavours.py for what was seen on each): the vehicle may be
armed only once its "EKF" is ready (`ekf_ready_after_s` simulated seconds
after boot: 41 s for ArduPilot, 4.5 s for PX4, as their SITLs took), with
SYS_STATUS's pre-arm bit clear and, on ArduPilot, "Arm: ..." and
"PreArm: ..." STATUSTEXTs saying why until then; ArduPilot boots in
STABILIZE, which arms once the AHRS is ready (at 58 % of that time) but
refuses AUTO until the EKF is. Parameters (params.py) are served over the
parameter protocol and read live by the flight rules (rules.py).
"""

import json
import math
import socket
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.cli import MockInputError
from sitl_mock.faults import Address, Faults, FaultyLink, LinkStats
from sitl_mock.flavours import (
    FLAVOURS,
    GUIDED,
    HOLD,
    LAND,
    MANUAL,
    MISSION,
    NAV_COMMANDS,
    RTL,
    TAKEOFF,
)
from sitl_mock.missions import Item, MissionServer
from sitl_mock.params import ParamServer, ParamStore
from sitl_mock.power import AIRFRAMES, Airframe
from sitl_mock.rules import rules_for
from sitl_mock.telemetry import (
    ARDUPILOT_ONLY,
    DATA_STREAMS,
    DEFAULT_INTERVALS_S,
    STREAM_NAMES,
    Telemetry,
    degE7,
)
from sitl_mock.vehicle import DEFAULT_TAKEOFF_M, Events, Vehicle

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's Zurich home
MAX_STEP_S = 0.05  # simulated time per physics step
TRACK_EVERY_S = 0.5  # simulated seconds between track lines
_TICK_S = 0.01  # wall-clock loop period
_MISSION_MESSAGES = {
    "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_ACK",
}
_PARAM_MESSAGES = {"PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET"}
_FORCE_DISARM = 21196
# ArduCopter's names in "Mission: N <name>" (AP_Mission / mode_auto.cpp)
_AP_ITEM_NAMES = {16: "WP", 17: "LoitUnlim", 18: "LoitTurns", 19: "LoitTime", 20: "RTL",
                  21: "Land", 22: "Takeoff", 82: "SplineWP", 93: "Delay", 112: "CondDelay",
                  177: "Jump", 178: "ChangeSpeed", 183: "SetServo", 201: "SetROI"}
# ArduCopter modes that need a position (ArduCopter's names), and the mock's names for them
_AP_POSITION_MODES = {HOLD: "LOITER", GUIDED: "GUIDED", RTL: "RTL"}
_PX4_TAB = "\t"  # PX4 ends its navigator/commander texts with a tab (they double as events)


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

    def __init__(self, mock: "MockAutopilot") -> None:
        self.mock = mock

    def write(self, data: bytes) -> None:
        self.mock._transmit(bytes(data))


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
        if profile is not None and battery_wh is None:
            battery_wh = getattr(profile, "battery_capacity_wh", None)
        if battery_wh is not None and not 0 < battery_wh < math.inf:
            raise MockInputError(f"battery_wh must be > 0 Wh, got {battery_wh}.")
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
        self.ekf_ready_after_s = float(self.flavour.ekf_ready_after_s
                                       if ekf_ready_after_s is None else ekf_ready_after_s)
        self.mav = mavlink.MAVLink(_Fanout(self), srcSystem=sysid, srcComponent=compid)
        self.telemetry = Telemetry(self.mav, self.flavour, self.vehicle)
        self.telemetry.mission_status = self._mission_status
        self.missions = MissionServer(self.flavour, self.mav, self.mav.send, self._home_item,
                                      lambda: self.vehicle.executing, self._on_plan_change)
        self.param_server = ParamServer(self.params, self.mav, self.mav.send)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._link = FaultyLink(self._sock, seed)
        self._peers: dict[Address, mavlink.MAVLink] = {out: self._parser()}
        self._intervals = {k: v for k, v in DEFAULT_INTERVALS_S.items()
                           if k not in ARDUPILOT_ONLY} if self.flavour.streams_by_default \
            else {"HEARTBEAT": DEFAULT_INTERVALS_S["HEARTBEAT"]}
        self._last_sent: dict[str, float] = {}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._track_path = Path(track_path) if track_path else None
        self._track: IO[str] | None = None
        self._next_track_s = 0.0
        self.reached: list[int] = []
        self.reached_sent: list[int] = []
        self.texts: list[tuple[float, int, str]] = []
        self._repeat: list = []  # [seq, copies left, next wall time] of MISSION_ITEM_REACHED
        self._next_prearm_s = self.flavour.prearm_period_s or math.inf
        self._was_ready = False
        self._home_set = False
        self.set_faults(**vars(faults or Faults()))
        self._update_readiness()

    # ---- life cycle -----------------------------------------------------------------------

    def start(self) -> "MockAutopilot":
        """Start the autopilot thread (returns self)."""
        if self._track_path is not None:
            self._track = self._track_path.open("w", encoding="utf-8")
        self._thread = threading.Thread(target=self._run, name="sitl-mock", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread, close the socket and the track file."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._sock.close()
        if self._track is not None:
            self._track.close()
            self._track = None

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
        return self._sock.getsockname()

    @property
    def mavsdk_url(self) -> str:
        """The MAVSDK connection URL that receives what the mock sends."""
        return f"udpin://127.0.0.1:{self.out[1]}"

    @property
    def faults(self) -> Faults:
        """The faults now in force."""
        with self._lock:
            return self._link.faults.updated(
                reject_upload=self.missions.reject_next_upload,
                stall_after_items=self.missions.stall_after_items,
                alter_upload_z_m=self.missions.alter_next_upload_z_m)

    @property
    def stats(self) -> LinkStats:
        """Datagrams sent, received, dropped and duplicated so far."""
        return self._link.stats

    def set_faults(self, **changes: object) -> Faults:
        """Change some faults (see `Faults`); clearing `stall_after_items` revives a dead link."""
        with self._lock:
            faults = self.faults.updated(**changes)
            self._link.faults = faults
            self.missions.reject_next_upload = faults.reject_upload
            self.missions.stall_after_items = faults.stall_after_items
            self.missions.alter_next_upload_z_m = faults.alter_upload_z_m
            if faults.stall_after_items is None:
                self.missions.stalled = False
            if hasattr(self, "_home_set"):
                self._update_readiness()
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
                            self._ekf_ready(), v.cruise_mps)

    def mission_items(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> list[Item]:
        """What a download of `mission_type` would return now."""
        with self._lock:
            return self.missions.items(mission_type)

    @property
    def upload_in_progress(self) -> bool:
        """True while the vehicle still expects items of an upload."""
        with self._lock:
            return self.missions.upload is not None

    # ---- the loop -------------------------------------------------------------------------

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                for data, address in self._link.receive():
                    self._on_datagram(data, address, now)
                self.missions.tick(now)
                self.param_server.tick()
                self._simulate((now - last) * self.speedup)
                self._update_readiness()
                self._stream(now)
                self._link.flush()
            last = now
            self._stop.wait(_TICK_S)

    def _transmit(self, data: bytes) -> None:
        if self.missions.stalled:
            return  # the link is dead until the fault is cleared
        for address in self._peers:
            self._link.send(data, address)

    def _parser(self) -> mavlink.MAVLink:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        return parser

    def _on_datagram(self, data: bytes, address: Address, now_s: float) -> None:
        if self.missions.stalled:
            return
        parser = self._peers.get(address)
        if parser is None:
            parser = self._peers[address] = self._parser()
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                continue
            target = getattr(msg, "target_system", 0)
            if target not in (0, self.sysid):
                continue
            self._dispatch(msg, now_s)

    def _dispatch(self, msg: mavlink.MAVLink_message, now_s: float) -> None:
        kind = msg.get_type()
        if kind in _MISSION_MESSAGES:
            self.missions.handle(msg, now_s)
        elif kind == "MISSION_SET_CURRENT":
            self._set_current(msg.seq)
        elif kind in _PARAM_MESSAGES:
            self.param_server.handle(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg, now_s)
        elif kind == "SET_MODE":
            self._set_mode(msg.custom_mode & 0xFFFF if self.flavour.name == "ardupilot"
                           else (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF,
                           now_s)
        elif kind == "REQUEST_DATA_STREAM":
            for name in DATA_STREAMS.get(msg.req_stream_id, ()):
                self._set_interval(name, 1.0 / msg.req_message_rate
                                   if msg.start_stop and msg.req_message_rate > 0 else None)

    # ---- readiness ------------------------------------------------------------------------

    def _ekf_ready(self) -> bool:
        """The EKF has a position (from GPS): every mode may be armed, AUTO entered."""
        return (not self._link.faults.no_position
                and self.vehicle.time_s >= self.ekf_ready_after_s)

    def _needs_position(self) -> bool:
        """The flight mode needs a position to arm (all but ArduCopter's STABILIZE)."""
        return not (self.flavour.name == "ardupilot" and self.vehicle.mode == MANUAL)

    def _armable(self) -> bool:
        """The pre-arm checks pass for the mode in force (SYS_STATUS's pre-arm bit)."""
        if self._needs_position():
            return self._ekf_ready()
        return self.vehicle.time_s >= self.flavour.ahrs_after * self.ekf_ready_after_s

    def _update_readiness(self) -> None:
        """Position, home and arming readiness from the simulated time since boot."""
        t, ready_s = self.vehicle.time_s, self.ekf_ready_after_s
        fix = not self._link.faults.no_position
        tel = self.telemetry
        tel.has_position = fix and t >= self.flavour.position_after * ready_s
        if fix and t >= self.flavour.home_after * ready_s:
            self._home_set = True
        tel.has_home = fix and self._home_set
        ready = self._ekf_ready()
        tel.ready = self._armable()
        tel.ekf_ready = ready
        tel.initialising = t < (0.1 * ready_s if self.flavour.name == "ardupilot" else ready_s)
        if ready and not self._was_ready and self.flavour.name == "ardupilot":
            self._say(mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
        self._was_ready = ready
        if self.flavour.prearm_period_s is not None and t >= self._next_prearm_s:
            self._next_prearm_s = t + self.flavour.prearm_period_s
            self._say_prearm()

    def _say_prearm(self) -> None:
        reason = self._not_ready_reason()
        if reason is not None and not self.vehicle.armed:
            self._say(mavlink.MAV_SEVERITY_CRITICAL, f"PreArm: {reason}")

    def _not_ready_reason(self) -> str | None:
        """ArduCopter's words for why it cannot arm yet in this mode, or None when it can."""
        if self._armable():
            return None
        if not self._needs_position():
            return "Gyros inconsistent"  # the IMUs still settling (seen until ~24 s)
        if self._link.faults.no_position or self.telemetry.has_home:
            return "Need Position Estimate"
        return "AHRS: waiting for home"

    # ---- commands -------------------------------------------------------------------------

    def _on_command(self, msg: mavlink.MAVLink_message, now_s: float) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            p += [msg.x, msg.y, msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        result, follow_up = self._command(msg.command, p, now_s)
        self.mav.send(self.mav.command_ack_encode(msg.command, result, 0, 0,
                                                  msg.get_srcSystem(), msg.get_srcComponent()))
        if follow_up is not None:
            self.mav.send(follow_up)

    def _command(self, command: int, p: list[float], now_s: float):
        """(MAV_RESULT, message to send after the ACK or None) for one command."""
        accepted, denied = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
        v = self.vehicle
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                return self._arm(), None
            if v.armed and not v.landed and int(p[1]) != _FORCE_DISARM:
                return denied, None  # refuse to drop out of the sky unforced
            if v.armed:
                v.disarm()
                self._on_disarmed("command")
            return accepted, None
        if command in (mavlink.MAV_CMD_REQUEST_MESSAGE,
                       mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            wanted = int(p[0]) if command == mavlink.MAV_CMD_REQUEST_MESSAGE \
                else mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            name = STREAM_NAMES.get(wanted)
            if name is None or name in ARDUPILOT_ONLY and self.flavour.name != "ardupilot":
                return mavlink.MAV_RESULT_UNSUPPORTED, None
            if not self.telemetry.available(name):  # no home or no position yet
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, None
            return accepted, self._encode(name, now_s)
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = STREAM_NAMES.get(int(p[0]))
            if name is None or name == "AUTOPILOT_VERSION" or (
                    name in ARDUPILOT_ONLY and self.flavour.name != "ardupilot"):
                return mavlink.MAV_RESULT_UNSUPPORTED, None
            interval_us = p[1]
            if interval_us == 0:
                self._set_interval(name, DEFAULT_INTERVALS_S[name])
            else:
                self._set_interval(name, None if interval_us < 0 else interval_us / 1e6)
            return accepted, None
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            return self._set_mode(p[1], p[2], now_s), None
        if command == mavlink.MAV_CMD_MISSION_START:
            if p[0] > 0 and self.missions.set_current(int(p[0])):
                self._report(v.set_current(int(p[0])))
            return self._enter_mission(now_s, start=True), None
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not self.flavour.set_current_command:
                return mavlink.MAV_RESULT_UNSUPPORTED, None  # PX4 1.17: "command 224 unsupported"
            return (accepted if self._set_current(int(p[0])) else denied), None
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not v.armed:
                return (mavlink.MAV_RESULT_FAILED if self.flavour.name == "ardupilot"
                        else denied), None
            if self.flavour.name == "px4":  # param7 is AMSL on PX4, NaN = MIS_TAKEOFF_ALT
                alt = self.params["MIS_TAKEOFF_ALT"] if math.isnan(p[6]) else p[6] - v.home[2]
            else:  # relative to home on ArduPilot
                alt = DEFAULT_TAKEOFF_M if math.isnan(p[6]) or p[6] <= 0 else p[6]
            v.takeoff(alt)
            return accepted, None
        if command == mavlink.MAV_CMD_NAV_LAND:
            v.land()
            return accepted, None
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if v.landed:
                return denied, None
            v.return_to_launch()
            return accepted, None
        if command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            v.change_speed(p[1])
            return accepted, None
        return mavlink.MAV_RESULT_UNSUPPORTED, None

    def _arm(self) -> int:
        v = self.vehicle
        if v.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        ardupilot = self.flavour.name == "ardupilot"
        reason = None
        if ardupilot and v.mode == MISSION:
            reason = "AUTO mode not armable"
        elif self._link.faults.refuse_arm:
            reason = "Safety switch"  # AP_Arming: the hardware safety switch is on
        elif not self._armable():
            reason = self._not_ready_reason()
        elif not ardupilot and v.mode == MISSION and not self._has_mission():
            reason = "no valid mission"
        if reason is not None:
            if self.flavour.arm_reasons:
                self._say(mavlink.MAV_SEVERITY_CRITICAL, f"Arm: {reason}")
            return self.flavour.arm_refused
        v.arm()
        self._say(mavlink.MAV_SEVERITY_INFO, "Arming motors" if ardupilot
                  else "Armed by external command" + _PX4_TAB)
        if v.mode == MISSION:  # PX4: armed in mission mode, it takes off and flies the plan
            self._start_mission()
        return mavlink.MAV_RESULT_ACCEPTED

    def _has_mission(self) -> bool:
        first = 1 if self.flavour.home_slot else 0
        return len(self.missions.nav_items()) > first

    def _set_mode(self, param2: float, param3: float, now_s: float) -> int:
        mode = self.flavour.mode_from_command(param2, param3)
        if mode is None:
            return mavlink.MAV_RESULT_UNSUPPORTED
        if mode == MISSION:
            return self._enter_mission(now_s, start=False)
        v = self.vehicle
        if mode == LAND:
            v.land()
        elif mode == TAKEOFF:
            if not v.armed:
                return mavlink.MAV_RESULT_DENIED
            v.takeoff(self.params.get("MIS_TAKEOFF_ALT") or DEFAULT_TAKEOFF_M)
        else:
            if self.flavour.name == "ardupilot" and v.armed and mode in _AP_POSITION_MODES \
                    and not self._ekf_ready():
                self._say(mavlink.MAV_SEVERITY_WARNING,
                          f"Mode change to {_AP_POSITION_MODES[mode]} failed: requires position")
                return mavlink.MAV_RESULT_FAILED
            v.hold(mode)
            self._mode_changed()
        return mavlink.MAV_RESULT_ACCEPTED

    def _mode_changed(self) -> None:
        """ArduCopter reports its pre-arm failure at once on entering a mode it fails in."""
        if self.flavour.prearm_period_s is not None and not self._armable():
            self._say_prearm()
            self._next_prearm_s = self.vehicle.time_s + self.flavour.prearm_period_s

    def _enter_mission(self, now_s: float, *, start: bool) -> int:
        """Switch to MISSION/AUTO (`start`: MAV_CMD_MISSION_START); fly if armed."""
        v = self.vehicle
        ardupilot = self.flavour.name == "ardupilot"
        if not v.armed:  # both take the mode while disarmed, even without a plan or position
            v.hold(MISSION)
            if ardupilot and self._has_mission():
                self._report(v.load_mission(self.missions.nav_items(), self._first_seq()))
            if ardupilot and start:
                v.auto_armed = True
            self._mode_changed()
            return mavlink.MAV_RESULT_ACCEPTED
        if not self._ekf_ready() or not self._has_mission():
            if ardupilot:
                self._say(mavlink.MAV_SEVERITY_WARNING, "Mode change to AUTO failed: "
                          + ("requires position" if not self._ekf_ready() else "no mission"))
                return mavlink.MAV_RESULT_FAILED
            return mavlink.MAV_RESULT_DENIED
        if ardupilot and v.landed:
            if not self._takeoff_first():
                self._say(mavlink.MAV_SEVERITY_CRITICAL, "Auto: Missing Takeoff Cmd")
                return mavlink.MAV_RESULT_FAILED
            if start:
                v.auto_armed = True
            if not v.auto_armed:  # AUTO on the ground waits for MAV_CMD_MISSION_START
                if v.mode != MISSION:
                    self._report(v.load_mission(self.missions.nav_items(), self._first_seq()))
                return mavlink.MAV_RESULT_ACCEPTED
        self._start_mission()
        return mavlink.MAV_RESULT_ACCEPTED

    def _first_seq(self) -> int:
        start = self.missions.current_seq
        return max(start, 1) if self.flavour.home_slot else start

    def _takeoff_first(self) -> bool:
        nav = [i for i in self.missions.nav_items()[1:] if i.command in NAV_COMMANDS]
        start = self._first_seq()
        nav = [i for i in nav if i.seq >= start] or nav
        return bool(nav) and nav[0].command == mavlink.MAV_CMD_NAV_TAKEOFF

    def _start_mission(self) -> None:
        v = self.vehicle
        if self.flavour.name == "px4":
            self._say(mavlink.MAV_SEVERITY_INFO, "Executing Mission" + _PX4_TAB)
        events = v.start_mission(self.missions.nav_items(), self._first_seq())
        self._report(events)
        if self.flavour.name == "px4" and v.index is not None \
                and v.index < len(self.missions.nav_items()):
            item = self.missions.nav_items()[v.index]
            if item.command == mavlink.MAV_CMD_NAV_TAKEOFF and v.landed:
                self._say(mavlink.MAV_SEVERITY_INFO,
                          f"Climb to {item.z:.1f} meters above home" + _PX4_TAB)

    def _set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: jump there, echo MISSION_CURRENT."""
        if not self.missions.set_current(seq):
            return False
        # Echo the seq asked for before any instant item moves it on, as both autopilots
        # do (ArduPilot's handle_mission_set_current: GCSs take it as the ACK).
        self.mav.send(self._encode("MISSION_CURRENT", time.monotonic()))
        events = self.vehicle.set_current(seq)
        if not events.started:
            events.started = [seq]  # ArduPilot says "Mission: N ..." either way
        self._report(events)
        self.mav.send(self._encode("MISSION_CURRENT", time.monotonic()))
        return True

    # ---- plan and parameter changes -------------------------------------------------------

    def _on_plan_change(self, event: str, seq: int) -> None:
        v = self.vehicle
        if event == "complete" and self.flavour.name == "ardupilot":
            self._say(mavlink.MAV_SEVERITY_INFO, "Flight plan received")
        if event in ("complete", "clear"):
            self.params.set_internal("MIS_TOTAL", len(self.missions.nav_items()))
        if v.executing is None or event == "clear":
            return
        if event == "item" and seq != v.index:
            return  # ArduPilot restarts the item in force once its new version is written
        self._report(v.replace_items(self.missions.nav_items()))
        if self.flavour.name == "ardupilot":
            self._say(mavlink.MAV_SEVERITY_CRITICAL, "Auto mission changed, restarted command")

    # ---- simulation, telemetry, track -----------------------------------------------------

    def _simulate(self, dt_s: float) -> None:
        steps = max(1, math.ceil(dt_s / MAX_STEP_S))
        for _ in range(steps):
            self._report(self.vehicle.step(dt_s / steps))
            if self._track is not None and self.vehicle.armed \
                    and self.vehicle.time_s >= self._next_track_s:
                self._write_track()

    def _report(self, events: Events) -> None:
        """Tell the world what a step or a command did, the way the flavour does."""
        ardupilot = self.flavour.name == "ardupilot"
        if events.took_off and not ardupilot:
            self._say(mavlink.MAV_SEVERITY_INFO, "Takeoff detected" + _PX4_TAB)
        self.reached.extend(events.reached)
        wire = [s for s in events.reached
                if self.flavour.landing_reached or s != events.landing_item]
        if wire:  # one slot: items completing together report only the last
            self._send_reached(wire[-1])
        if ardupilot:
            for seq in events.started:
                self._announce_item(seq)
        if events.current is not None and events.current != self.missions.current_seq:
            self.missions.current_seq = events.current
            self.mav.send(self._encode("MISSION_CURRENT", time.monotonic()))
        if events.landed and not ardupilot:
            self._say(mavlink.MAV_SEVERITY_INFO, "Landing detected" + _PX4_TAB)
            if events.landing_item is not None:
                self._say(mavlink.MAV_SEVERITY_INFO, "Mission finished, landed" + _PX4_TAB)
        if events.disarmed is not None:
            self._on_disarmed(events.disarmed)
        if events.landed or events.reached:
            self._write_track()

    def _send_reached(self, seq: int) -> None:
        self.reached_sent.append(seq)
        self.mav.send(self.mav.mission_item_reached_encode(seq))
        if self.flavour.name == "ardupilot":
            items = self.missions.nav_items()
            if seq < len(items) and items[seq].command in (16, 82):
                self._say(mavlink.MAV_SEVERITY_INFO, f"Reached command #{seq}")
        elif self.flavour.reached_repeats:
            self._repeat = [seq, self.flavour.reached_repeats, time.monotonic() + 1.0]

    def _on_disarmed(self, why: str) -> None:
        ardupilot = self.flavour.name == "ardupilot"
        if ardupilot:
            self._say(mavlink.MAV_SEVERITY_INFO, "Disarming motors")
        else:
            text = {"landed": "Disarmed by landing",
                    "preflight": "Disarmed by auto preflight disarming"}.get(
                why, "Disarmed by external command")
            self._say(mavlink.MAV_SEVERITY_INFO, text + _PX4_TAB)
        if self.flavour.reset_on_disarm:  # AP_Mission::reset: it starts over at item 1
            first = 1 if self.vehicle.mode == MISSION and self._has_mission() else 0
            self.missions.current_seq = -1  # so that the reset is sent even if unchanged
            self._report(self.vehicle.reset_mission(first))

    def _announce_item(self, seq: int | None) -> None:
        items = self.missions.nav_items()
        if seq is None or not 0 < seq < len(items):
            return
        name = _AP_ITEM_NAMES.get(items[seq].command, str(items[seq].command))
        self._say(mavlink.MAV_SEVERITY_INFO, f"Mission: {seq} {name}")

    def _mission_status(self) -> tuple[int, int, int, int]:
        """MISSION_CURRENT's (seq, total, mission_state, mission_mode) as the flavour says them."""
        v = self.vehicle
        count = len(self.missions.items())
        in_mission = v.mode == MISSION
        if self.flavour.home_slot:  # ArduPilot: home is not counted
            total = max(count - 1, 0)
            state = (mavlink.MISSION_STATE_NO_MISSION if total == 0 else
                     mavlink.MISSION_STATE_ACTIVE if in_mission else
                     mavlink.MISSION_STATE_NOT_STARTED)
            return max(self.missions.current_seq, 0), total, state, int(in_mission)
        state = (mavlink.MISSION_STATE_NO_MISSION if count == 0 else
                 mavlink.MISSION_STATE_COMPLETE if v.complete and in_mission else
                 mavlink.MISSION_STATE_ACTIVE if in_mission and v.armed else
                 mavlink.MISSION_STATE_NOT_STARTED)
        return max(self.missions.current_seq, 0), count, state, 1 if in_mission else 2

    def _write_track(self) -> None:
        if self._track is None:
            return
        v = self.vehicle
        lat, lon, alt = v.geodetic
        row = {
            "t_s": round(v.time_s, 3), "lat_deg": lat, "lon_deg": lon, "alt_amsl_m": alt,
            "alt_rel_m": alt - v.home[2], "speed_mps": v.ground_speed_mps,
            "climb_mps": float(v.velocity_mps[2]), "energy_used_j": v.energy_used_j,
            "battery_pct": self.telemetry.battery_pct, "power_w": v.power_draw_w,
            "mode": v.mode, "armed": v.armed, "landed": v.landed,
            "landed_state": self.telemetry.landed_state, "mission_seq": self.missions.current_seq,
        }
        self._track.write(json.dumps(row) + "\n")
        self._track.flush()
        self._next_track_s = v.time_s + TRACK_EVERY_S

    def _stream(self, now_s: float) -> None:
        for name, interval in self._intervals.items():
            if not self.telemetry.available(name):
                continue
            if now_s - self._last_sent.get(name, -math.inf) >= interval:
                self._last_sent[name] = now_s
                self.mav.send(self._encode(name, now_s))
        if self._repeat and now_s >= self._repeat[2]:  # PX4 repeats MISSION_ITEM_REACHED
            self.mav.send(self.mav.mission_item_reached_encode(self._repeat[0]))
            self._repeat[1] -= 1
            self._repeat[2] = now_s + 1.0
            if self._repeat[1] <= 0:
                self._repeat = []

    def _encode(self, name: str, now_s: float) -> mavlink.MAVLink_message:
        return self.telemetry.encode(name, now_s)

    def _set_interval(self, name: str, interval_s: float | None) -> None:
        if interval_s is None:
            self._intervals.pop(name, None)
        else:
            self._intervals[name] = interval_s

    def _say(self, severity: int, text: str) -> None:
        self.texts.append((self.vehicle.time_s, severity, text))
        self.mav.send(self.mav.statustext_encode(severity, text.encode()[:50]))

    def _home_item(self) -> Item | None:
        if not self.telemetry.has_home:
            return None
        lat, lon, alt = self.vehicle.home
        return Item(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1,
                    0.0, 0.0, 0.0, 0.0, degE7(lat), degE7(lon), alt)


__all__ = ["MockAutopilot", "Snapshot", "DEFAULT_HOME"]
