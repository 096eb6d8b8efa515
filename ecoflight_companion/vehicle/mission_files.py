"""Mission files: QGroundControl ``.plan`` (JSON) and WPL 110 ``.waypoints`` (text).

Both directions, read by the real tools: QGroundControl, Mission Planner,
MAVProxy and pymavlink's ``mavwp``, and MAVSDK's ``mission_raw``
``import_qgroundcontrol_mission`` / ``import_mission_planner_mission``.

``.plan`` follows QGroundControl's plan format (docs.qgroundcontrol.com, "Plan
File Format"), keys sorted and indented as QGC writes them. Home goes in
``plannedHomePosition`` and never among the items, as QGC does for both
autopilots: reading an ArduPilot plan (firmwareType 3) puts the home item back
at index 0, as MAVSDK's importer does. Items keep the MISSION_ITEM_INT frame we
upload (6, GLOBAL_RELATIVE_ALT_INT, where QGC itself writes its non-INT twin 3);
``AltitudeMode`` 1 (relative) tells QGC the same. NaN params are JSON null.

``.waypoints`` is the plain-text mission format (mavlink.io, "File Formats"):
``QGC WPL 110``, then one tab-separated line per item: index, current, frame,
command, param1..4, latitude, longitude, altitude, autocontinue. Line 0 is
the home position for both flavours, as Mission Planner and QGroundControl
expect: for ArduPilot it is the mission's item 0, for PX4 it is home only
(the mission is the lines after it). The file cannot say which autopilot it
is for, so `read_waypoints` is told (``flavour``). Readers that take every
line as an item (mavwp, MAVSDK's importer) see home first; MAVSDK's importer,
talking to an ArduPilot, adds one more home item of its own in front.

One module for both formats: they share the rules for numbers and coordinates
(shortest float32 text, degrees in the global frames only), and
`write_mission_file` / `read_mission_file` pick one by the file's extension.
Fresh names for the files: `mission_paths`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ecoflight_companion.errors import MissionError
from ecoflight_companion.vehicle.mission import (
    FLAVOURS,
    Mission,
    check_choice,
    home_item,
    resequence,
    summarize,
)
from ecoflight_companion.vehicle.mission_item import (
    GLOBAL_FRAMES,
    MissionItem,
    first_flown_seq,
    mav,
    mission_item,
    to_dege7,
)

GROUND_STATION = "EcoFlight Companion"
WPL_HEADER = "QGC WPL 110"
EXTENSIONS = (".plan", ".waypoints")

_FIRMWARE = {"px4": mav.MAV_AUTOPILOT_PX4, "ardupilot": mav.MAV_AUTOPILOT_ARDUPILOTMEGA}
_FLAVOUR_OF_FIRMWARE = {code: flavour for flavour, code in _FIRMWARE.items()}
#: QGroundControl's AltMode enum (QGroundControlQmlGlobal.h) for the frames we write.
_ALTITUDE_MODE = {
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: 1,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: 1,
    mav.MAV_FRAME_GLOBAL: 2,
    mav.MAV_FRAME_GLOBAL_INT: 2,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT: 4,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: 4,
}
_HOME_FRAMES = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT)
_ALTITUDE_TOLERANCE_M = 0.01


def _float32_text(value: float) -> str:
    """The shortest decimal text that reads back as the same float32 ("12.3", "nan")."""
    return np.format_float_positional(np.float32(value), unique=True, trim="0")


def _json_float(value: float) -> float | None:
    """A float32 value as the short float JSON shows (12.3, not 12.300000190734863); NaN -> null."""
    return None if math.isnan(value) else float(_float32_text(value))


def _coordinate(item: MissionItem, value: int) -> float:
    """x or y as files write it: degrees for the global frames, the plain integer otherwise."""
    return value / 1e7 if item.frame in GLOBAL_FRAMES else value


def _from_coordinate(frame: int, value: float) -> int:
    """The inverse of `_coordinate`: degE7 for the global frames, as MAVSDK's importers do."""
    return to_dege7(value) if frame in GLOBAL_FRAMES else int(round(value))


def _mission_from_items(
    flavour: str, home: tuple[float, float, float], items: Sequence[MissionItem]
) -> Mission:
    """A Mission read from a file: items renumbered, summary from the items alone."""
    items = resequence(items)
    return Mission(items, flavour, home, summarize(items, home))


# --------------------------------------------------------------------------- reading, writing


