"""The mission on the vehicle: download, upload and clear it, and check what it holds.

`MissionTransfer` (``link.missions``) moves a mission over a `MavsdkSession`
with MAVSDK's ``mission_raw``. A transfer cut short by the link is started
again while its budget lasts; a refusal by the vehicle is final at once.

`compare_missions` says whether a mission read back means the same as the one
sent: autopilots echo frames in their non-INT form, drop the ``current`` flag,
round through float32 (or centimetres), and ArduPilot replaces item 0 with its
own home.

This module is an edge: it does I/O and holds no physics.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable, Sequence

from mavsdk.asyncio.exceptions import MavsdkError
from mavsdk.asyncio.plugins.mission_raw import MissionItem as MavsdkItem
from mavsdk.asyncio.plugins.mission_raw import MissionPlan

from ecoflight_companion.errors import LinkError
from ecoflight_companion.vehicle.mavsdk_session import MavsdkSession, NoAnswer, result_name
from ecoflight_companion.vehicle.mission_item import MISSION_ITEM_FIELDS, MissionItem, first_flown_seq

#: A mission transfer (download or upload) that fails for want of an answer is started
#: again while it has taken less than this many timeouts in all: MAVSDK retries each
#: message a few times, which 20-30 % packet loss can exhaust.
TRANSFER_ATTEMPTS = 3

# MAVSDK results of a transfer cut short by the link, not refused by the vehicle: a lost
# answer (TIMEOUT), the vehicle still busy with an earlier try (ArduPilot DENIED to a
# download, PX4 ERROR to a new MISSION_COUNT), its timeout of that try (CANCELLED), an
# item repeated after a lost request (INVALID_SEQUENCE), or MAVSDK's own BUSY.
_TRANSIENT_DOWNLOAD = {"TIMEOUT", "DENIED", "PROTOCOL_ERROR", "TRANSFER_CANCELLED",
                       "INVALID_SEQUENCE", "BUSY", "UNKNOWN"}
_TRANSIENT_UPLOAD = {"TIMEOUT", "PROTOCOL_ERROR", "TRANSFER_CANCELLED", "INVALID_SEQUENCE",
                     "BUSY", "UNKNOWN"}
_MAV_MISSION_OPERATION_CANCELLED = 15

# MAV_FRAME pairs that mean the same position: the non-INT and INT form.
_SAME_FRAME = {0: 0, 5: 0, 3: 3, 6: 3, 10: 10, 11: 10}
# Commands whose x, y, z are a position; for the others (DO_CHANGE_SPEED, RTL, ...)
# frame and x, y, z carry nothing, and autopilots echo whatever frame they like.
_POSITIONAL_COMMANDS = {16, 17, 18, 19, 21, 22, 31, 82, 84, 85}
# Params ArduCopter stores per command (AP_Mission::mavlink_int_to_mission_cmd packs
# each command into a few bytes); the rest come back 0. Unlisted commands keep all four.
_ARDUPILOT_KEPT_PARAMS = {16: (1,), 17: (3,), 19: (1, 3), 20: (), 21: (1,), 22: (1,),
                          177: (1, 2), 178: (1, 2, 3)}
_ALT_TOLERANCE_M = 0.01  # ArduPilot stores altitudes in centimetres


def to_mavsdk(item: MissionItem) -> MavsdkItem:
    """Our MissionItem as a MAVSDK mission_raw item (same fields, MISSION_ITEM_INT)."""
    return MavsdkItem(**{name: getattr(item, name) for name in MISSION_ITEM_FIELDS})


def from_mavsdk(item: MavsdkItem) -> MissionItem:
    """A MAVSDK mission_raw item as our MissionItem."""
    return MissionItem(**{name: getattr(item, name) for name in MISSION_ITEM_FIELDS})


def _same_float(a: float, b: float, tolerance: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    # float32 keeps ~7 significant digits: compare at that precision.
    return abs(a - b) <= max(tolerance, 1e-6 * max(abs(a), abs(b)))


def item_differences(sent: MissionItem, received: MissionItem, flavour: str = "px4") -> list[str]:
    """The fields in which `received` means something other than `sent`.

    Equal meaning: the ``current`` flag is ignored (autopilots drop it or set
    it on the item being flown); a frame equals its INT twin (3 == 6, 0 == 5,
    10 == 11); frame, x, y, z count only for commands with a position; floats
    are equal within float32 rounding, and z within a centimetre; NaN equals
    NaN. For ArduPilot, only the params it stores for the command are compared.

    Parameters
    ----------
    sent, received : MissionItem
        The item uploaded and the item read back at the same sequence number.
    flavour : "px4" or "ardupilot"

    Returns
    -------
    list of str
        One "field: sent != received" text per differing field; empty if equal.

    Example
    -------
    >>> from ecoflight_companion.vehicle.mission_item import mission_item
    >>> a = mission_item(16, frame=6, current=1, param2=2.0, param4=float("nan"),
    ...                  x=1, y=2, z=30.0)
    >>> b = mission_item(16, frame=3, x=1, y=2, z=30.001)
    >>> item_differences(a, b, "ardupilot")
    []
    """
    differences = []

    def check(name: str, same: bool) -> None:
        if not same:
            differences.append(f"{name}: {getattr(sent, name)!r} != {getattr(received, name)!r}")

    command = int(sent.command)
    check("command", command == int(received.command))
    check("autocontinue", bool(sent.autocontinue) == bool(received.autocontinue))
    check("mission_type", int(sent.mission_type) == int(received.mission_type))
    kept = (1, 2, 3, 4)
    if flavour == "ardupilot":
        kept = _ARDUPILOT_KEPT_PARAMS.get(command, kept)
    for k in kept:
        name = f"param{k}"
        check(name, _same_float(float(getattr(sent, name)), float(getattr(received, name)), 0.0))
    if command in _POSITIONAL_COMMANDS:
        check("frame", _SAME_FRAME.get(int(sent.frame), sent.frame)
              == _SAME_FRAME.get(int(received.frame), received.frame))
        check("x", int(sent.x) == int(received.x))
        check("y", int(sent.y) == int(received.y))
        check("z", _same_float(float(sent.z), float(received.z), _ALT_TOLERANCE_M))
    return differences


def compare_missions(
    sent: Sequence[MissionItem], received: Sequence[MissionItem], flavour: str
) -> list[str]:
    """Every way in which the mission read back differs in meaning from the one sent.

    Parameters
    ----------
    sent, received : sequence of MissionItem
        The mission uploaded and the mission downloaded afterwards.
    flavour : "px4" or "ardupilot"
        ArduPilot overwrites item 0 with its own home position, so item 0 is
        compared only by its presence there.

    Returns
    -------
    list of str
        One sentence fragment per difference ("item 3 z: 30.0 != 31.0"); an
        empty list when the vehicle holds the mission that was sent.

    Example
    -------
    >>> from ecoflight_companion.vehicle.mission_item import mission_item
    >>> items = [mission_item(16, frame=6, current=1, param2=2.0, param4=float("nan"),
    ...                       x=1, y=2, z=30.0)]
    >>> compare_missions(items, items, "px4")
    []
    """
    if len(sent) != len(received):
        return [f"the vehicle holds {len(received)} items, {len(sent)} were sent"]
    skip = first_flown_seq(flavour)
    return [
        f"item {index} {difference}"
        for index, (a, b) in enumerate(zip(sent, received, strict=True))
        if index >= skip
        for difference in item_differences(a, b, flavour)
    ]


async def _retry_while_unanswered(attempt: Callable[[float], Awaitable], budget_s: float,
                                  pause_s: float = 0.5):
    """`attempt(seconds left)`, again after a `NoAnswer` while `budget_s` lasts (at least
    once); a refusal ends it at once. The pause lets a lossy link's stragglers land."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + budget_s
    number = 0
    while True:
        number += 1
        try:
            return await attempt(max(deadline - loop.time(), 0.1))
        except NoAnswer as error:
            if loop.time() + pause_s >= deadline:
                message = str(error).rstrip(".")
                raise LinkError(f"{message}, {number} attempts in {budget_s:g} s." if number > 1
                                else f"{message}.") from None
        await asyncio.sleep(pause_s)


