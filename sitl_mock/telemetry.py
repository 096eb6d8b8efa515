"""The vehicle's streamed messages, encoded from its state, and their default rates."""

import math

from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.flavours import LAND, RTL, TAKEOFF, Flavour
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
}
STREAM_NAMES = {number: name for name, number in MESSAGE_IDS.items()}
# REQUEST_DATA_STREAM groups as ArduPilot's GCS_MAVLINK streams them.
DATA_STREAMS = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT", "MISSION_CURRENT",
                                              "EXTENDED_SYS_STATE"),
    mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT",),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mavlink.MAV_DATA_STREAM_EXTRA3: ("BATTERY_STATUS",),
}
DATA_STREAMS[mavlink.MAV_DATA_STREAM_ALL] = tuple(
    name for names in DATA_STREAMS.values() for name in names)

_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
FULL_CELL_V, EMPTY_CELL_V, CELLS = 4.2, 3.5, 4  # a 4S LiPo, for the voltage shown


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
    """

    def __init__(self, mav: mavlink.MAVLink, flavour: Flavour, vehicle: Vehicle) -> None:
        self.mav = mav
        self.flavour = flavour
        self.vehicle = vehicle
        self.has_position = True
        self.boot_monotonic_s = 0.0

    def encode(self, name: str, now_s: float, mission_seq: int = 0,
               mission_total: int = 0) -> mavlink.MAVLink_message:
        """The message `name` (one of MESSAGE_IDS) for the vehicle's state now."""
        v = self.vehicle
        boot_ms = int((now_s - self.boot_monotonic_s) * 1000) & 0xFFFFFFFF
        lat, lon, alt = v.geodetic
        home_lat, home_lon, home_alt = v.home
        vel = v.velocity_mps
        if name == "HEARTBEAT":
            base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED)
            if v.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            state = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
            return self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, self.flavour.autopilot,
                                             base, self.flavour.custom_mode(v.mode), state, 3)
        if name == "SYS_STATUS":
            health = _SENSORS if self.has_position else _SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
            volts, amps = self._electrics()
            return self.mav.sys_status_encode(_SENSORS, _SENSORS, health, 200, int(volts * 1000),
                                              int(amps * 100), self.battery_pct, 0, 0, 0, 0, 0, 0)
        if name == "BATTERY_STATUS":
            volts, amps = self._electrics()
            cells = [int(volts / CELLS * 1000)] * CELLS + [65535] * 6
            return self.mav.battery_status_encode(
                0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
                int(amps * 100), int(v.energy_used_j / volts / 3.6), int(v.energy_used_j / 100),
                self.battery_pct)
        if name == "GPS_RAW_INT":
            fix = mavlink.GPS_FIX_TYPE_3D_FIX if self.has_position else mavlink.GPS_FIX_TYPE_NO_FIX
            speed = math.hypot(vel[0], vel[1])
            cog = int(math.degrees(math.atan2(vel[0], vel[1])) % 360 * 100) if speed > 0.1 else 65535
            return self.mav.gps_raw_int_encode(int(now_s * 1e6), fix, degE7(lat), degE7(lon),
                                               int(alt * 1000), 80, 120, int(speed * 100), cog, 14)
        if name == "GLOBAL_POSITION_INT":
            hdg = int(math.degrees(v.yaw_rad) % 360 * 100)
            return self.mav.global_position_int_encode(
                boot_ms, degE7(lat), degE7(lon), int(round(alt * 1000)),
                int(round((alt - home_alt) * 1000)),
                int(vel[1] * 100), int(vel[0] * 100), int(-vel[2] * 100), hdg)
        if name == "ATTITUDE":
            return self.mav.attitude_encode(boot_ms, 0.0, 0.0, _wrap_pi(v.yaw_rad), 0.0, 0.0, 0.0)
        if name == "EXTENDED_SYS_STATE":
            return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                      self.landed_state)
        if name == "HOME_POSITION":
            return self.mav.home_position_encode(degE7(home_lat), degE7(home_lon),
                                                 int(round(home_alt * 1000)), 0.0, 0.0, 0.0,
                                                 [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        if name == "MISSION_CURRENT":
            return self.mav.mission_current_encode(mission_seq, mission_total)
        if name == "AUTOPILOT_VERSION":
            uid = 0x4D4F434B00000000 | self.mav.srcSystem  # "MOCK" + system id
            return self.mav.autopilot_version_encode(
                CAPABILITIES, self.flavour.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                0, 0, uid)
        raise KeyError(name)

    @property
    def battery_pct(self) -> int:
        """Remaining charge as MAVLink reports it, whole percent."""
        return int(round(self.vehicle.battery_remaining * 100))

    @property
    def landed_state(self) -> int:
        v = self.vehicle
        if v.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if v.mode == TAKEOFF or v.velocity_mps[2] > 0.3 and v.position_m[2] < 2.0:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if v.mode in (LAND, RTL) and v.velocity_mps[2] < -0.1:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _electrics(self) -> tuple[float, float]:
        v = self.vehicle
        cell = EMPTY_CELL_V + (FULL_CELL_V - EMPTY_CELL_V) * v.battery_remaining
        volts = cell * CELLS
        flying = v.armed and not v.landed
        speed = math.hypot(*v.velocity_mps[:2])
        watts = v.power_w(speed, float(v.velocity_mps[2])) if flying else 0.0
        return volts, watts / volts


def _wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi

