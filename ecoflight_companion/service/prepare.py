"""From the vehicle's state and a goal to a mission, planned and costed as flown: pure.

`prepare` (picklable: the daemon runs it in a process pool) takes the start
from the vehicle unless one is given (`vehicle_position.start_from_vehicle`:
one outside the map is refused; a vehicle on the ground starts from the
lowest free layer above home, where its take-off item takes it), plans with
EcoFlight at the energy-best cruise speed (or the one asked, within the
vehicle's limits), refuses a plan with a leg or corner cut it could not keep
clear of the buildings, and builds the mission for the vehicle's flavour
(`mission_for_plan`, shared with ecoflight-plan --out). Energy and duration
are those of the mission as flown (`mission_flight_of`), take-off and
landing included.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ecoflight_companion import maps
from ecoflight_companion.energy import DroneProfile, EnergyModel, RotorcraftModel, energy_model
from ecoflight_companion.energy.flight_model import (
    DEFAULT_ACCEPTANCE_M,
    FlightEstimate,
    mission_flight,
)
from ecoflight_companion.energy.vehicle_limits import (
    VehicleLimits,
    limited_profile,
    profile_limits,
    vehicle_limits,
)
from ecoflight_companion.errors import NoPathError
from ecoflight_companion.planning import PlanResult, plan, replan
from ecoflight_companion.service.upload_request import UploadRequest
from ecoflight_companion.service.vehicle_position import start_from_vehicle
from ecoflight_companion.vehicle import link
from ecoflight_companion.vehicle.mission import Mission, build_mission


@dataclass(frozen=True, eq=False)
class Prepared:
    """A planned mission, ready to deliver: what `prepare` computes from the vehicle's state.

    energy_j and duration_s are those of the flown mission (`mission_flight_of`:
    take-off, path, landing or return), at the plan's cruise speed. limits
    are the vehicle's (its parameters, else the profile's) that the plan kept
    within; warnings say where a request was bent to fit them.
    """

    start_m: tuple[float, float, float]
    on_ground: bool
    plan: PlanResult
    mission: Mission
    energy_j: float
    duration_s: float
    limits: VehicleLimits
    warnings: tuple[str, ...] = ()


def prepare(obstacle_map: maps.ObstacleMap, profile: DroneProfile,
            state: link.VehicleState, request: UploadRequest) -> Prepared:
    """Plan from the vehicle's state to the goal and build its mission (no I/O).

    A pure function of picklable values, so the daemon can run it in a
    process pool while its event loop keeps the link alive.

    Parameters
    ----------
    obstacle_map : maps.ObstacleMap
        With an origin (the mission is in latitude and longitude).
    profile : DroneProfile
    state : link.VehicleState
        Flavour, home and position as the vehicle reported them.
    request : UploadRequest
        goal_m, start_m (None: from the vehicle), speed, wind, end.

    Returns
    -------
    Prepared

    Raises
    ------
    PlanInputError
        The start (the vehicle, or request.start_m) or the goal cannot be flown.
    NoPathError
        No path joins them, or the plan has a corner cut or segment it could not
        keep clear (`PlanResult.unresolved`): it is never flown.
    MissionError
        The path cannot become a mission (e.g. home on a rooftop).

    Example
    -------
    (`state` is what the link read from the vehicle, so not run as a doctest)

    >>> prepared = prepare(city, default_profile(), state,
    ...                    UploadRequest("city.npz", (90, 80, 20)))  # doctest: +SKIP
    >>> prepared.mission.flavour == state.flavour  # doctest: +SKIP
    True
    """
    limits = vehicle_limits(state.flavour, state.params, profile)
    model = energy_model("rotorcraft", limited_profile(profile, limits))
    warnings = []
    speed = request.speed
    if speed != "auto" and float(speed) > limits.max_speed_mps:
        warnings.append(f"asked for {float(speed):g} m/s, but the vehicle flies at most "
                        f"{limits.max_speed_mps:.1f} m/s ({limits.speed_limited_by}): "
                        "planned at that speed")
        speed = limits.max_speed_mps
    if request.start_m is None:
        occ = replan.kept_occupancy(obstacle_map, request.clearance_m, request.margin_m)
        start_m, on_ground = start_from_vehicle(obstacle_map, occ, state)
    else:
        start_m, on_ground = request.start_m, state.on_ground
    # Corners are cut by the vehicle's own acceptance radius (ArduCopter WPNAV_RADIUS).
    planned = plan(obstacle_map, start_m, request.goal_m, model, speed=speed,
                   wind=request.wind, clearance_m=request.clearance_m,
                   margin_m=request.margin_m,
                   acceptance_radius_m=max(limits.acceptance_radius_m or 0.0,
                                           DEFAULT_ACCEPTANCE_M))
    _refuse_unresolved(planned)
    mission = mission_for_plan(obstacle_map, model, planned, state.home, on_ground=on_ground,
                               end=request.end, flavour=state.flavour, wind=request.wind,
                               limits=limits)
    crossed = maps.guessed_under(obstacle_map, planned.waypoints_m)
    if crossed.buildings:
        # An OSM import guessed these heights: the clearance over them is a guess too.
        warnings.append(f"the route passes over {crossed.buildings} buildings of guessed "
                        f"height, lowest clearance {crossed.lowest_clearance_m:.1f} m")
    return Prepared(start_m, on_ground, planned, mission, mission.summary.energy_j,
                    mission.summary.duration_s, limits, tuple(warnings))


#: The waypoint rules whose breach would fly closer to a building than asked: a segment,
#: or a corner's cut (the autopilot turns within its acceptance radius of the corner).
UNSAFE_UNRESOLVED = ("segments", "chords")


def _refuse_unresolved(planned: PlanResult) -> None:
    """NoPathError if the plan has a segment or corner cut it could not keep clear."""
    broken = {rule: planned.unresolved.get(rule, 0) for rule in UNSAFE_UNRESOLVED}
    if any(broken.values()):
        raise NoPathError(
            f"the least-energy path has {broken['chords']} corner(s) whose cut (within the "
            f"autopilot's {planned.acceptance_radius_m:g} m acceptance radius) and "
            f"{broken['segments']} segment(s) that could not be kept "
            f"{planned.margin_m:g} m beside and {planned.clearance_m:g} m over the "
            "buildings; nothing is flown: give a smaller --margin or --clearance, or "
            "another goal.")


def mission_for_plan(obstacle_map: maps.ObstacleMap, model: EnergyModel, planned: PlanResult,
                     home: tuple[float, float, float], *, on_ground: bool, end: str,
                     flavour: str, wind: tuple[float, float] = (0.0, 0.0),
                     limits: VehicleLimits | None = None) -> Mission:
    """The mission that flies `planned` from `home`, its summary costed as flown.

    The summary's energy and duration are those of the flight the autopilot
    will make of it (`mission_flight_of`: take-off, legs with their speed
    changes and corners, landing or return), within `limits` (the vehicle's;
    default: the profile's), not of the path at constant speed.

    Raises
    ------
    MissionError
        The path cannot become a mission (e.g. home on a rooftop).
    """
    limits = profile_limits(model.profile) if limits is None else limits
    # A mission's figures are joules and seconds whatever the planner was costed with
    # (the paper model's "energy" is not one): the rotorcraft model costs the flight.
    rotorcraft = model if isinstance(model, RotorcraftModel) else RotorcraftModel(model.profile)
    flight = mission_flight_of(obstacle_map, rotorcraft, planned.waypoints_m,
                               planned.cruise_speed_mps, home, limits, on_ground=on_ground,
                               end=end, wind=wind)
    return build_mission(
        planned.waypoints_m, obstacle_map, home, planned.cruise_speed_mps,
        on_ground=on_ground, end=end, flavour=flavour,
        acceptance_radius_m=limits.acceptance_radius_m or DEFAULT_ACCEPTANCE_M,
        energy_j=flight.energy_j, duration_s=flight.duration_s,
    )


def mission_flight_of(obstacle_map: maps.ObstacleMap, model: EnergyModel,
                      waypoints_m: np.ndarray, cruise_speed_mps: float,
                      home: tuple[float, float, float], limits: VehicleLimits, *,
                      on_ground: bool, end: str,
                      wind: tuple[float, float] = (0.0, 0.0)) -> FlightEstimate:
    """How the vehicle will fly the mission of `waypoints_m` (`flight_model`): with its
    take-off from the ground, and its landing at the goal or (for "rtl") its return.

    RTL is taken as a straight line home at the last waypoint's height, then
    the landing (the autopilot's own return altitude and route are not known
    here).
    """
    points = np.asarray(waypoints_m, dtype=np.float64)
    first, last = points[0], points[-1]
    if end == "rtl":
        home_x, home_y, _ = maps.geodetic_to_enu(obstacle_map, *home)
        points = np.concatenate([points, [[home_x, home_y, last[2]]]])
    land_xy = points[-1][:2]
    return mission_flight(
        points, cruise_speed_mps, limits, model, wind,
        takeoff_from_z_m=float(maps.ground_at(obstacle_map, first[0], first[1]))
        if on_ground else None,
        land_to_z_m=float(maps.ground_at(obstacle_map, *land_xy)) if end != "loiter" else None)


__all__ = ["Prepared", "prepare", "mission_for_plan", "mission_flight_of",
           "UNSAFE_UNRESOLVED"]
