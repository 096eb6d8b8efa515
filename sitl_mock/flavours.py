"""Where PX4 and ArduPilot differ: identity, flight-mode numbers, mission-protocol habits.

Sources: the MAVLink mission protocol page (mavlink.io/en/services/mission.html,
"Timeouts and Retries" and "Implementations > ArduPilot"), PX4's
src/modules/mavlink/mavlink_mission.cpp and px4_custom_mode.h, ArduPilot's
GCS_MAVLink/MissionItemProtocol*.cpp, AP_Mission.cpp and ArduCopter/mode.h.
"""

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

# The mock's flight modes; each flavour maps them to its own custom_mode numbers.
HOLD, MISSION, TAKEOFF, LAND, RTL, MANUAL, GUIDED = (
    "HOLD", "MISSION", "TAKEOFF", "LAND", "RTL", "MANUAL", "GUIDED",
)

# PX4 custom_mode = main_mode << 16 | sub_mode << 24 (px4_custom_mode.h).
_PX4_MODES = {
    MANUAL: (1, 0),
    GUIDED: (3, 0),  # POSCTL: the closest PX4 has to a guided hover
    HOLD: (4, 3),  # AUTO_LOITER
    MISSION: (4, 4),
    TAKEOFF: (4, 2),
    LAND: (4, 6),
    RTL: (4, 5),
}
# ArduCopter's Mode::Number (ArduCopter/mode.h).
_COPTER_MODES = {MANUAL: 0, MISSION: 3, GUIDED: 4, HOLD: 5, RTL: 6, LAND: 9, TAKEOFF: 4}

# What each mission type may hold, per MAV_MISSION_TYPE.
NAV_COMMANDS = {16, 17, 18, 19, 20, 21, 22, 82, 93, 94}
DO_COMMANDS = {112, 113, 114, 115, 177, 178, 179, 181, 183, 189, 201, 203, 205, 206, 2000}
FENCE_COMMANDS = {5000, 5001, 5002, 5003, 5004}
RALLY_COMMANDS = {5100}
COMMANDS_BY_TYPE = {
    mavlink.MAV_MISSION_TYPE_MISSION: NAV_COMMANDS | DO_COMMANDS,
    mavlink.MAV_MISSION_TYPE_FENCE: FENCE_COMMANDS,
    mavlink.MAV_MISSION_TYPE_RALLY: RALLY_COMMANDS,
}
GLOBAL_FRAMES = {0, 3, 5, 6, 10, 11}  # GLOBAL, RELATIVE_ALT, *_INT, TERRAIN_ALT(_INT)
MISSION_FRAME = 2  # MAV_FRAME_MISSION: "params are not a position"
# ArduPilot answers downloads in the float frame numbers (AP_Mission::mission_cmd_to_mavlink_int).
ARDUPILOT_FRAME_ECHO = {5: 0, 6: 3, 11: 10}
# Params ArduCopter keeps per command (AP_Mission's packed storage); others come back 0.
# Commands not listed keep all four params.
ARDUPILOT_KEPT_PARAMS = {16: (1,), 19: (1, 3), 20: (), 21: (1,), 22: (1,), 177: (1, 2), 178: (1, 2, 3)}


@dataclass(frozen=True)
class Flavour:
    """One autopilot's behaviour as seen on the wire.

    atomic_upload: the stored plan changes only when an upload completes (PX4);
        otherwise items are written as they arrive and the count truncates (ArduPilot).
    home_slot: mission item 0 is the home position, writes to it are ignored (ArduPilot).
    request_retry_s / max_request_retries: how often and how many times the vehicle
        re-requests a missing item during an upload before it gives up.
    streams_by_default: streams telemetry without being asked (PX4) or only what a
        link requests with SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM (ArduPilot).
    capacity: items per mission type.
    """

    name: str
    autopilot: int
    atomic_upload: bool
    home_slot: bool
    request_retry_s: float
    max_request_retries: int
    streams_by_default: bool
    capacity: dict[int, int]
    flight_sw_version: int

    def custom_mode(self, mode: str) -> int:
        """The HEARTBEAT custom_mode for one of the mock's modes."""
        if self.name == "px4":
            main, sub = _PX4_MODES[mode]
            return main << 16 | sub << 24
        return _COPTER_MODES[mode]

    def mode_from_command(self, param2: float, param3: float) -> str | None:
        """Decode MAV_CMD_DO_SET_MODE / SET_MODE custom mode parameters, or None."""
        if self.name == "px4":
            return _PX4_BY_NUMBER.get((int(param2), int(param3)))
        return _COPTER_BY_NUMBER.get(int(param2))


_PX4_BY_NUMBER = {number: mode for mode, number in _PX4_MODES.items()} | {(4, 0): HOLD}
# GUIDED and TAKEOFF share ArduCopter's number 4; a mode change asks for GUIDED.
_COPTER_BY_NUMBER = {number: mode for mode, number in _COPTER_MODES.items() if mode != TAKEOFF}


PX4 = Flavour(
    name="px4",
    autopilot=mavlink.MAV_AUTOPILOT_PX4,
    atomic_upload=True,
    home_slot=False,
    # mavlink_mission.cpp: MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT 250 ms (the spec's item timeout)
    request_retry_s=0.25,
    max_request_retries=8,
    streams_by_default=True,
    # dataman: NUM_MISSIONS_SUPPORTED, fence and safe-point storage
    capacity={
        mavlink.MAV_MISSION_TYPE_MISSION: 2000,
        mavlink.MAV_MISSION_TYPE_FENCE: 64,
        mavlink.MAV_MISSION_TYPE_RALLY: 8,
    },
    flight_sw_version=0x010F00FF,  # 1.15.0 official
)

ARDUPILOT = Flavour(
    name="ardupilot",
    autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    atomic_upload=False,
    home_slot=True,
    # MissionItemProtocol::update: re-request once a second, give up after 8 s
    request_retry_s=1.0,
    max_request_retries=8,
    streams_by_default=False,
    capacity={
        mavlink.MAV_MISSION_TYPE_MISSION: 724,  # SITL's storage: 724 commands
        mavlink.MAV_MISSION_TYPE_FENCE: 84,
        mavlink.MAV_MISSION_TYPE_RALLY: 10,
    },
    flight_sw_version=0x040500FF,  # 4.5.0 official
)

FLAVOURS = {"px4": PX4, "ardupilot": ARDUPILOT}
