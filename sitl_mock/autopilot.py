"""MockAutopilot: the UDP endpoint, the clock, and the command handling that ties it together.

One thread owns the socket: it reads datagrams through the faulty link,
dispatches messages (commands here, the mission protocol to MissionServer),
steps the vehicle in simulated time and streams telemetry in wall time.
Everything it sends goes to the `--out` address and to every address that
has talked to it, as a SITL does.
"""

import json
import math
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from pymavlink.dialects.v20 import common as mavlink

from ecoflight_companion.energy import DroneProfile, default_profile, energy_model
from ecoflight_companion.errors import InputError
from sitl_mock.faults import Address, Faults, FaultyLink, LinkStats
from sitl_mock.flavours import FLAVOURS, LAND, MISSION, NAV_COMMANDS, TAKEOFF
from sitl_mock.missions import Item, MissionServer
from sitl_mock.telemetry import (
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
    "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
    "MISSION_ACK",
}


@dataclass(frozen=True)
class Snapshot:
    """The mock's true state, for tests to compare telemetry against.

    mode is one of "HOLD", "MISSION", "TAKEOFF", "LAND", "RTL", "MANUAL", "GUIDED"
    (sitl_mock.flavours), whatever the flavour's own numbers are.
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
        Simulated seconds per wall-clock second (flight and battery). Telemetry rates
        and mission-protocol timeouts stay in wall-clock time, as MAVSDK's do.
    seed : int
        Seeds the fault draws.
    faults : Faults
        Initial faults; change them later with `set_faults`.
    track_path : path or None
        Write the flown track as JSON Lines there.
    profile : DroneProfile or None
        Limits, battery and power model (default: the package's Iris profile).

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
        profile: DroneProfile | None = None,
    ) -> None:
        if flavour not in FLAVOURS:
            raise InputError(f"flavour must be one of {sorted(FLAVOURS)}, got {flavour!r}.")
        if not 1 <= sysid <= 255 or not 1 <= compid <= 255:
            raise InputError(f"sysid and compid must be 1..255, got {sysid} and {compid}.")
        if not speedup > 0:
            raise InputError(f"speedup must be > 0, got {speedup}.")
        if not (-90 <= home[0] <= 90 and -180 <= home[1] <= 180):
            raise InputError(f"home must be lat,lon,alt in degrees and metres, got {home}.")
        self.out = out
        self.flavour = FLAVOURS[flavour]
        self.speedup = float(speedup)
        self.sysid, self.compid = sysid, compid
        profile = profile or default_profile()
        model = energy_model("rotorcraft", profile)
        self.vehicle = Vehicle(tuple(map(float, home)), profile, model.power_w)
        self.mav = mavlink.MAVLink(_Fanout(self), srcSystem=sysid, srcComponent=compid)
        self.telemetry = Telemetry(self.mav, self.flavour, self.vehicle)
        self.missions = MissionServer(self.flavour, self.mav, self.mav.send, self._home_item,
                                      lambda: self.vehicle.executing)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._link = FaultyLink(self._sock, seed)
        self._peers: dict[Address, mavlink.MAVLink] = {out: self._parser()}
        self._intervals = dict(DEFAULT_INTERVALS_S) if self.flavour.streams_by_default \
            else {"HEARTBEAT": DEFAULT_INTERVALS_S["HEARTBEAT"]}
        self._last_sent: dict[str, float] = {}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._track_path = Path(track_path) if track_path else None
        self._track: IO[str] | None = None
        self._next_track_s = 0.0
        self.reached: list[int] = []
        self.set_faults(**vars(faults or Faults()))

    # ---- life cycle -----------------------------------------------------------------------

    def start(self) -> "MockAutopilot":
        """Start the autopilot thread (returns self)."""
        if self._track_path is not None:
            self._track = self._track_path.open("w", encoding="utf-8")
        self.telemetry.boot_monotonic_s = time.monotonic()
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
            self.telemetry.has_position = not faults.no_position
            return faults

    def snapshot(self) -> Snapshot:
        """The vehicle's true state now."""
        with self._lock:
            v = self.vehicle
            lat, lon, alt = v.geodetic
            return Snapshot(lat, lon, alt, alt - v.home[2], v.home, self.telemetry.battery_pct,
                            v.armed, v.landed, v.mode, v.energy_used_j, v.time_s,
                            self.missions.current_seq)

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
                self._simulate((now - last) * self.speedup)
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
            if kind == "MISSION_SET_CURRENT" and self.vehicle.mode == MISSION \
                    and self.vehicle.armed:
                self._start_mission(now_s)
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
                return self._arm(now_s), None
            if not v.landed and int(p[1]) != 21196:  # refuse to drop out of the sky unforced
                return denied, None
            v.disarm()
            return accepted, None
        if command in (mavlink.MAV_CMD_REQUEST_MESSAGE,
                       mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            wanted = int(p[0]) if command == mavlink.MAV_CMD_REQUEST_MESSAGE \
                else mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            name = STREAM_NAMES.get(wanted)
            if name is None:
                return mavlink.MAV_RESULT_UNSUPPORTED, None
            if name == "HOME_POSITION" and not self.telemetry.has_position:
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, None
            return accepted, self._encode(name, now_s)
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = STREAM_NAMES.get(int(p[0]))
            if name is None or name == "AUTOPILOT_VERSION":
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
            if p[0] > 0:
                self.missions.current_seq = int(p[0])
            return self._enter_mission(now_s), None
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not self.missions.set_current(int(p[0])):
                return denied, None
            if v.mode == MISSION and v.armed:
                self._start_mission(now_s)
            return accepted, None
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not v.armed:
                return denied, None
            if self.flavour.name == "px4":  # param7 is AMSL on PX4, NaN = MIS_TAKEOFF_ALT
                alt = DEFAULT_TAKEOFF_M if math.isnan(p[6]) else p[6] - v.home[2]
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
            if p[1] > 0:
                v.cruise_mps = min(p[1], v.profile.max_speed_mps)
            return accepted, None
        return mavlink.MAV_RESULT_UNSUPPORTED, None

    def _arm(self, now_s: float) -> int:
        v = self.vehicle
        if v.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if self._link.faults.refuse_arm or not self.telemetry.has_position \
                or not self._has_mission():
            self._say(mavlink.MAV_SEVERITY_CRITICAL, "Arming denied")
            return mavlink.MAV_RESULT_DENIED
        v.arm()
        if v.mode == MISSION:
            self._start_mission(now_s)
        return mavlink.MAV_RESULT_ACCEPTED

    def _has_mission(self) -> bool:
        first = 1 if self.flavour.home_slot else 0
        return len(self.missions.nav_items()) > first

    def _set_mode(self, param2: float, param3: float, now_s: float) -> int:
        mode = self.flavour.mode_from_command(param2, param3)
        if mode is None:
            return mavlink.MAV_RESULT_UNSUPPORTED
        if mode == MISSION:
            return self._enter_mission(now_s)
        v = self.vehicle
        if mode == LAND:
            v.land()
        elif mode == TAKEOFF:
            if not v.armed:
                return mavlink.MAV_RESULT_DENIED
            v.takeoff(DEFAULT_TAKEOFF_M)
        else:
            v.hold(mode)
        return mavlink.MAV_RESULT_ACCEPTED

    def _enter_mission(self, now_s: float) -> int:
        """Switch to MISSION/AUTO; fly at once if armed."""
        v = self.vehicle
        if not self.telemetry.has_position or not self._has_mission():
            self._say(mavlink.MAV_SEVERITY_CRITICAL, "Mission mode denied: no position or plan")
            return mavlink.MAV_RESULT_DENIED
        if self.flavour.name == "ardupilot" and v.landed and not self._takeoff_first():
            self._say(mavlink.MAV_SEVERITY_CRITICAL, "Missing Takeoff Cmd")  # ModeAuto::init
            return mavlink.MAV_RESULT_FAILED
        v.mode = MISSION
        if v.armed:
            self._start_mission(now_s)
        return mavlink.MAV_RESULT_ACCEPTED

    def _takeoff_first(self) -> bool:
        nav = [i for i in self.missions.nav_items()[1:] if i.command in NAV_COMMANDS]
        return bool(nav) and nav[0].command == mavlink.MAV_CMD_NAV_TAKEOFF

    def _start_mission(self, now_s: float) -> None:
        start = self.missions.current_seq
        if self.flavour.home_slot:
            start = max(start, 1)  # item 0 is home, not a command
        self._report(self.vehicle.start_mission(self.missions.nav_items(), start))

    # ---- simulation, telemetry, track -----------------------------------------------------

    def _simulate(self, dt_s: float) -> None:
        steps = max(1, math.ceil(dt_s / MAX_STEP_S))
        for _ in range(steps):
            self._report(self.vehicle.step(dt_s / steps))
            if self._track is not None and self.vehicle.armed \
                    and self.vehicle.time_s >= self._next_track_s:
                self._write_track()

    def _report(self, events: Events) -> None:
        for seq in events.reached:
            self.reached.append(seq)
            self.mav.send(self.mav.mission_item_reached_encode(seq))
        if events.current is not None and events.current != self.missions.current_seq:
            self.missions.current_seq = events.current
            self.mav.send(self._encode("MISSION_CURRENT", time.monotonic()))
        if events.landed or events.reached:
            self._write_track()

    def _write_track(self) -> None:
        if self._track is None:
            return
        v = self.vehicle
        lat, lon, alt = v.geodetic
        row = {
            "t_s": round(v.time_s, 3), "lat_deg": lat, "lon_deg": lon, "alt_amsl_m": alt,
            "alt_rel_m": alt - v.home[2], "speed_mps": float(math.hypot(*v.velocity_mps)),
            "energy_used_j": v.energy_used_j, "battery_pct": self.telemetry.battery_pct,
            "mode": v.mode, "armed": v.armed, "landed": v.landed,
            "mission_seq": self.missions.current_seq,
        }
        self._track.write(json.dumps(row) + "\n")
        self._track.flush()
        self._next_track_s = v.time_s + TRACK_EVERY_S

    def _stream(self, now_s: float) -> None:
        for name, interval in self._intervals.items():
            if name == "HOME_POSITION" and not self.telemetry.has_position:
                continue
            if now_s - self._last_sent.get(name, -math.inf) >= interval:
                self._last_sent[name] = now_s
                self.mav.send(self._encode(name, now_s))

    def _encode(self, name: str, now_s: float) -> mavlink.MAVLink_message:
        return self.telemetry.encode(name, now_s, self.missions.current_seq,
                                     len(self.missions.items()))

    def _set_interval(self, name: str, interval_s: float | None) -> None:
        if interval_s is None:
            self._intervals.pop(name, None)
        else:
            self._intervals[name] = interval_s

    def _say(self, severity: int, text: str) -> None:
        self.mav.send(self.mav.statustext_encode(severity, text.encode()[:50]))

    def _home_item(self) -> Item | None:
        if not self.telemetry.has_position:
            return None
        lat, lon, alt = self.vehicle.home
        return Item(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1,
                    0.0, 0.0, 0.0, 0.0, degE7(lat), degE7(lon), alt)


__all__ = ["MockAutopilot", "Snapshot", "DEFAULT_HOME"]
