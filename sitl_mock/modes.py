"""Flight-mode changes and the mission's start, the way each autopilot takes them.

Both take MISSION/AUTO while disarmed, even without a plan or a position.
Armed, AUTO needs the EKF and a plan (ArduPilot says why not: "Mode change to
AUTO failed: ..."); ArduCopter on the ground also needs a take-off first and
waits for MAV_CMD_MISSION_START before it leaves the ground; PX4 armed in
mission mode flies the plan at once. ArduCopter refuses LOITER, GUIDED and
RTL without a position. MISSION_SET_CURRENT jumps to an item, in flight too,
echoing MISSION_CURRENT with the seq asked for first (see flavours.py for
what was seen on each).
"""

from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.flavours import GUIDED, HOLD, LAND, MISSION, NAV_COMMANDS, RTL, TAKEOFF, Flavour
from sitl_mock.flight import default_takeoff_m
from sitl_mock.missions import MissionServer
from sitl_mock.params import ParamStore
from sitl_mock.readiness import Readiness
from sitl_mock.reports import PX4_TAB, Reporter
from sitl_mock.vehicle import Vehicle

# ArduCopter modes that need a position (ArduCopter's names), and the mock's names for them
_AP_POSITION_MODES = {HOLD: "LOITER", GUIDED: "GUIDED", RTL: "RTL"}


class Modes:
    """Mode changes (SET_MODE, DO_SET_MODE), MISSION_START and the current mission item.

    Parameters
    ----------
    flavour : Flavour
    vehicle : Vehicle
    params : ParamStore
        MIS_TAKEOFF_ALT for a TAKEOFF mode.
    missions : MissionServer
        The plan flown.
    readiness : Readiness
        Whether the EKF is ready; the pre-arm text on entering a mode.
    reporter : Reporter
        Says and reports what the vehicle did.
    """

    def __init__(self, flavour: Flavour, vehicle: Vehicle, params: ParamStore,
                 missions: MissionServer, readiness: Readiness, reporter: Reporter) -> None:
        self.flavour = flavour
        self.vehicle = vehicle
        self.params = params
        self.missions = missions
        self.readiness = readiness
        self.reporter = reporter

    def set_mode(self, param2: float, param3: float) -> int:
        """The flavour's mode numbers (DO_SET_MODE's param2, param3) -> MAV_RESULT."""
        mode = self.flavour.mode_from_command(param2, param3)
        if mode is None:
            return mavlink.MAV_RESULT_UNSUPPORTED
        if mode == MISSION:
            return self.enter_mission(start=False)
        v = self.vehicle
        if mode == LAND:
            v.land()
        elif mode == TAKEOFF:
            if not v.armed:
                return mavlink.MAV_RESULT_DENIED
            v.takeoff(default_takeoff_m(self.params))
        else:
            if self.flavour.name == "ardupilot" and v.armed and mode in _AP_POSITION_MODES \
                    and not self.readiness.ekf_ready():
                self.reporter.say(mavlink.MAV_SEVERITY_WARNING,
                                  f"Mode change to {_AP_POSITION_MODES[mode]} failed: "
                                  "requires position")
                return mavlink.MAV_RESULT_FAILED
            v.hold(mode)
            self.readiness.mode_changed()
        return mavlink.MAV_RESULT_ACCEPTED

    def enter_mission(self, *, start: bool) -> int:
        """Switch to MISSION/AUTO (`start`: MAV_CMD_MISSION_START); fly if armed."""
        v = self.vehicle
        ardupilot = self.flavour.name == "ardupilot"
        say = self.reporter.say
        if not v.armed:  # both take the mode while disarmed, even without a plan or position
            v.hold(MISSION)
            if ardupilot and self.missions.has_flight_plan():
                self.reporter.report(v.load_mission(self.missions.nav_items(), self.first_seq()))
            if ardupilot and start:
                v.auto_armed = True
            self.readiness.mode_changed()
            return mavlink.MAV_RESULT_ACCEPTED
        ekf_ready = self.readiness.ekf_ready()
        if not ekf_ready or not self.missions.has_flight_plan():
            if ardupilot:
                say(mavlink.MAV_SEVERITY_WARNING, "Mode change to AUTO failed: "
                    + ("requires position" if not ekf_ready else "no mission"))
                return mavlink.MAV_RESULT_FAILED
            return mavlink.MAV_RESULT_DENIED
        if ardupilot and v.landed:
            if not self._takeoff_first():
                say(mavlink.MAV_SEVERITY_CRITICAL, "Auto: Missing Takeoff Cmd")
                return mavlink.MAV_RESULT_FAILED
            if start:
                v.auto_armed = True
            if not v.auto_armed:  # AUTO on the ground waits for MAV_CMD_MISSION_START
                if v.mode != MISSION:
                    self.reporter.report(v.load_mission(self.missions.nav_items(),
                                                        self.first_seq()))
                return mavlink.MAV_RESULT_ACCEPTED
        self.start_mission()
        return mavlink.MAV_RESULT_ACCEPTED

    def first_seq(self) -> int:
        """The item a mission starts at (ArduPilot: never item 0, home)."""
        start = self.missions.current_seq
        return max(start, 1) if self.flavour.home_slot else start

    def start_mission(self) -> None:
        """Fly the stored plan from the current item."""
        v = self.vehicle
        px4 = self.flavour.name == "px4"
        if px4:
            self.reporter.say(mavlink.MAV_SEVERITY_INFO, "Executing Mission" + PX4_TAB)
        events = v.start_mission(self.missions.nav_items(), self.first_seq())
        self.reporter.report(events)
        if px4 and v.index is not None and v.index < len(self.missions.nav_items()):
            item = self.missions.nav_items()[v.index]
            if item.command == mavlink.MAV_CMD_NAV_TAKEOFF and v.landed:
                self.reporter.say(mavlink.MAV_SEVERITY_INFO,
                                  f"Climb to {item.z:.1f} meters above home" + PX4_TAB)

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: jump there, echo MISSION_CURRENT."""
        if not self.missions.set_current(seq):
            return False
        # Echo the seq asked for before any instant item moves it on, as both autopilots
        # do (ArduPilot's handle_mission_set_current: GCSs take it as the ACK).
        self.reporter.send_mission_current()
        events = self.vehicle.set_current(seq)
        if not events.started:
            events.started = [seq]  # ArduPilot says "Mission: N ..." either way
        self.reporter.report(events)
        self.reporter.send_mission_current()
        return True

    def _takeoff_first(self) -> bool:
        nav = [i for i in self.missions.nav_items()[1:] if i.command in NAV_COMMANDS]
        start = self.first_seq()
        nav = [i for i in nav if i.seq >= start] or nav
        return bool(nav) and nav[0].command == mavlink.MAV_CMD_NAV_TAKEOFF


__all__ = ["Modes"]
