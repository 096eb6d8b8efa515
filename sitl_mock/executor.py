"""The mission executor: which item is in force, what flying it means, when it is done.

Each item becomes a target for the flight (sitl_mock.flight): a take-off
straight up, a waypoint or loiter with its acceptance radius and hold time, a
landing, a return to launch; DO_ and CONDITION_ items complete at once
(DO_CHANGE_SPEED changes the cruise). The speed the vehicle may keep through
a waypoint comes from the turn the path makes there: straight through, no
slow-down; a turn, the corner speed; the last item, a vertical leg or a hold,
a stop. Item positions are converted from the global frame with pymap3d,
over flat ground at home's altitude.
"""

import math
from collections.abc import Sequence

import numpy as np
import pymap3d

from sitl_mock.events import Events
from sitl_mock.flavours import NAV_COMMANDS
from sitl_mock.flight import Flight, Guide, default_takeoff_m
from sitl_mock.plans import Item
from sitl_mock.rules import FlightRules

_NAV_TO_POINT = {16, 17, 18, 19, 31, 82}  # waypoint, loiters, spline
_PASS_THROUGH = {16, 82}  # flown through (no stop) when the next item is one of these too
_TAKEOFF, _LAND, _RTL, _CHANGE_SPEED = 22, 21, 20, 178
_HOLD_FOREVER = 17  # NAV_LOITER_UNLIM


class MissionExecutor:
    """The stored plan being flown and the item in force.

    Parameters
    ----------
    home : (lat_deg, lon_deg, alt_amsl_m)
        Where ENU is measured from; the ground is flat at its altitude.
    rules : FlightRules
        Acceptance radii, corner speeds, the return altitude, the take-off altitude.
    flight : Flight
        What the items are flown with.

    Example
    -------
    >>> from sitl_mock.params import ParamStore
    >>> from sitl_mock.power import IRIS_QUAD
    >>> from sitl_mock.rules import rules_for
    >>> rules = rules_for("px4", ParamStore("px4"), IRIS_QUAD)
    >>> executor = MissionExecutor((47.0, 8.0, 400.0), rules, Flight(rules))
    >>> speed = Item(0, 2, 178, 0, 1, 1.0, 6.5, -1.0, 0.0, 0, 0, 0.0)
    >>> takeoff = Item(1, 6, 22, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 15.0)
    >>> executor.items = [speed, takeoff]
    >>> events = executor.begin(0)
    >>> events.reached, events.current, executor.flight.guide.kind
    ([0], 1, 'takeoff')
    """

    def __init__(self, home: tuple[float, float, float], rules: FlightRules,
                 flight: Flight) -> None:
        self.home = home
        self.rules = rules
        self.flight = flight
        self.items: list[Item] = []
        self.index: int | None = None  # mission item in force
        self.complete = False  # the mission ran to its end
        self._hold_s = 0.0

    def load(self, items: Sequence[Item], start_seq: int) -> Events:
        """`items` held from `start_seq`, not flying yet (ArduCopter's AUTO on the ground
        before MISSION_START)."""
        self.items = list(items)
        self.complete = False
        self.flight.guide = None
        self.index = start_seq
        return Events(current=start_seq, started=[start_seq])

    def start(self, items: Sequence[Item], start_seq: int) -> Events:
        """Fly `items` from `start_seq` on, at the default speed."""
        self.items = list(items)
        self.complete = False
        self.flight.requested_speed_mps = None  # a mission (re)start flies the default speed
        return self.begin(start_seq)

    def reset(self, seq: int, in_mission: bool) -> Events:
        """ArduCopter's AP_Mission::reset on disarm: the mission starts over at `seq`."""
        self.index = seq
        self.complete = False
        started = [seq] if in_mission and seq < len(self.items) else []
        return Events(current=seq, started=started)

    def arrived(self, dt_s: float, events: Events) -> None:
        """The item in force reached its target: once its hold time is over, the next."""
        self._hold_s -= dt_s
        if self._hold_s <= 0.0:
            events.reached.append(self.index)
            events.merge(self.begin(self.index + 1))

    def landed(self, events: Events) -> None:
        """The land detector decided: a LAND or RTL item in force is complete."""
        if self.index is not None and not self.complete and self.index < len(self.items) \
                and self.items[self.index].command in (_LAND, _RTL):
            events.reached.append(self.index)
            events.landing_item = self.index
            self._finish(events)

    def begin(self, seq: int) -> Events:
        """Start item `seq`; items with no motion of their own complete at once."""
        events = Events()
        self.complete = False
        while seq < len(self.items):
            item = self.items[seq]
            self.index = seq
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
        if self.flight.flying:
            self.flight.set_guide(self.flight.hold_guide())

    def _start_item(self, item: Item, seq: int) -> bool:
        """Set up one item; False if it completes immediately (DO_ and CONDITION_ items)."""
        self._hold_s = 0.0
        flight = self.flight
        here = flight.position_m.copy()
        if item.command == _CHANGE_SPEED:
            flight.change_speed(float(item.param2))
            return False
        if item.command == _TAKEOFF:
            flight.set_guide(Guide("takeoff", np.array([here[0], here[1], self._alt_rel_m(item)]),
                                   leg_start=here))
            return True
        if item.command == _LAND:
            point = self._point_m(item)
            far = float(np.hypot(*(point[:2] - here[:2]))) > 1.0
            flight.set_guide(Guide("land", np.array([point[0], point[1], 0.0]),
                                   stage="approach" if far else "descend"))
            return True
        if item.command == _RTL:
            flight.set_guide(flight.rtl_guide())
            return True
        if item.command in _NAV_TO_POINT:
            target = self._point_m(item)
            accept = self.rules.acceptance_m(float(item.param2) if item.command == 16 else 0.0)
            if item.command in (16, 19, 82):
                self._hold_s = max(0.0, float(item.param1))
            if item.command == _HOLD_FOREVER:
                self._hold_s = math.inf
            guide = Guide("goto", target, accept_m=accept, leg_start=here)
            guide.exit_mps = self._exit_speed(seq, target, here, accept)
            flight.set_guide(guide)
            return True
        return False

    def _exit_speed(self, seq: int, target: np.ndarray, start: np.ndarray,
                    accept_m: float) -> float:
        """How fast the vehicle may pass waypoint `seq` (0: it stops there)."""
        item = self.items[seq]
        if item.command not in _PASS_THROUGH or self._hold_s > 0:
            return 0.0
        following = next((i for i in self.items[seq + 1:] if i.command in NAV_COMMANDS), None)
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

    def _alt_rel_m(self, item: Item) -> float:
        if item.frame in (0, 5):  # GLOBAL(_INT): AMSL
            return float(item.z) - self.home[2]
        if item.command == _TAKEOFF and item.z <= 0:
            return default_takeoff_m(self.rules.params)
        return float(item.z)  # relative or terrain (flat ground): above home

    def _point_m(self, item: Item) -> np.ndarray:
        if item.x == 0 and item.y == 0:  # "use the current position"
            east, north = self.flight.position_m[:2]
        else:
            east, north, _ = pymap3d.geodetic2enu(
                item.x / 1e7, item.y / 1e7, self.home[2], *self.home)
        alt = self.flight.position_m[2] if item.command == _LAND else self._alt_rel_m(item)
        return np.array([float(east), float(north), alt])


__all__ = ["MissionExecutor"]
