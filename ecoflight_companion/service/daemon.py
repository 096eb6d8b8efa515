"""The planner as a service on the drone's companion computer (ecoflight-daemon;
its command line is `ecoflight_companion.cli.daemon`).

One `Service` holds one MAVSDK link (reconnected with backoff when it drops:
`supervisor`), the map (loaded once; SIGHUP reloads it and keeps the old one
if the new one is bad), the state dir (`state.Ledger`) and a one-process
planning pool (`worker`), so a plan never blocks the event loop. Its parts
share one `context.Context`:

- `supervisor.LinkSupervisor`: the link, the telemetry, the check that the
  vehicle holds the mission we last gave it;
- `goals.GoalWorkflow`: every goal through the one upload flow,
  `prepare.prepare` then `upload_flow.deliver`, on the held link; start, clear;
- `flight_watch.FlightWatch`: a started mission followed to its end, and the
  --on-low-battery policy when the rest of it no longer fits the battery;
- `status`: what GET /v1/status and the mission routes show.

The HTTP API (`api.make_app(service)`) talks to it through
`api.ServiceProtocol`. This module is an edge: it does I/O and holds no physics.
"""

from __future__ import annotations

import asyncio
import logging
import os

from ecoflight_companion import maps
from ecoflight_companion.checks import check_keepout
from ecoflight_companion.energy import energy_model
from ecoflight_companion.energy.profile import load_profile_or_default
from ecoflight_companion.errors import InputError, MapError
from ecoflight_companion.service.api import GoalRequest
from ecoflight_companion.service.context import Config, Context, VehicleView
from ecoflight_companion.service.flight_watch import FlightWatch
from ecoflight_companion.service.goals import GoalWorkflow
from ecoflight_companion.service.state import Ledger, StateDir, utc_now
from ecoflight_companion.service.status import mission_brief, mission_json, status_json
from ecoflight_companion.service.supervisor import LinkSupervisor
from ecoflight_companion.service.worker import PlanningWorker

_log = logging.getLogger("ecoflight.daemon")


def load_flyable_map(path: str | os.PathLike) -> maps.ObstacleMap:
    """maps.load, refusing a map without an origin (it cannot become a mission).

    Raises
    ------
    MapError
        The file is not a map, or the map has no origin.
    """
    obstacle_map = maps.load(path)
    if obstacle_map.origin is None:
        raise MapError(f"{path}: the map has no 'origin' (lat_deg, lon_deg, alt_amsl_m), "
                       "so missions cannot be made on it; add one.")
    return obstacle_map


class Service:
    """The daemon: its parts wired together, started and stopped;
    `api.make_app(service)` serves it.

    Parameters
    ----------
    config : Config

    Raises
    ------
    MapError, ProfileError, InputError
        A bad map, profile or state dir: the daemon does not start.

    Example
    -------
    (inside a coroutine, with a vehicle to connect to: not run as a doctest)

    >>> service = Service(Config(url="udpin://0.0.0.0:14540", map_path=Path("city.npz"),
    ...                          state_dir=Path("state")))         # doctest: +SKIP
    >>> await service.start()                                       # doctest: +SKIP
    >>> service.status()["link"]["up"]                              # doctest: +SKIP
    True
    """

    def __init__(self, config: Config) -> None:
        obstacle_map = load_flyable_map(config.map_path)
        check_keepout(obstacle_map, config.clearance_m, config.margin_m)
        profile = load_profile_or_default(config.profile_path)
        self.context = Context(config=config, map=obstacle_map, profile=profile,
                               model=energy_model("rotorcraft", profile),
                               ledger=Ledger(StateDir(config.state_dir)),
                               vehicle=VehicleView(config.url))
        self.map_info = self._map_info()
        self.worker = PlanningWorker(config.keep_searches_mb)
        self.goals = GoalWorkflow(self.context, self.worker)
        self.watch = FlightWatch(self.context, self.goals.submit)
        self.supervisor = LinkSupervisor(self.context, on_poll=self.watch.follow)
        self._tasks: list[asyncio.Task] = []

    # -- life cycle --------------------------------------------------------

    async def start(self) -> None:
        """Start the planning worker and the link supervisor."""
        await self.worker.start()
        self._tasks.append(asyncio.create_task(self.supervisor.run(), name="link"))

    async def stop(self) -> None:
        """Stop the supervisor and any low-battery action, close the link, stop the worker."""
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, self.watch.stop(), return_exceptions=True)
        vehicle = self.context.vehicle.link
        if vehicle is not None:
            await vehicle.close()
            self.context.vehicle.link = None
        self.worker.stop()

    def reload_map(self) -> bool:
        """Load the map file again (SIGHUP); a bad file is refused and the old map kept."""
        config = self.context.config
        try:
            new_map = load_flyable_map(config.map_path)
            check_keepout(new_map, config.clearance_m, config.margin_m)
        except InputError as error:
            self.context.alerts.add(f"map reload refused, the previous map is kept: {error}")
            return False
        self.context.map = new_map
        self.map_info = self._map_info()
        _log.info("map reloaded from %s (%d x %d cells)", config.map_path,
                  new_map.nx, new_map.ny)
        return True

    def _map_info(self) -> dict:
        m = self.context.map
        return {"file": str(self.context.config.map_path), "nx": m.nx, "ny": m.ny,
                "nz": m.nz, "resolution_m": m.resolution, "origin": list(m.origin),
                "loaded_utc": utc_now()}

    # -- what the API calls (api.ServiceProtocol) ---------------------------

    async def submit_goal(self, request: GoalRequest) -> dict:
        """Plan to the goal from where the vehicle is, upload, verify, maybe start
        (goals.GoalWorkflow.submit)."""
        return await self.goals.submit(request)

    async def start_mission(self, mission_id: str) -> dict:
        """Arm and start `mission_id`, which must be the mission the vehicle holds."""
        return await self.goals.start_mission(mission_id)

    async def clear_mission(self) -> dict:
        """Remove the mission from the vehicle."""
        return await self.goals.clear_mission()

    def status(self) -> dict:
        """The daemon's view now (JSON-ready)."""
        return status_json(self.context, map_info=self.map_info,
                           planning=self.goals.planning, low_battery=self.watch.low_battery)

    def missions(self) -> list[dict]:
        return [mission_brief(r) for r in self.context.ledger.records.values()]

    def mission(self, mission_id: str) -> dict | None:
        record = self.context.ledger.records.get(mission_id)
        return None if record is None else mission_json(record)


__all__ = ["Service", "load_flyable_map"]
