"""A point-mass multirotor that flies a stored mission in simulated time, by its autopilot's rules.

Position is kept in ENU metres from home (pymap3d converts at the edges).
Every limit comes from the flavour's FlightRules, which read the vehicle's
parameters live (sitl_mock.rules): cruise speed (DO_CHANGE_SPEED capped by
the vehicle), climb, descent and landing rates, horizontal and vertical
acceleration, the speed it may keep through a waypoint where the path turns
(straight through: no slow-down; a turn: the corner speed; the last item, a
vertical leg or a hold: a stop), acceptance radii, land detection and the
disarm after landing or after sitting armed on the ground.

Legs are flown as straight 3D lines (horizontal speed at most the cruise,
vertical at most the climb or descent rate), braking at constant
acceleration to arrive at the corner speed. The battery drains by the
airframe's own power model (sitl_mock.power), never the planner's.

Phases (what EXTENDED_SYS_STATE reports): on the ground, taking off (the
whole take-off item), in the air, landing (the whole LAND item, RTL's final
descent, and on the ground until the land detector has decided).
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pymap3d

from sitl_mock.flavours import HOLD, LAND, MISSION, NAV_COMMANDS, RTL, TAKEOFF
from sitl_mock.missions import Item
from sitl_mock.power import Airframe
from sitl_mock.rules import FlightRules

DEFAULT_TAKEOFF_M = 2.5  # PX4 MIS_TAKEOFF_ALT default: a take-off with no altitude
LANDED_M = 0.05
GROUND, TAKING_OFF, AIRBORNE, LANDING, TOUCHDOWN = (
    "ground", "takeoff", "air", "landing", "touchdown")
_FLYING = (TAKING_OFF, AIRBORNE, LANDING)

_NAV_TO_POINT = {16, 17, 18, 19, 31, 82}  # waypoint, loiters, spline
_PASS_THROUGH = {16, 82}  # flown through (no stop) when the next item is one of these too
_TAKEOFF, _LAND, _RTL, _CHANGE_SPEED = 22, 21, 20, 178
_HOLD_FOREVER = 17  # NAV_LOITER_UNLIM
_STOPPED_MPS = 1.0  # a stop-point is reached once within its radius and this slow


@dataclass
class Events:
    """What one simulation step (or one command) produced, for the protocol side to report.

    reached: items completed, in order (DO items at once, a LAND on touch-down).
    landing_item: the LAND/RTL item completed by touching down, if any.
    started: items begun (ArduPilot announces each: "Mission: 3 WP").
    current: the mission item now in force, if it changed.
    took_off / touchdown / landed: the vehicle left the ground, touched it, was
        declared landed by the land detector.
    disarmed: why the vehicle disarmed itself ("landed", "preflight"), or None.
    mission_done: the mission ran to its end.
    """

    reached: list[int] = field(default_factory=list)
    landing_item: int | None = None
    started: list[int] = field(default_factory=list)
    current: int | None = None
    took_off: bool = False
    touchdown: bool = False
    landed: bool = False
    disarmed: str | None = None
    mission_done: bool = False

    def merge(self, other: "Events") -> None:
        self.reached.extend(other.reached)
        self.started.extend(other.started)
        if other.current is not None:
            self.current = other.current
        self.landing_item = other.landing_item if other.landing_item is not None \
            else self.landing_item
        self.mission_done = self.mission_done or other.mission_done


@dataclass
class _Guide:
    """What the vehicle is flying to.

    kind: "hold", "goto", "takeoff", "land" or "rtl".
    exit_mps: horizontal speed to pass the target at (0: stop there, inf: full cruise).
    stage: for "land" "approach" or "descend"; for "rtl" "climb", "return" or "land".
    """

    kind: str
    target: np.ndarray
    exit_mps: float = 0.0
    accept_m: float = 2.0
    leg_start: np.ndarray | None = None
    stage: str = ""
    cruise_mps: float | None = None  # a speed of its own (RTL flies the default cruise)


class Vehicle:
    """The simulated airframe, its battery and the mission executor.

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
    """

    def __init__(self, home: tuple[float, float, float], rules: FlightRules,
                 airframe: Airframe, capacity_j: float | None = None) -> None:
        self.home = home
        self.rules = rules
        self.airframe = airframe
        self.capacity_override_j = capacity_j
        self.position_m = np.zeros(3)  # ENU from home
        self.velocity_mps = np.zeros(3)
        self.time_s = 0.0
        self.energy_used_j = 0.0
        self.armed = False
        self.mode = HOLD
        self.phase = GROUND
        self.requested_speed_mps: float | None = None  # DO_CHANGE_SPEED in force
        self.auto_armed = False  # ArduCopter: AUTO may leave the ground (MISSION_START)
        self.complete = False  # the mission ran to its end
        self.yaw_rad = 0.0
        self._items: list[Item] = []
        self._index: int | None = None  # mission item in force
        self._guide: _Guide | None = None
        self._hold_s = 0.0
        self._armed_at_s = 0.0
        self._touchdown_s = 0.0
        self._landed_at_s: float | None = None

    # ---- state read by telemetry --------------------------------------------------------

    @property
    def geodetic(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_amsl_m) now."""
        lat, lon, alt = pymap3d.enu2geodetic(*self.position_m, *self.home)
        return float(lat), float(lon), float(alt)

    @property
    def landed(self) -> bool:
        """On the ground, as the land detector says (not yet during the touch-down)."""
        return self.phase == GROUND

    @property
    def flying(self) -> bool:
        return self.phase in _FLYING

    @property
    def capacity_j(self) -> float:
        """The battery's energy when full."""
        if self.capacity_override_j is not None:
            return self.capacity_override_j
        return self.capacity_mah / 1000.0 * 3600.0 * self.airframe.nominal_voltage_v

    @property
    def capacity_mah(self) -> float:
        params = self.rules.params
        value = params.get("BATT_CAPACITY") if "BATT_CAPACITY" in params \
            else params.get("BAT1_CAPACITY")
        return value if value is not None and value > 0 else self.airframe.capacity_mah

    @property
    def battery_remaining(self) -> float:
        """Charge left, 0..1."""
        return max(0.0, 1.0 - self.energy_used_j / self.capacity_j)

    @property
    def consumed_mah(self) -> float:
        return self.energy_used_j / 3.6 / self.airframe.nominal_voltage_v

    @property
    def voltage_v(self) -> float:
        return self.airframe.voltage_v(self.battery_remaining)

    @property
    def ground_speed_mps(self) -> float:
        return float(math.hypot(self.velocity_mps[0], self.velocity_mps[1]))

    @property
    def power_draw_w(self) -> float:
        """Electrical power now (0 on the ground: SITL's battery shows no current there)."""
        if not self.armed or not self.flying:
            return 0.0
        return self.airframe.power_w(self.ground_speed_mps, float(self.velocity_mps[2]))

    @property
    def current_a(self) -> float:
        return self.power_draw_w / self.voltage_v

    @property
    def cruise_mps(self) -> float:
        """The horizontal speed a mission leg is flown at now."""
        return self.rules.cruise_mps(self.requested_speed_mps)

    @property
    def index(self) -> int | None:
        """Seq of the mission item in force (flown, or next to fly), or None."""
        return self._index

    @property
    def executing(self) -> int | None:
        """Seq of the mission item being flown, or None outside a running mission."""
        if self.mode == MISSION and self.armed and not self.complete:
            return self._index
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
        self.velocity_mps[:] = 0.0
        self._guide = None
        self._landed_at_s = None
        if self.phase != GROUND:
            self.position_m[2] = 0.0
            self.phase = GROUND

    def change_speed(self, speed_mps: float) -> None:
        """DO_CHANGE_SPEED: a mission speed (the vehicle caps it); <= 0 changes nothing."""
        if speed_mps > 0:
            self.requested_speed_mps = float(speed_mps)

    def takeoff(self, alt_rel_m: float) -> None:
        """Climb straight up to alt_rel_m and hold there."""
        self.mode = TAKEOFF
        self._set_guide(_Guide("takeoff", np.array([*self.position_m[:2], alt_rel_m])))

    def hold(self, mode: str = HOLD) -> None:
        """Stop where it is (HOLD, or a mode with no target of its own)."""
        self.mode = mode
        self._set_guide(_Guide("hold", self.position_m.copy()) if self.flying else None)

    def land(self) -> None:
        """Descend where it is; the land detector then lands and disarms it."""
        self.mode = LAND
        if self.flying:
            self._set_guide(_Guide("land", self.position_m.copy(), stage="descend"))

    def return_to_launch(self) -> None:
        """Climb to the return altitude if lower, fly home, land there."""
        self.mode = RTL
        self._set_guide(self._rtl_guide())

    def load_mission(self, items: Sequence[Item], start_seq: int) -> Events:
        """Mode MISSION with `items` held from `start_seq`, not flying yet (ArduCopter's AUTO
        on the ground before MISSION_START)."""
        self._items = list(items)
        self.mode = MISSION
        self.complete = False
        self._guide = None
        self._index = start_seq
        return Events(current=start_seq, started=[start_seq])

    def start_mission(self, items: Sequence[Item], start_seq: int) -> Events:
        """Fly `items` from `start_seq` on; the mode becomes MISSION."""
        self._items = list(items)
        self.mode = MISSION
        self.complete = False
        self.requested_speed_mps = None  # a mission (re)start flies the default speed
        return self._begin(start_seq)

    def replace_items(self, items: Sequence[Item]) -> Events:
        """A new plan arrived while flying: the item in force restarts from the new plan
        at the same index (both autopilots keep the index)."""
        self._items = list(items)
        if self.executing is None:
            return Events()
        return self._begin(self._index)

    def set_current(self, seq: int) -> Events:
        """MISSION_SET_CURRENT: fly `seq` next (at once when a mission is being flown)."""
        if self.executing is not None:
            return self._begin(seq)
        self._index = seq
        return Events(current=seq)

    def reset_mission(self, seq: int) -> Events:
        """ArduCopter's AP_Mission::reset on disarm: the mission starts over at `seq`."""
        self._index = seq
        self.complete = False
        started = [seq] if self.mode == MISSION and seq < len(self._items) else []
        return Events(current=seq, started=started)

    # ---- simulation -------------------------------------------------------------------

    def step(self, dt_s: float) -> Events:
        """Advance the simulation by dt_s seconds."""
        events = Events()
        self.time_s += dt_s
        if not self.armed:
            return events
        if self.phase == TOUCHDOWN:
            if self.time_s - self._touchdown_s >= self.rules.land_detect_s:
                self.phase = GROUND
                self._landed_at_s = self.time_s
                events.landed = True
                self._landed_in_mission(events)
                self._maybe_disarm_landed(events)
            return events
        if self.phase == GROUND:
            if self._landed_at_s is not None:
                self._maybe_disarm_landed(events)
                return events
            if self._wants_to_fly():
                if self.time_s - self._armed_at_s < self.rules.spool_up_s:
                    return events  # rotors spinning up (SITL's battery counts nothing yet)
                self.phase = TAKING_OFF if self._guide.kind == "takeoff" else AIRBORNE
                events.took_off = True
            else:
                if self.time_s - self._armed_at_s >= self.rules.preflight_disarm_s():
                    self.disarm()
                    events.disarmed = "preflight"
                return events
        self._accelerate(self._desired_velocity(dt_s), dt_s)
        self.position_m += self.velocity_mps * dt_s
        if self.position_m[2] <= 0.0:
            self.position_m[2] = 0.0
            self.velocity_mps[2] = max(self.velocity_mps[2], 0.0)
            if self.phase == LANDING:
                self.phase = TOUCHDOWN
                self._touchdown_s = self.time_s
                self.velocity_mps[:] = 0.0
                events.touchdown = True
                return events
        if self.ground_speed_mps > 0.1:
            self.yaw_rad = math.atan2(self.velocity_mps[0], self.velocity_mps[1])
        self.energy_used_j += self.power_draw_w * dt_s
        self._progress(dt_s, events)
        return events

    def _maybe_disarm_landed(self, events: Events) -> None:
        if self.time_s - self._landed_at_s >= self.rules.disarm_after_land_s - 1e-9:
            self.disarm()
            events.disarmed = "landed"

    def _landed_in_mission(self, events: Events) -> None:
        if self.mode == MISSION and self._index is not None and not self.complete \
                and self._index < len(self._items) \
                and self._items[self._index].command in (_LAND, _RTL):
            events.reached.append(self._index)
            events.landing_item = self._index
            self._finish(events)

    def _wants_to_fly(self) -> bool:
        g = self._guide
        if g is None or g.kind in ("hold", "land"):
            return False
        if g.kind == "rtl":
            return g.stage != "land"
        return g.target[2] > LANDED_M

    def _set_guide(self, guide: _Guide | None) -> None:
        self._guide = guide
        if not self.flying or guide is None:
            return
        if guide.kind == "land" or guide.kind == "rtl" and guide.stage == "land":
            self.phase = LANDING
        elif guide.kind == "takeoff":
            self.phase = TAKING_OFF
        else:
            self.phase = AIRBORNE

    # ---- guidance ---------------------------------------------------------------------

    def _desired_velocity(self, dt_s: float) -> np.ndarray:
        g = self._guide
        if g is None:
            return np.zeros(3)
        if g.kind == "land" or g.kind == "rtl" and g.stage == "land":
            return self._descend(g, dt_s)
        if g.kind == "takeoff":
            return self._toward(g.target, 0.0, dt_s, climb_mps=self.rules.takeoff_climb_mps())
        return self._toward(g.target, g.exit_mps, dt_s, cruise_mps=g.cruise_mps,
                            accept_m=g.accept_m)

    def _toward(self, target: np.ndarray, exit_mps: float, dt_s: float, *,
                climb_mps: float | None = None, cruise_mps: float | None = None,
                accept_m: float = 0.0) -> np.ndarray:
        """Velocity along the straight line to `target`, within the speed limits, braking to
        be at `exit_mps` horizontally where its acceptance radius `accept_m` begins (the
        vehicle turns there), or to stop on it (`exit_mps` 0)."""
        r = self.rules
        delta = target - self.position_m
        dist = float(np.linalg.norm(delta))
        if dist < 1e-6:
            return np.zeros(3)
        u = delta / dist
        uh, uz = float(math.hypot(u[0], u[1])), float(u[2])
        cruise = cruise_mps if cruise_mps is not None else self.cruise_mps
        climb = climb_mps if climb_mps is not None else r.climb_mps()
        speed_cap, brake = math.inf, math.inf
        if uh > 1e-9:
            speed_cap = min(speed_cap, cruise / uh)
            brake = min(brake, r.accel_h_mps2() / uh)
        if uz > 1e-9:
            speed_cap = min(speed_cap, climb / uz)
            brake = min(brake, r.accel_down_mps2() / uz)
        elif uz < -1e-9:
            speed_cap = min(speed_cap, r.descent_mps() / -uz)
            brake = min(brake, r.accel_up_mps2() / -uz)
        exit_along = min(exit_mps / uh, speed_cap) if exit_mps > 0 and uh > 1e-9 else 0.0
        room = max(dist - accept_m, 0.0) if exit_along > 0 else dist
        speed = min(speed_cap, math.sqrt(exit_along ** 2 + 2.0 * brake * room))
        if exit_along == 0.0:
            speed = min(speed, dist / dt_s)  # never past a stop-point in one step
        return u * speed

    def _descend(self, g: _Guide, dt_s: float) -> np.ndarray:
        """Fly over the landing point first (at the present altitude), then descend on it."""
        offset = g.target[:2] - self.position_m[:2]
        distance = float(np.hypot(*offset))
        if g.stage == "approach":
            if distance > 1.0 or self.ground_speed_mps > 0.5:
                level = np.array([g.target[0], g.target[1], self.position_m[2]])
                return self._toward(level, 0.0, dt_s, cruise_mps=g.cruise_mps)
            g.stage = "descend"
        v = np.zeros(3)
        if distance > 1e-3:
            v[:2] = offset / distance * min(distance / max(dt_s, 1e-3) * 0.5, 1.0)
        v[2] = -self.rules.land_descent_mps(float(self.position_m[2]))
        return v

    def _accelerate(self, desired: np.ndarray, dt_s: float) -> None:
        r = self.rules
        dv = desired - self.velocity_mps
        horizontal = float(np.hypot(dv[0], dv[1]))
        limit = r.accel_h_mps2() * dt_s
        if horizontal > limit:
            dv[:2] *= limit / horizontal
        vertical_limit = (r.accel_up_mps2() if dv[2] > 0 else r.accel_down_mps2()) * dt_s
        dv[2] = min(max(dv[2], -vertical_limit), vertical_limit)
        self.velocity_mps += dv

    def _arrived(self, g: _Guide) -> bool:
        delta = g.target - self.position_m
        horizontal, vertical = float(np.hypot(delta[0], delta[1])), abs(float(delta[2]))
        if g.kind == "takeoff":
            return vertical <= self.rules.takeoff_accept_m
        alt_accept = self.rules.alt_acceptance_m()
        if alt_accept is None:
            inside = float(np.linalg.norm(delta)) <= g.accept_m
        else:
            inside = horizontal <= g.accept_m and vertical <= alt_accept
        if g.exit_mps > 0:
            if inside:
                return True
            if g.leg_start is not None:  # passed it (a small radius at speed)
                leg = g.target - g.leg_start
                return float(np.dot(delta, leg)) < 0.0 and horizontal < 3.0 * g.accept_m + 5.0
            return False
        return inside and float(np.linalg.norm(self.velocity_mps)) <= _STOPPED_MPS

    def _progress(self, dt_s: float, events: Events) -> None:
        g = self._guide
        if g is None or g.kind in ("hold", "land"):
            return
        if g.kind == "rtl":
            if g.stage == "climb" and self.position_m[2] >= g.target[2] - 0.3:
                g.stage = "return"
                g.target = np.array([0.0, 0.0, g.target[2]])
            elif g.stage == "return" and float(np.hypot(*self.position_m[:2])) <= 1.0 \
                    and self.ground_speed_mps <= 0.5:
                g.stage = "land"
                g.target = np.zeros(3)
                self._set_guide(g)
            return
        if not self._arrived(g):
            return
        if self.mode == TAKEOFF:
            self.hold()
        elif self.mode == MISSION and self._index is not None:
            self._hold_s -= dt_s
            if self._hold_s <= 0.0:
                events.reached.append(self._index)
                events.merge(self._begin(self._index + 1))
        elif g.kind != "hold":
            self.hold(self.mode)

    # ---- the mission ------------------------------------------------------------------

    def _begin(self, seq: int) -> Events:
        """Start item `seq`; items with no motion of their own complete at once."""
        events = Events()
        self.complete = False
        while seq < len(self._items):
            item = self._items[seq]
            self._index = seq
            events.current = seq
            events.started.append(seq)
            if self._start_item(item, seq):
                return events
            events.reached.append(seq)
            seq += 1
        self._finish(events)
        return events

    def _finish(self, events: Events) -> None:
        events.mission_done = True
        self.complete = True
        if self.flying:
            self._set_guide(_Guide("hold", self.position_m.copy()))

    def _start_item(self, item: Item, seq: int) -> bool:
        """Set up one item; False if it completes immediately (DO_ and CONDITION_ items)."""
        self._hold_s = 0.0
        here = self.position_m.copy()
        if item.command == _CHANGE_SPEED:
            self.change_speed(float(item.param2))
            return False
        if item.command == _TAKEOFF:
            self._set_guide(_Guide("takeoff", np.array([here[0], here[1], self._alt_rel_m(item)]),
                                   leg_start=here))
            return True
        if item.command == _LAND:
            point = self._point_m(item)
            far = float(np.hypot(*(point[:2] - here[:2]))) > 1.0
            self._set_guide(_Guide("land", np.array([point[0], point[1], 0.0]),
                                   stage="approach" if far else "descend"))
            return True
        if item.command == _RTL:
            self._set_guide(self._rtl_guide())
            return True
        if item.command in _NAV_TO_POINT:
            target = self._point_m(item)
            accept = self.rules.acceptance_m(float(item.param2) if item.command == 16 else 0.0)
            if item.command in (16, 19, 82):
                self._hold_s = max(0.0, float(item.param1))
            if item.command == _HOLD_FOREVER:
                self._hold_s = math.inf
            guide = _Guide("goto", target, accept_m=accept, leg_start=here)
            guide.exit_mps = self._exit_speed(seq, target, here, accept)
            self._set_guide(guide)
            return True
        return False

    def _exit_speed(self, seq: int, target: np.ndarray, start: np.ndarray,
                    accept_m: float) -> float:
        """How fast the vehicle may pass waypoint `seq` (0: it stops there)."""
        item = self._items[seq]
        if item.command not in _PASS_THROUGH or self._hold_s > 0:
            return 0.0
        following = next((i for i in self._items[seq + 1:] if i.command in NAV_COMMANDS), None)
        if following is None or following.command not in _PASS_THROUGH:
            return 0.0
        after = self._point_m(following)
        leg_in, leg_out = target - start, after - target
        h_in, h_out = float(np.hypot(*leg_in[:2])), float(np.hypot(*leg_out[:2]))
        if h_in < 1.0 or h_out < 1.0 or abs(leg_in[2]) > h_in or abs(leg_out[2]) > h_out:
            return 0.0  # a vertical leg: stop, then climb or descend
        cosine = float(np.dot(leg_in[:2], leg_out[:2])) / (h_in * h_out)
        turn = math.acos(min(max(cosine, -1.0), 1.0))
        return self.rules.corner_speed_mps(turn, accept_m)

    def _rtl_guide(self) -> _Guide:
        alt = max(float(self.position_m[2]), self.rules.rtl_alt_m())
        return _Guide("rtl", np.array([self.position_m[0], self.position_m[1], alt]),
                      stage="climb", cruise_mps=self.rules.default_cruise_mps())

    def _alt_rel_m(self, item: Item) -> float:
        if item.frame in (0, 5):  # GLOBAL(_INT): AMSL
            return float(item.z) - self.home[2]
        if item.command == _TAKEOFF and item.z <= 0:
            takeoff = self.rules.params.get("MIS_TAKEOFF_ALT")
            return takeoff if takeoff else DEFAULT_TAKEOFF_M
        return float(item.z)  # relative or terrain (flat ground): above home

    def _point_m(self, item: Item) -> np.ndarray:
        if item.x == 0 and item.y == 0:  # "use the current position"
            east, north = self.position_m[:2]
        else:
            east, north, _ = pymap3d.geodetic2enu(
                item.x / 1e7, item.y / 1e7, self.home[2], *self.home)
        alt = self.position_m[2] if item.command == _LAND else self._alt_rel_m(item)
        return np.array([float(east), float(north), alt])
