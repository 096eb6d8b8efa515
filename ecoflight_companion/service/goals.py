"""The daemon's goal workflow: a goal is planned in the worker from where the vehicle
is, uploaded and verified through the one upload flow (`prepare.prepare` then
`upload_flow.deliver`) on the held link, and started when asked or when the
vehicle is already flying one of our missions (a replan). Also: start the
mission the vehicle holds, clear it.

Every plan keeps the daemon's --clearance over roofs and --margin beside
walls unless the goal asks for others, and a plan with a corner cut or a leg
it could not keep clear is refused, never flown. The goal is written to the
state dir before anything else, its mission before it is uploaded.

This module is an edge: it does I/O and holds no physics.
"""

from __future__ import annotations

import json
import time
from functools import partial

from ecoflight_companion import maps
from ecoflight_companion.checks import check_keepout
from ecoflight_companion.errors import (
    EcoFlightError,
    InputError,
    InsufficientBattery,
    MissionError,
    NoPathError,
)
from ecoflight_companion.service import prepare, upload_flow, upload_request, vehicle_position
from ecoflight_companion.service.api import BadRequest, GoalRequest
from ecoflight_companion.service.context import Context
from ecoflight_companion.service.state import GoalRecord, MissionRecord
from ecoflight_companion.vehicle.mission_item import items_to_json
from ecoflight_companion.service.status import mission_brief
from ecoflight_companion.service.worker import PlanningWorker
from ecoflight_companion.vehicle import link
from ecoflight_companion.vehicle.mission_transfer import compare_missions
from ecoflight_companion.vehicle.mission_files import plan_text


