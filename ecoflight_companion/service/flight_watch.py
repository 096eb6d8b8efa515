"""The daemon's flight watch: follow a started mission to its end, and on the way
compare the energy of the rest of it (as the vehicle will fly it:
`flight_model`) with the battery left above the reserve. When it falls short
it does what --on-low-battery says:

return (default)
    plan the least-energy path from where the vehicle is to over home (the
    only landing spot the map vouches for) with the same planner, the same
    battery check and the same verified upload as a goal, start it from its
    first leg and follow it to touchdown (status: "low_battery" "returning",
    with the return's planned energy). Only when no return fits the battery,
    or planning or uploading it fails, does it command the autopilot's RTL,
    saying why in status and log; any error on that path ends in RTL too.
rtl
    command the autopilot's RTL at once (its own straight line at its own
    return altitude, which the map does not check).
warn
    only say so in status and log.

This module is an edge: it does I/O and calls energy for the numbers.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable, Coroutine, Sequence

import numpy as np

from ecoflight_companion import maps
from ecoflight_companion.energy import battery_check
from ecoflight_companion.energy.flight_model import mission_flight
from ecoflight_companion.energy.vehicle_limits import VehicleLimits, profile_limits
from ecoflight_companion.errors import EcoFlightError, InsufficientBattery, LinkError, MissionError
from ecoflight_companion.service import vehicle_position
from ecoflight_companion.service.api import GoalRequest
from ecoflight_companion.service.context import Context
from ecoflight_companion.service.state import MissionRecord
from ecoflight_companion.vehicle import link
from ecoflight_companion.vehicle.mission import mav
from ecoflight_companion.vehicle.mission_item import RELATIVE_FRAMES, items_from_json

_PATH_COMMANDS = (mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_NAV_LAND)
_log = logging.getLogger("ecoflight.daemon")


def remaining_path_m(obstacle_map: maps.ObstacleMap, record: MissionRecord, current: int,
                     position_m: Sequence[float], ground_m: float | None = None) -> np.ndarray:
    """The polyline still to fly: from `position_m` (ENU) through the positional
    items from `current` on (waypoints, loiters, land), in the map's ENU metres
    (heights relative to home, as the items carry them: `vehicle_position.height_m`;
    `ground_m` is `vehicle_position.home_ground_m` of the record's home, computed here
    when not given)."""
    home = tuple(record.home)
    if ground_m is None:
        ground_m = vehicle_position.home_ground_m(obstacle_map, home)
    points = [list(position_m)]
    for item in items_from_json(record.items[current:]):
        if item.command in _PATH_COMMANDS and item.frame in RELATIVE_FRAMES and (
                item.x or item.y):
            x, y, _ = maps.geodetic_to_enu(obstacle_map, item.x / 1e7, item.y / 1e7, home[2])
            points.append((x, y, ground_m + item.z))
    return np.asarray(points, dtype=np.float64)


class FlightWatch:
    """Follows the started mission on every poll, and acts on a battery shortfall.

    Parameters
    ----------
    context : Context
    submit_goal : async callable(GoalRequest) -> dict
        The goal workflow's `submit`: the low-battery return is a goal.

    Example
    -------
    (inside a coroutine, with a vehicle flying a mission: not run as a doctest)

    >>> watch = FlightWatch(context, goals.submit)   # doctest: +SKIP
    >>> await watch.follow(vehicle)                  # doctest: +SKIP
    >>> watch.low_battery                            # doctest: +SKIP
    {'state': 'returning', 'reason': 'mission m000003: the rest of the flight ...', ...}
    """

    def __init__(self, context: Context,
                 submit_goal: Callable[[GoalRequest], Awaitable[dict]]) -> None:
        self.context = context
        self.submit_goal = submit_goal
        #: What the low-battery policy did last: state (planning the return, returning,
        #: returned, rtl, rtl failed, warned), the sentence why, the return's mission and
        #: its planned energy.
        self.low_battery: dict | None = None
        self._battery_handled: set[str] = set()
        self._actions: set[asyncio.Task] = set()  # low-battery actions under way
        # Started missions the vehicle has flown in the air: the furthest item it reported.
        self._airborne: dict[str, int] = {}

    async def stop(self) -> None:
        """Cancel any low-battery action under way."""
        actions = list(self._actions)
        for task in actions:
            task.cancel()
        await asyncio.gather(*actions, return_exceptions=True)

    async def follow(self, vehicle: link.Link) -> None:
        """Note the end of a started mission; check its battery margin on the way.

        The end is what the vehicle says (as `FlightControl.follow_mission` reads
        it): past the last item (PX4), or on it and landed and disarmed after
        having flown (ArduPilot stays on its last item). Landed and disarmed
        before that, the mission is "stopped" (a failsafe, an RTL, a pilot).
        """
        ledger, view = self.context.ledger, self.context.vehicle
        record = ledger.current(("started",))
        if record is None or view.progress is None:
            return
        current, total = view.progress
        record.progress = [current, total]
        if record.id in ledger.starting:
            if not (0 <= current < total):
                return  # the vehicle still reports the previous mission's end
            ledger.starting.discard(record.id)
        flight = view.flight
        if flight is not None and not flight.on_ground:
            self._airborne[record.id] = max(current, self._airborne.get(record.id, 0))
        # ArduPilot's current item does not stay put once it has disarmed on the ground:
        # the furthest item it reported in the air is what it flew to.
        furthest = self._airborne.get(record.id, current)
        down = (flight is not None and flight.on_ground and not flight.armed
                and (record.id in self._airborne or record.id in ledger.resumed))
        if total > 0 and (current >= total or (down and furthest >= total - 1)):
            ledger.set_mission(record, "completed")
            if self.low_battery and self.low_battery.get("mission_id") == record.id:
                self.low_battery["state"] = "returned"
                self.context.alerts.add(f"mission {record.id}: the low-battery return ended "
                                        "on the ground.")
            return
        if down:
            ledger.set_mission(record, "stopped", f"the vehicle landed and disarmed at item "
                               f"{furthest} of {total}, before the end of the mission.")
            return
        if record.id in self._battery_handled or self.context.goal_lock.locked():
            return
        shortfall = self.shortfall(record, current)
        if shortfall is not None:
            self._battery_handled.add(record.id)
            self._run(self._low_battery(record, shortfall), f"low battery {record.id}")

    def _run(self, action: Coroutine, name: str) -> asyncio.Task:
        """Run `action` as a task this watch holds (so it is neither collected nor lost,
        and `stop` cancels it) and whose failure is logged, never dropped."""
        task = asyncio.create_task(action, name=name)
        self._actions.add(task)

        def done(finished: asyncio.Task) -> None:
            self._actions.discard(finished)
            if not finished.cancelled() and finished.exception() is not None:
                self.context.alerts.add(f"the {name} task failed ({finished.exception()!r}); "
                                        "the log has the traceback.", level=logging.ERROR,
                                        exc_info=finished.exception())

        task.add_done_callback(done)
        return task

    def shortfall(self, record: MissionRecord, current: int) -> str | None:
        """The InsufficientBattery sentence for the rest of `record` from item `current`
        and where the vehicle is, or None if it fits (or the battery or position is
        unknown)."""
        context, view = self.context, self.context.vehicle
        charge = None if view.battery is None else view.battery.remaining_fraction
        if charge is None or view.position is None:
            return None
        x, y, _ = maps.geodetic_to_enu(context.map, *view.position[:3])
        ground_m = vehicle_position.home_ground_m(context.map, tuple(record.home))
        position_m = (x, y, ground_m + view.position[3])
        path_m = remaining_path_m(context.map, record, current, position_m, ground_m)
        if len(path_m) < 2:
            return None
        speed = record.summary.get("cruise_speed_mps") or context.profile.max_speed_mps
        known = record.summary.get("vehicle_limits")
        limits = profile_limits(context.profile) if not known else VehicleLimits(**known)
        lands = int(record.items[-1]["command"]) == mav.MAV_CMD_NAV_LAND
        # As the vehicle will fly it (flight_model): the legs, then the landing if any.
        energy_j = mission_flight(path_m[:-1] if lands else path_m, speed, limits,
                                  context.model, context.config.wind_mps,
                                  land_to_z_m=float(path_m[-1][2]) if lands else None).energy_j
        try:
            battery_check(energy_j, context.profile, charge_fraction=min(max(charge, 0.0), 1.0),
                          reserve_pct=context.config.reserve_pct)
        except InsufficientBattery as error:
            return str(error)
        return None

    async def _low_battery(self, record: MissionRecord, shortfall: str) -> None:
        """The rest of `record` no longer fits the battery: do what --on-low-battery says.

        With "return", any failure of the planned return (no plan fits, the
        upload fails, a bug) ends in the autopilot's RTL, with the sentence why.
        """
        alerts = self.context.alerts
        why = (f"mission {record.id}: the rest of the flight no longer fits the battery "
               f"({shortfall.rstrip('.')})")
        action = self.context.config.on_low_battery
        if action == "warn":
            self.low_battery = {"state": "warned", "reason": f"{why}; --on-low-battery warn: "
                                "the vehicle flies on."}
            alerts.add(self.low_battery["reason"])
            return
        if action == "rtl":
            await self._rtl(f"{why}; --on-low-battery rtl")
            return
        self.low_battery = {"state": "planning the return", "reason": why}
        alerts.add(f"{why}; planning the least-energy return home.")
        try:
            result = await self._return_home(record)
        except EcoFlightError as error:
            await self._rtl(f"no planned return home: {str(error).rstrip('.')}")
        except Exception as error:  # a bug must still end in the safe action
            _log.exception("the planned return failed")
            await self._rtl(f"the planned return failed ({error!r}; the log has the traceback)")
        else:
            energy_j = result["summary"]["energy_j"]
            self.low_battery = {"state": "returning", "reason": why,
                                "mission_id": result["mission_id"],
                                "energy_j": energy_j, "energy_wh": round(energy_j / 3600.0, 3),
                                "charge_pct": result["summary"].get("charge_pct")}
            alerts.add(f"returning home on mission {result['mission_id']}: "
                       f"{energy_j / 3600.0:.2f} Wh planned, "
                       f"{result['summary']['distance_m']:.0f} m.")

    async def _return_home(self, record: MissionRecord) -> dict:
        """Plan, check, upload, verify and start the least-energy way home from where the
        vehicle is, as a goal: with the clearance and margin `record` was planned with."""
        summary = record.summary
        result = await self.submit_goal(GoalRequest(
            goal_m=None, goal_geodetic=None, end="land",
            clearance_m=summary.get("clearance_m"), margin_m=summary.get("margin_m")))
        # The way home is not cut short in its turn: there is nothing better to do.
        self._battery_handled.add(result["mission_id"])
        if not result["started"]:
            raise MissionError(f"the return {result['mission_id']} was uploaded but not "
                               "started: the vehicle was on the ground.")
        return result

    async def _rtl(self, why: str) -> None:
        """The safe action: the autopilot's own return to launch; `why` says why (a
        sentence without its full stop)."""
        vehicle = self.context.vehicle.link
        try:
            if vehicle is None:
                raise LinkError("the link is down")
            await vehicle.flight.return_to_launch()
        except LinkError as error:
            self.low_battery = {"state": "rtl failed", "reason": f"{why}; and the RTL command "
                                f"failed: {str(error).rstrip('.')}."}
        else:
            self.low_battery = {"state": "rtl", "reason": f"{why}; RTL commanded."}
        self.context.alerts.add(self.low_battery["reason"])


__all__ = ["FlightWatch", "remaining_path_m"]
