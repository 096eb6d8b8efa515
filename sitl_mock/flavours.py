"""Where PX4 and ArduPilot differ: identity, flight-mode numbers, mission-protocol habits,
start-up, arming and the end of a mission.

Sources: the MAVLink mission protocol page (mavlink.io/en/services/mission.html,
"Timeouts and Retries" and "Implementations > ArduPilot"), PX4's
src/modules/mavlink/mavlink_mission.cpp and px4_custom_mode.h, ArduPilot's
GCS_MAVLink/MissionItemProtocol*.cpp, AP_Mission.cpp and ArduCopter/mode.h;
and what the real SITLs under ../shared did (ArduCopter V4.7.0-dev 2598e9d4
on its SITL frame, PX4 v1.17.0-alpha1 752ecd3d1b on SIH), watched with
pymavlink and MAVSDK 4.1 (simulated seconds after boot):

ArduCopter
    boots in STABILIZE; position (GLOBAL_POSITION_INT, zeros before) after ~11 s,
    home after ~20 s, the AHRS ready at ~24 s (SYS_STATUS's pre-arm bit set and
    arming possible in STABILIZE), the EKF using GPS at 41.3-41.6 s
    (EKF_STATUS_REPORT flags 167 -> 831). Until then, in LOITER/GUIDED/AUTO, the
    pre-arm bit is clear and an arm is answered MAV_RESULT_FAILED with STATUSTEXT
    "Arm: Need Position Estimate" (earlier "Arm: AHRS: waiting for home"), and
    "PreArm: Need Position Estimate" comes every 30 s (first at 30 s, and at once
    on switching to such a mode); armed in STABILIZE, AUTO is refused ("Mode change
    to AUTO failed: requires position") and DISARM_DELAY disarms it after 10 s.
    Any mode may be set while disarmed; arming in AUTO is refused ("Arm: AUTO
    mode not armable"); AUTO on the ground waits for MAV_CMD_MISSION_START (which
    MAVSDK's start_mission sends after the mode change).
    MISSION_ITEM_REACHED is one slot per loop: a take-off followed by a DO item
    reports only the DO item. The final LAND is never "reached": it lands
    (ON_GROUND ~1.7 s after touch-down), disarms 0.25 s later, and on the disarm
    AP_Mission resets: MISSION_CURRENT goes back to item 1 ("Mission: 1
    Takeoff"), still in AUTO. MISSION_CURRENT.total excludes home (count - 1).
    A mission uploaded in flight keeps the current index ("Auto mission
    changed, restarted command"). MISSION_SET_CURRENT and
    MAV_CMD_DO_SET_MISSION_CURRENT both jump at once.
PX4
    home after ~2.4 s, position ~3.1 s, armable at 4.3 s (pre-arm bit in
    SYS_STATUS health, never in present/enabled); before that an arm is
    answered MAV_RESULT_TEMPORARILY_REJECTED with no STATUSTEXT on either link
    (the reason goes out only as an EVENT message, which needs PX4's event
    metadata to read). MISSION_ITEM_REACHED is repeated about once a second,
    ten times, and the final LAND is reached: it lands, is landed and disarmed
    together ~3 s after touch-down ("Landing detected", "Mission finished,
    landed", "Disarmed by landing"), MISSION_CURRENT stays on the last item with
    mission_state COMPLETE. MISSION_CURRENT.total is the item count. A mission
    uploaded in flight keeps the current index. MISSION_SET_CURRENT jumps;
    MAV_CMD_DO_SET_MISSION_CURRENT is answered UNSUPPORTED ("command 224
    unsupported").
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
    request_retry_s: during an upload, the vehicle requests the missing item again after
        this long without it (ArduPilot 1 s, PX4 250 ms), for as long as the upload lives.
    upload_timeout_s: it gives the upload up after this long without hearing from its
        partner (ArduPilot: without a new item, 8 s, then MISSION_ACK CANCELLED; PX4:
        without any mission message, 5 s, then STATUSTEXT "Operation timeout" and no ACK).
    streams_by_default: streams telemetry without being asked (PX4) or only what a
        link requests with SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM (ArduPilot).
    capacity: items per mission type.
    ekf_ready_after_s: simulated seconds from boot until it may be armed.
    home_after, position_after, ahrs_after: when home and a position are known, and when
        it may be armed in a mode that needs no position, as fractions of ekf_ready_after_s.
    boot_mode: the flight mode at boot.
    arm_refused: the MAV_RESULT of a refused arm; arm_reasons: whether a STATUSTEXT
        says why ("Arm: ..."), prearm_period_s: how often "PreArm: ..." repeats.
    set_current_command: answers MAV_CMD_DO_SET_MISSION_CURRENT (else UNSUPPORTED).
    reached_repeats: extra copies of each MISSION_ITEM_REACHED, one a second.
    landing_reached: the LAND item that ends a mission is reported reached.
    reset_on_disarm: the mission restarts at item 1 when the vehicle disarms.
    auto_waits_for_start: AUTO on the ground flies only after MAV_CMD_MISSION_START.
    """

    name: str
    autopilot: int
    atomic_upload: bool
    home_slot: bool
    request_retry_s: float
    upload_timeout_s: float
    streams_by_default: bool
    capacity: dict[int, int]
    flight_sw_version: int
    ekf_ready_after_s: float
    home_after: float
    position_after: float
    ahrs_after: float
    boot_mode: str
    arm_refused: int
    arm_reasons: bool
    prearm_period_s: float | None
    set_current_command: bool
    reached_repeats: int
    landing_reached: bool
    reset_on_disarm: bool
    auto_waits_for_start: bool
    vtol_state: int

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
    # mavlink_mission.h: MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT 250 ms (the spec's item
    # timeout), MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT 5 s since the last message received
    request_retry_s=0.25,
    upload_timeout_s=5.0,
    streams_by_default=True,
    # dataman: NUM_MISSIONS_SUPPORTED, fence and safe-point storage
    capacity={
        mavlink.MAV_MISSION_TYPE_MISSION: 2000,
        mavlink.MAV_MISSION_TYPE_FENCE: 64,
        mavlink.MAV_MISSION_TYPE_RALLY: 8,
    },
    flight_sw_version=0x010F00FF,  # 1.15.0 official
    ekf_ready_after_s=4.5,
    home_after=0.55,
    position_after=0.7,
    ahrs_after=1.0,
    boot_mode=HOLD,
    arm_refused=mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
    arm_reasons=False,
    prearm_period_s=None,
    set_current_command=False,
    reached_repeats=10,
    landing_reached=True,
    reset_on_disarm=False,
    auto_waits_for_start=False,
    vtol_state=mavlink.MAV_VTOL_STATE_UNDEFINED,
)

