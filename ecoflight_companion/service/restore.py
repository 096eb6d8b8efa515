"""Nothing lost on the vehicle: a transfer ends with a known mission there, never a mix.

`upload_and_verify` uploads, reads back and compares; when either fails it
puts the previous mission back (`_put_previous_back`), retrying while the
link is silent, and finds the new one in place when only its last answers
were lost. `repair_interrupted` runs at the next start after an upload cut
short (its record, `upload_intent`, was written before the first item): the
vehicle is left holding the new mission if it got it whole, else the
previous one. A mix of the two that cannot be mended is cleared rather than
left to fly.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from pathlib import Path

from ecoflight_companion.errors import LinkError, VerificationError
from ecoflight_companion.service.upload_request import (
    Progress,
    Step,
    UploadRequest,
    no_progress,
)
from ecoflight_companion.vehicle import link
from ecoflight_companion.vehicle.mission_transfer import compare_missions
from ecoflight_companion.vehicle.mission import Mission, MissionItem, resequence
from ecoflight_companion.vehicle.mission_item import first_flown_seq
from ecoflight_companion.vehicle.upload_intent import (
    clear_intent,
    intent_path,
    pending_intents,
    read_intent,
)


async def repair_interrupted(vehicle: link.Link, directory: Path, *, timeout_s: float,
                             restore_timeout_s: float = 30.0,
                             progress: Progress = no_progress) -> list[str]:
    """Find uploads to this vehicle that did not finish (their records in `directory`),
    and leave the vehicle holding a known mission: the new one if it got it whole, else
    its previous one, put back and verified. Returns a sentence per record.

    Raises
    ------
    LinkError
        The vehicle holds neither and the previous mission could not be put
        back (the record stays for the next try; the message says what the
        vehicle holds).
    """
    said = []
    for path in pending_intents(directory):
        intent = read_intent(path)
        if intent.flavour != vehicle.flavour:
            continue  # another vehicle's
        held = await vehicle.missions.download()
        holds_new = not compare_missions(intent.new_items, held, vehicle.flavour)
        holds_previous = not compare_missions(intent.previous_items, held,
                                                   vehicle.flavour)
        if intent.url != vehicle.url and not (holds_new or holds_previous):
            # Made through another address and this vehicle holds neither of its missions:
            # most likely another vehicle's record. Never put its mission on this one.
            said.append(f"left the record {path} of an upload through {intent.url} alone: "
                        f"the vehicle at {vehicle.url} holds neither of its missions")
            progress(Step("repair", said[-1]))
            continue
        if holds_new:
            sentence = (f"an earlier upload was cut short after it completed: the vehicle "
                        f"holds its mission ({intent.new_plan})")
        elif holds_previous:
            sentence = (f"an earlier upload was cut short before it changed anything: the "
                        f"vehicle holds its previous mission ({intent.previous_plan})")
        else:
            progress(Step("repair", f"an earlier upload ({intent.new_plan}) was cut short "
                                    f"and left a mixed mission on the vehicle"))
            held_now, how = await _put_previous_back(
                vehicle, intent.previous_items, timeout_s, restore_timeout_s, progress,
                new=intent.new_items)
            if held_now not in ("previous", "new"):
                raise LinkError(f"an earlier upload ({intent.new_plan}) was cut short and left "
                                f"a mixed mission on the vehicle at {vehicle.url}; {how}; the "
                                f"record {path} stays for the next try.")
            kept = intent.previous_plan if held_now == "previous" else intent.new_plan
            sentence = (f"an earlier upload ({intent.new_plan}) was cut short and left a mixed "
                        f"mission; {how} ({kept})")
        clear_intent(path)
        progress(Step("repair", sentence))
        said.append(sentence)
    return said


async def upload_and_verify(vehicle: link.Link, mission: Mission,
                            previous: Sequence[MissionItem], request: UploadRequest, *,
                            plan_path: Path, backup_path: Path,
                            progress: Progress = no_progress) -> str | None:
    """Upload `mission`, read it back, compare; on a failure put `previous` back and raise.

    An upload whose last answers were lost may yet be whole on the vehicle:
    the restore reads the vehicle first and takes the new mission, verified,
    where it finds it. The upload's record (`upload_intent`, beside
    `plan_path`) is cleared once the vehicle holds a known mission.

    Parameters
    ----------
    vehicle : link.Link
    mission : Mission
        The new mission, written to `plan_path`.
    previous : sequence of MissionItem
        What the vehicle held before (its backup is `backup_path`).
    request : UploadRequest
        url, timeout_s, restore_timeout_s.
    plan_path, backup_path : Path
        Named in the error messages.
    progress : callable(Step)

    Returns
    -------
    str or None
        None when the vehicle holds the mission as sent; a warning when it was
        found whole only after the transfer failed.

    Raises
    ------
    LinkError, VerificationError
        The transfer failed, or the read-back differs, after the restore
        attempt; the message says how that went and names both files.
    """
    def on_upload(fraction: float) -> None:
        progress(Step("upload", f"upload {fraction:.0%}", fraction))

    record = intent_path(plan_path)
    verified = Step("verify", f"verified: the vehicle holds the {len(mission.items)} items")
    try:
        await vehicle.missions.upload(mission.items, on_upload)
        progress(Step("verify", "reading the mission back"))
        differences = compare_missions(
            mission.items, await vehicle.missions.download(), vehicle.flavour)
    except LinkError as error:
        failure, differences = error, None
    else:
        if not differences:
            clear_intent(record)
            progress(verified)
            return None
        failure = VerificationError(
            f"the mission read back from {request.url} differs from the one sent "
            f"({'; '.join(differences[:3])})")
    # Only a transfer that failed may have left the new mission whole (a read-back that
    # differs says it did not).
    held, restored = await _put_previous_back(
        vehicle, previous, request.timeout_s, request.restore_timeout_s, progress,
        new=mission.items if differences is None else None)
    if held == "new":
        clear_intent(record)
        progress(verified)
        return f"{str(failure).rstrip('.')}; read back, the vehicle holds the new mission whole"
    if held == "previous":
        clear_intent(record)
    else:
        restored += (f"; the upload record {record} stays: the next start of "
                     "ecoflight-upload or the daemon puts a known mission back")
    files = f"the new mission is in {plan_path}, the previous one in {backup_path}"
    raise type(failure)(f"{str(failure).rstrip('.')}; {restored}; {files}.")


async def _put_previous_back(vehicle: link.Link, previous: Sequence[MissionItem],
                             timeout_s: float, restore_timeout_s: float, progress: Progress,
                             *, new: Sequence[MissionItem] | None = None) -> tuple[str, str]:
    """Put `previous` back on the vehicle, or find `new` whole there; what it holds after,
    and a sentence saying so.

    Each pass reads the vehicle first (a restore, or an upload of `new`, whose last
    answer was lost is found in place), then uploads `previous` (clears, if it is
    empty); passes go on for `restore_timeout_s`, each transfer within min(timeout_s,
    5 s) per step. Past that (within 3 such steps more), the vehicle is read once more
    so that the sentence tells what it holds, not what the last answer said; a mission
    that is neither (a mix of the two: take-off of one, waypoints of the other, maybe
    no landing) is cleared rather than left to fly.

    Returns
    -------
    ("previous" | "new" | "mixed" | "cleared" | "unknown", sentence)
        "new" only where `new` is given.
    """
    progress(Step("restore", f"putting the previous mission ({len(previous)} items) back"))
    flavour = vehicle.flavour
    step_s = min(timeout_s, 5.0)
    loop = asyncio.get_running_loop()
    deadline = loop.time() + restore_timeout_s

    def holds(wanted: Sequence[MissionItem] | None, held: Sequence[MissionItem]) -> bool:
        return wanted is not None and not compare_missions(wanted, held, flavour)

    passes = 0
    while loop.time() < deadline:
        passes += 1
        left_s = max(deadline - loop.time(), 0.1)
        try:
            held = await vehicle.missions.download(step_s, budget_s=min(3 * step_s, left_s))
            if holds(previous, held):
                return "previous", ("the vehicle holds its previous mission" if passes == 1
                                    else "the previous mission was put back and verified")
            if holds(new, held):
                return "new", "the vehicle holds the new mission whole"
            if previous:
                # As downloaded, the current flag may sit anywhere or nowhere; an upload
                # needs it on exactly one item (MAVSDK: CURRENT_INVALID otherwise).
                await vehicle.missions.upload(resequence(previous), timeout_s=step_s,
                                             budget_s=max(deadline - loop.time(), 0.1))
            else:
                await vehicle.missions.clear(step_s)
        except LinkError:
            pass  # silent or busy: the next pass reads back and tries again
        await asyncio.sleep(0.5)
    # The last word is the vehicle's: read it once more, after its own upload timeout
    # (ArduPilot 8 s, PX4 5 s) has ended any transfer still open on its side.
    said = f"the previous mission could NOT be put back within {restore_timeout_s:g} s"
    last_deadline = loop.time() + 3 * step_s
    try:
        held = await vehicle.missions.download(step_s, budget_s=2 * step_s)
    except LinkError:
        return "unknown", (f"{said}, and the vehicle's mission could not be read back: it may "
                           f"hold a MIX of the previous and the new mission; do not fly it")
    if holds(previous, held):
        return "previous", ("the previous mission was put back and verified (its last "
                            "answer had been lost)")
    if holds(new, held):
        return "new", "the vehicle holds the new mission whole"
    if len(held) <= first_flown_seq(flavour):  # ArduPilot's item 0 is home
        return "cleared", f"{said}; the vehicle holds no mission"
    neither = "neither the previous nor the new mission whole (a MIX of the two)"
    try:
        await vehicle.missions.clear(max(min(step_s, last_deadline - loop.time()), 0.5))
        held = await vehicle.missions.download(
            step_s, budget_s=max(last_deadline - loop.time(), 0.5))
    except LinkError:
        held = None
    if held is not None and len(held) <= first_flown_seq(flavour):
        return "cleared", (f"{said}; the vehicle held {neither}, so it was cleared rather "
                           f"than left to fly")
    return "mixed", (f"{said}; the vehicle holds {neither}, which could not be cleared "
                     f"either: do not fly it")


__all__ = ["repair_interrupted", "upload_and_verify"]
