"""The daemon's link supervision: connect to the vehicle, reconnect with backoff when
the link drops, poll its telemetry, and after each connection put an interrupted
upload right and check that the vehicle holds the mission we last gave it.

What it learns goes into the context's `VehicleView`; on each good poll it
calls `on_poll(link)` (the flight watch). This module is an edge: it does I/O
and holds no physics.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable

from ecoflight_companion.errors import EcoFlightError, LinkError
from ecoflight_companion.service import restore
from ecoflight_companion.service.context import Context
from ecoflight_companion.service.state import ACTIVE_STATES
from ecoflight_companion.vehicle import link
from ecoflight_companion.vehicle.mission_transfer import compare_missions

BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0)  # waits between reconnection attempts, then the last
POLL_S = 0.5  # telemetry poll period
LOST_AFTER_FAILURES = 2  # consecutive failed polls (no heartbeat, no answer): link down
_log = logging.getLogger("ecoflight.daemon")


class LinkSupervisor:
    """Hold one link to the vehicle for as long as `run` runs.

    Parameters
    ----------
    context : Context
        Its `vehicle` view is written here; `config.url` and `config.timeout_s`
        say where and how long to wait.
    on_poll : async callable(link.Link)
        Called after every poll that answered.

    Example
    -------
    (inside a coroutine, with a vehicle to connect to: not run as a doctest)

    >>> supervisor = LinkSupervisor(context, on_poll=watch.follow)  # doctest: +SKIP
    >>> task = asyncio.create_task(supervisor.run())                 # doctest: +SKIP
    """

    def __init__(self, context: Context,
                 on_poll: Callable[[link.Link], Awaitable[None]]) -> None:
        self.context = context
        self.on_poll = on_poll

    async def run(self) -> None:
        """Connect, serve the link until it goes silent, reconnect; until cancelled."""
        config, view = self.context.config, self.context.vehicle
        attempt = 0
        while True:
            try:
                vehicle = await link.connect(config.url, timeout_s=config.timeout_s)
            except LinkError as error:
                view.link_status["last_error"] = str(error)
                await asyncio.sleep(BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)])
                attempt += 1
                continue
            attempt = 0
            try:
                await self._serve(vehicle)
            except Exception:  # a bug must not end the supervision: log it, reconnect
                _log.exception("the link supervisor failed; reconnecting")
            finally:
                view.forget()
                # A goal may still be finishing on this link (its own timeouts end it).
                async with self.context.goal_lock:
                    await vehicle.close()

    async def _serve(self, vehicle: link.Link) -> None:
        """Hold one connected link until it goes silent."""
        config, view = self.context.config, self.context.vehicle
        try:
            await vehicle.request_rates()
            view.home = await vehicle.home()
        except LinkError as error:
            view.link_status["last_error"] = str(error)
            return
        view.link = vehicle
        view.link_status.update(up=True, flavour=vehicle.flavour, last_error=None,
                                connects=view.link_status["connects"] + 1)
        _log.info("link up: %s autopilot at %s", vehicle.flavour, config.url)
        await self._repair_interrupted(vehicle)
        await self.check_vehicle_mission(vehicle)
        silent = 0
        while silent < LOST_AFTER_FAILURES:
            try:
                # The reads below may answer from MAVSDK's cache: the heartbeat says alive.
                if not await vehicle.is_connected():
                    raise LinkError(f"no heartbeat from {config.url}.")
                view.flight = await vehicle.flight_state(timeout_s=2.0)
                view.battery = await vehicle.battery(timeout_s=2.0)
                view.progress = await vehicle.flight.mission_progress(timeout_s=2.0)
                silent = 0
            except LinkError as error:
                silent += 1
                view.link_status["last_error"] = str(error)
                await asyncio.sleep(POLL_S)
                continue
            await self.on_poll(vehicle)
            await asyncio.sleep(POLL_S)
        view.link_status["drops"] += 1
        self.context.alerts.add(f"the link to {config.url} went silent; reconnecting.")

    async def _repair_interrupted(self, vehicle: link.Link) -> None:
        """An upload of ours cut short (the daemon killed mid-transfer): leave the vehicle
        with a known mission, before anything else reads it."""
        try:
            said = await restore.repair_interrupted(
                vehicle, self.context.ledger.state.missions_dir,
                timeout_s=self.context.config.timeout_s)
        except EcoFlightError as error:
            said = [str(error)]
        for sentence in said:
            self.context.alerts.add(sentence)

    async def check_vehicle_mission(self, vehicle: link.Link) -> None:
        """After (re)connecting: does the vehicle still hold the mission we last gave it?

        A mission still "planned" (the daemon stopped during its upload) becomes
        "verified" if the vehicle holds it, else "interrupted", and its goal with it.
        """
        ledger, view = self.context.ledger, self.context.vehicle
        record = ledger.current(("planned",) + ACTIVE_STATES)
        if record is None:
            view.mission = None
            return
        try:
            held = await vehicle.missions.download()
        except LinkError as error:
            view.mission = {"mission_id": record.id, "matches": None,
                            "differences": [str(error)]}
            return
        differences = compare_missions(record.mission_items(), held, vehicle.flavour)
        view.mission = {"mission_id": record.id, "matches": not differences,
                        "differences": differences[:5]}
        if record.status == "planned":
            goal = ledger.goals.get(record.goal_id)
            if differences:
                ledger.set_mission(record, "interrupted")
                if goal is not None:
                    ledger.set_goal(goal, "interrupted", "the daemon stopped during the upload "
                                    "and the vehicle does not hold the mission; post it again.")
            else:
                ledger.set_mission(record, "verified")
                if goal is not None:
                    ledger.set_goal(goal, "verified")
        if differences:
            self.context.alerts.add(f"the vehicle does not hold mission {record.id} "
                                    f"({'; '.join(differences[:2])}).")


__all__ = ["LinkSupervisor", "BACKOFF_S", "POLL_S", "LOST_AFTER_FAILURES"]
