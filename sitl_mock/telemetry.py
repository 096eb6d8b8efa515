"""The vehicle's streamed messages, encoded from its state, and their default rates.

What each flavour puts in them follows the real SITLs (see flavours.py):
time_boot_ms is simulated time (a SITL's clock runs at its speed-up);
SYS_STATUS carries the sensor words the real ones send, with
MAV_SYS_STATUS_PREARM_CHECK healthy only once the vehicle may be armed
(ArduPilot also sets it in present and enabled, PX4 only in health);
BATTERY_STATUS has the pack voltage in voltages[0], the current, the charge
used (current_consumed, mAh) and the energy used (energy_consumed, hJ);
EXTENDED_SYS_STATE's landed_state follows the flight's phase; ArduPilot's
GLOBAL_POSITION_INT is zeros until it has a position (PX4 sends none), and
its EKF_STATUS_REPORT (ardupilotmega dialect) says when GPS is in use.
"""

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega
from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.flavours import MANUAL, Flavour
from sitl_mock.flight import AIRBORNE, GROUND, LANDING, TAKING_OFF, TOUCHDOWN
from sitl_mock.vehicle import Vehicle

# Stream name -> default interval (s) where the autopilot streams unasked (PX4's
# "normal" UDP profile, slowed where tests need nothing faster).
DEFAULT_INTERVALS_S = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "BATTERY_STATUS": 1.0,
    "GPS_RAW_INT": 1.0,
    "GLOBAL_POSITION_INT": 0.2,
    "ATTITUDE": 0.2,
    "EXTENDED_SYS_STATE": 1.0,
    "HOME_POSITION": 2.0,
    "MISSION_CURRENT": 1.0,
    "EKF_STATUS_REPORT": 1.0,
}
MESSAGE_IDS = {
    "HEARTBEAT": mavlink.MAVLINK_MSG_ID_HEARTBEAT,
    "SYS_STATUS": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "BATTERY_STATUS": mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    "GPS_RAW_INT": mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    "GLOBAL_POSITION_INT": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "EXTENDED_SYS_STATE": mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "HOME_POSITION": mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    "MISSION_CURRENT": mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
    "AUTOPILOT_VERSION": mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    "EKF_STATUS_REPORT": ardupilotmega.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
}
STREAM_NAMES = {number: name for name, number in MESSAGE_IDS.items()}
ARDUPILOT_ONLY = {"EKF_STATUS_REPORT"}
# REQUEST_DATA_STREAM groups as ArduPilot's GCS_MAVLINK streams them.
DATA_STREAMS = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT", "MISSION_CURRENT",
                                              "EXTENDED_SYS_STATE"),
    mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT",),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mavlink.MAV_DATA_STREAM_EXTRA3: ("BATTERY_STATUS", "EKF_STATUS_REPORT"),
}
DATA_STREAMS[mavlink.MAV_DATA_STREAM_ALL] = tuple(
    name for names in DATA_STREAMS.values() for name in names)

PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
GPS_BIT = mavlink.MAV_SYS_STATUS_SENSOR_GPS
# SYS_STATUS sensor words as the real SITLs send them (present, enabled disarmed,
# enabled armed, health ready), with the pre-arm bit cleared until ready.
_ARDUPILOT_WORDS = (0x5371FC2F, 0x52619C2F, 0x5361FC2F, 0x57719C2F)
_PX4_WORDS = (0x0200402F, 0x0201402F, 0x0201402F, 0x1320C83F)
# EKF_STATUS_REPORT flags seen on ArduCopter SITL: initialising, attitude and
# velocities in constant-position mode, then positions absolute once GPS is used.
EKF_UNINITIALIZED, EKF_NO_GPS, EKF_GPS = 1024, 167, 831
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
_LANDED_STATE = {
    GROUND: mavlink.MAV_LANDED_STATE_ON_GROUND,
    TAKING_OFF: mavlink.MAV_LANDED_STATE_TAKEOFF,
    AIRBORNE: mavlink.MAV_LANDED_STATE_IN_AIR,
    LANDING: mavlink.MAV_LANDED_STATE_LANDING,
    TOUCHDOWN: mavlink.MAV_LANDED_STATE_LANDING,
}


def degE7(deg: float) -> int:
    """Degrees to the int32 1e-7 degree units MAVLink carries."""
    return int(round(deg * 1e7))


