"""A point-mass multirotor flying to one target at a time, within its autopilot's limits.

Position is kept in ENU metres from home. Every limit comes from the
flavour's FlightRules, which read the vehicle's parameters live
(sitl_mock.rules): cruise speed (DO_CHANGE_SPEED capped by the vehicle),
climb, descent and landing rates, horizontal and vertical acceleration.

Legs are flown as straight 3D lines (horizontal speed at most the cruise,
vertical at most the climb or descent rate), braking at constant
acceleration to pass the target at its exit speed (the corner speed where
the path turns, 0 where it stops). A landing flies over its point first,
then descends on it; RTL climbs to the return altitude, flies home and lands.

Phases (what EXTENDED_SYS_STATE reports): on the ground, taking off (the
whole take-off), in the air, landing (the whole descent, and on the ground
until the land detector has decided: touch-down).
"""

import math
from dataclasses import dataclass

import numpy as np

from sitl_mock.params import ParamStore
from sitl_mock.rules import FlightRules

DEFAULT_TAKEOFF_M = 2.5  # PX4 MIS_TAKEOFF_ALT default: a take-off with no altitude
LANDED_M = 0.05
GROUND, TAKING_OFF, AIRBORNE, LANDING, TOUCHDOWN = (
    "ground", "takeoff", "air", "landing", "touchdown")
_FLYING = (TAKING_OFF, AIRBORNE, LANDING)
_STOPPED_MPS = 1.0  # a stop-point is reached once within its radius and this slow


def default_takeoff_m(params: ParamStore) -> float:
    """A take-off's altitude when none is given: MIS_TAKEOFF_ALT where the vehicle has it
    (PX4) and it is non-zero, else DEFAULT_TAKEOFF_M."""
    return params.get("MIS_TAKEOFF_ALT") or DEFAULT_TAKEOFF_M


@dataclass
class Guide:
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

    @property
    def landing(self) -> bool:
        """Descending to land: a LAND, or an RTL in its land stage."""
        return self.kind == "land" or self.kind == "rtl" and self.stage == "land"


class Flight:
    """Position, velocity, phase and the target flown to, stepped by `move` and `advance`.

    Parameters
    ----------
    rules : FlightRules
        The autopilot's limits, read from its parameters.

    Example
    -------
    >>> from sitl_mock.params import ParamStore
    >>> from sitl_mock.power import IRIS_QUAD
    >>> from sitl_mock.rules import rules_for
    >>> flight = Flight(rules_for("px4", ParamStore("px4"), IRIS_QUAD))
    >>> flight.phase = TAKING_OFF
    >>> flight.set_guide(Guide("takeoff", np.array([0.0, 0.0, 10.0])))
    >>> while not flight.advance():
    ...     touched_down = flight.move(0.05)
    >>> round(float(flight.position_m[2]), 3)  # within PX4's 0.8 m take-off acceptance
    9.205
    """

    def __init__(self, rules: FlightRules) -> None:
        self.rules = rules
        self.position_m = np.zeros(3)  # ENU from home
        self.velocity_mps = np.zeros(3)
        self.phase = GROUND
        self.yaw_rad = 0.0
        self.requested_speed_mps: float | None = None  # DO_CHANGE_SPEED in force
        self.guide: Guide | None = None

    @property
    def flying(self) -> bool:
        return self.phase in _FLYING

    @property
    def ground_speed_mps(self) -> float:
        return float(math.hypot(self.velocity_mps[0], self.velocity_mps[1]))

    @property
    def cruise_mps(self) -> float:
        """The horizontal speed a leg is flown at now."""
        return self.rules.cruise_mps(self.requested_speed_mps)

    def change_speed(self, speed_mps: float) -> None:
        """DO_CHANGE_SPEED: a mission speed (the vehicle caps it); <= 0 changes nothing."""
        if speed_mps > 0:
            self.requested_speed_mps = float(speed_mps)

    def set_guide(self, guide: Guide | None) -> None:
        """Fly to `guide` from now on; in the air, the phase follows what it is."""
        self.guide = guide
        if not self.flying or guide is None:
            return
        if guide.landing:
            self.phase = LANDING
        elif guide.kind == "takeoff":
            self.phase = TAKING_OFF
        else:
            self.phase = AIRBORNE

    def hold_guide(self) -> Guide:
        """Stop where it is."""
        return Guide("hold", self.position_m.copy())

    def rtl_guide(self) -> Guide:
        """Climb to the return altitude if lower, fly home at the default cruise, land there."""
        alt = max(float(self.position_m[2]), self.rules.rtl_alt_m())
        return Guide("rtl", np.array([self.position_m[0], self.position_m[1], alt]),
                     stage="climb", cruise_mps=self.rules.default_cruise_mps())

    def wants_to_fly(self) -> bool:
        """On the ground, whether the target flown to is in the air."""
        g = self.guide
        if g is None or g.kind in ("hold", "land"):
            return False
        if g.kind == "rtl":
            return g.stage != "land"
        return g.target[2] > LANDED_M

    def stop(self) -> None:
        """Motors off: no target, no speed; in the air it falls (put on the ground at once)."""
        self.velocity_mps[:] = 0.0
        self.guide = None
        if self.phase != GROUND:
            self.position_m[2] = 0.0
            self.phase = GROUND

    def move(self, dt_s: float) -> bool:
        """Fly toward the target for dt_s seconds; True if a landing touched down."""
        self._accelerate(self._desired_velocity(dt_s), dt_s)
        self.position_m += self.velocity_mps * dt_s
        if self.position_m[2] <= 0.0:
            self.position_m[2] = 0.0
            self.velocity_mps[2] = max(self.velocity_mps[2], 0.0)
            if self.phase == LANDING:
                self.phase = TOUCHDOWN
                self.velocity_mps[:] = 0.0
                return True
        if self.ground_speed_mps > 0.1:
            self.yaw_rad = math.atan2(self.velocity_mps[0], self.velocity_mps[1])
        return False

    def advance(self) -> bool:
        """True once the target of a take-off or a leg is reached; moves RTL through its
        stages (it never arrives: the land detector ends it); holds and landings neither."""
        g = self.guide
        if g is None or g.kind in ("hold", "land"):
            return False
        if g.kind == "rtl":
            if g.stage == "climb" and self.position_m[2] >= g.target[2] - 0.3:
                g.stage = "return"
                g.target = np.array([0.0, 0.0, g.target[2]])
            elif g.stage == "return" and float(np.hypot(*self.position_m[:2])) <= 1.0 \
                    and self.ground_speed_mps <= 0.5:
                g.stage = "land"
                g.target = np.zeros(3)
                self.set_guide(g)
            return False
        return self._arrived(g)

    # ---- guidance ---------------------------------------------------------------------

    def _desired_velocity(self, dt_s: float) -> np.ndarray:
        g = self.guide
        if g is None:
            return np.zeros(3)
        if g.landing:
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

    def _descend(self, g: Guide, dt_s: float) -> np.ndarray:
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

    def _arrived(self, g: Guide) -> bool:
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


__all__ = ["Flight", "Guide", "DEFAULT_TAKEOFF_M", "default_takeoff_m", "LANDED_M", "GROUND",
           "TAKING_OFF", "AIRBORNE", "LANDING", "TOUCHDOWN"]
