"""A point-mass multirotor that flies a stored mission in simulated time.

Position is kept in ENU metres from home (pymap3d converts at the edges);
speed, climb and descent are limited by the drone profile, acceleration by
a constant. The battery drains by the power the energy model draws
(`ecoflight_companion.energy`, `power_w(airspeed_mps, climb_mps)`): the mock
holds no physics of its own.
"""

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pymap3d

from ecoflight_companion.energy import DroneProfile
from sitl_mock.flavours import HOLD, LAND, MISSION, RTL, TAKEOFF
from sitl_mock.missions import Item

ACCEL_MPS2 = 3.0  # horizontal and vertical acceleration limit of the mock
DEFAULT_CRUISE_MPS = 5.0  # PX4 MPC_XY_CRUISE default
DEFAULT_ACCEPTANCE_M = 2.0  # PX4 NAV_ACC_RAD default
DEFAULT_TAKEOFF_M = 2.5  # PX4 MIS_TAKEOFF_ALT default
LANDED_M = 0.05

_NAV_TO_POINT = {16, 17, 18, 19, 31, 82}  # waypoint, loiters, spline
_TAKEOFF, _LAND, _RTL, _CHANGE_SPEED = 22, 21, 20, 178
_HOLD_FOREVER = 17  # NAV_LOITER_UNLIM


@dataclass
class Events:
    """What one simulation step produced, for the protocol side to report."""

    reached: list[int] = field(default_factory=list)
    current: int | None = None
    landed: bool = False
    mission_done: bool = False


