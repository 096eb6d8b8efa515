"""One MAVLink mission item, exactly as the wire holds it.

A `MissionItem` is one MISSION_ITEM_INT (the fields MAVSDK's ``mission_raw``
and the MAVLink mission protocol carry), and holds what the wire holds:
integers for the integer fields and float32-rounded values for the float
ones, so an item read back from a vehicle or a file compares equal to the one
sent (NaN equals NaN here, as MAVLink uses NaN for "unchanged").
`mission_item` builds one by name. The mission these items make up is
`ecoflight_companion.vehicle.mission`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, astuple, dataclass, fields

import numpy as np
from pymavlink import mavutil

mav = mavutil.mavlink

#: Frames whose x, y are latitude, longitude in degE7 (the others carry plain integers).
GLOBAL_FRAMES = frozenset(
    {
        mav.MAV_FRAME_GLOBAL,
        mav.MAV_FRAME_GLOBAL_INT,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mav.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)

#: Frames whose z is metres above home (the vehicle's take-off point).
RELATIVE_FRAMES = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


def first_flown_seq(flavour: str) -> int:
    """The first item a vehicle of `flavour` flies: 1 for ArduPilot (its item 0 is
    home), else 0.

    Example
    -------
    >>> first_flown_seq("ardupilot"), first_flown_seq("px4")
    (1, 0)
    """
    return 1 if flavour == "ardupilot" else 0


_INT_FIELDS = ("seq", "frame", "command", "current", "autocontinue", "x", "y", "mission_type")
_FLOAT_FIELDS = ("param1", "param2", "param3", "param4", "z")


def float32(value: float) -> float:
    """`value` rounded to the nearest float32, as MAVLink carries it (a Python float)."""
    return float(np.float32(value))


def to_dege7(degrees: float) -> int:
    """Degrees -> the integer degE7 of MISSION_ITEM_INT x/y (round half away from zero)."""
    return int(math.floor(abs(degrees) * 1e7 + 0.5)) * (1 if degrees >= 0 else -1)


@dataclass(frozen=True)
class MissionItem:
    """One MAVLink MISSION_ITEM_INT (target ids aside), field for field.

    x, y are latitude, longitude in degE7 for the global frames (see
    `GLOBAL_FRAMES`), z metres in the frame's altitude sense. The constructor
    coerces the integer fields to int and the float fields to float32 values,
    so equality means "the same on the wire"; NaN equals NaN.

    The fields are in MISSION_ITEM_INT's order (`MISSION_ITEM_FIELDS`); build
    one by name with `mission_item`, which needs only what differs from a
    plain item.

    Example
    -------
    >>> a = MissionItem(seq=0, frame=6, command=16, current=1, autocontinue=1, param1=0.0,
    ...                 param2=2.0, param3=0.0, param4=float("nan"), x=473977420, y=85455940,
    ...                 z=30.1)
    >>> a == mission_item(16, frame=6, current=1, param2=2, param4=float("nan"),
    ...                   x=473977420.0, y=85455940, z=30.1)
    True
    >>> a.z
    30.100000381469727
    """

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
    mission_type: int = mav.MAV_MISSION_TYPE_MISSION

    def __post_init__(self) -> None:
        for name in _INT_FIELDS:
            object.__setattr__(self, name, int(getattr(self, name)))
        for name in _FLOAT_FIELDS:
            object.__setattr__(self, name, float32(getattr(self, name)))

    def _key(self) -> tuple:
        # NaN is "no value" in MAVLink params: two NaNs mean the same item.
        return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in astuple(self))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MissionItem):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    @property
    def params(self) -> tuple[float, float, float, float]:
        """(param1, param2, param3, param4)."""
        return (self.param1, self.param2, self.param3, self.param4)


MISSION_ITEM_FIELDS = tuple(f.name for f in fields(MissionItem))


def mission_item(
    command: int,
    *,
    frame: int = mav.MAV_FRAME_MISSION,
    param1: float = 0.0,
    param2: float = 0.0,
    param3: float = 0.0,
    param4: float = 0.0,
    x: int = 0,
    y: int = 0,
    z: float = 0.0,
    seq: int = 0,
    current: int = 0,
    autocontinue: int = 1,
    mission_type: int = mav.MAV_MISSION_TYPE_MISSION,
) -> MissionItem:
    """A MissionItem for `command`, every other field by name (the rest: a plain item).

    A plain item is item 0 of a mission, not current, continuing to the next
    item, in MAV_FRAME_MISSION (no position), all params and x, y, z zero.

    Example
    -------
    >>> speed = mission_item(mav.MAV_CMD_DO_CHANGE_SPEED, param1=1, param2=6.5, param3=-1)
    >>> speed.params, speed.frame, speed.autocontinue
    ((1.0, 6.5, -1.0, 0.0), 2, 1)
    """
    return MissionItem(seq=seq, frame=frame, command=command, current=current,
                       autocontinue=autocontinue, param1=param1, param2=param2, param3=param3,
                       param4=param4, x=x, y=y, z=z, mission_type=mission_type)


def items_to_json(items: Sequence[MissionItem]) -> list[dict]:
    """MissionItems as JSON-ready dicts (NaN -> null: the files stay strict JSON)."""
    return [{k: (None if isinstance(v, float) and math.isnan(v) else v)
             for k, v in asdict(item).items()} for item in items]


def items_from_json(rows: Sequence[dict]) -> list[MissionItem]:
    """`items_to_json`'s dicts as MissionItems again (null -> NaN).

    Example
    -------
    >>> item = mission_item(mav.MAV_CMD_NAV_WAYPOINT, param4=float("nan"), z=30.1)
    >>> items_from_json(items_to_json([item])) == [item]
    True
    """
    return [MissionItem(**{k: (math.nan if row[k] is None else row[k])
                           for k in MISSION_ITEM_FIELDS}) for row in rows]
