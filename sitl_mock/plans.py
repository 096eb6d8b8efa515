"""What the two sides of the mission protocol share: the stored item, the plans, the replies.

An Item is field for field a MISSION_ITEM_INT. Plans keeps one list of items
per mission type (mission, fence, rally) the way the flavour stores them
(ArduPilot keeps home in item 0 of the flight plan and writes items as they
arrive) and the current mission item, and tells the autopilot of every change
to the flight plan. Replies encodes and sends the answers both the upload
side (sitl_mock.mission_upload) and the download side (sitl_mock.missions) give.
"""

from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.flavours import GLOBAL_FRAMES

MISSION_TYPES = (
    mavlink.MAV_MISSION_TYPE_MISSION,
    mavlink.MAV_MISSION_TYPE_FENCE,
    mavlink.MAV_MISSION_TYPE_RALLY,
)

Emit = Callable[[mavlink.MAVLink_message], None]


@dataclass(frozen=True)
class Item:
    """One stored mission item, field for field a MISSION_ITEM_INT."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    @classmethod
    def from_message(cls, msg: mavlink.MAVLink_message) -> "Item":
        """From MISSION_ITEM_INT, or the deprecated float MISSION_ITEM (degrees in x, y)."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1.0
            x, y = int(round(x * scale)), int(round(y * scale))
        return cls(
            msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
            msg.param1, msg.param2, msg.param3, msg.param4, int(x), int(y), msg.z,
            getattr(msg, "mission_type", 0),
        )


class Plans:
    """The stored plan of each mission type, as uploaded, and the current mission item.

    Parameters
    ----------
    home_slot : bool
        The flight plan's item 0 is home (ArduPilot): an upload's item 0 is not stored
        over it.
    on_change : callable(event, seq), optional
        Told of changes to the flight plan: ("item", seq) when ArduPilot writes an
        uploaded item, ("complete", count) when an upload completes, ("clear", 0).

    Example
    -------
    >>> plans = Plans(home_slot=False)
    >>> plans.write(Item(0, 6, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 473977420, 85455940, 20.0))
    >>> [i.seq for i in plans.by_type[mavlink.MAV_MISSION_TYPE_MISSION]]
    [0]
    """

    def __init__(self, home_slot: bool,
                 on_change: Callable[[str, int], None] | None = None) -> None:
        self.home_slot = home_slot
        self.on_change = on_change
        self.by_type: dict[int, list[Item]] = {t: [] for t in MISSION_TYPES}
        self.current_seq = 0

    def write(self, item: Item) -> None:
        """Store one item where its seq says, as ArduPilot writes them during an upload."""
        store = self.by_type[item.mission_type]
        if self.home_slot and item.mission_type == mavlink.MAV_MISSION_TYPE_MISSION \
                and item.seq == 0:
            if not store:  # AP_Mission::replace_cmd ignores index 0; keep a placeholder
                store.append(item)
            return
        if item.seq < len(store):
            store[item.seq] = item
        else:
            store.append(item)

    def completed(self, mission_type: int, count: int) -> None:
        """An upload of `count` items completed: the current item stays where the new plan
        has it (both real autopilots keep it, in flight too), or goes back to 0."""
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION and self.current_seq >= count:
            self.current_seq = 0
        self.changed("complete", count, mission_type)

    def clear(self, mission_type: int) -> None:
        self.by_type[mission_type] = []
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.current_seq = 0
        self.changed("clear", 0, mission_type)

    def changed(self, event: str, seq: int, mission_type: int) -> None:
        if self.on_change is not None and mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.on_change(event, seq)


class Replies:
    """The vehicle's answers of the mission protocol, encoded by `mav` and sent by `emit`."""

    def __init__(self, mav: mavlink.MAVLink, emit: Emit) -> None:
        self.mav = mav
        self.emit = emit

    def ack(self, partner: tuple[int, int], result: int, mission_type: int) -> None:
        self.emit(self.mav.mission_ack_encode(partner[0], partner[1], result, mission_type))

    def request(self, partner: tuple[int, int], seq: int, mission_type: int) -> None:
        self.emit(self.mav.mission_request_int_encode(partner[0], partner[1], seq, mission_type))

    def say(self, text: bytes) -> None:
        self.emit(self.mav.statustext_encode(mavlink.MAV_SEVERITY_WARNING, text))


__all__ = ["Item", "Plans", "Replies", "MISSION_TYPES", "Emit"]
