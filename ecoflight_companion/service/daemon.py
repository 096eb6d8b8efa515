"""ecoflight-daemon: the planner as a service on the drone's companion computer.

    ecoflight-daemon --connect URL --map FILE [--profile FILE] [--listen 127.0.0.1:8750]
                     [--state-dir DIR] [--token-file FILE] [--reserve PCT]
                     [--clearance M] [--margin M] [--on-low-battery return|rtl|warn]
                     [--keep-searches MB]

One `Service` holds one MAVSDK link (reconnected with backoff when it drops),
the map (loaded once; SIGHUP reloads it and keeps the old one if the new one
is bad), the state dir (daemon_state) and a one-process planning pool, so a
plan never blocks the event loop (the numba core holds the GIL: a thread
would). The HTTP API is daemon_api. Every goal goes through the one upload
flow, `pipeline.prepare` then `pipeline.deliver`, on the held link. Every plan
keeps --clearance over roofs and --margin beside walls (a goal may ask for
others), and a plan with a corner cut or leg it could not keep clear is
refused, never flown.

While a mission flies, the daemon compares the energy of the rest of it (as
the vehicle will fly it: `flight_model`) with the battery left above the
reserve. When it falls short it does what --on-low-battery says:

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

This module is an edge: it does I/O and holds no physics.
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import multiprocessing
import os
import signal
import stat
import sys
import time
from collections import deque
from collections.abc import Coroutine, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
from aiohttp import web

from ecoflight_companion.vehicle import link as mavlink
from ecoflight_companion import maps
from ecoflight_companion.service import pipeline
from ecoflight_companion.cli.common import (
    DEFAULT_CLEARANCE_M,
    DEFAULT_MARGIN_M,
    PROFILE_HELP,
    ArgumentParser,
    add_keepout_options,
    check_keepout,
    check_range,
    check_reserve,
    check_timeout,
    check_url,
    check_wind,
    parse_floats,
    run,
)
from ecoflight_companion.service.api import BadRequest, GoalRequest, make_app
from ecoflight_companion.service.state import (
    GoalRecord,
    MissionRecord,
    StateDir,
    items_to_json,
    utc_now,
)
from ecoflight_companion.energy import battery_check, default_profile, energy_model, load_profile
from ecoflight_companion.errors import (
    EcoFlightError,
    InputError,
    InsufficientBattery,
    LinkError,
    MapError,
    MissionError,
    NoPathError,
)
from ecoflight_companion.energy.flight_model import mission_flight
from ecoflight_companion.vehicle.mission import mav
from ecoflight_companion.vehicle.mission_files import plan_text
from ecoflight_companion.energy.vehicle_limits import VehicleLimits, profile_limits

DEFAULT_LISTEN = "127.0.0.1:8750"
LOW_BATTERY_ACTIONS = ("return", "rtl", "warn")
#: Search trees kept for replans, MB: the bundled city's take ~70, a 2 km city's ~600.
DEFAULT_KEEP_SEARCHES_MB = 300.0
MAX_KEEP_SEARCHES_MB = 1.0e5
BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0)  # waits between reconnection attempts, then the last
POLL_S = 0.5  # telemetry poll period
LOST_AFTER_FAILURES = 2  # consecutive failed polls (no heartbeat, no answer): link down
_ACTIVE = ("verified", "started", "completed")  # mission states the vehicle should hold
_PATH_COMMANDS = (mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_NAV_LAND)
_RELATIVE_FRAMES = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
_log = logging.getLogger("ecoflight.daemon")


@dataclass(frozen=True)
class Config:
    """What the daemon was started with (the command-line options)."""

    url: str
    map_path: Path
    state_dir: Path
    profile_path: Path | None = None
    reserve_pct: float = 20.0
    on_low_battery: str = "return"
    timeout_s: float = 10.0
    #: (east, north) m/s the air moves: every plan and the remaining-energy check see it.
    wind_mps: tuple[float, float] = (0.0, 0.0)
    #: Metres over roofs and beside walls every plan keeps, unless a goal asks for others.
    clearance_m: float = DEFAULT_CLEARANCE_M
    margin_m: float = DEFAULT_MARGIN_M
    #: MB of search trees the planning worker keeps, so that replans reuse them (0: none).
    keep_searches_mb: float = DEFAULT_KEEP_SEARCHES_MB


def load_flyable_map(path: str | os.PathLike) -> maps.ObstacleMap:
    """maps.load, refusing a map without an origin (it cannot become a mission)."""
    obstacle_map = maps.load(path)
    if obstacle_map.origin is None:
        raise MapError(f"{path}: the map has no 'origin' (lat_deg, lon_deg, alt_amsl_m), "
                       "so missions cannot be made on it; add one.")
    return obstacle_map


def remaining_path_m(obstacle_map: maps.ObstacleMap, record: MissionRecord, current: int,
                     position_m: Sequence[float]) -> np.ndarray:
    """The polyline still to fly: from `position_m` (ENU) through the positional
    items from `current` on (waypoints, loiters, land), in the map's ENU metres
    (heights relative to home, as the items carry them: `pipeline.height_m`)."""
    home = tuple(record.home)
    points = [list(position_m)]
    for item in record.mission_items()[current:]:
        if item.command in _PATH_COMMANDS and item.frame in _RELATIVE_FRAMES and (
                item.x or item.y):
            x, y, _ = maps.geodetic_to_enu(obstacle_map, item.x / 1e7, item.y / 1e7, home[2])
            points.append((x, y, pipeline.height_m(obstacle_map, home, item.z)))
    return np.asarray(points, dtype=np.float64)


def _planning_pool(keep_searches_mb: float) -> ProcessPoolExecutor:
    # spawn, not fork: MAVSDK runs threads, and a forked copy of them is undefined.
    return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_worker,
                               initargs=(os.getpid(), keep_searches_mb))


def _init_worker(parent_pid: int, keep_searches_mb: float) -> None:
    """Planning worker: die with the daemon, and keep searches so that a replan to the
    same goal (the vehicle has moved, or a low-battery return) resumes the last search
    instead of starting over (planning.keep_searches). In the initializer, so that a
    restarted worker keeps them too."""
    _die_with_parent(parent_pid)
    from ecoflight_companion import planning

    planning.keep_searches(keep_searches_mb)


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _die_with_parent(parent_pid: int) -> None:
    """In the planning worker, first of all: end when the daemon `parent_pid` ends.

    The worker waits for work on a pipe whose write end it holds itself, so it
    never sees the daemon go: without this a daemon killed with SIGKILL (or by
    the OOM killer, or a crash) leaves the worker, the planner loaded (~250 MB),
    and through it multiprocessing's resource tracker, running under init for
    good. On Linux the kernel kills the worker the moment the daemon dies
    (PR_SET_PDEATHSIG; it follows the thread that started the worker: the pool
    starts it from the thread that submits, the event loop's, which lives as
    long as the daemon). Elsewhere a thread watches the parent pid; it cannot
    run while a plan holds the GIL, so there the worker ends after that plan.
    """
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
        if armed:
            if os.getppid() != parent_pid:  # the daemon died before the prctl took hold
                os._exit(1)
            return
    import threading

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _warm_up() -> None:
    """Import the planner in the worker before the first goal needs it."""
    import ecoflight_companion.planning  # noqa: F401


class Service:
    """The daemon's state and its work; `daemon_api.make_app(service)` serves it.

    Parameters
    ----------
    config : Config

    Raises
    ------
    MapError, ProfileError, InputError
        A bad map, profile or state dir: the daemon does not start.
    """

    def __init__(self, config: Config) -> None:
        self.config = config
        self.map = load_flyable_map(config.map_path)
        check_keepout(self.map, config.clearance_m, config.margin_m)
        self.map_info = self._map_info()
        self.profile = (default_profile() if config.profile_path is None
                        else load_profile(config.profile_path))
        self.model = energy_model("rotorcraft", self.profile)
        self.state = StateDir(config.state_dir)
        self.goals: dict[str, GoalRecord] = self.state.load_goals()
        self.records: dict[str, MissionRecord] = self.state.load_missions()
        for goal in self.goals.values():
            pending = self.records.get(goal.mission_id or "")
            if goal.status in ("accepted", "planning") and (
                    pending is None or pending.status != "planned"):
                # Stopped before its mission reached the vehicle: kept, not re-flown
                # unasked (the vehicle may be anywhere by now).
                self._set_goal(goal, "interrupted", "the daemon stopped before this goal's "
                               "mission was uploaded; post it again.")
        self.link: mavlink.Link | None = None
        self.link_status = {"up": False, "url": config.url, "flavour": None, "connects": 0,
                            "drops": 0, "last_error": None}
        self.home: tuple[float, float, float] | None = None
        self.position: tuple[float, float, float, float] | None = None
        self.battery: mavlink.Battery | None = None
        self.progress: tuple[int, int] | None = None
        self.flight: mavlink.FlightState | None = None  # armed, landed, speeds
        self.vehicle_mission: dict | None = None  # the last comparison with the vehicle
        self.planning: dict | None = None
        self.alerts: deque[str] = deque(maxlen=20)
        #: What the low-battery watcher did last: state (planning the return, returning,
        #: returned, rtl, rtl failed, warned), the sentence why, the return's mission and
        #: its planned energy.
        self.low_battery: dict | None = None
        self._goal_lock = asyncio.Lock()
        self._battery_handled: set[str] = set()
        self._watchers: set[asyncio.Task] = set()  # low-battery actions under way
        self._starting: set[str] = set()  # started here, not yet seen flying
        # Started missions the vehicle has flown in the air: the furthest item it reported.
        self._airborne: dict[str, int] = {}
        # Missions flying when an earlier daemon stopped: this one may never see them in
        # the air, only landed at their end.
        self._resumed = {r.id for r in self.records.values() if r.status == "started"}
        self._pool: ProcessPoolExecutor | None = None
        self._tasks: list[asyncio.Task] = []

    # -- life cycle --------------------------------------------------------

    async def start(self) -> None:
        """Start the planning worker and the link supervisor."""
        self._pool = _planning_pool(self.config.keep_searches_mb)
        await self._in_worker(_warm_up)
        self._tasks.append(asyncio.create_task(self._supervise(), name="link"))

    async def stop(self) -> None:
        """Stop the supervisor and any low-battery action, close the link, stop the worker."""
        tasks = [*self._tasks, *self._watchers]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        if self.link is not None:
            await self.link.close()
            self.link = None
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)

    def reload_map(self) -> bool:
        """Load the map file again (SIGHUP); a bad file is refused and the old map kept."""
        try:
            new_map = load_flyable_map(self.config.map_path)
            check_keepout(new_map, self.config.clearance_m, self.config.margin_m)
        except InputError as error:
            self._alert(f"map reload refused, the previous map is kept: {error}")
            return False
        self.map = new_map
        self.map_info = self._map_info()
        _log.info("map reloaded from %s (%d x %d cells)", self.config.map_path,
                  new_map.nx, new_map.ny)
        return True

    def _map_info(self) -> dict:
        m = self.map
        return {"file": str(self.config.map_path), "nx": m.nx, "ny": m.ny, "nz": m.nz,
                "resolution_m": m.resolution, "origin": list(m.origin),
                "loaded_utc": utc_now()}

    def _alert(self, sentence: str) -> None:
        _log.warning(sentence)
        self.alerts.append(sentence)

    # -- the link ----------------------------------------------------------

    async def _supervise(self) -> None:
        attempt = 0
        while True:
            try:
                vehicle = await mavlink.connect(self.config.url, timeout_s=self.config.timeout_s)
            except LinkError as error:
                self.link_status["last_error"] = str(error)
                await asyncio.sleep(BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)])
                attempt += 1
                continue
            attempt = 0
            try:
                await self._serve_link(vehicle)
            except Exception:  # a bug must not end the supervision: log it, reconnect
                _log.exception("the link supervisor failed; reconnecting")
            finally:
                self.link = None
                self.link_status.update(up=False)
                # Unknown until the next connection says otherwise.
                self.position = self.battery = self.progress = self.vehicle_mission = None
                self.flight = None
                # A goal may still be finishing on this link (its own timeouts end it).
                async with self._goal_lock:
                    await vehicle.close()

    async def _serve_link(self, vehicle: mavlink.Link) -> None:
        """Hold one connected link until it goes silent."""
        try:
            await vehicle.request_rates()
            self.home = await vehicle.home()
        except LinkError as error:
            self.link_status["last_error"] = str(error)
            return
        self.link = vehicle
        self.link_status.update(up=True, flavour=vehicle.flavour, last_error=None,
                                connects=self.link_status["connects"] + 1)
        _log.info("link up: %s autopilot at %s", vehicle.flavour, self.config.url)
        await self._repair_interrupted(vehicle)
        await self._check_vehicle_mission(vehicle)
        silent = 0
        while silent < LOST_AFTER_FAILURES:
            try:
                # The reads below may answer from MAVSDK's cache: the heartbeat says alive.
                if not await vehicle.is_connected():
                    raise LinkError(f"no heartbeat from {self.config.url}.")
                self.flight = await vehicle.flight_state(timeout_s=2.0)
                self.position = (*self.flight.position, self.flight.relative_alt_m)
                self.battery = await vehicle.battery(timeout_s=2.0)
                self.progress = await vehicle.mission_progress(timeout_s=2.0)
                silent = 0
            except LinkError as error:
                silent += 1
                self.link_status["last_error"] = str(error)
                await asyncio.sleep(POLL_S)
                continue
            await self._follow_flight(vehicle)
            await asyncio.sleep(POLL_S)
        self.link_status["drops"] += 1
        self._alert(f"the link to {self.config.url} went silent; reconnecting.")

    async def _repair_interrupted(self, vehicle: mavlink.Link) -> None:
        """An upload of ours cut short (the daemon killed mid-transfer): leave the vehicle
        with a known mission, before anything else reads it."""
        try:
            said = await pipeline.repair_interrupted(vehicle, self.state.missions_dir,
                                                     timeout_s=self.config.timeout_s)
        except EcoFlightError as error:
            said = [str(error)]
        for sentence in said:
            self._alert(sentence)

    async def _check_vehicle_mission(self, vehicle: mavlink.Link) -> None:
        """After (re)connecting: does the vehicle still hold the mission we last gave it?"""
        record = self._current_record(("planned",) + _ACTIVE)
        if record is None:
            self.vehicle_mission = None
            return
        try:
            held = await vehicle.download_mission()
        except LinkError as error:
            self.vehicle_mission = {"mission_id": record.id, "matches": None,
                                    "differences": [str(error)]}
            return
        differences = mavlink.compare_missions(record.mission_items(), held, vehicle.flavour)
        self.vehicle_mission = {"mission_id": record.id, "matches": not differences,
                                "differences": differences[:5]}
        if record.status == "planned":  # the daemon stopped during the upload
            goal = self.goals.get(record.goal_id)
            if differences:
                self._set_mission(record, "interrupted")
                if goal is not None:
                    self._set_goal(goal, "interrupted", "the daemon stopped during the upload "
                                   "and the vehicle does not hold the mission; post it again.")
            else:
                self._set_mission(record, "verified")
                if goal is not None:
                    self._set_goal(goal, "verified")
        if differences:
            self._alert(f"the vehicle does not hold mission {record.id} "
                        f"({'; '.join(differences[:2])}).")

    def _current_record(self, states: Sequence[str] = _ACTIVE) -> MissionRecord | None:
        """The newest mission in one of `states`."""
        for record in reversed(self.records.values()):
            if record.status in states:
                return record
        return None

    def _set_mission(self, record: MissionRecord, status: str, error: str | None = None) -> None:
        record.status = status
        record.error = error
        self.state.save_mission(record)

    def _set_goal(self, goal: GoalRecord, status: str, error: str | None = None) -> None:
        goal.status = status
        goal.error = error
        self.state.save_goal(goal)

    def _require_link(self) -> mavlink.Link:
        if self.link is None:
            raise LinkError(f"the vehicle link to {self.config.url} is down; try again when "
                            "GET /v1/status says link up.")
        return self.link

    # -- goals -------------------------------------------------------------

    async def submit_goal(self, request: GoalRequest) -> dict:
        """Plan to the goal from where the vehicle is, upload, verify, maybe start.

        The goal is written to the state dir before anything else, the mission
        before it is uploaded. A vehicle flying one of our missions flies the
        new one at once (replanning).
        """
        self._require_link()
        async with self._goal_lock:
            vehicle = self._require_link()
            goal = self.state.new_goal(request.to_json())
            self.goals[goal.id] = goal
            try:
                return await self._fly_to(vehicle, goal, request)
            except (InputError, NoPathError, InsufficientBattery) as error:
                self._set_goal(goal, "rejected", str(error))
                raise
            except EcoFlightError as error:
                self._set_goal(goal, "failed", str(error))
                raise
            finally:
                self.planning = None

    async def _fly_to(self, vehicle: mavlink.Link, goal: GoalRecord, request: GoalRequest) -> dict:
        self.planning = {"goal_id": goal.id, "step": "reading the vehicle"}
        self._set_goal(goal, "planning")
        clearance_m, margin_m = self._keepout(request)
        state = await vehicle.state()
        self.home = state.home
        goal_m = request.goal_m
        if request.goal_geodetic is not None:
            lat, lon, alt_rel = request.goal_geodetic
            x, y, _ = maps.geodetic_to_enu(self.map, lat, lon, state.home[2])
            goal_m = (float(x), float(y), float(pipeline.height_m(self.map, state.home, alt_rel)))
        elif goal_m is None:  # home: the low-battery return
            goal_m = await self._in_worker(partial(
                pipeline.return_goal_m, self.map, state.home, clearance_m=clearance_m,
                margin_m=margin_m))
        flying = self._current_record(("started",))
        mission_id = self.state.new_mission_id()
        upload = pipeline.UploadRequest(
            map_path=self.config.map_path, goal_m=goal_m, url=self.config.url,
            speed=request.speed, end=request.end, reserve_pct=self.config.reserve_pct,
            wind=self.config.wind_mps, clearance_m=clearance_m, margin_m=margin_m,
            out=self.state.mission_out(mission_id), timeout_s=self.config.timeout_s)
        self.planning["step"] = "planning"
        started_s = time.perf_counter()
        prepared = await self._plan(state, upload)
        timings_s = {"planning": time.perf_counter() - started_s}
        record = MissionRecord(
            id=mission_id, goal_id=goal.id, flavour=prepared.mission.flavour,
            home=list(prepared.mission.home), goal_m=list(goal_m),
            start_m=list(prepared.start_m), waypoints_m=prepared.plan.waypoints_m.tolist(),
            items=items_to_json(prepared.mission.items),
            summary={"energy_j": round(prepared.energy_j, 1),
                     "duration_s": round(prepared.duration_s, 1),
                     "cruise_speed_mps": round(prepared.plan.cruise_speed_mps, 2),
                     "distance_m": round(prepared.plan.length_m, 1),
                     "mission_items": len(prepared.mission.items)},
            plan=_plan_json(prepared.mission))
        self.records[mission_id] = record
        self.state.save_mission(record)  # before anything reaches the vehicle
        goal.mission_id = mission_id
        self.state.save_goal(goal)

        def on_step(step: pipeline.Step) -> None:
            self.planning["step"] = step.detail

        try:
            result = await pipeline.deliver(vehicle, prepared, state, self.profile, upload,
                                            on_step, timings_s=timings_s, defer_signals=False)
        except EcoFlightError as error:
            self._set_mission(record, "failed", str(error))
            raise
        record.summary = result.summary()
        for other in self.records.values():
            if other is not record and other.status in _ACTIVE + ("planned",):
                self._set_mission(other, "superseded")
        self._set_mission(record, "verified")
        self._set_goal(goal, "verified")
        self.vehicle_mission = {"mission_id": record.id, "matches": True, "differences": []}
        started = False
        if flying is not None and not state.on_ground:
            # Replanned in flight: fly the new one now, from its first leg.
            await vehicle.start_mission(first_item=prepared.mission.first_flown_seq)
            started = True
        elif request.start_mission:
            await self._arm_and_start(vehicle)
            started = True
        if started:
            self._starting.add(record.id)
            self._set_mission(record, "started")
        return {"goal_id": goal.id, "mission_id": record.id, "started": started,
                "summary": record.summary}

    def _keepout(self, request: GoalRequest) -> tuple[float, float]:
        """The goal's clearance and margin (the daemon's where it asks for none), held to
        the map (BadRequest naming the key)."""
        clearance_m = self.config.clearance_m if request.clearance_m is None \
            else request.clearance_m
        margin_m = self.config.margin_m if request.margin_m is None else request.margin_m
        try:
            return check_keepout(self.map, clearance_m, margin_m, names=("clearance", "margin"))
        except InputError as error:
            raise BadRequest(str(error)) from None

    async def _plan(self, state: mavlink.VehicleState,
                    upload: pipeline.UploadRequest) -> pipeline.Prepared:
        """The daemon's one planning call, for goals and returns alike: `pipeline.prepare`
        in the planning worker."""
        return await self._in_worker(pipeline.prepare, self.map, self.profile, state, upload)

    async def _in_worker(self, function, *args):
        """Run `function(*args)` in the planning process; a crashed one is replaced."""
        try:
            return await asyncio.get_running_loop().run_in_executor(self._pool, function, *args)
        except BrokenProcessPool:
            self._pool = _planning_pool(self.config.keep_searches_mb)
            raise RuntimeError("the planning worker died; it was restarted") from None

    async def _arm_and_start(self, vehicle: mavlink.Link) -> None:
        def on_wait(line: str) -> None:
            if self.planning is not None:
                self.planning["step"] = line

        await vehicle.arm_and_start(progress=on_wait)

    async def start_mission(self, mission_id: str) -> dict:
        """Arm and start `mission_id`, which must be the mission the vehicle holds."""
        vehicle = self._require_link()
        record = self.records[mission_id]
        async with self._goal_lock:
            held = await vehicle.download_mission()
            differences = mavlink.compare_missions(record.mission_items(), held,
                                                   vehicle.flavour)
            if differences:
                raise MissionError(f"mission {mission_id} is not the one the vehicle holds "
                                   f"({differences[0]}); post its goal again.")
            await self._arm_and_start(vehicle)
            self._starting.add(record.id)
            self._set_mission(record, "started")
        return self._brief(record)

    async def clear_mission(self) -> dict:
        """Remove the mission from the vehicle."""
        vehicle = self._require_link()
        async with self._goal_lock:
            await vehicle.clear_mission()
            for record in self.records.values():
                if record.status in _ACTIVE + ("planned",):
                    self._set_mission(record, "cleared")
            self.vehicle_mission = None
        return {"cleared": True}

    # -- following a flight ------------------------------------------------

    async def _follow_flight(self, vehicle: mavlink.Link) -> None:
        """Note the end of a started mission; check its battery margin on the way.

        The end is what the vehicle says (as `link.Link.follow_mission` reads
        it): past the last item (PX4), or on it and landed and disarmed after
        having flown (ArduPilot stays on its last item). Landed and disarmed
        before that, the mission is "stopped" (a failsafe, an RTL, a pilot).
        """
        record = self._current_record(("started",))
        if record is None or self.progress is None:
            return
        current, total = self.progress
        record.progress = [current, total]
        if record.id in self._starting:
            if not (0 <= current < total):
                return  # the vehicle still reports the previous mission's end
            self._starting.discard(record.id)
        flight = self.flight
        if flight is not None and not flight.on_ground:
            self._airborne[record.id] = max(current, self._airborne.get(record.id, 0))
        # ArduPilot's current item does not stay put once it has disarmed on the ground:
        # the furthest item it reported in the air is what it flew to.
        furthest = self._airborne.get(record.id, current)
        down = (flight is not None and flight.on_ground and not flight.armed
                and (record.id in self._airborne or record.id in self._resumed))
        if total > 0 and (current >= total or (down and furthest >= total - 1)):
            self._set_mission(record, "completed")
            if self.low_battery and self.low_battery.get("mission_id") == record.id:
                self.low_battery["state"] = "returned"
                self._alert(f"mission {record.id}: the low-battery return ended on the ground.")
            return
        if down:
            self._set_mission(record, "stopped", f"the vehicle landed and disarmed at item "
                              f"{furthest} of {total}, before the end of the mission.")
            return
        if record.id in self._battery_handled or self._goal_lock.locked():
            return
        shortfall = self._battery_shortfall(record, current)
        if shortfall is not None:
            self._battery_handled.add(record.id)
            self._watch(self._low_battery(record, shortfall), f"low battery {record.id}")

    def _watch(self, action: Coroutine, name: str) -> asyncio.Task:
        """Run `action` as a task this service holds (so it is neither collected nor lost,
        and `stop` cancels it) and whose failure is logged, never dropped."""
        task = asyncio.create_task(action, name=name)
        self._watchers.add(task)

        def done(finished: asyncio.Task) -> None:
            self._watchers.discard(finished)
            if not finished.cancelled() and finished.exception() is not None:
                _log.error("the %s task failed", name, exc_info=finished.exception())
                self.alerts.append(f"the {name} task failed ({finished.exception()!r}); "
                                   "the log has the traceback.")

        task.add_done_callback(done)
        return task

    def _battery_shortfall(self, record: MissionRecord, current: int) -> str | None:
        """The InsufficientBattery sentence for the rest of `record`, or None if it fits."""
        charge = None if self.battery is None else self.battery.remaining_fraction
        if charge is None or self.position is None:
            return None
        x, y, _ = maps.geodetic_to_enu(self.map, *self.position[:3])
        position_m = (x, y, pipeline.height_m(self.map, tuple(record.home), self.position[3]))
        path_m = remaining_path_m(self.map, record, current, position_m)
        if len(path_m) < 2:
            return None
        speed = record.summary.get("cruise_speed_mps") or self.profile.max_speed_mps
        known = record.summary.get("vehicle_limits")
        limits = profile_limits(self.profile) if not known else VehicleLimits(**known)
        lands = record.mission_items()[-1].command == mav.MAV_CMD_NAV_LAND
        # As the vehicle will fly it (flight_model): the legs, then the landing if any.
        energy_j = mission_flight(path_m[:-1] if lands else path_m, speed, limits, self.model,
                                  self.config.wind_mps,
                                  land_to_z_m=float(path_m[-1][2]) if lands else None).energy_j
        try:
            battery_check(energy_j, self.profile, charge_fraction=min(max(charge, 0.0), 1.0),
                          reserve_pct=self.config.reserve_pct)
        except InsufficientBattery as error:
            return str(error)
        return None

    async def _low_battery(self, record: MissionRecord, shortfall: str) -> None:
        """The rest of `record` no longer fits the battery: do what --on-low-battery says.

        With "return", any failure of the planned return (no plan fits, the
        upload fails, a bug) ends in the autopilot's RTL, with the sentence why.
        """
        why = (f"mission {record.id}: the rest of the flight no longer fits the battery "
               f"({shortfall.rstrip('.')})")
        action = self.config.on_low_battery
        if action == "warn":
            self.low_battery = {"state": "warned", "reason": f"{why}; --on-low-battery warn: "
                                "the vehicle flies on."}
            self._alert(self.low_battery["reason"])
            return
        if action == "rtl":
            await self._rtl(f"{why}; --on-low-battery rtl")
            return
        self.low_battery = {"state": "planning the return", "reason": why}
        self._alert(f"{why}; planning the least-energy return home.")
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
            self._alert(f"returning home on mission {result['mission_id']}: "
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
        vehicle = self.link
        try:
            if vehicle is None:
                raise LinkError("the link is down")
            await vehicle.return_to_launch()
        except LinkError as error:
            self.low_battery = {"state": "rtl failed", "reason": f"{why}; and the RTL command "
                                f"failed: {str(error).rstrip('.')}."}
        else:
            self.low_battery = {"state": "rtl", "reason": f"{why}; RTL commanded."}
        self._alert(self.low_battery["reason"])

    # -- what the API shows ------------------------------------------------

    def status(self) -> dict:
        """The daemon's view now (JSON-ready)."""
        record = self._current_record(("planned",) + _ACTIVE)
        vehicle = {"home": None if self.home is None else dict(zip(("lat", "lon", "alt_amsl"),
                                                                   self.home)),
                   "position": None}
        if self.position is not None:
            lat, lon, alt, rel = self.position
            x, y, _ = maps.geodetic_to_enu(self.map, lat, lon, alt)
            z = (None if self.home is None
                 else round(float(pipeline.height_m(self.map, self.home, rel)), 2))
            vehicle["position"] = {"lat": lat, "lon": lon, "alt_amsl": alt, "alt_rel": rel,
                                   "local_m": [round(x, 2), round(y, 2), z]}
        if self.flight is not None:
            vehicle.update(armed=self.flight.armed, landed=self.flight.landed,
                           ground_speed_mps=round(self.flight.ground_speed_mps, 2))
        battery = {"remaining_pct": None, "voltage_v": None,
                   "capacity_wh": self.profile.battery_capacity_wh,
                   "reserve_pct": self.config.reserve_pct}
        if self.battery is not None:
            fraction = self.battery.remaining_fraction
            battery.update(remaining_pct=None if fraction is None else round(100 * fraction, 1),
                           voltage_v=self.battery.voltage_v)
        mission = None
        if record is not None:
            mission = self._brief(record)
            if self.progress is not None:
                current, total = self.progress
                mission["progress"] = {"current": current, "total": total,
                                       "finished": total > 0 and current >= total}
        return {
            "link": dict(self.link_status),
            "vehicle": vehicle,
            "battery": battery,
            "mission": mission,
            "vehicle_mission": self.vehicle_mission,
            "planning": self.planning,
            "low_battery": self.low_battery,
            "map": self.map_info,
            "goals": {"count": len(self.goals),
                      "last": None if not self.goals else self._goal_json(
                          next(reversed(self.goals.values())))},
            "alerts": list(self.alerts),
        }

    @staticmethod
    def _goal_json(goal: GoalRecord) -> dict:
        return {"id": goal.id, "status": goal.status, "mission_id": goal.mission_id,
                "error": goal.error, "request": goal.request}

    @staticmethod
    def _brief(record: MissionRecord) -> dict:
        return {"id": record.id, "goal_id": record.goal_id, "status": record.status,
                "created_utc": record.created_utc, "error": record.error,
                "summary": record.summary}

    def missions(self) -> list[dict]:
        return [self._brief(r) for r in self.records.values()]

    def mission(self, mission_id: str) -> dict | None:
        record = self.records.get(mission_id)
        if record is None:
            return None
        return {**self._brief(record), "goal_m": record.goal_m, "start_m": record.start_m,
                "waypoints_m": record.waypoints_m, "plan": record.plan}


