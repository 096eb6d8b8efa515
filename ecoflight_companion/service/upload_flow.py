"""The upload flow: map + goal + vehicle -> a verified mission on the vehicle.

In steps, each reported to a `progress` callback (no printing here):

1. `upload` loads the map and the drone profile and lets the planner check
   the goal and speed, before any link: a bad goal costs no connection and
   sends nothing; then it connects and reads the vehicle (`link.Link.state`:
   flavour, home, position, battery) and repairs an upload to it that an
   earlier run left cut short (`restore.repair_interrupted`);
2. `prepare.prepare` (pure) plans from the vehicle's state and builds the
   mission for its flavour, costed as flown;
3. `deliver` (the daemon's too) writes the .plan and .waypoints before
   anything can go wrong on the link (nothing planned is ever lost), checks
   the battery against the vehicle's reported charge (InsufficientBattery
   unless `force`), downloads the vehicle's mission and writes it as a
   backup, then uploads, reads back and compares (`restore.upload_and_verify`:
   on a failure it puts the backup back and raises LinkError /
   VerificationError saying whether that worked and where the files are);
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
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ecoflight_companion import maps
from ecoflight_companion.energy import (
    BatteryReport,
    DroneProfile,
    battery_check,
    energy_model,
)
from ecoflight_companion.energy.profile import load_profile_or_default
from ecoflight_companion.errors import InsufficientBattery, Interrupted, MapError
from ecoflight_companion.planning import check_speed, make_problem
from ecoflight_companion.service.prepare import Prepared, prepare
from ecoflight_companion.service.restore import repair_interrupted, upload_and_verify
from ecoflight_companion.service.upload_request import (
    Progress,
    Step,
    UploadRequest,
    no_progress,
    output_paths,
)
from ecoflight_companion.service.upload_result import UploadResult, flight_energy_j
from ecoflight_companion.vehicle import link
from ecoflight_companion.vehicle.mission import Mission, summarize
from ecoflight_companion.vehicle.mission_files import write_plan, write_waypoints
from ecoflight_companion.vehicle.upload_intent import Intent, intent_path, write_intent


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


async def deliver(vehicle: link.Link, prepared: Prepared, state: link.VehicleState,
                  profile: DroneProfile, request: UploadRequest,
                  progress: Progress = no_progress, *,
                  timings_s: dict[str, float] | None = None,
                  defer_signals: bool = True) -> UploadResult:
    """Write the mission's files, check the battery, back up, upload, verify (or restore).

    Parameters
    ----------
    vehicle : link.Link
        The connected vehicle `state` was read from.
    prepared : Prepared
        From `prepare.prepare`.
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

    Example
    -------
    (needs a connected vehicle, so not run as a doctest)

    >>> result = await deliver(vehicle, prepared, state, default_profile(),
    ...                        request)  # doctest: +SKIP
    >>> result.verified  # doctest: +SKIP
    True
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
    result.battery = _check_battery(prepared.energy_j, profile, state.battery, request, result)
    with clock.measure("upload"):
        previous = await vehicle.missions.download()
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
            warning = await upload_and_verify(vehicle, prepared.mission, previous, request,
                                              plan_path=plan_path, backup_path=backup_path,
                                              progress=progress)
        # upload_and_verify returns only once the vehicle holds the new mission, verified.
        result.uploaded = result.verified = True
        if warning is not None:
            result.warnings.append(warning)
        if caught:
            raise Interrupted(f"interrupted ({caught[0].name}) during the upload, which was "
                              f"finished first: the vehicle holds the new mission, verified "
                              f"({plan_path}).")
    return result


def _check_battery(energy_j: float, profile: DroneProfile, battery: link.Battery,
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


async def upload(request: UploadRequest, progress: Progress = no_progress) -> UploadResult:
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
        profile = load_profile_or_default(request.profile_path)
        model = energy_model("rotorcraft", profile)
        # The planner's own checks, before any link: a bad goal or speed sends nothing.
        check_speed(request.speed, model)
        make_problem(obstacle_map, request.start_m or request.goal_m, request.goal_m, model,
                     clearance_m=request.clearance_m, margin_m=request.margin_m)
    progress(Step("map", f"map {request.map_path}: {obstacle_map.nx} x {obstacle_map.ny} cells"))

    progress(Step("connect", f"connecting to {request.url}"))
    with clock.measure("connect"):
        vehicle = await link.connect(request.url, timeout_s=request.timeout_s)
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
            await _start_follow_and_measure(vehicle, request, result, profile, progress)
    return result


async def _start_follow_and_measure(vehicle: link.Link, request: UploadRequest,
                                    result: UploadResult, profile: DroneProfile,
                                    progress: Progress) -> None:
    """Arm (once the vehicle is ready), start, follow to the end the vehicle reports;
    record the flight and the energy the battery says it used in `result`."""
    progress(Step("flight", "arming and starting the mission"))

    def on_item(current: int, total: int) -> None:
        progress(Step("flight", f"mission item {current} of {total}", current / max(total, 1)))

    def on_wait(line: str) -> None:
        progress(Step("flight", line))

    # Generous: the mission's own duration three times over, plus take-off and landing.
    flight = await vehicle.flight.follow_mission(
        result.mission.items, on_item, until_landed=request.end != "loiter",
        timeout_s=request.timeout_s + 3.0 * result.duration_s + 120.0, on_wait=on_wait,
        sample_s=request.track_sample_s)
    result.flight = flight
    result.flight_energy_j = flight_energy_j(flight, profile)
    progress(Step("flight", f"mission done in {flight.duration_s:.0f} s"))


def run(request: UploadRequest, progress: Progress = no_progress) -> UploadResult:
    """`upload` for synchronous callers (the CLI)."""
    return asyncio.run(upload(request, progress))


__all__ = ["deliver", "upload", "run"]
