"""What the daemon's API shows: GET /v1/status from the context, and missions and
goals as JSON. Pure functions of what they are given (the map converts the
vehicle's position to local metres); no I/O, no physics.
"""

from __future__ import annotations

from ecoflight_companion import maps
from ecoflight_companion.service import vehicle_position
from ecoflight_companion.service.context import Context
from ecoflight_companion.service.state import ACTIVE_STATES, GoalRecord, MissionRecord


def status_json(context: Context, *, map_info: dict, planning: dict | None,
                low_battery: dict | None) -> dict:
    """The daemon's view now (JSON-ready): link, vehicle, battery, the current mission
    and its progress, the goal being planned, the low-battery action, the map, the
    goals and the alerts."""
    view, ledger = context.vehicle, context.ledger
    record = ledger.current(("planned",) + ACTIVE_STATES)
    mission = None
    if record is not None:
        mission = mission_brief(record)
        if view.progress is not None:
            current, total = view.progress
            mission["progress"] = {"current": current, "total": total,
                                   "finished": total > 0 and current >= total}
    last = ledger.last_goal()
    return {
        "link": dict(view.link_status),
        "vehicle": _vehicle_json(context),
        "battery": _battery_json(context),
        "mission": mission,
        "vehicle_mission": view.mission,
        "planning": planning,
        "low_battery": low_battery,
        "map": map_info,
        "goals": {"count": len(ledger.goals), "last": None if last is None else goal_json(last)},
        "alerts": list(context.alerts),
    }


def _vehicle_json(context: Context) -> dict:
    view = context.vehicle
    vehicle = {"home": None if view.home is None else dict(
        zip(("lat", "lon", "alt_amsl"), view.home, strict=True)), "position": None}
    if view.position is not None:
        lat, lon, alt, rel = view.position
        x, y, _ = maps.geodetic_to_enu(context.map, lat, lon, alt)
        z = (None if view.home is None
             else round(float(vehicle_position.height_m(context.map, view.home, rel)), 2))
        vehicle["position"] = {"lat": lat, "lon": lon, "alt_amsl": alt, "alt_rel": rel,
                               "local_m": [round(x, 2), round(y, 2), z]}
    if view.flight is not None:
        vehicle.update(armed=view.flight.armed, landed=view.flight.landed,
                       ground_speed_mps=round(view.flight.ground_speed_mps, 2))
    return vehicle


def _battery_json(context: Context) -> dict:
    battery = {"remaining_pct": None, "voltage_v": None,
               "capacity_wh": context.profile.battery_capacity_wh,
               "reserve_pct": context.config.reserve_pct}
    if context.vehicle.battery is not None:
        fraction = context.vehicle.battery.remaining_fraction
        battery.update(remaining_pct=None if fraction is None else round(100 * fraction, 1),
                       voltage_v=context.vehicle.battery.voltage_v)
    return battery


def goal_json(goal: GoalRecord) -> dict:
    """A goal as the API shows it."""
    return {"id": goal.id, "status": goal.status, "mission_id": goal.mission_id,
            "error": goal.error, "request": goal.request}


def mission_brief(record: MissionRecord) -> dict:
    """A mission as GET /v1/missions lists it."""
    return {"id": record.id, "goal_id": record.goal_id, "status": record.status,
            "created_utc": record.created_utc, "error": record.error,
            "summary": record.summary}


def mission_json(record: MissionRecord) -> dict:
    """A mission as GET /v1/missions/{id} shows it: the brief, its points and its .plan."""
    return {**mission_brief(record), "goal_m": record.goal_m, "start_m": record.start_m,
            "waypoints_m": record.waypoints_m, "plan": record.plan}


__all__ = ["status_json", "goal_json", "mission_brief", "mission_json"]