ARDUPILOT = Flavour(
    name="ardupilot",
    autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    atomic_upload=False,
    home_slot=True,
    # MissionItemProtocol::update: re-request after 1 s (wp_recv_timeout_ms, plus any stream
    # slow-down), give up 8 s after the last item received (upload_timeout_ms)
    request_retry_s=1.0,
    upload_timeout_s=8.0,
    streams_by_default=False,
    capacity={
        mavlink.MAV_MISSION_TYPE_MISSION: 724,  # SITL's storage: 724 commands
        mavlink.MAV_MISSION_TYPE_FENCE: 84,
        mavlink.MAV_MISSION_TYPE_RALLY: 10,
    },
    flight_sw_version=0x040500FF,  # 4.5.0 official
    ekf_ready_after_s=41.0,
    home_after=0.48,
    position_after=0.26,
    ahrs_after=0.58,
    boot_mode=MANUAL,
    arm_refused=mavlink.MAV_RESULT_FAILED,
    arm_reasons=True,
    prearm_period_s=30.0,
    set_current_command=True,
    reached_repeats=0,
    landing_reached=False,
    reset_on_disarm=True,
    auto_waits_for_start=True,
    vtol_state=mavlink.MAV_VTOL_STATE_MC,
)

FLAVOURS = {"px4": PX4, "ardupilot": ARDUPILOT}