def _read_text(path: str | os.PathLike) -> str:
    try:
        with open(path, encoding="utf-8") as file:
            return file.read()
    except FileNotFoundError:
        raise MissionError(f"mission file {path} does not exist.") from None
    except UnicodeDecodeError:
        raise MissionError(f"mission file {path} is not UTF-8 text.") from None
    except OSError as error:
        raise MissionError(f"cannot read mission file {path}: {error.strerror}.") from None


def _write_text(path: str | os.PathLike, text: str, *, overwrite: bool) -> Path:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # "x" creates or fails, so a file that appeared meanwhile is never clobbered.
        with open(path, "w" if overwrite else "x", encoding="utf-8", newline="\n") as file:
            file.write(text)
    except FileExistsError:
        raise MissionError(f"mission file {path} exists already and was not overwritten.") from None
    except OSError as error:
        raise MissionError(f"cannot write mission file {path}: {error.strerror}.") from None
    return path


# --------------------------------------------------------------------------- .plan


def plan_text(mission: Mission) -> str:
    """The mission as QGroundControl .plan JSON text."""
    items = mission.items[first_flown_seq(mission.flavour):]
    json_items = []
    for jump_id, item in enumerate(items, start=1):
        entry = {
            "autoContinue": bool(item.autocontinue),
            "command": item.command,
            "doJumpId": jump_id,
            "frame": item.frame,
            "params": [
                *(_json_float(p) for p in item.params),
                _coordinate(item, item.x),
                _coordinate(item, item.y),
                _json_float(item.z),
            ],
            "type": "SimpleItem",
        }
        if item.frame in _ALTITUDE_MODE:
            entry.update(
                AMSLAltAboveTerrain=None,
                Altitude=_json_float(item.z),
                AltitudeMode=_ALTITUDE_MODE[item.frame],
            )
        json_items.append(entry)
    speed = mission.summary.cruise_speed_mps
    plan = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": GROUND_STATION,
        "mission": {
            "cruiseSpeed": _json_float(speed) if speed is not None else None,
            "firmwareType": _FIRMWARE[mission.flavour],
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": _json_float(speed) if speed is not None else None,
            "items": json_items,
            "plannedHomePosition": [mission.home[0], mission.home[1], _json_float(mission.home[2])],
            "vehicleType": mav.MAV_TYPE_QUADROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
    return json.dumps(plan, indent=4, sort_keys=True, allow_nan=False) + "\n"


def write_plan(mission: Mission, path: str | os.PathLike) -> None:
    """Write the mission as a QGroundControl .plan file (replacing any file there).

    Raises
    ------
    MissionError
        If the file cannot be written.
    """
    _write_text(path, plan_text(mission), overwrite=True)


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


class _PlanReader:
    """Reads keys of a parsed .plan, refusing with the JSON key at fault."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, value: object, expected: str) -> MissionError:
        shown = "missing" if value is _MISSING else f"{json.dumps(value)[:60]}"
        return MissionError(f"{self.source}: JSON key '{key}' is {shown}; expected {expected}.")

    def get(self, obj: dict, name: str, where: str, test, expected: str):
        key = f"{where}.{name}" if where else name
        value = obj.get(name, _MISSING)
        if value is _MISSING or not test(value):
            raise self.fail(key, value, expected)
        return value


_MISSING = object()


def parse_plan(text: str, source: str = "plan") -> Mission:
    """A Mission from .plan JSON text; `source` names it in error messages.

    Raises
    ------
    MissionError
        Not JSON (with line and column), or a key missing or of the wrong
        kind (named like ``mission.items[2].params``).
    """
    try:
        root = json.loads(text)
    except json.JSONDecodeError as error:
        raise MissionError(
            f"{source} is not JSON: {error.msg} at line {error.lineno}, column {error.colno}."
        ) from None
    plan = _PlanReader(source)
    if not isinstance(root, dict):
        raise plan.fail("(top level)", root, "an object")
    plan.get(root, "fileType", "", lambda v: v == "Plan", '"Plan"')
    plan.get(root, "version", "", lambda v: v == 1, "1")
    mission = plan.get(root, "mission", "", lambda v: isinstance(v, dict), "an object")
    plan.get(mission, "version", "mission", lambda v: v == 2, "2")
    firmware = plan.get(
        mission, "firmwareType", "mission", lambda v: v in _FLAVOUR_OF_FIRMWARE,
        f"{_FIRMWARE['px4']} (PX4) or {_FIRMWARE['ardupilot']} (ArduPilot)",
    )
    flavour = _FLAVOUR_OF_FIRMWARE[firmware]
    lat, lon, alt = plan.get(
        mission, "plannedHomePosition", "mission",
        lambda v: isinstance(v, list) and len(v) == 3 and all(_is_number(x) for x in v),
        "[lat_deg, lon_deg, alt_amsl_m]",
    )
    home = (float(lat), float(lon), float(alt))
    json_items = plan.get(
        mission, "items", "mission", lambda v: isinstance(v, list) and v, "a non-empty list"
    )
    items = [home_item(home)] if flavour == "ardupilot" else []
    for index, entry in enumerate(json_items):
        where = f"mission.items[{index}]"
        if not isinstance(entry, dict):
            raise plan.fail(where, entry, "an object")
        plan.get(entry, "type", where, lambda v: v == "SimpleItem",
                 '"SimpleItem" (survey and other complex items are not supported)')
        command = plan.get(entry, "command", where, _is_int, "an integer (MAV_CMD)")
        frame = plan.get(entry, "frame", where, _is_int, "an integer (MAV_FRAME)")
        autocontinue = plan.get(entry, "autoContinue", where, lambda v: isinstance(v, bool),
                                "true or false")
        params = plan.get(
            entry, "params", where,
            lambda v: isinstance(v, list) and len(v) == 7
            and all(x is None or _is_number(x) for x in v),
            "a list of 7 numbers or nulls",
        )
        p1, p2, p3, p4, x, y, z = (math.nan if v is None else float(v) for v in params)
        if frame in GLOBAL_FRAMES and not (math.isfinite(x) and math.isfinite(y)):
            raise plan.fail(f"{where}.params", params, "a latitude and longitude in params 5 and 6")
        altitude = entry.get("Altitude")
        if _is_number(altitude) and not abs(altitude - z) <= _ALTITUDE_TOLERANCE_M:
            raise plan.fail(f"{where}.Altitude", altitude, f"the altitude in params[6] ({z:g})")
        items.append(mission_item(
            command, frame=frame, autocontinue=int(autocontinue),
            param1=p1, param2=p2, param3=p3, param4=p4,
            x=_from_coordinate(frame, x if math.isfinite(x) else 0.0),
            y=_from_coordinate(frame, y if math.isfinite(y) else 0.0), z=z,
        ))
    return _mission_from_items(flavour, home, items)


def read_plan(path: str | os.PathLike) -> Mission:
    """Read a QGroundControl .plan file.

    Raises
    ------
    MissionError
        If the file is missing, not JSON, or a key is missing or malformed.
    """
    return parse_plan(_read_text(path), str(path))


# --------------------------------------------------------------------------- .waypoints


def _wpl_line(index: int, item: MissionItem) -> str:
    def coordinate(value: int) -> str:
        return f"{value / 1e7:.7f}" if item.frame in GLOBAL_FRAMES else str(value)

    def number(value: float) -> str:
        # "NaN" is what .NET (Mission Planner), strtod, Qt and Python all read.
        return "NaN" if math.isnan(value) else _float32_text(value)

    fields = (
        str(index), "1" if index == 0 else "0", str(item.frame), str(item.command),
        *(number(p) for p in item.params),
        coordinate(item.x), coordinate(item.y), number(item.z), str(item.autocontinue),
    )
    return "\t".join(fields)


def waypoints_text(mission: Mission) -> str:
    """The mission as WPL 110 text; line 0 is home (see the module's docstring)."""
    rows = mission.items
    if mission.flavour == "px4":
        rows = (home_item(mission.home),) + rows
    return "\n".join([WPL_HEADER, *(_wpl_line(i, item) for i, item in enumerate(rows))]) + "\n"


def write_waypoints(mission: Mission, path: str | os.PathLike) -> None:
    """Write the mission as a WPL 110 .waypoints file (replacing any file there).

    Raises
    ------
    MissionError
        If the file cannot be written.
    """
    _write_text(path, waypoints_text(mission), overwrite=True)


_WPL_FIELDS = (
    ("index", int), ("current", int), ("frame", int), ("command", int),
    ("param1", float), ("param2", float), ("param3", float), ("param4", float),
    ("latitude", float), ("longitude", float), ("altitude", float), ("autocontinue", int),
)


def _wpl_fields(text: str, line_number: int, source: str) -> list:
    parts = text.split()
    if len(parts) != len(_WPL_FIELDS):
        raise MissionError(
            f"{source} line {line_number}: {len(parts)} fields; expected {len(_WPL_FIELDS)} "
            "(index current frame command param1..4 latitude longitude altitude autocontinue)."
        )
    values = []
    for part, (name, kind) in zip(parts, _WPL_FIELDS, strict=True):
        try:
            values.append(kind(part))
        except ValueError:
            expected = "an integer" if kind is int else "a number"
            raise MissionError(
                f"{source} line {line_number}: {name} is {part!r}; expected {expected}."
            ) from None
    return values


def parse_waypoints(text: str, source: str = "waypoints", *, flavour: str = "ardupilot") -> Mission:
    """A Mission from WPL 110 text; line 0 must be home.

    Parameters
    ----------
    text : str
    source : str
        Names the file in error messages.
    flavour : "px4" or "ardupilot"
        Which autopilot the mission is for: ArduPilot keeps the home line as
        item 0, PX4 does not.

    Raises
    ------
    MissionError
        A wrong header, a line with the wrong number of fields or a field that
        is not a number, indices out of order, a first line that is not
        home, or no item after it; each names the line (1 = the header).
    """
    check_choice("flavour", flavour, FLAVOURS)
    lines = text.splitlines()
    header = lines[0].strip() if lines else ""
    if header != WPL_HEADER:
        raise MissionError(f"{source} line 1: {header[:40]!r}; expected {WPL_HEADER!r}.")
    rows: list[tuple[int, MissionItem]] = []
    for line_number, line in enumerate(lines[1:], start=2):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        index, _current, frame, command, p1, p2, p3, p4, lat, lon, alt, auto = _wpl_fields(
            stripped, line_number, source
        )
        if index != len(rows):
            raise MissionError(
                f"{source} line {line_number}: index {index}; expected {len(rows)} "
                "(items are numbered from 0 in file order)."
            )
        if frame in GLOBAL_FRAMES and not (math.isfinite(lat) and math.isfinite(lon)):
            raise MissionError(
                f"{source} line {line_number}: latitude {lat}, longitude {lon}; expected numbers."
            )
        if index == 0 and (command != mav.MAV_CMD_NAV_WAYPOINT or frame not in _HOME_FRAMES):
            raise MissionError(
                f"{source} line {line_number}: command {command} in frame {frame}; expected "
                f"the home position (command {mav.MAV_CMD_NAV_WAYPOINT} in frame "
                f"{mav.MAV_FRAME_GLOBAL})."
            )
        item = mission_item(
            command, frame=frame, seq=index, autocontinue=auto,
            param1=p1, param2=p2, param3=p3, param4=p4,
            x=_from_coordinate(frame, lat), y=_from_coordinate(frame, lon), z=alt,
        )
        rows.append((line_number, item))
    if len(rows) < 2:
        raise MissionError(f"{source} holds no mission item after the home line.")
    home_row = rows[0][1]
    home = (home_row.x / 1e7, home_row.y / 1e7, home_row.z)
    items = [item for _, item in (rows if flavour == "ardupilot" else rows[1:])]
    return _mission_from_items(flavour, home, items)


def read_waypoints(path: str | os.PathLike, *, flavour: str = "ardupilot") -> Mission:
    """Read a WPL 110 .waypoints file (see `parse_waypoints`).

    Raises
    ------
    MissionError
        If the file is missing or malformed (naming the line).
    """
    return parse_waypoints(_read_text(path), str(path), flavour=flavour)


# --------------------------------------------------------------------------- by extension


def mission_file_extension(path: str | os.PathLike) -> str:
    """".plan" or ".waypoints": the extension of `path` (any case); MissionError if neither."""
    extension = Path(path).suffix.lower()
    if extension not in EXTENSIONS:
        raise MissionError(
            f"mission file {path} must end in {' or '.join(EXTENSIONS)}, not {extension!r}."
        )
    return extension


def write_mission_file(
    mission: Mission, path: str | os.PathLike, *, overwrite: bool = False
) -> Path:
    """Write `.plan` or `.waypoints` by the name's extension, creating its directory.

    Parameters
    ----------
    mission : Mission
    path : path ending in .plan or .waypoints
    overwrite : bool
        Replace an existing file; by default an existing file is refused.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    MissionError
        Another extension, an existing file (unless `overwrite`), or an OS error.

    Example
    -------
    ::

        path = mission_paths.default_mission_path("missions", "city.npz", goal_m,
                                                  datetime.now())
        write_mission_file(mission, path)
    """
    is_plan = mission_file_extension(path) == ".plan"
    text = plan_text(mission) if is_plan else waypoints_text(mission)
    return _write_text(path, text, overwrite=overwrite)


def read_mission_file(path: str | os.PathLike, *, flavour: str = "ardupilot") -> Mission:
    """Read `.plan` or `.waypoints` by the name's extension (`flavour` for .waypoints only).

    Raises
    ------
    MissionError
        Another extension, or the file is missing or malformed.
    """
    if mission_file_extension(path) == ".plan":
        return read_plan(path)
    return read_waypoints(path, flavour=flavour)
