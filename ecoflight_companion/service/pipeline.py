"""The one flow both programs run: map + goal + vehicle -> a verified mission on the vehicle.

In steps, each reported to a `progress` callback (no printing here):

1. `upload` loads the map and the drone profile and lets the planner check
   the goal and speed, before any link: a bad goal costs no connection and
   sends nothing; then it connects and reads the vehicle (`link.Link.state`:
   flavour, home, position, battery);
2. `prepare` (pure, picklable: the daemon runs it in a process pool) takes
   the start from the vehicle unless one is given, refusing one outside the
   map (a vehicle on the ground starts from the lowest free layer above it,
   where its take-off item takes it), plans with EcoFlight at the
   energy-best cruise speed (or the one asked) and builds the mission for
   the vehicle's flavour; energy and duration are those of the mission as
   flown, take-off and landing included;
3. `deliver` writes the .plan and .waypoints before anything can go wrong on
   the link (nothing planned is ever lost), checks the battery against the
   vehicle's reported charge (InsufficientBattery unless `force`), downloads
   the vehicle's mission and writes it as a backup, uploads with progress,
   reads back and compares (`link.compare_missions`); on a failure it puts
   the backup back, retrying while the link is silent, and raises
   LinkError / VerificationError saying whether that worked and where the
   files are;
4. with `start_mission`, `upload` then arms, starts and follows the mission
   to its end, and measures the energy the battery says it used.

`dry_run` stops before the upload (the backup is still taken: it reads,
never writes, the vehicle). Only the named errors of
`ecoflight_companion.errors` come out.

Example
-------
(needs an autopilot, so not run as a doctest)

>>> result = run(UploadRequest(map_path="missions/city.npz", goal_m=(574.5, 574.5, 30.0)))  # doctest: +SKIP
>>> result.verified, result.plan_path  # doctest: +SKIP
"""

from __future__ import annotations

import asyncio
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ecoflight_companion.vehicle import link as mavlink
from ecoflight_companion import maps
from ecoflight_companion.energy import (
    BatteryReport,
    DroneProfile,
    EnergyModel,
    RotorcraftModel,
    battery_check,
    default_profile,
    energy_model,
    load_profile,
)
from ecoflight_companion.errors import (
    InsufficientBattery,
    Interrupted,
    MapError,
    LinkError,
    NoPathError,
    PlanInputError,
    VerificationError,
)
from ecoflight_companion.vehicle.mission import (
    Mission,
    MissionItem,
    build_mission,
    resequence,
    summarize,
)
from ecoflight_companion.vehicle.mission_files import write_plan, write_waypoints
from ecoflight_companion.planning import PlanResult, check_speed, make_problem, plan
from ecoflight_companion.vehicle.upload_intent import (
    Intent,
    clear_intent,
    intent_path,
    pending_intents,
    read_intent,
    write_intent,
)
from ecoflight_companion.energy.flight_model import DEFAULT_ACCEPTANCE_M, FlightEstimate, mission_flight
from ecoflight_companion.energy.vehicle_limits import (
    VehicleLimits,
    limited_profile,
    profile_limits,
    vehicle_limits,
)

_EDGE_M = 1e-6  # positions this close outside the map's edge count as on it
DEFAULT_OUT_DIR = Path("missions")


@dataclass(frozen=True)
class UploadRequest:
    """What to fly and where to send it; the options of `ecoflight-upload`.

    goal_m and start_m are ENU metres in the map's frame; start_m None means
    "where the vehicle is". speed is "auto" (energy-best) or m/s. out is a
    directory, or a file name whose stem names the written files. clearance_m
    (over roofs) and margin_m (beside walls) are what the plan keeps from the
    buildings, and what the start over home is chosen by.
    track_sample_s is the period of the flown track recorded with start_mission.
    """

    map_path: str | Path
    goal_m: tuple[float, float, float]
    url: str = mavlink.DEFAULT_URL
    start_m: tuple[float, float, float] | None = None
    profile_path: str | Path | None = None
    speed: str | float = "auto"
    wind: tuple[float, float] = (0.0, 0.0)
    end: str = "land"
    reserve_pct: float = 20.0
    out: str | Path = DEFAULT_OUT_DIR
    dry_run: bool = False
    start_mission: bool = False
    force: bool = False
    timeout_s: float = 10.0
    #: How long to keep trying to put the backup back while the link is silent.
    restore_timeout_s: float = 30.0
    clearance_m: float = 2.0
    margin_m: float = 1.0
    track_sample_s: float = 0.25