class MissionTransfer:
    """The mission on one vehicle: `download`, `upload`, `clear` (``link.missions``).

    Every method takes ``timeout_s`` (default: the session's) and raises
    LinkError naming the URL when what it waits for does not arrive.
    """

    def __init__(self, session: MavsdkSession):
        self._session = session

    async def download(self, timeout_s: float | None = None, *,
                       budget_s: float | None = None) -> list[MissionItem]:
        """The mission the vehicle holds now (for ArduPilot, item 0 is its home).

        A transfer cut short by the link (MAVSDK's TIMEOUT after its own
        retries, or the vehicle still busy with an earlier transfer: see
        _TRANSIENT_DOWNLOAD) is started again until `budget_s` (default
        TRANSFER_ATTEMPTS x timeout_s) is spent; a refusal is final.
        """
        mission_raw = self._session.mission_raw

        async def download_once(left_s: float) -> list[MissionItem]:
            try:
                items = await self._session.call(
                    mission_raw.download_mission(), "the mission download", left_s,
                    cancel=mission_raw.cancel_mission_download, transient=_TRANSIENT_DOWNLOAD,
                )
            except LinkError as error:
                if "NO_MISSION_AVAILABLE" in str(error):
                    return []
                raise
            return [from_mavsdk(item) for item in items]

        return await _retry_while_unanswered(download_once, self._budget_s(timeout_s, budget_s))

    async def upload(
        self,
        items: Sequence[MissionItem],
        progress: Callable[[float], None] | None = None,
        timeout_s: float | None = None,
        *,
        budget_s: float | None = None,
    ) -> None:
        """Upload `items`, calling progress(fraction 0..1) as the vehicle takes them.

        `timeout_s` bounds each step: the upload fails if the vehicle takes
        no item for that long (a silent link). A transfer cut short by the
        link (MAVSDK's TIMEOUT after its own per-message retries, or the
        vehicle answering a restart while still busy with the try before:
        _TRANSIENT_UPLOAD) is cancelled on the vehicle and started again
        until `budget_s` (default TRANSFER_ATTEMPTS x timeout_s) is spent; a
        refusal (DENIED, no space, unsupported, ...) is final at once.

        On ArduPilot, which writes items as they arrive, a failed upload may
        leave a mix of the old and the new mission: the caller puts a known
        one back (`service.restore`).
        """
        session = self._session
        timeout_s = session.timeout(timeout_s)
        plan = MissionPlan([to_mavsdk(item) for item in items])

        async def upload_once(left_s: float) -> None:
            stream = session.mission_raw.upload_mission_with_progress(plan)
            step_s = min(timeout_s, left_s)
            try:
                while True:
                    try:
                        _result, data = await asyncio.wait_for(anext(stream), step_s)
                    except StopAsyncIteration:
                        return
                    if progress is not None and not math.isnan(data.progress):
                        progress(float(data.progress))
            except TimeoutError:
                await session.cancel_quietly(session.mission_raw.cancel_mission_upload)
                raise LinkError(
                    f"the autopilot at {session.url} stopped taking mission items "
                    f"(nothing for {step_s:g} s)."
                ) from None
            except MavsdkError as error:
                if result_name(error) not in _TRANSIENT_UPLOAD:
                    raise LinkError(f"the autopilot at {session.url} did not take the mission "
                                    f"({result_name(error)}).") from None
                # PX4 stays busy with the abandoned try (and refuses a new one) until its
                # partner cancels it or 5 s pass; ArduPilot lets its partner start over.
                await self._send_cancel()
                raise NoAnswer(f"the autopilot at {session.url} did not take the mission "
                               f"({result_name(error)}).") from None
            finally:
                await stream.aclose()

        await _retry_while_unanswered(upload_once, self._budget_s(timeout_s, budget_s))

    async def clear(self, timeout_s: float | None = None) -> None:
        """Remove every mission item from the vehicle."""
        await self._session.call(self._session.mission_raw.clear_mission(), "the mission clear",
                                 timeout_s)

    def _budget_s(self, timeout_s: float | None, budget_s: float | None) -> float:
        """The time all tries of one transfer may take."""
        if budget_s is not None:
            return budget_s
        return TRANSFER_ATTEMPTS * self._session.timeout(timeout_s)

    async def _send_cancel(self) -> None:
        """Send MISSION_ACK OPERATION_CANCELLED to the vehicle, unanswered."""
        try:
            await self._session.send_message(
                "MISSION_ACK", {"type": _MAV_MISSION_OPERATION_CANCELLED, "mission_type": 0},
                "the mission cancel", 1.0)
        except LinkError:
            pass  # a lost cancel: the vehicle's own timeout ends its side


__all__ = [
    "TRANSFER_ATTEMPTS",
    "MissionTransfer",
    "compare_missions",
    "item_differences",
    "to_mavsdk",
    "from_mavsdk",
]
