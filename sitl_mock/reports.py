"""What the autopilot tells the ground station of what its vehicle did, the way each flavour does.

STATUSTEXTs (PX4 ends its navigator/commander texts with a tab: they double
as events; ArduCopter names each item it starts, "Mission: 3 WP"),
MISSION_ITEM_REACHED (items completing together report only the last, PX4
repeats it once a second, the landing item only where the flavour reports
it), MISSION_CURRENT when the item in force changes, the disarm texts and
ArduCopter's mission reset on disarm, and a plan replaced in flight. Also
MISSION_CURRENT's content (seq, total, state, mode) as each flavour fills it.
"""

import time

from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.events import Events
from sitl_mock.flavours import MISSION, Flavour
from sitl_mock.missions import MissionServer
from sitl_mock.params import ParamStore
from sitl_mock.telemetry import Telemetry
from sitl_mock.track import Track
from sitl_mock.vehicle import Vehicle

PX4_TAB = "\t"  # PX4 ends its navigator/commander texts with a tab (they double as events)
# ArduCopter's names in "Mission: N <name>" (AP_Mission / mode_auto.cpp)
_AP_ITEM_NAMES = {16: "WP", 17: "LoitUnlim", 18: "LoitTurns", 19: "LoitTime", 20: "RTL",
                  21: "Land", 22: "Takeoff", 82: "SplineWP", 93: "Delay", 112: "CondDelay",
                  177: "Jump", 178: "ChangeSpeed", 183: "SetServo", 201: "SetROI"}


class Reporter:
    """Turns the vehicle's Events and plan changes into messages, and keeps what it said.

    Parameters
    ----------
    flavour : Flavour
    mav : pymavlink MAVLink
        Encodes and sends (through the mock's faulty link).
    vehicle, missions, params, telemetry, track
        The parts of the mock it reports on (and writes a track row for).

    Attributes
    ----------
    texts : list of (simulated time s, severity, text)
        Every STATUSTEXT sent.
    reached : list of int
        The items the vehicle completed.
    reached_sent : list of int
        The MISSION_ITEM_REACHED sent (not counting PX4's repeats).
    """

    def __init__(self, flavour: Flavour, mav: mavlink.MAVLink, vehicle: Vehicle,
                 missions: MissionServer, params: ParamStore, telemetry: Telemetry,
                 track: Track) -> None:
        self.flavour = flavour
        self.mav = mav
        self.vehicle = vehicle
        self.missions = missions
        self.params = params
        self.telemetry = telemetry
        self.track = track
        self.texts: list[tuple[float, int, str]] = []
        self.reached: list[int] = []
        self.reached_sent: list[int] = []
        self._repeat: list = []  # [seq, copies left, next wall time] of MISSION_ITEM_REACHED

    def say(self, severity: int, text: str) -> None:
        """One STATUSTEXT (cut to its 50 bytes)."""
        self.texts.append((self.vehicle.time_s, severity, text))
        self.mav.send(self.mav.statustext_encode(severity, text.encode()[:50]))

    def send_mission_current(self) -> None:
        self.mav.send(self.telemetry.encode("MISSION_CURRENT", time.monotonic()))

    def report(self, events: Events) -> None:
        """Tell the world what a step or a command did, the way the flavour does."""
        ardupilot = self.flavour.name == "ardupilot"
        if events.took_off and not ardupilot:
            self.say(mavlink.MAV_SEVERITY_INFO, "Takeoff detected" + PX4_TAB)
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
            self.send_mission_current()
        if events.landed and not ardupilot:
            self.say(mavlink.MAV_SEVERITY_INFO, "Landing detected" + PX4_TAB)
            if events.landing_item is not None:
                self.say(mavlink.MAV_SEVERITY_INFO, "Mission finished, landed" + PX4_TAB)
        if events.disarmed is not None:
            self.on_disarmed(events.disarmed)
        if events.landed or events.reached:
            self.track.write()

    def on_disarmed(self, why: str) -> None:
        """The motors stopped: say why; ArduCopter starts its mission over."""
        ardupilot = self.flavour.name == "ardupilot"
        if ardupilot:
            self.say(mavlink.MAV_SEVERITY_INFO, "Disarming motors")
        else:
            text = {"landed": "Disarmed by landing",
                    "preflight": "Disarmed by auto preflight disarming"}.get(
                why, "Disarmed by external command")
            self.say(mavlink.MAV_SEVERITY_INFO, text + PX4_TAB)
        if self.flavour.reset_on_disarm:  # AP_Mission::reset: it starts over at item 1
            first = 1 if self.vehicle.mode == MISSION and self.missions.has_flight_plan() else 0
            self.missions.current_seq = -1  # so that the reset is sent even if unchanged
            self.report(self.vehicle.reset_mission(first))

    def on_plan_change(self, event: str, seq: int) -> None:
        """MissionServer's on_change: a vehicle flying the plan flies the new one."""
        v = self.vehicle
        if event == "complete" and self.flavour.name == "ardupilot":
            self.say(mavlink.MAV_SEVERITY_INFO, "Flight plan received")
        if event in ("complete", "clear"):
            self.params.set_internal("MIS_TOTAL", len(self.missions.nav_items()))
        if v.executing is None or event == "clear":
            return
        if event == "item" and seq != v.index:
            return  # ArduPilot restarts the item in force once its new version is written
        self.report(v.replace_items(self.missions.nav_items()))
        if self.flavour.name == "ardupilot":
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Auto mission changed, restarted command")

    def mission_status(self) -> tuple[int, int, int, int]:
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
                 mavlink.MISSION_STATE_COMPLETE if v.mission.complete and in_mission else
                 mavlink.MISSION_STATE_ACTIVE if in_mission and v.armed else
                 mavlink.MISSION_STATE_NOT_STARTED)
        return max(self.missions.current_seq, 0), count, state, 1 if in_mission else 2

    def tick(self, now_s: float) -> None:
        """PX4 repeats MISSION_ITEM_REACHED once a second, `Flavour.reached_repeats` times."""
        if self._repeat and now_s >= self._repeat[2]:
            self.mav.send(self.mav.mission_item_reached_encode(self._repeat[0]))
            self._repeat[1] -= 1
            self._repeat[2] = now_s + 1.0
            if self._repeat[1] <= 0:
                self._repeat = []

    def _send_reached(self, seq: int) -> None:
        self.reached_sent.append(seq)
        self.mav.send(self.mav.mission_item_reached_encode(seq))
        if self.flavour.name == "ardupilot":
            items = self.missions.nav_items()
            if seq < len(items) and items[seq].command in (16, 82):
                self.say(mavlink.MAV_SEVERITY_INFO, f"Reached command #{seq}")
        elif self.flavour.reached_repeats:
            self._repeat = [seq, self.flavour.reached_repeats, time.monotonic() + 1.0]

    def _announce_item(self, seq: int | None) -> None:
        items = self.missions.nav_items()
        if seq is None or not 0 < seq < len(items):
            return
        name = _AP_ITEM_NAMES.get(items[seq].command, str(items[seq].command))
        self.say(mavlink.MAV_SEVERITY_INFO, f"Mission: {seq} {name}")


__all__ = ["Reporter", "PX4_TAB"]
