"""The daemon's state directory: every accepted goal and every mission, written atomically;
and its `Ledger`, the records in memory.

Layout under the state dir::

    goals/g000001.json        one accepted goal: the request, its status, its mission
    missions/m000001.json     one mission: its items, waypoints, summary, status
    missions/m000001.plan     the files an upload writes (.plan, .waypoints, backup)

A record is written (temporary file, fsync, `os.replace`, fsync of the
directory) before the daemon acts on it, so after a crash every file is
either the old or the new record, never half of one. Ids are sequential and
never reused across restarts.

This module is an edge: it does file I/O and holds no physics.
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from datetime import datetime, timezone
from pathlib import Path

from ecoflight_companion.checks import is_number, shown
from ecoflight_companion.atomic_file import write_json_atomic
from ecoflight_companion.errors import InputError
from ecoflight_companion.vehicle.mission_item import MISSION_ITEM_FIELDS, MissionItem, items_from_json

GOAL_STATES = ("accepted", "planning", "verified", "rejected", "failed", "interrupted")
#: "unreadable": a record whose stored items are malformed (`StateDir.load_missions`);
#: what it held is unknown, so it is never compared with the vehicle nor flown.
#: "stopped": landed and disarmed before the end of the mission (a failsafe, a pilot).
MISSION_STATES = ("planned", "verified", "started", "completed", "stopped", "failed",
                  "cleared", "superseded", "interrupted", "unreadable")
#: Mission states whose mission the vehicle should hold.
ACTIVE_STATES = ("verified", "started", "completed")
_ID = re.compile(r"^[gm]\d{6}$")
_log = logging.getLogger("ecoflight.daemon")


def utc_now() -> str:
    """The time now, ISO 8601 UTC to the millisecond."""
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def valid_id(text: str) -> bool:
    """True for a goal or mission id this module makes (g000001, m000001)."""
    return bool(_ID.match(text))


@dataclass
class GoalRecord:
    """One accepted goal. `request` is the validated body (see api.GoalRequest)."""

    id: str
    request: dict
    status: str = "accepted"
    received_utc: str = field(default_factory=utc_now)
    updated_utc: str = field(default_factory=utc_now)
    mission_id: str | None = None
    error: str | None = None


@dataclass
class MissionRecord:
    """One mission the daemon planned; `items` as on the wire, waypoints in ENU metres."""

    id: str
    goal_id: str
    flavour: str
    home: list[float]
    goal_m: list[float]
    start_m: list[float]
    waypoints_m: list[list[float]]
    items: list[dict]
    summary: dict
    plan: dict
    status: str = "planned"
    created_utc: str = field(default_factory=utc_now)
    updated_utc: str = field(default_factory=utc_now)
    error: str | None = None
    progress: list[int] | None = None  # [current item, total] last seen

    def mission_items(self) -> list[MissionItem]:
        """The items as MissionItem (NaN params were stored as null)."""
        return items_from_json(self.items)


def items_problem(items: object) -> str | None:
    """What is wrong with stored mission items (a phrase naming the item and the key), or
    None when every item has every MissionItem field as a number (null for a NaN param)."""
    if not isinstance(items, list):
        return f"'items' is {type(items).__name__}, not a list"
    for index, item in enumerate(items):
        if not isinstance(item, dict):
            return f"item {index} is {type(item).__name__}, not an object"
        for key in MISSION_ITEM_FIELDS:
            if key not in item:
                return f"item {index} has no {key!r}"
            value = item[key]
            nullable = key.startswith("param")
            if not ((value is None and nullable) or (
                    is_number(value) and abs(value) < 2**53)):
                return f"item {index} has {key} {shown(value)}, not a number"
    return None


class StateDir:
    """The goals and missions of one daemon, on disk.

    Parameters
    ----------
    root : path
        Created if missing. It must be writable: the daemon refuses to start otherwise.

    Raises
    ------
    InputError
        If the directory cannot be created or written, or a record in it is
        not one this module wrote (names the file).

    Example
    -------
    >>> import tempfile
    >>> state = StateDir(tempfile.mkdtemp())   # on the companion: /var/lib/ecoflight
    >>> goal = state.new_goal({"goal": [10.0, 20.0, 30.0]})
    >>> state.load_goals()[goal.id].status
    'accepted'
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self.goals_dir = self.root / "goals"
        self.missions_dir = self.root / "missions"
        try:
            self.goals_dir.mkdir(parents=True, exist_ok=True)
            self.missions_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise InputError(f"cannot create state dir {self.root}: {error.strerror}.") from None
        if not os.access(self.root, os.W_OK):
            raise InputError(f"state dir {self.root} is not writable.")
        self._counters = {"g": self._highest(self.goals_dir), "m": self._highest(self.missions_dir)}

    @staticmethod
    def _highest(directory: Path) -> int:
        numbers = [int(p.stem[1:]) for p in directory.glob("*.json") if valid_id(p.stem)]
        return max(numbers, default=0)

    def _next_id(self, prefix: str) -> str:
        self._counters[prefix] += 1
        return f"{prefix}{self._counters[prefix]:06d}"

    def new_goal(self, request: dict) -> GoalRecord:
        """Write and return a new accepted goal."""
        goal = GoalRecord(id=self._next_id("g"), request=request)
        self.save_goal(goal)
        return goal

    def new_mission_id(self) -> str:
        """A mission id not used before (the record is written by `save_mission`)."""
        return self._next_id("m")

    def mission_out(self, mission_id: str) -> Path:
        """Where an upload writes a mission's .plan (and, beside it, .waypoints and backup)."""
        return self.missions_dir / f"{mission_id}.plan"

    def save_goal(self, goal: GoalRecord) -> None:
        goal.updated_utc = utc_now()
        write_json_atomic(self.goals_dir / f"{goal.id}.json", asdict(goal))

    def save_mission(self, mission: MissionRecord) -> None:
        mission.updated_utc = utc_now()
        write_json_atomic(self.missions_dir / f"{mission.id}.json", asdict(mission))

    def load_goals(self) -> dict[str, GoalRecord]:
        """Every goal on disk, by id, oldest first."""
        return self._load(self.goals_dir, GoalRecord)

    def load_missions(self) -> dict[str, MissionRecord]:
        """Every mission on disk, by id, oldest first.

        A record whose items are malformed (a hand edit, a foreign tool) is kept
        as "unreadable", its items dropped, with one log line: the daemon then
        takes what the vehicle holds as unknown instead of failing on it.
        """
        records = self._load(self.missions_dir, MissionRecord)
        for record in records.values():
            problem = items_problem(record.items)
            if problem is not None:
                record.error = (f"its state file {self.missions_dir / (record.id + '.json')} "
                                f"holds malformed mission items ({problem}); what the vehicle "
                                f"holds is taken as unknown")
                _log.warning("mission %s (was %s): %s.", record.id, record.status, record.error)
                record.status, record.items = "unreadable", []
        return records

    @staticmethod
    def _load(directory: Path, record_type: type) -> dict:
        names = {f.name for f in fields(record_type)}
        states = GOAL_STATES if record_type is GoalRecord else MISSION_STATES
        records = {}
        for path in sorted(directory.glob("*.json")):
            if not valid_id(path.stem):
                continue
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
                if not isinstance(data, dict) or set(data) - names:
                    raise ValueError
                records[path.stem] = record = record_type(**data)
                if record.status not in states or record.id != path.stem:
                    raise ValueError
            except (OSError, ValueError, TypeError):
                raise InputError(
                    f"state file {path} is not a {record_type.__name__} this daemon wrote; "
                    f"move it aside or give another --state-dir.") from None
        return records