class Vehicle:
    """The simulated airframe, its battery and the mission executor.

    Parameters
    ----------
    home : (lat_deg, lon_deg, alt_amsl_m)
        Take-off point; the ground is flat at its altitude.
    profile : DroneProfile
        Speed, climb and descent limits and battery capacity.
    power_w : callable
        Electrical power (W) for (airspeed_mps, climb_mps), from the energy model.
    """

    def __init__(
        self,
        home: tuple[float, float, float],
        profile: DroneProfile,
        power_w: Callable[[float, float], float],
    ) -> None:
        self.home = home
        self.profile = profile
        self.power_w = power_w
        self.capacity_j = profile.battery_capacity_wh * 3600.0
        self.position_m = np.zeros(3)  # ENU from home
        self.velocity_mps = np.zeros(3)
        self.time_s = 0.0
        self.energy_used_j = 0.0
        self.armed = False
        self.mode = HOLD
        self.landed = True
        self.cruise_mps = DEFAULT_CRUISE_MPS
        self.yaw_rad = 0.0
        self._items: list[Item] = []
        self._index: int | None = None  # mission item being flown
        self._target_m: np.ndarray | None = None
        self._acceptance_m = DEFAULT_ACCEPTANCE_M
        self._hold_s = 0.0
        self._landing = False

    # ---- state read by telemetry --------------------------------------------------------

    @property
    def geodetic(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_amsl_m) now."""
        lat, lon, alt = pymap3d.enu2geodetic(*self.position_m, *self.home)
        return float(lat), float(lon), float(alt)

    @property
    def battery_remaining(self) -> float:
        """Charge left, 0..1."""
        return max(0.0, 1.0 - self.energy_used_j / self.capacity_j)

    @property
    def executing(self) -> int | None:
        """Seq of the mission item being flown, or None outside a mission."""
        return self._index if self.mode == MISSION else None

    # ---- commands ---------------------------------------------------------------------

    def arm(self) -> None:
        self.armed = True

    def disarm(self) -> None:
        self.armed = False
        self.velocity_mps[:] = 0.0

    def takeoff(self, alt_rel_m: float) -> None:
        """Climb straight up to alt_rel_m and hold there."""
        self.mode = TAKEOFF
        self.landed = False
        self._landing = False
        self._target_m = np.array([self.position_m[0], self.position_m[1], alt_rel_m])
        self._acceptance_m = 0.5

    def hold(self, mode: str = HOLD) -> None:
        """Stop where it is (HOLD, or a mode with no target of its own)."""
        self.mode = mode
        self._target_m = None if self.landed else self.position_m.copy()

    def land(self) -> None:
        """Descend where it is, then disarm on touchdown."""
        self.mode = LAND
        self._target_m = np.array([self.position_m[0], self.position_m[1], 0.0])
        self._landing = True

    def return_to_launch(self) -> None:
        """Fly home at the current altitude, then land."""
        self.mode = RTL
        self._target_m = np.zeros(3)
        self._acceptance_m = 1.0
        self._landing = True

    def start_mission(self, items: Sequence[Item], start_seq: int) -> Events:
        """Fly `items` from `start_seq` on; the mode becomes MISSION."""
        self._items = list(items)
        self.mode = MISSION
        return self._begin(start_seq)

    # ---- simulation -------------------------------------------------------------------

    def step(self, dt_s: float) -> Events:
        """Advance the simulation by dt_s seconds."""
        events = Events()
        self.time_s += dt_s
        if not self.armed:
            return events
        desired = self._desired_velocity(dt_s)
        dv = desired - self.velocity_mps
        limit = ACCEL_MPS2 * dt_s
        norm = float(np.linalg.norm(dv))
        if norm > limit:
            dv *= limit / norm
        self.velocity_mps += dv
        self.position_m += self.velocity_mps * dt_s
        if self.position_m[2] < 0.0:
            self.position_m[2] = 0.0
            self.velocity_mps[2] = max(self.velocity_mps[2], 0.0)
        horizontal = float(np.hypot(*self.velocity_mps[:2]))
        if horizontal > 0.1:
            self.yaw_rad = math.atan2(self.velocity_mps[0], self.velocity_mps[1])
        if not self.landed:
            self.energy_used_j += self.power_w(horizontal, float(self.velocity_mps[2])) * dt_s
        elif self._target_m is not None and self._target_m[2] > self.position_m[2]:
            self.landed = False
        self._progress(dt_s, events)
        return events

    def _desired_velocity(self, dt_s: float) -> np.ndarray:
        if self._target_m is None or self.landed and not self._climbing():
            return np.zeros(3)
        delta = self._target_m - self.position_m
        horizontal = float(np.hypot(*delta[:2]))
        v = np.zeros(3)
        if horizontal > 1e-6:
            # slow down to arrive at rest: v = sqrt(2 a d), never past the point in one step
            speed = min(self.cruise_mps, math.sqrt(2 * ACCEL_MPS2 * horizontal), horizontal / dt_s)
            v[:2] = delta[:2] / horizontal * speed
        dz = float(delta[2])
        vz = math.copysign(min(abs(dz) / dt_s, math.sqrt(2 * ACCEL_MPS2 * abs(dz))), dz)
        v[2] = min(max(vz, -self.profile.max_descent_mps), self.profile.max_climb_mps)
        if self._landing and horizontal > self._acceptance_m:
            v[2] = 0.0  # fly to the landing point first, then descend
        return v

    def _climbing(self) -> bool:
        return self._target_m is not None and self._target_m[2] > LANDED_M

    def _progress(self, dt_s: float, events: Events) -> None:
        if self._landing and self.position_m[2] <= LANDED_M \
                and np.hypot(*(self._target_m - self.position_m)[:2]) <= self._acceptance_m:
            self.position_m[2] = 0.0
            self.velocity_mps[:] = 0.0
            self.landed = True
            self._landing = False
            self._target_m = None
            events.landed = True
            if self.mode == MISSION and self._index is not None:
                events.reached.append(self._index)
                self._finish(events)
            self.disarm()  # auto-disarm on touchdown (PX4 COM_DISARM_LAND, ArduPilot AUTO land)
            self.mode = LAND if self.mode != MISSION else HOLD
            return
        if self._target_m is None or self._landing:
            return
        if np.linalg.norm(self._target_m - self.position_m) > self._acceptance_m:
            return
        if self.mode == TAKEOFF:
            self.hold()
        elif self.mode == MISSION and self._index is not None:
            self._hold_s -= dt_s
            if self._hold_s <= 0.0:
                events.reached.append(self._index)
                self._advance(self._index + 1, events)

    def _advance(self, seq: int, events: Events) -> None:
        merged = self._begin(seq)
        events.reached.extend(merged.reached)
        events.current = merged.current
        events.mission_done = events.mission_done or merged.mission_done

    def _begin(self, seq: int) -> Events:
        """Start item `seq`; items with no motion of their own complete at once."""
        events = Events()
        while seq < len(self._items):
            item = self._items[seq]
            self._index = seq
            events.current = seq
            if self._start_item(item):
                return events
            events.reached.append(seq)
            seq += 1
        self._finish(events)
        return events

    def _finish(self, events: Events) -> None:
        events.mission_done = True
        self._index = None
        if not self.landed:
            self.hold()

    def _start_item(self, item: Item) -> bool:
        """Set up one item; False if it completes immediately (DO_ and CONDITION_ items)."""
        self._acceptance_m = DEFAULT_ACCEPTANCE_M
        self._hold_s = 0.0
        self._landing = False
        if item.command == _CHANGE_SPEED:
            if item.param2 > 0:
                self.cruise_mps = min(float(item.param2), self.profile.max_speed_mps)
            return False
        if item.command == _TAKEOFF:
            alt = self._alt_rel_m(item)
            self._target_m = np.array([self.position_m[0], self.position_m[1], alt])
            self._acceptance_m = 0.5
            self.landed = False
            return True
        if item.command == _LAND:
            point = self._point_m(item)
            self._target_m = np.array([point[0], point[1], 0.0])
            self._landing = True
            return True
        if item.command == _RTL:  # home at the current altitude, then land there
            self._target_m = np.zeros(3)
            self._acceptance_m = 1.0
            self._landing = True
            return True
        if item.command in _NAV_TO_POINT:
            self._target_m = self._point_m(item)
            if item.command == 16 and item.param2 > 0:
                self._acceptance_m = float(item.param2)
            if item.command in (16, 19, 82):
                self._hold_s = max(0.0, float(item.param1))
            if item.command == _HOLD_FOREVER:
                self._hold_s = math.inf
            return True
        return False

    def _alt_rel_m(self, item: Item) -> float:
        if item.frame in (0, 5):  # GLOBAL(_INT): AMSL
            return float(item.z) - self.home[2]
        if item.command == _TAKEOFF and item.z <= 0:
            return DEFAULT_TAKEOFF_M
        return float(item.z)  # relative or terrain (flat ground): above home

    def _point_m(self, item: Item) -> np.ndarray:
        if item.x == 0 and item.y == 0:  # "use the current position"
            east, north = self.position_m[:2]
        else:
            east, north, _ = pymap3d.geodetic2enu(
                item.x / 1e7, item.y / 1e7, self.home[2], *self.home)
        alt = self.position_m[2] if item.command == _LAND else self._alt_rel_m(item)
        return np.array([float(east), float(north), alt])
