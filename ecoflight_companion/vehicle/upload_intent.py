"""An upload's intent record: what a mission upload is about to change on a vehicle.

Written durably (fsync, atomic rename) beside the mission files before the
first item is sent, and removed once the vehicle is known to hold either the
new mission (verified) or its previous one (put back). An upload cut short
by anything (Ctrl-C, SIGTERM, kill -9, a crash, a link that died mid-way)
leaves the record behind, and the next start of either program compares it
with what the vehicle holds and puts a known mission back
(`restore.repair_interrupted`).

Why: ArduPilot writes mission items as they arrive, so a transfer stopped
half-way leaves a mix of the old and the new mission on the vehicle (PX4
swaps the whole mission in only when the upload completes).

Example
-------
>>> import tempfile
>>> record = Intent(url="udpin://0.0.0.0:14540", flavour="px4", new_items=(), previous_items=(),
...                 new_plan="missions/a.plan", previous_plan="missions/a.backup.plan")
>>> path = intent_path(Path(tempfile.mkdtemp()) / "a.plan")
>>> write_intent(path, record); read_intent(path).previous_plan
'missions/a.backup.plan'
>>> clear_intent(path); pending_intents(path.parent)
[]
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from ecoflight_companion.atomic_file import write_json_atomic
from ecoflight_companion.errors import InputError
from ecoflight_companion.vehicle.mission_item import MissionItem, items_from_json, items_to_json

SUFFIX = ".intent.json"


@dataclass(frozen=True)
class Intent:
    """One upload in progress: the vehicle, the mission sent, the one it replaces."""

    url: str
    flavour: str
    new_items: tuple[MissionItem, ...]
    previous_items: tuple[MissionItem, ...]
    new_plan: str  # the .plan files holding each, for people
    previous_plan: str
    created_utc: str = ""


def intent_path(plan_path: Path) -> Path:
    """The record's file for the upload of `plan_path` (NAME.plan -> NAME.intent.json)."""
    return plan_path.with_name(plan_path.name.removesuffix(".plan") + SUFFIX)


def write_intent(path: Path, intent: Intent) -> None:
    """Write the record durably (a crash leaves no record or a whole one)."""
    write_json_atomic(path, {
        "url": intent.url, "flavour": intent.flavour,
        "new_items": items_to_json(intent.new_items),
        "previous_items": items_to_json(intent.previous_items),
        "new_plan": intent.new_plan, "previous_plan": intent.previous_plan,
        "created_utc": intent.created_utc or datetime.now(timezone.utc).isoformat()})


def read_intent(path: Path) -> Intent:
    """The record in `path`.

    Raises
    ------
    InputError
        The file cannot be read or is not a record (names the file).
    """
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        intent = Intent(url=str(data["url"]), flavour=str(data["flavour"]),
                        new_items=tuple(items_from_json(data["new_items"])),
                        previous_items=tuple(items_from_json(data["previous_items"])),
                        new_plan=str(data["new_plan"]), previous_plan=str(data["previous_plan"]),
                        created_utc=str(data.get("created_utc", "")))
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as error:
        raise InputError(f"the upload record {path} cannot be read ({error}); it is kept for "
                         "inspection: remove it once the vehicle's mission is checked.") from None
    return intent


def clear_intent(path: Path) -> None:
    """Remove the record: the vehicle holds a known mission."""
    path.unlink(missing_ok=True)


def pending_intents(directory: Path) -> list[Path]:
    """The records left in `directory` by uploads that did not finish, oldest first."""
    if not directory.is_dir():
        return []
    return sorted(directory.glob(f"*{SUFFIX}"), key=lambda p: p.stat().st_mtime)


__all__ = ["Intent", "intent_path", "write_intent", "read_intent", "clear_intent",
           "pending_intents", "SUFFIX"]
