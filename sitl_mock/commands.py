"""COMMAND_LONG / COMMAND_INT, SET_MODE and MISSION_SET_CURRENT, answered as each autopilot does.

Every command gets a COMMAND_ACK with the flavour's result (and, for
REQUEST_MESSAGE, the message after it). Arming is refused, with the
flavour's result and on ArduPilot an "Arm: ..." STATUSTEXT, until the
pre-arm checks pass (sitl_mock.readiness), in ArduPilot's AUTO, on the
refuse_arm fault (the safety switch) and on PX4 in mission mode without a
plan; disarming in the air needs the force code. Mode changes and the
mission's start are in sitl_mock.modes.
"""

import math

from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.faults import FaultyLink
from sitl_mock.flavours import MISSION, Flavour
from sitl_mock.flight import DEFAULT_TAKEOFF_M
from sitl_mock.missions import MissionServer
from sitl_mock.modes import Modes
from sitl_mock.params import ParamStore
from sitl_mock.readiness import Readiness
from sitl_mock.reports import PX4_TAB, Reporter
from sitl_mock.telemetry import (
    ARDUPILOT_ONLY,
    DEFAULT_INTERVALS_S,
    STREAM_NAMES,
    Streams,
    Telemetry,
)
from sitl_mock.vehicle import Vehicle

_FORCE_DISARM = 21196


class Commander:
    """The autopilot's command handler.

    Parameters
    ----------
    flavour : Flavour
    mav : pymavlink MAVLink
        Encodes and sends the answers.
    vehicle, params, missions, telemetry, streams
        The parts commands act on (streams: SET_MESSAGE_INTERVAL).
    readiness : Readiness
        Whether it may arm, and why not.
    reporter : Reporter
        Says and reports what the vehicle did.
    link : FaultyLink
        Its faults in force (refuse_arm).
    """

    def __init__(self, flavour: Flavour, mav: mavlink.MAVLink, vehicle: Vehicle,
                 params: ParamStore, missions: MissionServer, telemetry: Telemetry,
                 streams: Streams, readiness: Readiness, reporter: Reporter,
                 link: FaultyLink) -> None:
        self.flavour = flavour
        self.mav = mav
        self.vehicle = vehicle
        self.params = params
        self.missions = missions
        self.telemetry = telemetry
        self.streams = streams
        self.readiness = readiness
        self.reporter = reporter
        self.link = link
        self.modes = Modes(flavour, vehicle, params, missions, readiness, reporter)

    def handle(self, msg: mavlink.MAVLink_message, now_s: float) -> None:
        """One COMMAND_LONG, COMMAND_INT, SET_MODE or MISSION_SET_CURRENT."""
        kind = msg.get_type()
        if kind == "MISSION_SET_CURRENT":
            self.modes.set_current(msg.seq)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg, now_s)
        elif kind == "SET_MODE":
            self.modes.set_mode(msg.custom_mode & 0xFFFF if self.flavour.name == "ardupilot"
                                else (msg.custom_mode >> 16) & 0xFF,
                                (msg.custom_mode >> 24) & 0xFF)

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
                self.reporter.on_disarmed("command")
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
            return accepted, self.telemetry.encode(name, now_s)
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = STREAM_NAMES.get(int(p[0]))
            if name is None or name == "AUTOPILOT_VERSION" or (
                    name in ARDUPILOT_ONLY and self.flavour.name != "ardupilot"):
                return mavlink.MAV_RESULT_UNSUPPORTED, None
            interval_us = p[1]
            if interval_us == 0:
                self.streams.set_interval(name, DEFAULT_INTERVALS_S[name])
            else:
                self.streams.set_interval(name, None if interval_us < 0 else interval_us / 1e6)
            return accepted, None
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            return self.modes.set_mode(p[1], p[2]), None
        if command == mavlink.MAV_CMD_MISSION_START:
            if p[0] > 0 and self.missions.set_current(int(p[0])):
                self.reporter.report(v.set_current(int(p[0])))
            return self.modes.enter_mission(start=True), None
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not self.flavour.set_current_command:
                return mavlink.MAV_RESULT_UNSUPPORTED, None  # PX4 1.17: "command 224 unsupported"
            return (accepted if self.modes.set_current(int(p[0])) else denied), None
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
        elif self.link.faults.refuse_arm:
            reason = "Safety switch"  # AP_Arming: the hardware safety switch is on
        elif not self.readiness.armable():
            reason = self.readiness.not_ready_reason()
        elif not ardupilot and v.mode == MISSION and not self.missions.has_flight_plan():
            reason = "no valid mission"
        if reason is not None:
            if self.flavour.arm_reasons:
                self.reporter.say(mavlink.MAV_SEVERITY_CRITICAL, f"Arm: {reason}")
            return self.flavour.arm_refused
        v.arm()
        self.reporter.say(mavlink.MAV_SEVERITY_INFO, "Arming motors" if ardupilot
                          else "Armed by external command" + PX4_TAB)
        if v.mode == MISSION:  # PX4: armed in mission mode, it takes off and flies the plan
            self.modes.start_mission()
        return mavlink.MAV_RESULT_ACCEPTED


__all__ = ["Commander"]