@dataclass(frozen=True)
class Step:
    """One progress report: a step's name, a line for people, and 0..1 where it has one."""

    name: str
    detail: str
    fraction: float | None = None


Progress = Callable[[Step], None]


@dataclass
class UploadResult:
    """Everything the flow found and did (files, figures, timings in seconds)."""

    url: str
    flavour: str
    start_m: tuple[float, float, float]
    goal_m: tuple[float, float, float]
    plan: PlanResult
    mission: Mission
    energy_j: float  # the flown mission: take-off, the path, landing (or return)
    duration_s: float
    capacity_wh: float
    charge_fraction: float | None
    plan_path: Path
    waypoints_path: Path
    battery: BatteryReport | None = None
    backup_path: Path | None = None
    uploaded: bool = False
    verified: bool = False
    warnings: list[str] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)
    flight: mavlink.FlightReport | None = None
    flight_energy_j: float | None = None
    limits: VehicleLimits | None = None

    def summary(self) -> dict:
        """The result as one JSON-ready dict (SI units, plus Wh and % for people)."""
        p = self.plan
        return {
            "verified": self.verified,
            "uploaded": self.uploaded,
            "url": self.url,
            "flavour": self.flavour,
            "start_m": [round(v, 2) for v in self.start_m],
            "goal_m": [round(v, 2) for v in self.goal_m],
            "energy_j": round(self.energy_j, 1),
            "energy_wh": round(self.energy_j / 3600.0, 3),
            "path_energy_j": round(float(p.energy_j), 1),
            "battery_pct": None if self.battery is None
            else round(100.0 * self.battery.energy_wh / self.capacity_wh, 1),
            "battery_share_of_usable": None if self.battery is None
            else round(self.battery.share_of_usable, 3),
            "charge_pct": None if self.charge_fraction is None
            else round(100.0 * self.charge_fraction, 1),
            "distance_m": round(float(p.length_m), 1),
            "duration_s": round(self.duration_s, 1),
            "cruise_speed_mps": round(float(p.cruise_speed_mps), 2),
            "clearance_m": float(p.clearance_m),
            "margin_m": float(p.margin_m),
            "vehicle_limits": None if self.limits is None else {
                key: value if not isinstance(value, float) else round(value, 2)
                for key, value in self.limits.as_dict().items()},
            "waypoints": int(len(p.waypoints_m)),
            "mission_items": len(self.mission.items),
            **{f"{name}_ms": round(1000.0 * self.timings_s.get(name, 0.0), 1)
               for name in ("load", "connect", "planning", "upload")},
            "plan_file": str(self.plan_path),
            "waypoints_file": str(self.waypoints_path),
            "backup_file": None if self.backup_path is None else str(self.backup_path),
            "warnings": list(self.warnings),
            "flight": None if self.flight is None else {
                "items_reached": list(self.flight.items_reached),
                "duration_s": round(self.flight.duration_s, 1),
                "energy_j": None if self.flight_energy_j is None
                else round(self.flight_energy_j, 1),
                "cruise_speed_mps": round(cruise_speed_mps(self.flight), 2),
                "wall_s": None if self.flight.wall_s is None else round(self.flight.wall_s, 1),
                "last_position": None if not self.flight.track else {
                    "lat": self.flight.track[-1].lat_deg, "lon": self.flight.track[-1].lon_deg,
                    "alt_rel": round(self.flight.track[-1].alt_rel_m, 2)},
            },
        }


def _noop(step: Step) -> None:
    pass


def output_paths(request: UploadRequest) -> tuple[Path, Path, Path]:
    """The .plan, .waypoints and backup .plan to write for one run.

    `request.out` is a directory, or a file name ending in .plan or .waypoints
    whose name before that extension (dots and all: ``route_v1.2.plan``) names
    the three files (`missionfiles.mission_file_names`). In a directory the
    name is fresh, from the map, the goal (every digit) and the time: none of
    the three files exists, and the .plan is created empty at once so that no
    other run takes the name (`missionfiles.reserve_mission_path`). Whether an
    explicit file may be replaced is the caller's to decide (ecoflight-upload
    refuses an existing one without --overwrite before it connects).
    """
    from ecoflight_companion.vehicle import mission_files as missionfiles

    out = Path(request.out)
    if out.suffix in (".plan", ".waypoints"):
        return missionfiles.mission_file_names(out)
    plan_path = missionfiles.reserve_mission_path(
        out, request.map_path, request.goal_m, datetime.now(timezone.utc),
        companions=(".waypoints", ".backup.plan"))
    return missionfiles.mission_file_names(plan_path)


