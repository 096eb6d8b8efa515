"""Flying the uploaded mission: ready to arm, arm and start, RTL, and following it to its end.

`FlightControl` (``link.flight``) commands one vehicle through its `Link`:
it waits for the pre-arm checks, arms (quoting the autopilot's own reason
when refused), starts the mission and follows it to the end the vehicle
reports, recording a `FlightReport`.

This module is an edge: it does I/O and holds no physics.
"""

from __future__ import annotations

import asyncio
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ecoflight_companion.errors import LinkError
from ecoflight_companion.vehicle.mission_item import MissionItem, first_flown_seq

if TYPE_CHECKING:  # link.py builds a FlightControl: a run-time import would be circular
    from ecoflight_companion.vehicle.link import Battery, FlightState, Link

_PREARM_CHECK = 1 << 28  # MAV_SYS_STATUS_PREARM_CHECK
# EKF_STATUS_REPORT flags (ArduPilot): an absolute horizontal position, and not the
# constant-position mode it holds before GPS is in use. Its pre-arm bit is healthy
# seconds before that, and AUTO is refused until then.
_EKF_POS_HORIZ_ABS, _EKF_CONST_POS_MODE = 16, 128
# STATUSTEXTs that give a reason for a refusal (ArduPilot "PreArm: ...", "Arm: ...";
# PX4 "Preflight Fail: ...", "Arming denied: ...").
_REFUSAL = re.compile(r"prearm|pre-arm|preflight|arm(ing)?\b.*(denied|fail|refus)|^arm:",
                      re.IGNORECASE)