class GoalWorkflow:
    """Goals, starts and clears, one at a time (under the context's goal lock).

    Parameters
    ----------
    context : Context
    worker : PlanningWorker
        Where every plan runs.

    Example
    -------
    (inside a coroutine, with a vehicle on the link: not run as a doctest)

    >>> goals = GoalWorkflow(context, worker)                        # doctest: +SKIP
    >>> await goals.submit(parse_goal({"goal": [100, 60, 11]}))      # doctest: +SKIP
    {'goal_id': 'g000001', 'mission_id': 'm000001', 'started': False, 'summary': {...}}
    """

    def __init__(self, context: Context, worker: PlanningWorker) -> None:
        self.context = context
        self.worker = worker
        #: The goal being planned and its step, for GET /v1/status (None: none).
        self.planning: dict | None = None

    async def submit(self, request: GoalRequest) -> dict:
        """Plan to the goal from where the vehicle is, upload, verify, maybe start.

        A vehicle flying one of our missions flies the new one at once (replanning).

        Raises
        ------
        LinkError
            The link is down (the goal is not recorded), or failed on the way.
        BadRequest, InputError, NoPathError, InsufficientBattery
            The goal cannot be flown: recorded as "rejected".
        EcoFlightError
            The upload failed: recorded as "failed".
        """
        view, ledger = self.context.vehicle, self.context.ledger
        view.require_link()
        async with self.context.goal_lock:
            vehicle = view.require_link()
            goal = ledger.new_goal(request.to_json())
            try:
                return await self._fly_to(vehicle, goal, request)
            except (InputError, NoPathError, InsufficientBattery) as error:
                ledger.set_goal(goal, "rejected", str(error))
                raise
            except EcoFlightError as error:
                ledger.set_goal(goal, "failed", str(error))
                raise
            finally:
                self.planning = None

    async def _fly_to(self, vehicle: link.Link, goal: GoalRecord, request: GoalRequest) -> dict:
        config, ledger, view = self.context.config, self.context.ledger, self.context.vehicle
        self.planning = {"goal_id": goal.id, "step": "reading the vehicle"}
        ledger.set_goal(goal, "planning")
        clearance_m, margin_m = self._keepout(request)
        state = await vehicle.state()
        view.home = state.home
        goal_m = await self._goal_m(request, state.home, clearance_m, margin_m)
        flying = ledger.current(("started",))
        mission_id = ledger.state.new_mission_id()
        upload = upload_request.UploadRequest(
            map_path=config.map_path, goal_m=goal_m, url=config.url,
            speed=request.speed, end=request.end, reserve_pct=config.reserve_pct,
            wind=config.wind_mps, clearance_m=clearance_m, margin_m=margin_m,
            out=ledger.state.mission_out(mission_id), timeout_s=config.timeout_s)
        self.planning["step"] = "planning"
        started_s = time.perf_counter()
        prepared = await self.worker.run(prepare.prepare, self.context.map,
                                         self.context.profile, state, upload)
        timings_s = {"planning": time.perf_counter() - started_s}
        record = _planned_record(mission_id, goal, goal_m, prepared)
        ledger.add_mission(goal, record)  # before anything reaches the vehicle

        def on_step(step: upload_request.Step) -> None:
            self.planning["step"] = step.detail

        try:
            result = await upload_flow.deliver(vehicle, prepared, state, self.context.profile,
                                            upload, on_step, timings_s=timings_s,
                                            defer_signals=False)
        except EcoFlightError as error:
            ledger.set_mission(record, "failed", str(error))
            raise
        record.summary = result.summary()
        ledger.retire_held("superseded", keep=record)
        ledger.set_mission(record, "verified")
        ledger.set_goal(goal, "verified")
        view.mission = {"mission_id": record.id, "matches": True, "differences": []}
        started = False
        if flying is not None and not state.on_ground:
            # Replanned in flight: fly the new one now, from its first leg.
            await vehicle.flight.start_mission(first_item=prepared.mission.first_flown_seq)
            started = True
        elif request.start_mission:
            await self._arm_and_start(vehicle)
            started = True
        if started:
            ledger.started(record)
        return {"goal_id": goal.id, "mission_id": record.id, "started": started,
                "summary": record.summary}

    async def _goal_m(self, request: GoalRequest, home: tuple[float, float, float],
                      clearance_m: float, margin_m: float) -> tuple[float, float, float]:
        """The goal in map metres: as given, from lat/lon/height above home, or (neither)
        over home, the low-battery return's, found in the worker."""
        obstacle_map = self.context.map
        if request.goal_geodetic is not None:
            lat, lon, alt_rel = request.goal_geodetic
            x, y, _ = maps.geodetic_to_enu(obstacle_map, lat, lon, home[2])
            return (float(x), float(y), float(vehicle_position.height_m(obstacle_map, home, alt_rel)))
        if request.goal_m is None:
            return await self.worker.run(partial(
                vehicle_position.return_goal_m, obstacle_map, home, clearance_m=clearance_m,
                margin_m=margin_m))
        return request.goal_m

    def _keepout(self, request: GoalRequest) -> tuple[float, float]:
        """The goal's clearance and margin (the daemon's where it asks for none), held to
        the map (BadRequest naming the key)."""
        config = self.context.config
        clearance_m = config.clearance_m if request.clearance_m is None else request.clearance_m
        margin_m = config.margin_m if request.margin_m is None else request.margin_m
        try:
            return check_keepout(self.context.map, clearance_m, margin_m,
                                 names=("clearance", "margin"))
        except InputError as error:
            raise BadRequest(str(error)) from None

    async def _arm_and_start(self, vehicle: link.Link) -> None:
        def on_wait(line: str) -> None:
            if self.planning is not None:
                self.planning["step"] = line

        await vehicle.flight.arm_and_start(progress=on_wait)

    async def start_mission(self, mission_id: str) -> dict:
        """Arm and start `mission_id`, which must be the mission the vehicle holds
        (else MissionError)."""
        vehicle = self.context.vehicle.require_link()
        record = self.context.ledger.records[mission_id]
        async with self.context.goal_lock:
            held = await vehicle.missions.download()
            differences = compare_missions(record.mission_items(), held, vehicle.flavour)
            if differences:
                raise MissionError(f"mission {mission_id} is not the one the vehicle holds "
                                   f"({differences[0]}); post its goal again.")
            await self._arm_and_start(vehicle)
            self.context.ledger.started(record)
        return mission_brief(record)

    async def clear_mission(self) -> dict:
        """Remove the mission from the vehicle."""
        vehicle = self.context.vehicle.require_link()
        async with self.context.goal_lock:
            await vehicle.missions.clear()
            self.context.ledger.retire_held("cleared")
            self.context.vehicle.mission = None
        return {"cleared": True}


def _planned_record(mission_id: str, goal: GoalRecord, goal_m: tuple[float, float, float],
                    prepared: prepare.Prepared) -> MissionRecord:
    """The record of a mission planned for `goal`, not yet on the vehicle."""
    mission = prepared.mission
    return MissionRecord(
        id=mission_id, goal_id=goal.id, flavour=mission.flavour, home=list(mission.home),
        goal_m=list(goal_m), start_m=list(prepared.start_m),
        waypoints_m=prepared.plan.waypoints_m.tolist(), items=items_to_json(mission.items),
        summary={"energy_j": round(prepared.energy_j, 1),
                 "duration_s": round(prepared.duration_s, 1),
                 "cruise_speed_mps": round(prepared.plan.cruise_speed_mps, 2),
                 "distance_m": round(prepared.plan.length_m, 1),
                 "mission_items": len(mission.items)},
        # The mission's QGroundControl .plan, as the JSON object the API returns.
        plan=json.loads(plan_text(mission)))


__all__ = ["GoalWorkflow"]