def height_m(obstacle_map: maps.ObstacleMap, home: tuple[float, float, float],
             alt_rel_m: float | np.ndarray) -> float | np.ndarray:
    """The map's z (metres above its datum) of a height `alt_rel_m` above `home`.

    Vehicles hold altitude relative to where they took off (the barometer),
    and missions carry it so: z = the ground at home + alt_rel. Never GPS
    altitude minus the map origin's altitude, which may be in another datum
    (OSM imports default it to 0 m). A home off the map takes the ground at
    the nearest edge.
    """
    home_x, home_y, _ = maps.geodetic_to_enu(obstacle_map, *home)
    width_m, depth_m, _ = obstacle_map.extent_m
    ground_m = maps.ground_at(obstacle_map, min(max(home_x, 0.0), width_m - _EDGE_M),
                              min(max(home_y, 0.0), depth_m - _EDGE_M))
    return ground_m + alt_rel_m


def start_from_vehicle(
    obstacle_map: maps.ObstacleMap, occ: maps.Occupancy, state: mavlink.VehicleState,
) -> tuple[tuple[float, float, float], bool]:
    """Where to plan from for the vehicle in `state`, and whether it is on the ground
    (then: the lowest free layer above it, where it takes off to).

    The height is the one the vehicle flies by: the ground at home (in the
    map's datum) plus the vehicle's height above home, not GPS altitude minus
    the map origin's altitude, which may be in another datum (or 0).

    Raises PlanInputError if the vehicle is outside the map.
    """
    x, y, _ = maps.geodetic_to_enu(obstacle_map, *state.position)
    # pymap3d gives -1e-10 m for a vehicle standing exactly on the map's corner.
    x, y = (0.0 if -_EDGE_M < v < 0.0 else v for v in (x, y))
    width_m, depth_m, _ = obstacle_map.extent_m
    if not (0.0 <= x < width_m and 0.0 <= y < depth_m):
        raise PlanInputError(
            f"the vehicle is at x={x:.1f}, y={y:.1f} m, outside the map, which spans "
            f"x 0..{width_m:g} and y 0..{depth_m:g} m; give --start or move the vehicle."
        )
    z = height_m(obstacle_map, state.home, state.relative_alt_m)
    on_ground = state.on_ground
    if on_ground:
        # Take-off brings the vehicle straight up above home (the mission's NAV_TAKEOFF),
        # to the lowest layer it may fly in. Home, not the position: the two are separate
        # GPS readings (PX4 SIH's differ by decimetres), and the path must start over home.
        home_x, home_y, _ = maps.geodetic_to_enu(obstacle_map, *state.home)
        if 0.0 <= home_x < width_m and 0.0 <= home_y < depth_m:
            x, y = home_x, home_y
        z = _lowest_free_z(obstacle_map, occ, x, y)
    return (float(x), float(y), float(z)), on_ground


def _lowest_free_z(obstacle_map: maps.ObstacleMap, occ: maps.Occupancy, x: float,
                   y: float) -> float:
    """The centre height of the lowest voxel a drone may occupy over (x, y)."""
    ix, iy, _ = maps.enu_to_cell(obstacle_map, x, y, 0.0)
    return float(maps.cell_to_enu(obstacle_map, ix, iy, int(occ.min_free_iz[iy, ix]))[2])


def return_goal_m(obstacle_map: maps.ObstacleMap, home: tuple[float, float, float], *,
                  clearance_m: float = 2.0, margin_m: float = 1.0) -> tuple[float, float, float]:
    """Where a planned return ends: over `home`, in the lowest layer the clearance and
    margin allow (its LAND goes straight down from there).

    Parameters
    ----------
    obstacle_map : maps.ObstacleMap
        With an origin.
    home : (lat_deg, lon_deg, alt_amsl_m)
    clearance_m, margin_m : as the return is planned with.

    Raises
    ------
    PlanInputError
        Home is off the map, or no drone may be over it (a building or its margin).

    Example
    -------
    >>> city = maps.load("missions/city.npz")
    >>> x, y, z = return_goal_m(city, maps.enu_to_geodetic(city, 4.5, 4.5, 0.0))
    >>> round(x, 6), round(y, 6), z
    (4.5, 4.5, 2.5)
    """
    x, y, _ = maps.geodetic_to_enu(obstacle_map, *home)
    width_m, depth_m, _ = obstacle_map.extent_m
    if not (0.0 <= x < width_m and 0.0 <= y < depth_m):
        raise PlanInputError(f"home is at x={x:.1f}, y={y:.1f} m, outside the map, which spans "
                             f"x 0..{width_m:g} and y 0..{depth_m:g} m: no return to it can "
                             "be planned.")
    occ = maps.occupancy(obstacle_map, clearance_m=clearance_m, margin_m=margin_m)
    ix, iy, _ = maps.enu_to_cell(obstacle_map, x, y, 0.0)
    if occ.min_free_iz[iy, ix] > occ.max_free_iz[iy, ix]:
        raise PlanInputError(f"home (x={x:.1f}, y={y:.1f} m) lies in a building or within "
                             f"the {margin_m:g} m margin of one: no return to it can be "
                             "planned.")
    return float(x), float(y), _lowest_free_z(obstacle_map, occ, x, y)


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