@dataclass(frozen=True)
class TrackPoint:
    """One sample of a flown track: seconds since the arm command, where, how fast."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_m: float
    ground_speed_mps: float
    climb_mps: float


@dataclass(frozen=True)
class FlightReport:
    """How a flown mission went: the items the vehicle passed, in order, and its track.

    duration_s and the track's t_s are on the vehicle's clock where it sends
    one (GLOBAL_POSITION_INT.time_boot_ms), else the wall's; wall_s is the
    wall-clock time the flight took.
    """

    items_reached: tuple[int, ...]
    duration_s: float
    battery_start: Battery
    battery_end: Battery
    track: tuple[TrackPoint, ...] = ()
    wall_s: float | None = None


def _distance_m(item: MissionItem, state: FlightState) -> float:
    """Horizontal distance from the vehicle to a positional item (equirectangular: metres
    apart, not kilometres, so the flat-earth error is far below a GPS's)."""
    lat_deg = item.x / 1e7
    north_m = (state.position[0] - lat_deg) * 111_320.0
    east_m = (state.position[1] - item.y / 1e7) * 111_320.0 * math.cos(math.radians(lat_deg))
    return math.hypot(north_m, east_m)


class FlightControl:
    """Arm, start, return and follow the mission of one vehicle (``link.flight``).

    Every method takes ``timeout_s`` (default: the link's) and raises
    LinkError naming the URL when what it waits for does not arrive.
    """

    def __init__(self, link: Link):
        self._link = link
        self._session = link.session

    def _refusal_reason(self, since_s: float) -> str:
        """The autopilot's own latest reason since `since_s` ("PreArm: ..."), or ''."""
        texts = self._session.status_texts(since_s) or self._session.status_texts()
        reasons = [t for t in texts if _REFUSAL.search(t)]
        return (reasons or texts or [""])[-1]

    async def wait_ready_to_arm(self, timeout_s: float | None = None,
                                progress: Callable[[str], None] | None = None) -> bool:
        """Wait until the autopilot says it may be armed (SYS_STATUS pre-arm checks, as
        MAVSDK's health.is_armable reads them); True if it did within the timeout.

        `progress` gets a line every few seconds with the autopilot's latest
        reason ("PreArm: EKF3 waiting for GPS config data"). Not ready in
        time is not an error here: the arm command has the last word, and its
        refusal carries the reason.
        """
        timeout_s = self._session.timeout(timeout_s)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        said = -math.inf
        while True:
            if await self._ready_to_arm(timeout_s):
                return True
            now = loop.time()
            if now >= deadline:
                return False
            if progress is not None and now - said >= 5.0:
                reason = self._refusal_reason(now - 10.0)
                progress("waiting for the vehicle to be ready to arm"
                         + (f" (it says: {reason})" if reason else ""))
                said = now
            await asyncio.sleep(0.5)

    async def _ready_to_arm(self, timeout_s: float | None) -> bool:
        """SYS_STATUS's pre-arm check bit where the vehicle reports it, else MAVSDK's
        health (which for ArduPilot stays False though its checks pass); and,
        where the vehicle reports its EKF (ArduPilot), a position from GPS."""
        ekf = self._session.last_message("EKF_STATUS_REPORT")
        if ekf is not None and (not ekf.get("flags", 0) & _EKF_POS_HORIZ_ABS
                                or ekf.get("flags", 0) & _EKF_CONST_POS_MODE):
            return False
        status = self._session.last_message("SYS_STATUS")
        if status is not None and status.get("onboard_control_sensors_present", 0) & _PREARM_CHECK:
            return bool(status.get("onboard_control_sensors_health", 0) & _PREARM_CHECK)
        health = await self._session.call(self._session.telemetry.health(), "the health report",
                                          timeout_s)
        return bool(health.is_armable)

    async def arm_and_start(self, timeout_s: float | None = None,
                            progress: Callable[[str], None] | None = None) -> None:
        """Wait (up to the timeout) until the vehicle is ready, arm, start the mission.

        Raises
        ------
        LinkError
            The arm or the mission start refused; the message quotes the
            autopilot's own reason (its latest STATUSTEXT, "PreArm: ...").
        """
        loop = asyncio.get_running_loop()
        asked_s = loop.time()
        ready = await self.wait_ready_to_arm(timeout_s, progress)
        try:
            await self._session.call(self._session.action.arm(), "the arm command", timeout_s)
        except LinkError as error:
            await asyncio.sleep(0.5)  # the reason follows the refusal within a few frames
            reason = self._refusal_reason(asked_s)
            waited = "" if ready else (f" after waiting {self._session.timeout(timeout_s):g} s "
                                       "for it to be ready")
            raise LinkError(f"{str(error).rstrip('.')}{waited}"
                            + (f"; the autopilot says: {reason!r}." if reason else ".")) from None
        await self.start_mission(timeout_s, first_item=0)

    async def start_mission(self, timeout_s: float | None = None, *,
                            first_item: int | None = None) -> None:
        """Fly the uploaded mission now, from `first_item` if given (MISSION_SET_CURRENT).

        For a mission replaced in flight give the first new leg: ArduPilot
        otherwise resumes at its old index in the new list.
        """
        mission_raw = self._session.mission_raw
        if first_item is not None:
            await self._session.call(mission_raw.set_current_mission_item(first_item),
                                     f"setting the current mission item to {first_item}",
                                     timeout_s)
        await self._session.call(mission_raw.start_mission(), "the mission start", timeout_s)

    async def return_to_launch(self, timeout_s: float | None = None) -> None:
        """Command RTL (the vehicle flies home and lands by its own rules)."""
        await self._session.call(self._session.action.return_to_launch(),
                                 "the return-to-launch command", timeout_s)

    async def mission_progress(self, timeout_s: float | None = None) -> tuple[int, int]:
        """(current item, item count) as MAVSDK last heard it (MISSION_CURRENT).

        The count is 0 until MAVSDK has transferred or been told of a mission.
        MAVSDK reports current == count once the last item is reached, which
        PX4 says and ArduPilot does not: its current item stays on the last
        one (see `follow_mission`).
        """
        progress = await self._session.call(self._session.mission_raw.mission_progress(),
                                            "the mission progress", timeout_s)
        return int(progress.current), int(progress.total)

    async def follow_mission(
        self,
        items: Sequence[MissionItem],
        on_item: Callable[[int, int], None] | None = None,
        *,
        until_landed: bool = True,
        timeout_s: float = 600.0,
        sample_s: float = 0.25,
        on_wait: Callable[[str], None] | None = None,
    ) -> FlightReport:
        """Arm, start the uploaded `items` and follow them to the end the vehicle reports.

        The end is what the vehicle says, never the item count alone: with
        `until_landed`, the vehicle has been in the air, is on its last item
        (or past it) and reports itself landed (EXTENDED_SYS_STATE) and
        disarmed; otherwise (a mission ending in a loiter) it has reached the
        last item, or holds within 3 m of it. A vehicle that lands and
        disarms before its last item ends the flight with a LinkError.

        Parameters
        ----------
        items : sequence of MissionItem
            The mission the vehicle holds (as uploaded).
        on_item : callable(current, total), optional
            Called each time the vehicle moves on to another item.
        until_landed : bool
            The mission ends on the ground (LAND, RTL).
        timeout_s : float
            For the whole flight, from the arm command.
        sample_s : float
            Period of the recorded track (wall seconds).
        on_wait : callable(str), optional
            Lines while waiting for the vehicle to be ready to arm.

        Returns
        -------
        FlightReport
            The items passed in order, the duration, the battery just before
            arming and just after the end, and the track.

        Raises
        ------
        LinkError
            Arming or starting refused (with the autopilot's reason), the
            vehicle down before the mission's end, or the end not reached
            within timeout_s.
        """
        link = self._link
        loop = asyncio.get_running_loop()
        count = len(items)
        last_seq = count - 1
        battery_start = await link.battery(fresh=True)
        await link.request_rates()
        await self.arm_and_start(progress=on_wait)
        # The vehicle's clock where it sends one (a SITL's runs faster than the wall's).
        on_vehicle_clock = link.vehicle_time_s() is not None

        def clock() -> float:
            return link.vehicle_time_s() if on_vehicle_clock else loop.time()

        started, started_wall = clock(), loop.time()
        reached: list[int] = []
        track: list[TrackPoint] = []
        airborne = False
        current = -1
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    progress, _total = await self.mission_progress()
                    state = await link.flight_state()
                    now = clock() - started
                    track.append(TrackPoint(now, *state.position, state.relative_alt_m,
                                            state.ground_speed_mps, state.climb_mps))
                    # Only forwards: ArduPilot's current item moves once it has disarmed.
                    if progress > current:
                        reached.extend(range(max(current, 0), min(progress, count)))
                        current = progress
                        if on_item is not None:
                            on_item(current, count)
                    airborne = airborne or not state.on_ground
                    on_last = current >= last_seq
                    if until_landed and airborne and state.on_ground and not state.armed:
                        if not on_last:
                            raise LinkError(
                                f"the vehicle at {link.url} landed and disarmed at item "
                                f"{current} of {count}, before the end of its mission.")
                        break
                    if not until_landed and airborne and (
                            current >= count
                            or (on_last and _distance_m(items[last_seq], state) < 3.0)):
                        break
                    await asyncio.sleep(sample_s)
        except TimeoutError:
            raise LinkError(
                f"the mission at {link.url} did not end within {timeout_s:g} s "
                f"(at item {current} of {count}).") from None
        reached.extend(range(max(current, 0), count))
        first_seq = first_flown_seq(link.flavour)  # ArduPilot's item 0 is home
        return FlightReport(
            items_reached=tuple(seq for seq in dict.fromkeys(reached) if seq >= first_seq),
            duration_s=clock() - started, battery_start=battery_start,
            battery_end=await link.battery(fresh=True), track=tuple(track),
            wall_s=loop.time() - started_wall)


__all__ = ["TrackPoint", "FlightReport", "FlightControl"]