class Ledger:
    """One daemon's goals and missions in memory, every change written to `state` first.

    Parameters
    ----------
    state : StateDir
        Loaded at once. A goal that was being planned when an earlier daemon
        stopped, its mission not uploaded, becomes "interrupted": it is kept,
        not re-flown unasked (the vehicle may be anywhere by now).

    Raises
    ------
    InputError
        A record on disk this module did not write.

    Example
    -------
    >>> import tempfile
    >>> ledger = Ledger(StateDir(tempfile.mkdtemp()))
    >>> goal = ledger.new_goal({"goal": [10.0, 20.0, 30.0]})
    >>> ledger.set_goal(goal, "rejected", "no path.")
    >>> ledger.last_goal().status
    'rejected'
    """

    def __init__(self, state: StateDir) -> None:
        self.state = state
        self.goals: dict[str, GoalRecord] = state.load_goals()
        self.records: dict[str, MissionRecord] = state.load_missions()
        for goal in self.goals.values():
            pending = self.records.get(goal.mission_id or "")
            if goal.status in ("accepted", "planning") and (
                    pending is None or pending.status != "planned"):
                self.set_goal(goal, "interrupted", "the daemon stopped before this goal's "
                              "mission was uploaded; post it again.")
        #: Missions flying when an earlier daemon stopped: this one may never see them in
        #: the air, only landed at their end.
        self.resumed = {r.id for r in self.records.values() if r.status == "started"}
        #: Missions started by this daemon that the vehicle has not yet reported flying.
        self.starting: set[str] = set()

    def current(self, states: Sequence[str] = ACTIVE_STATES) -> MissionRecord | None:
        """The newest mission in one of `states`."""
        for record in reversed(self.records.values()):
            if record.status in states:
                return record
        return None

    def last_goal(self) -> GoalRecord | None:
        return next(reversed(self.goals.values()), None)

    def new_goal(self, request: dict) -> GoalRecord:
        """A new accepted goal, written."""
        goal = self.state.new_goal(request)
        self.goals[goal.id] = goal
        return goal

    def add_mission(self, goal: GoalRecord, record: MissionRecord) -> None:
        """Write `record`, planned for `goal` (before anything reaches the vehicle)."""
        self.records[record.id] = record
        self.state.save_mission(record)
        goal.mission_id = record.id
        self.state.save_goal(goal)

    def set_goal(self, goal: GoalRecord, status: str, error: str | None = None) -> None:
        goal.status = status
        goal.error = error
        self.state.save_goal(goal)

    def set_mission(self, record: MissionRecord, status: str,
                    error: str | None = None) -> None:
        record.status = status
        record.error = error
        self.state.save_mission(record)

    def started(self, record: MissionRecord) -> None:
        """`record` was started on the vehicle just now."""
        self.starting.add(record.id)
        self.set_mission(record, "started")

    def retire_held(self, status: str, keep: MissionRecord | None = None) -> None:
        """Every mission the vehicle may hold (planned or active) but `keep` becomes
        `status`: "superseded" by a new upload, "cleared" off the vehicle."""
        for record in self.records.values():
            if record is not keep and record.status in ACTIVE_STATES + ("planned",):
                self.set_mission(record, status)


__all__ = ["StateDir", "Ledger", "GoalRecord", "MissionRecord", "GOAL_STATES", "MISSION_STATES",
           "ACTIVE_STATES", "items_problem", "utc_now",
           "valid_id"]