@contextmanager
def _signals_deferred(enabled: bool) -> Iterator[list[signal.Signals]]:
    """Hold SIGINT/SIGTERM while the body runs; the list says which arrived."""
    caught: list[signal.Signals] = []
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield caught
        return
    loop = asyncio.get_running_loop()
    for number in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(number, caught.append, number)
    try:
        yield caught
    finally:
        for number in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(number)


class _Clock:
    """Wall time per step (summed over repeats), for the summary and the benchmark."""

    def __init__(self, timings_s: dict[str, float] | None = None) -> None:
        self.timings_s: dict[str, float] = {} if timings_s is None else timings_s

    @contextmanager
    def measure(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings_s[name] = self.timings_s.get(name, 0.0) + time.perf_counter() - t0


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
            state: mavlink.VehicleState, request: UploadRequest) -> Prepared:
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
    (`state` is what `deliver`'s link read from the vehicle, so not run as a doctest)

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
        occ = maps.occupancy(obstacle_map, clearance_m=request.clearance_m,
                             margin_m=request.margin_m)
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
    # (the paper model's "energy" is not one): the rotorcraft model flies it.
    flyer = model if isinstance(model, RotorcraftModel) else RotorcraftModel(model.profile)
    flight = mission_flight_of(obstacle_map, flyer, planned.waypoints_m,
                               planned.cruise_speed_mps, home, limits, on_ground=on_ground,
                               end=end, wind=wind)
    return build_mission(
        planned.waypoints_m, obstacle_map, home, planned.cruise_speed_mps,
        on_ground=on_ground, end=end, flavour=flavour,
        acceptance_radius_m=limits.acceptance_radius_m or DEFAULT_ACCEPTANCE_M,
        energy_j=flight.energy_j, duration_s=flight.duration_s,
    )


async def deliver(vehicle: mavlink.Link, prepared: Prepared, state: mavlink.VehicleState,
                  profile: DroneProfile, request: UploadRequest, progress: Progress = _noop,
                  *, timings_s: dict[str, float] | None = None,
                  defer_signals: bool = True) -> UploadResult:
    """Write the mission's files, check the battery, back up, upload, verify (or restore).

    Parameters
    ----------
    vehicle : link.Link
        The connected vehicle `state` was read from.
    prepared : Prepared
        From `prepare`.
    state : link.VehicleState
        Its battery is checked against the mission's energy.
    profile : DroneProfile
    request : UploadRequest
        out, reserve_pct, force, dry_run, url, timeout_s, restore_timeout_s.
    progress : callable(Step)
    timings_s : dict, optional
        Timings so far (seconds by step), carried into the result.
    defer_signals : bool
        Hold SIGINT and SIGTERM during the transfer (main thread only): the
        upload, read-back and any restore finish first, then Interrupted is
        raised. A program with its own handlers (the daemon) passes False.

    Returns
    -------
    UploadResult
        verified (False only for a dry run).

    Raises
    ------
    InsufficientBattery
        Unless request.force; the files are written first, nothing is uploaded.
    LinkError, VerificationError
        After the restore attempt; the message says how it went and names the files.
    Interrupted
        SIGINT/SIGTERM arrived during a verified transfer (a failed one raises
        its own error, which says how the restore went).
    """
    clock = _Clock(timings_s)
    plan_path, waypoints_path, backup_path = output_paths(request)
    write_plan(prepared.mission, plan_path)
    write_waypoints(prepared.mission, waypoints_path)
    progress(Step("files", f"mission written to {plan_path} and {waypoints_path}"))
    result = UploadResult(
        url=request.url, flavour=state.flavour, start_m=prepared.start_m, goal_m=request.goal_m,
        plan=prepared.plan, mission=prepared.mission, energy_j=prepared.energy_j,
        duration_s=prepared.duration_s, capacity_wh=profile.battery_capacity_wh,
        charge_fraction=state.battery.remaining_fraction,
        plan_path=plan_path, waypoints_path=waypoints_path, timings_s=clock.timings_s,
        limits=prepared.limits, warnings=list(prepared.warnings),
    )
    result.battery = _battery(prepared.energy_j, profile, state.battery, request, result)
    with clock.measure("upload"):
        previous = await vehicle.download_mission()
        write_plan(Mission(items=tuple(previous), flavour=state.flavour, home=state.home,
                           summary=summarize(previous, state.home)), backup_path)
        result.backup_path = backup_path
        progress(Step("backup", f"previous mission ({len(previous)} items) kept in {backup_path}"))
        if request.dry_run:
            result.warnings.append("dry run: nothing was uploaded")
            return result
        # Durably, before the first item: whatever stops the transfer, the next start
        # knows what the vehicle may hold (ArduPilot writes items as they arrive).
        write_intent(intent_path(plan_path), Intent(
            url=request.url, flavour=state.flavour, new_items=prepared.mission.items,
            previous_items=tuple(previous), new_plan=str(plan_path),
            previous_plan=str(backup_path)))
        with _signals_deferred(defer_signals) as caught:
            await _upload_and_verify(vehicle, prepared.mission, previous, request, result,
                                     progress)
        if caught:
            raise Interrupted(f"interrupted ({caught[0].name}) during the upload, which was "
                              f"finished first: the vehicle holds the new mission, verified "
                              f"({plan_path}).")
    return result


async def upload(request: UploadRequest, progress: Progress = _noop) -> UploadResult:
    """The whole flow of `ecoflight-upload`: load, connect, `prepare`, `deliver`, fly.

    Parameters
    ----------
    request : UploadRequest
    progress : callable(Step)
        Called at each step and as the upload advances (fraction 0..1).

    Returns
    -------
    UploadResult
        ``verified`` is True when the vehicle holds the planned mission
        (always False for a dry run); ``flight`` is set with start_mission.

    Raises
    ------
    MapError, ProfileError, PlanInputError, MissionError
        Bad input (exit 2); a bad goal, speed or map is refused before any
        connection, so nothing is sent.
    NoPathError
        No path joins start and goal (exit 3).
    InsufficientBattery
        The mission needs more than the usable charge (exit 4); the mission
        files are written, nothing is uploaded.
    LinkError
        No autopilot, a refused or abandoned upload (exit 5); the message
        says whether the previous mission was put back, and names the files.
    VerificationError
        The vehicle holds something else than what was sent (exit 6), after
        the same restore attempt.

    Example
    -------
    (needs an autopilot, so not run as a doctest)

    >>> result = asyncio.run(upload(UploadRequest("missions/city.npz", (574.5, 574.5, 30))))  # doctest: +SKIP
    >>> result.verified  # doctest: +SKIP
    True
    """
    clock = _Clock()
    with clock.measure("load"):
        obstacle_map = maps.load(request.map_path)
        if obstacle_map.origin is None:
            raise MapError(f"{request.map_path}: the map has no 'origin' (lat_deg, lon_deg, "
                           f"alt_amsl_m), so it can be planned on but not flown; add one.")
        profile = (default_profile() if request.profile_path is None
                   else load_profile(request.profile_path))
        model = energy_model("rotorcraft", profile)
        # The planner's own checks, before any link: a bad goal or speed sends nothing.
        check_speed(request.speed, model)
        make_problem(obstacle_map, request.start_m or request.goal_m, request.goal_m, model,
                     clearance_m=request.clearance_m, margin_m=request.margin_m)
    progress(Step("map", f"map {request.map_path}: {obstacle_map.nx} x {obstacle_map.ny} cells"))

    progress(Step("connect", f"connecting to {request.url}"))
    with clock.measure("connect"):
        vehicle = await mavlink.connect(request.url, timeout_s=request.timeout_s)
    async with vehicle:
        with clock.measure("connect"):
            state = await vehicle.state()
        progress(Step("vehicle", f"{state.flavour} at {request.url}, home "
                                 f"{state.home[0]:.6f}, {state.home[1]:.6f}"))
        out = Path(request.out)
        repaired = await repair_interrupted(
            vehicle, out.parent if out.suffix in (".plan", ".waypoints") else out,
            timeout_s=request.timeout_s, restore_timeout_s=request.restore_timeout_s,
            progress=progress)
        with clock.measure("planning"):
            prepared = prepare(obstacle_map, profile, state, request)
        progress(Step("plan", f"planned {prepared.plan.length_m:.0f} m, "
                              f"{prepared.energy_j / 3600:.2f} Wh at "
                              f"{prepared.plan.cruise_speed_mps:.1f} m/s"))
        result = await deliver(vehicle, prepared, state, profile, request, progress,
                               timings_s=clock.timings_s)
        result.warnings[:0] = repaired
        if request.start_mission and not request.dry_run:
            await _follow_flight(vehicle, request, result, profile, progress)
    return result


def _battery(energy_j: float, profile: DroneProfile, battery: mavlink.Battery,
             request: UploadRequest, result: UploadResult) -> BatteryReport | None:
    """The battery check against the vehicle's charge; None if it had to be skipped.

    An unknown charge (no battery report, or battery_remaining -1) is refused
    as InsufficientBattery unless `force`: it may be anything.
    """
    charge = battery.remaining_fraction
    if charge is None:
        sentence = (f"the vehicle at {request.url} does not report its battery charge (no "
                    "battery message, or 'unknown'), so the mission's "
                    f"{energy_j / 3600.0:.2f} Wh cannot be checked against it")
        if not request.force:
            raise InsufficientBattery(f"{sentence}; nothing was uploaded (give --force to fly "
                                      f"anyway), the mission is in {result.plan_path}.")
        result.warnings.append(f"forced past the battery check: {sentence}")
        return None
    try:
        return battery_check(energy_j, profile, charge_fraction=min(max(charge, 0.0), 1.0),
                             reserve_pct=request.reserve_pct)
    except InsufficientBattery as error:
        if not request.force:
            raise InsufficientBattery(
                f"{str(error).rstrip('.')}; nothing was uploaded, the mission is in "
                f"{result.plan_path}.") from None
        result.warnings.append(f"forced past the battery check: {error}")
        return None


async def repair_interrupted(vehicle: mavlink.Link, directory: Path, *, timeout_s: float,
                             restore_timeout_s: float = 30.0,
                             progress: Progress = _noop) -> list[str]:
    """Find uploads to this vehicle that did not finish (their records in `directory`),
    and leave the vehicle holding a known mission: the new one if it got it whole, else
    its previous one, put back and verified. Returns a sentence per record.

    Raises
    ------
    LinkError
        The vehicle holds neither and the previous mission could not be put
        back (the record stays for the next try; the message says what the
        vehicle holds).
    """
    said = []
    for path in pending_intents(directory):
        intent = read_intent(path)
        if intent.flavour != vehicle.flavour:
            continue  # another vehicle's
        held = await vehicle.download_mission()
        holds_new = not mavlink.compare_missions(intent.new_items, held, vehicle.flavour)
        holds_previous = not mavlink.compare_missions(intent.previous_items, held,
                                                      vehicle.flavour)
        if intent.url != vehicle.url and not (holds_new or holds_previous):
            # Made through another address and this vehicle holds neither of its missions:
            # most likely another vehicle's record. Never put its mission on this one.
            said.append(f"left the record {path} of an upload through {intent.url} alone: "
                        f"the vehicle at {vehicle.url} holds neither of its missions")
            progress(Step("repair", said[-1]))
            continue
        if holds_new:
            sentence = (f"an earlier upload was cut short after it completed: the vehicle "
                        f"holds its mission ({intent.new_plan})")
        elif holds_previous:
            sentence = (f"an earlier upload was cut short before it changed anything: the "
                        f"vehicle holds its previous mission ({intent.previous_plan})")
        else:
            progress(Step("repair", f"an earlier upload ({intent.new_plan}) was cut short "
                                    f"and left a mixed mission on the vehicle"))
            held_now, how = await _restore(vehicle, intent.previous_items, timeout_s,
                                           restore_timeout_s, progress, new=intent.new_items)
            if held_now not in ("previous", "new"):
                raise LinkError(f"an earlier upload ({intent.new_plan}) was cut short and left "
                                f"a mixed mission on the vehicle at {vehicle.url}; {how}; the "
                                f"record {path} stays for the next try.")
            kept = intent.previous_plan if held_now == "previous" else intent.new_plan
            sentence = (f"an earlier upload ({intent.new_plan}) was cut short and left a mixed "
                        f"mission; {how} ({kept})")
        clear_intent(path)
        progress(Step("repair", sentence))
        said.append(sentence)
    return said


async def _upload_and_verify(vehicle: mavlink.Link, mission: Mission, previous: list,
                             request: UploadRequest, result: UploadResult,
                             progress: Progress) -> None:
    """Upload, read back, compare; on failure restore `previous` and raise.

    An upload whose last answers were lost may yet be whole on the vehicle:
    the restore reads the vehicle first and takes the new mission, verified,
    where it finds it (then this returns, with a warning).
    """
    def on_upload(fraction: float) -> None:
        progress(Step("upload", f"upload {fraction:.0%}", fraction))

    try:
        await vehicle.upload_mission(mission.items, on_upload)
        result.uploaded = True
        progress(Step("verify", "reading the mission back"))
        differences = mavlink.compare_missions(
            mission.items, await vehicle.download_mission(), vehicle.flavour)
    except LinkError as error:
        failure, differences = error, None
    else:
        if not differences:
            result.verified = True
            clear_intent(intent_path(result.plan_path))
            progress(Step("verify", f"verified: the vehicle holds the {len(mission.items)} items"))
            return
        failure = VerificationError(
            f"the mission read back from {request.url} differs from the one sent "
            f"({'; '.join(differences[:3])})")
    # Only a transfer that failed may have left the new mission whole (a read-back that
    # differs says it did not).
    held, restored = await _restore(vehicle, previous, request.timeout_s,
                                    request.restore_timeout_s, progress,
                                    new=mission.items if differences is None else None)
    if held == "new":
        result.uploaded = result.verified = True
        clear_intent(intent_path(result.plan_path))
        result.warnings.append(f"{str(failure).rstrip('.')}; read back, the vehicle holds the "
                               f"new mission whole")
        progress(Step("verify", f"verified: the vehicle holds the {len(mission.items)} items"))
        return
    if held == "previous":
        clear_intent(intent_path(result.plan_path))
    else:
        restored += (f"; the upload record {intent_path(result.plan_path)} stays: the next "
                     "start of ecoflight-upload or the daemon puts a known mission back")
    files = f"the new mission is in {result.plan_path}, the previous one in {result.backup_path}"
    raise type(failure)(f"{str(failure).rstrip('.')}; {restored}; {files}.")


async def _restore(vehicle: mavlink.Link, previous: Sequence[MissionItem], timeout_s: float,
                   restore_timeout_s: float, progress: Progress, *,
                   new: Sequence[MissionItem] | None = None) -> tuple[str, str]:
    """Put `previous` back on the vehicle, or find `new` whole there; what it holds after,
    and a sentence saying so.

    Each pass reads the vehicle first (a restore, or an upload of `new`, whose last
    answer was lost is found in place), then uploads `previous` (clears, if it is
    empty); passes go on for `restore_timeout_s`, each transfer within min(timeout_s,
    5 s) per step. Past that (within 3 such steps more), the vehicle is read once more
    so that the sentence tells what it holds, not what the last answer said; a mission
    that is neither (a mix of the two: take-off of one, waypoints of the other, maybe
    no landing) is cleared rather than left to fly.

    Returns
    -------
    ("previous" | "new" | "mixed" | "cleared" | "unknown", sentence)
        "new" only where `new` is given.
    """
    progress(Step("restore", f"putting the previous mission ({len(previous)} items) back"))
    flavour = vehicle.flavour
    step_s = min(timeout_s, 5.0)
    loop = asyncio.get_running_loop()
    deadline = loop.time() + restore_timeout_s

    def holds(wanted: Sequence[MissionItem] | None, held: Sequence[MissionItem]) -> bool:
        return wanted is not None and not mavlink.compare_missions(wanted, held, flavour)

    passes = 0
    while loop.time() < deadline:
        passes += 1
        left_s = max(deadline - loop.time(), 0.1)
        try:
            held = await vehicle.download_mission(step_s, budget_s=min(3 * step_s, left_s))
            if holds(previous, held):
                return "previous", ("the vehicle holds its previous mission" if passes == 1
                                    else "the previous mission was put back and verified")
            if holds(new, held):
                return "new", "the vehicle holds the new mission whole"
            if previous:
                # As downloaded, the current flag may sit anywhere or nowhere; an upload
                # needs it on exactly one item (MAVSDK: CURRENT_INVALID otherwise).
                await vehicle.upload_mission(resequence(previous), timeout_s=step_s,
                                             budget_s=max(deadline - loop.time(), 0.1))
            else:
                await vehicle.clear_mission(step_s)
        except LinkError:
            pass  # silent or busy: the next pass reads back and tries again
        await asyncio.sleep(0.5)
    # The last word is the vehicle's: read it once more, after its own upload timeout
    # (ArduPilot 8 s, PX4 5 s) has ended any transfer still open on its side.
    said = f"the previous mission could NOT be put back within {restore_timeout_s:g} s"
    last_deadline = loop.time() + 3 * step_s
    try:
        held = await vehicle.download_mission(step_s, budget_s=2 * step_s)
    except LinkError:
        return "unknown", (f"{said}, and the vehicle's mission could not be read back: it may "
                           f"hold a MIX of the previous and the new mission; do not fly it")
    if holds(previous, held):
        return "previous", ("the previous mission was put back and verified (its last "
                            "answer had been lost)")
    if holds(new, held):
        return "new", "the vehicle holds the new mission whole"
    if len(held) <= (1 if flavour == "ardupilot" else 0):  # ArduPilot's item 0 is home
        return "cleared", f"{said}; the vehicle holds no mission"
    neither = "neither the previous nor the new mission whole (a MIX of the two)"
    try:
        await vehicle.clear_mission(max(min(step_s, last_deadline - loop.time()), 0.5))
        held = await vehicle.download_mission(
            step_s, budget_s=max(last_deadline - loop.time(), 0.5))
    except LinkError:
        held = None
    if held is not None and len(held) <= (1 if flavour == "ardupilot" else 0):
        return "cleared", (f"{said}; the vehicle held {neither}, so it was cleared rather "
                           f"than left to fly")
    return "mixed", (f"{said}; the vehicle holds {neither}, which could not be cleared "
                     f"either: do not fly it")


async def _follow_flight(vehicle: mavlink.Link, request: UploadRequest, result: UploadResult,
                         profile: DroneProfile, progress: Progress) -> None:
    """Arm (once the vehicle is ready), start, follow to the end the vehicle reports;
    record the energy the battery says was used."""
    progress(Step("flight", "arming and starting the mission"))

    def on_item(current: int, total: int) -> None:
        progress(Step("flight", f"mission item {current} of {total}", current / max(total, 1)))

    def on_wait(line: str) -> None:
        progress(Step("flight", line))

    # Generous: the mission's own duration three times over, plus take-off and landing.
    flight = await vehicle.follow_mission(
        result.mission.items, on_item, until_landed=request.end != "loiter",
        timeout_s=request.timeout_s + 3.0 * result.duration_s + 120.0, on_wait=on_wait,
        sample_s=request.track_sample_s)
    result.flight = flight
    result.flight_energy_j = flight_energy_j(flight, profile)
    progress(Step("flight", f"mission done in {flight.duration_s:.0f} s"))


def cruise_speed_mps(flight: mavlink.FlightReport) -> float:
    """The speed the vehicle cruised at: the 90th percentile of its ground speed in the
    air (0 for a flight without a track).

    A percentile rather than the maximum, so an overshoot or a gust is not
    taken for the cruise; on a mission with a few long legs most airborne
    samples are at cruise.
    """
    speeds = [p.ground_speed_mps for p in flight.track if p.alt_rel_m > 1.0]
    return float(np.percentile(speeds, 90)) if speeds else 0.0


def flight_energy_j(flight: mavlink.FlightReport, profile: DroneProfile) -> float | None:
    """The energy the battery reports spent during a flight, in joules (None if unreported).

    From the energy drawn (BATTERY_STATUS.energy_consumed) where the vehicle
    reports it, else the charge drawn (Ah) times the mean voltage, else the
    fall in remaining charge times the capacity.
    """
    a, b = flight.battery_start, flight.battery_end
    if None not in (a.consumed_j, b.consumed_j):
        return b.consumed_j - a.consumed_j
    if None not in (a.consumed_ah, b.consumed_ah, a.voltage_v, b.voltage_v):
        return (b.consumed_ah - a.consumed_ah) * 0.5 * (a.voltage_v + b.voltage_v) * 3600.0
    if None not in (a.remaining_fraction, b.remaining_fraction):
        return (a.remaining_fraction - b.remaining_fraction) * profile.battery_capacity_wh * 3600.0
    return None


def run(request: UploadRequest, progress: Progress = _noop) -> UploadResult:
    """`upload` for synchronous callers (the CLI)."""
    return asyncio.run(upload(request, progress))


__all__ = [
    "UploadRequest", "UploadResult", "Prepared", "Step", "Progress", "prepare", "deliver",
    "repair_interrupted",
    "upload", "run",
    "output_paths", "height_m", "start_from_vehicle", "return_goal_m", "mission_flight_of",
    "flight_energy_j", "cruise_speed_mps", "UNSAFE_UNRESOLVED",
    "DEFAULT_OUT_DIR",
]