class Telemetry:
    """Encodes the streamed messages for one vehicle.

    Parameters
    ----------
    mav : pymavlink MAVLink
        The encoder (carries the mock's system and component ids).
    flavour : Flavour
    vehicle : Vehicle

    The autopilot keeps has_position, has_home, ready (the pre-arm checks pass) and
    ekf_ready (the EKF uses GPS) up to date, and mission_status() -> (seq, total,
    mission_state, mission_mode) for MISSION_CURRENT.
    """

    def __init__(self, mav: mavlink.MAVLink, flavour: Flavour, vehicle: Vehicle) -> None:
        self.mav = mav
        self.flavour = flavour
        self.vehicle = vehicle
        self.has_position = True
        self.has_home = True
        self.ready = True  # the pre-arm checks pass (for the mode in force)
        self.ekf_ready = True  # the EKF uses GPS
        self.initialising = False
        self.mission_status = lambda: (0, 0, mavlink.MISSION_STATE_UNKNOWN, 0)

    def available(self, name: str) -> bool:
        """Whether the vehicle sends `name` now at all."""
        if name in ARDUPILOT_ONLY and self.flavour.name != "ardupilot":
            return False
        if name == "HOME_POSITION":
            return self.has_home
        if name == "GLOBAL_POSITION_INT" and self.flavour.name == "px4":
            return self.has_position
        return True

    def encode(self, name: str, now_s: float) -> mavlink.MAVLink_message:
        """The message `name` (one of MESSAGE_IDS) for the vehicle's state now."""
        v = self.vehicle
        boot_ms = int(v.time_s * 1000) & 0xFFFFFFFF
        ardupilot = self.flavour.name == "ardupilot"
        lat, lon, alt = v.geodetic
        home_lat, home_lon, home_alt = v.home
        vel = v.flight.velocity_mps
        if name == "HEARTBEAT":
            if ardupilot:  # ArduCopter: STABILIZE shows no GUIDED flag
                base = 81 if v.mode == MANUAL else 89
            else:
                base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                        | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                        | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED)
            if v.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            if v.armed and (v.flying or not ardupilot):
                state = mavlink.MAV_STATE_ACTIVE
            elif self.initialising and not ardupilot:
                state = mavlink.MAV_STATE_UNINIT
            else:
                state = mavlink.MAV_STATE_STANDBY
            return self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, self.flavour.autopilot,
                                             base, self.flavour.custom_mode(v.mode), state, 3)
        if name == "SYS_STATUS":
            present, enabled_off, enabled_on, health = \
                _ARDUPILOT_WORDS if ardupilot else _PX4_WORDS
            enabled = enabled_on if v.armed else enabled_off
            if not self.ready:
                health &= ~PREARM
            if not self.has_position:
                health &= ~GPS_BIT
            return self.mav.sys_status_encode(present, enabled, health, 200,
                                              int(round(v.battery.voltage_v * 1000)),
                                              int(round(v.current_a * 100)), self.battery_pct,
                                              0, 0, 0, 0, 0, 0)
        if name == "BATTERY_STATUS":
            volts = [int(round(v.battery.voltage_v * 1000))] + [65535] * 9
            function, chemistry = (mavlink.MAV_BATTERY_FUNCTION_UNKNOWN,
                                   mavlink.MAV_BATTERY_TYPE_UNKNOWN) if ardupilot else \
                (mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO)
            pct = self.battery_pct
            charge = (mavlink.MAV_BATTERY_CHARGE_STATE_OK if pct > 20 else
                      mavlink.MAV_BATTERY_CHARGE_STATE_LOW if pct > 10 else
                      mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL)
            return self.mav.battery_status_encode(
                0, function, chemistry, 32767, volts, int(round(v.current_a * 100)),
                int(v.battery.consumed_mah), int(v.energy_used_j / 100.0), pct, 0, charge)
        if name == "GPS_RAW_INT":
            fix = mavlink.GPS_FIX_TYPE_3D_FIX if self.has_position else mavlink.GPS_FIX_TYPE_NO_FIX
            speed = math.hypot(vel[0], vel[1])
            cog = int(math.degrees(math.atan2(vel[0], vel[1])) % 360 * 100) if speed > 0.1 else 65535
            if not self.has_position:
                return self.mav.gps_raw_int_encode(int(v.time_s * 1e6), fix, 0, 0, 0, 65535,
                                                   65535, 0, 65535, 0)
            return self.mav.gps_raw_int_encode(int(v.time_s * 1e6), fix, degE7(lat), degE7(lon),
                                               int(alt * 1000), 80, 120, int(speed * 100), cog, 14)
        if name == "GLOBAL_POSITION_INT":
            if not self.has_position:  # ArduPilot: zeros until the EKF has a position
                return self.mav.global_position_int_encode(boot_ms, 0, 0, 0, 0, 0, 0, 0, 0)
            hdg = int(math.degrees(v.flight.yaw_rad) % 360 * 100)
            return self.mav.global_position_int_encode(
                boot_ms, degE7(lat), degE7(lon), int(round(alt * 1000)),
                int(round((alt - home_alt) * 1000)),
                int(vel[1] * 100), int(vel[0] * 100), int(-vel[2] * 100), hdg)
        if name == "ATTITUDE":
            return self.mav.attitude_encode(boot_ms, 0.0, 0.0, _wrap_pi(v.flight.yaw_rad),
                                            0.0, 0.0, 0.0)
        if name == "EXTENDED_SYS_STATE":
            return self.mav.extended_sys_state_encode(self.flavour.vtol_state, self.landed_state)
        if name == "HOME_POSITION":
            return self.mav.home_position_encode(degE7(home_lat), degE7(home_lon),
                                                 int(round(home_alt * 1000)), 0.0, 0.0, 0.0,
                                                 [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        if name == "MISSION_CURRENT":
            return self.mav.mission_current_encode(*self.mission_status())
        if name == "EKF_STATUS_REPORT":
            flags = EKF_UNINITIALIZED if self.initialising else \
                EKF_GPS if self.ekf_ready and self.has_position else EKF_NO_GPS
            return ardupilotmega.MAVLink_ekf_status_report_message(
                flags, 0.02, 0.01, 0.01, 0.01, 0.0, 0.0)
        if name == "AUTOPILOT_VERSION":
            uid = 0x4D4F434B00000000 | self.mav.srcSystem  # "MOCK" + system id
            return self.mav.autopilot_version_encode(
                CAPABILITIES, self.flavour.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                0, 0, uid)
        raise KeyError(name)

    @property
    def battery_pct(self) -> int:
        """Remaining charge as MAVLink reports it, whole percent."""
        return int(round(self.vehicle.battery.remaining * 100))

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for the vehicle's phase."""
        return _LANDED_STATE[self.vehicle.flight.phase]


class Streams:
    """Which messages are streamed, at what wall-clock interval, and sending those due.

    Parameters
    ----------
    telemetry : Telemetry
        Encodes each message (and says whether it is sent at all now).
    send : callable(message)
        Sends one encoded message.

    PX4 streams its default set unasked; ArduPilot only HEARTBEAT until a link asks
    (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM).
    """

    def __init__(self, telemetry: Telemetry,
                 send: Callable[[mavlink.MAVLink_message], None]) -> None:
        self.telemetry = telemetry
        self.send = send
        self.intervals_s = {k: v for k, v in DEFAULT_INTERVALS_S.items()
                            if k not in ARDUPILOT_ONLY} if telemetry.flavour.streams_by_default \
            else {"HEARTBEAT": DEFAULT_INTERVALS_S["HEARTBEAT"]}
        self._last_sent: dict[str, float] = {}

    def set_interval(self, name: str, interval_s: float | None) -> None:
        """Stream `name` every interval_s seconds (None: stop it)."""
        if interval_s is None:
            self.intervals_s.pop(name, None)
        else:
            self.intervals_s[name] = interval_s

    def request_data_stream(self, msg: mavlink.MAVLink_message) -> None:
        """REQUEST_DATA_STREAM: start or stop one of ArduPilot's stream groups."""
        for name in DATA_STREAMS.get(msg.req_stream_id, ()):
            self.set_interval(name, 1.0 / msg.req_message_rate
                              if msg.start_stop and msg.req_message_rate > 0 else None)

    def tick(self, now_s: float) -> None:
        """Send every message whose interval has gone by (wall-clock seconds)."""
        for name, interval in self.intervals_s.items():
            if not self.telemetry.available(name):
                continue
            if now_s - self._last_sent.get(name, -math.inf) >= interval:
                self._last_sent[name] = now_s
                self.send(self.telemetry.encode(name, now_s))


def _wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


__all__ = ["Telemetry", "Streams", "DEFAULT_INTERVALS_S", "MESSAGE_IDS", "STREAM_NAMES",
           "DATA_STREAMS", "degE7"]
