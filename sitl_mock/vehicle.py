"""A point-mass multirotor that flies a stored mission in simulated time, by its autopilot's rules.

The vehicle is three parts and what ties them: the flight (sitl_mock.flight:
position, speed, phase, the target flown to), the battery
(sitl_mock.battery, drained by the airframe's own power model, never the
planner's) and the mission executor (sitl_mock.executor: the item in force).
Here are the arming state, the flight mode and the clock, the commands that
change them, and the step that runs the parts in order: the rotors' spool-up
before a take-off, the flight, the land detector after a touch-down, and the
disarm after landing or after sitting armed on the ground (FlightRules, read
live from the vehicle's parameters: sitl_mock.rules).
"""

from collections.abc import Sequence

import numpy as np
import pymap3d

from sitl_mock.battery import Battery
from sitl_mock.events import Events
from sitl_mock.executor import MissionExecutor
from sitl_mock.flavours import HOLD, LAND, MISSION, RTL, TAKEOFF
from sitl_mock.flight import AIRBORNE, GROUND, TAKING_OFF, TOUCHDOWN, Flight, Guide
from sitl_mock.plans import Item
from sitl_mock.power import Airframe
from sitl_mock.rules import FlightRules


class Vehicle:
    """The simulated airframe: its flight, its battery and the mission executor.

    Parameters
    ----------
    home : (lat_deg, lon_deg, alt_amsl_m)
        Take-off point; the ground is flat at its altitude.
    rules : FlightRules
        The autopilot's limits, read from its parameters.
    airframe : Airframe
        Mass, rotors and battery: the power model.
    capacity_j : float, optional
        The battery's energy; default the vehicle's battery parameter or the airframe's pack.

    Example
    -------
    >>> from sitl_mock.params import ParamStore
    >>> from sitl_mock.power import IRIS_QUAD
    >>> from sitl_mock.rules import rules_for
    >>> vehicle = Vehicle((47.0, 8.0, 400.0), rules_for("px4", ParamStore("px4"), IRIS_QUAD),
    ...                   IRIS_QUAD)
    >>> vehicle.arm()
    >>> vehicle.takeoff(10.0)
    >>> while vehicle.mode == TAKEOFF:
    ...     events = vehicle.step(0.05)
    >>> vehicle.mode, vehicle.landed, round(vehicle.geodetic[2], 1), vehicle.energy_used_j > 0
    ('HOLD', False, 409.2, True)
    """

    def __init__(self, home: tuple[float, float, float], rules: FlightRules,
                 airframe: Airframe, capacity_j: float | None = None) -> None:
        self.home = home
        self.rules = rules
        self.airframe = airframe
        self.flight = Flight(rules)
        self.battery = Battery(airframe, rules.params, capacity_j)
        self.mission = MissionExecutor(home, rules, self.flight)
        self.time_s = 0.0
        self.armed = False
        self.mode = HOLD
        self.auto_armed = False  # ArduCopter: AUTO may leave the ground (MISSION_START)
        self._armed_at_s = 0.0
        self._touchdown_s = 0.0
        self._landed_at_s: float | None = None

    # ---- state read by telemetry --------------------------------------------------------

    @property
    def geodetic(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_amsl_m) now."""
        lat, lon, alt = pymap3d.enu2geodetic(*self.flight.position_m, *self.home)
        return float(lat), float(lon), float(alt)

    @property
    def landed(self) -> bool:
        """On the ground, as the land detector says (not yet during the touch-down)."""
        return self.flight.phase == GROUND

    @property
    def flying(self) -> bool:
        return self.flight.flying

    @property
    def energy_used_j(self) -> float:
        """Energy drawn from the battery so far (set it to start with a part-used pack)."""
        return self.battery.energy_used_j

    @energy_used_j.setter
    def energy_used_j(self, value_j: float) -> None:
        self.battery.energy_used_j = value_j

    @property
    def capacity_j(self) -> float:
        """The battery's energy when full."""
        return self.battery.capacity_j

    @property
    def power_draw_w(self) -> float:
        """Electrical power now (0 on the ground: SITL's battery shows no current there)."""
        if not self.armed or not self.flying:
            return 0.0
        velocity = self.flight.velocity_mps
        return self.airframe.power_w(self.flight.ground_speed_mps, float(velocity[2]))

    @property
    def current_a(self) -> float:
        return self.power_draw_w / self.battery.voltage_v

    @property
    def cruise_mps(self) -> float:
        """The horizontal speed a mission leg is flown at now."""
        return self.flight.cruise_mps

    @property
    def index(self) -> int | None:
        """Seq of the mission item in force (flown, or next to fly), or None."""
        return self.mission.index

    @property
    def executing(self) -> int | None:
        """Seq of the mission item being flown, or None outside a running mission."""
        if self.mode == MISSION and self.armed and not self.mission.complete:
            return self.mission.index
        return None

    # ---- commands ---------------------------------------------------------------------

    def arm(self) -> None:
        self.armed = True
        self._armed_at_s = self.time_s
        self._landed_at_s = None
        self.auto_armed = False

    def disarm(self) -> None:
        """Motors off; in the air it falls (the mock puts it on the ground at once)."""
        self.armed = False
        self.auto_armed = False
        self._landed_at_s = None
        self.flight.stop()

    def change_speed(self, speed_mps: float) -> None:
        """DO_CHANGE_SPEED: a mission speed (the vehicle caps it); <= 0 changes nothing."""
        self.flight.change_speed(speed_mps)

    def takeoff(self, alt_rel_m: float) -> None:
        """Climb straight up to alt_rel_m and hold there."""
        self.mode = TAKEOFF
        position = self.flight.position_m
        self.flight.set_guide(Guide("takeoff", np.array([*position[:2], alt_rel_m])))

    def hold(self, mode: str = HOLD) -> None:
        """Stop where it is (HOLD, or a mode with no target of its own)."""
        self.mode = mode
        self.flight.set_guide(self.flight.hold_guide() if self.flying else None)

    def land(self) -> None:
        """Descend where it is; the land detector then lands and disarms it."""
        self.mode = LAND
        if self.flying:
            self.flight.set_guide(Guide("land", self.flight.position_m.copy(), stage="descend"))

    def return_to_launch(self) -> None:
        """Climb to the return altitude if lower, fly home, land there."""
        self.mode = RTL
        self.flight.set_guide(self.flight.rtl_guide())

    def load_mission(self, items: Sequence[Item], start_seq: int) -> Events:
        """Mode MISSION with `items` held from `start_seq`, not flying yet (ArduCopter's AUTO
        on the ground before MISSION_START)."""
        self.mode = MISSION
        return self.mission.load(items, start_seq)

    def start_mission(self, items: Sequence[Item], start_seq: int) -> Events:
        """Fly `items` from `start_seq` on; the mode becomes MISSION."""
        self.mode = MISSION
        return self.mission.start(items, start_seq)

    def replace_items(self, items: Sequence[Item]) -> Events:
        """A new plan arrived while flying: the item in force restarts from the new plan
        at the same index (both autopilots keep the index)."""
        self.mission.items = list(items)
        if self.executing is None:
            return Events()
        return self.mission.begin(self.mission.index)

    def set_current(self, seq: int) -> Events:
        """MISSION_SET_CURRENT: fly `seq` next (at once when a mission is being flown)."""
        if self.executing is not None:
            return self.mission.begin(seq)
        self.mission.index = seq
        return Events(current=seq)

    def reset_mission(self, seq: int) -> Events:
        """ArduCopter's AP_Mission::reset on disarm: the mission starts over at `seq`."""
        return self.mission.reset(seq, in_mission=self.mode == MISSION)

    # ---- simulation -------------------------------------------------------------------

    def step(self, dt_s: float) -> Events:
        """Advance the simulation by dt_s seconds."""
        events = Events()
        self.time_s += dt_s
        if not self.armed:
            return events
        flight = self.flight
        if flight.phase == TOUCHDOWN:
            if self.time_s - self._touchdown_s >= self.rules.land_detect_s:
                flight.phase = GROUND
                self._landed_at_s = self.time_s
                events.landed = True
                if self.mode == MISSION:
                    self.mission.landed(events)
                self._maybe_disarm_landed(events)
            return events
        if flight.phase == GROUND:
            if self._landed_at_s is not None:
                self._maybe_disarm_landed(events)
                return events
            if flight.wants_to_fly():
                if self.time_s - self._armed_at_s < self.rules.spool_up_s:
                    return events  # rotors spinning up (SITL's battery counts nothing yet)
                flight.phase = TAKING_OFF if flight.guide.kind == "takeoff" else AIRBORNE
                events.took_off = True
            else:
                if self.time_s - self._armed_at_s >= self.rules.preflight_disarm_s():
                    self.disarm()
                    events.disarmed = "preflight"
                return events
        if flight.move(dt_s):
            self._touchdown_s = self.time_s
            return events
        self.battery.energy_used_j += self.power_draw_w * dt_s
        self._progress(dt_s, events)
        return events

    def _maybe_disarm_landed(self, events: Events) -> None:
        if self.time_s - self._landed_at_s >= self.rules.disarm_after_land_s - 1e-9:
            self.disarm()
            events.disarmed = "landed"

    def _progress(self, dt_s: float, events: Events) -> None:
        """What reaching the target means in the mode in force."""
        if not self.flight.advance():
            return
        if self.mode == TAKEOFF:
            self.hold()
        elif self.mode == MISSION and self.mission.index is not None:
            self.mission.arrived(dt_s, events)
        else:
            self.hold(self.mode)


__all__ = ["Vehicle"]