def _plan_json(mission) -> dict:
    """The mission's QGroundControl .plan, as the JSON object the API returns."""
    return json.loads(plan_text(mission))


# -------------------------------------------------------------------------- program

def parse_listen(text: str) -> tuple[str, int]:
    """HOST:PORT (IPv4, [IPv6] or localhost) for --listen, or InputError."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    try:
        number = int(port)
        if host != "localhost":
            ipaddress.ip_address(host)
    except ValueError:
        sep = ""
    if not sep or not 0 <= number <= 65535:
        raise InputError(f"--listen takes HOST:PORT with an IP address (or localhost) and a "
                         f"port 0..65535, got {text!r}.")
    return host, number


def is_loopback(host: str) -> bool:
    return host == "localhost" or ipaddress.ip_address(host).is_loopback


def read_token(path: str) -> str:
    """The bearer token in `path` (one line), or InputError."""
    try:
        info = os.stat(path)
        token = Path(path).read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"--token-file {path} cannot be read "
                         f"({getattr(error, 'strerror', None) or error}).") from None
    if len(token) < 16 or any(c.isspace() for c in token):
        raise InputError(f"--token-file {path} must hold one token of at least 16 characters "
                         "without spaces.")
    if info.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        _log.warning("token file %s is readable by others; chmod 600 it", path)
    return token


def build_parser() -> ArgumentParser:
    from ecoflight_companion.cli.common import TIMEOUT_RANGE_S

    parser = ArgumentParser(
        prog="ecoflight-daemon",
        description="Serve least-energy missions for the vehicle on this companion computer: "
                    "an HTTP JSON API (see /v1/openapi.json) that plans, uploads and verifies.")
    add = parser.add_argument
    add("--connect", default=mavlink.DEFAULT_URL, metavar="URL",
        help=f"MAVSDK connection URL (default {mavlink.DEFAULT_URL}; e.g. "
             "udpin://127.0.0.1:14541 behind mavlink-router, serial:///dev/ttyAMA0:921600)")
    add("--map", required=True, metavar="FILE", help="obstacle map (.npz) with an origin")
    add("--profile", metavar="FILE|NAME", help=PROFILE_HELP)
    add("--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
        help=f"address of the HTTP API (default {DEFAULT_LISTEN}; a non-loopback address "
             "needs --token-file)")
    add("--state-dir", metavar="DIR",
        default=os.environ.get("STATE_DIRECTORY", "~/.local/state/ecoflight-daemon"),
        help="where goals and missions are kept (default $STATE_DIRECTORY, set by systemd, "
             "else ~/.local/state/ecoflight-daemon)")
    add("--token-file", metavar="FILE",
        help="file holding the bearer token every request must carry")
    add("--reserve", type=float, default=20.0, metavar="PCT",
        help="battery reserve in %% of capacity, 0 to below 100 (default 20)")
    add("--on-low-battery", choices=LOW_BATTERY_ACTIONS, default="return",
        help="when the rest of a flight no longer fits the battery above the reserve: "
             "return (default: plan, upload and fly the least-energy way home; the "
             "autopilot's RTL only if none fits or it fails), rtl (the autopilot's RTL at "
             "once) or warn (status and log only)")
    add_keepout_options(parser)
    add("--wind", default="0,0", metavar="E,N",
        help="wind (east, north) in m/s, blowing to, below the profile's top speed; planned "
             "with (default 0,0)")
    add("--timeout", type=float, default=10.0, metavar="S",
        help="seconds to wait for the autopilot and for each answer, "
             f"{TIMEOUT_RANGE_S[0]:g} to {TIMEOUT_RANGE_S[1]:g} (default 10)")
    add("--keep-searches", type=float, default=DEFAULT_KEEP_SEARCHES_MB, metavar="MB",
        help="memory for the search trees the planner keeps so that replans reuse them, "
             f"0 to {MAX_KEEP_SEARCHES_MB:g} MB (default {DEFAULT_KEEP_SEARCHES_MB:g}; the "
             "bundled city's take about 70 MB, a 2 km city's about 600 MB)")
    add("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return parser


async def serve(config: Config, host: str, port: int, token: str | None) -> None:
    """Run the service and its API until SIGTERM or SIGINT; SIGHUP reloads the map."""
    service = Service(config)
    await service.start()
    runner = web.AppRunner(make_app(service, token=token), access_log=None)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port)
        try:
            await site.start()
        except OSError as error:
            raise InputError(f"cannot listen on {host}:{port} ({error.strerror}).") from None
        _log.info("listening on http://%s:%d (state dir %s)", host, port, config.state_dir)
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        loop.add_signal_handler(signal.SIGTERM, stop.set)
        loop.add_signal_handler(signal.SIGINT, stop.set)
        loop.add_signal_handler(signal.SIGHUP, service.reload_map)
        await stop.wait()
    finally:
        await runner.cleanup()
        await service.stop()


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    host, port = parse_listen(args.listen)
    token = None if args.token_file is None else read_token(args.token_file)
    if token is None and not is_loopback(host):
        raise InputError(f"refusing to listen on {host}, which is not loopback, without "
                         "--token-file: anyone on that network could fly the vehicle.")
    # Every option, the profile and the wind against it, before the service starts.
    check_timeout(args.timeout)
    check_reserve(args.reserve)
    check_range(args.keep_searches, "--keep-searches", "MB", 0.0, MAX_KEEP_SEARCHES_MB)
    check_url(args.connect)
    wind = tuple(parse_floats(args.wind, "--wind", 2))
    check_wind(wind, default_profile() if args.profile is None else load_profile(args.profile))
    config = Config(url=args.connect, map_path=Path(args.map),
                    state_dir=Path(args.state_dir).expanduser(),
                    profile_path=None if args.profile is None else Path(args.profile),
                    reserve_pct=args.reserve, on_low_battery=args.on_low_battery,
                    timeout_s=args.timeout, wind_mps=wind, clearance_m=args.clearance,
                    margin_m=args.margin, keep_searches_mb=args.keep_searches)
    asyncio.run(serve(config, host, port, token))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: 0 after SIGTERM, 2 on bad options, map or state dir."""
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
