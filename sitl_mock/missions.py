"""The vehicle's side of the MAVLink mission protocol, for mission, fence and rally.

Follows mavlink.io/en/services/mission.html: upload (MISSION_COUNT ->
MISSION_REQUEST_INT ... -> MISSION_ACK, the vehicle re-requesting a missing
item on its own timer), download (MISSION_REQUEST_LIST -> MISSION_COUNT ->
MISSION_REQUEST_INT -> MISSION_ITEM_INT ...; stateless on the vehicle's
side, the ground station re-requests), MISSION_CLEAR_ALL,
MISSION_SET_CURRENT (handled by the autopilot, which flies it).

On a lossy link it answers as the real ones do (ArduPilot's
GCS_MAVLink/MissionItemProtocol.cpp and GCS_Common.cpp, PX4's
mavlink_mission.cpp): during an upload it re-requests the missing item every
1 s (ArduPilot) or 250 ms (PX4) and gives up 8 s after the last item
(ArduPilot, MISSION_ACK CANCELLED) or 5 s after the last mission message
(PX4, "Operation timeout", no ACK). While it receives, ArduPilot answers
downloads and clears of that mission type DENIED / ERROR, lets only the
uploader start over with a new MISSION_COUNT, and NACKs an item out of
sequence (INVALID_SEQUENCE) without ending the upload; PX4 ignores downloads,
clears and unexpected items (saying "Busy" in a STATUSTEXT), answers a new
MISSION_COUNT ERROR once an item has arrived, and ends the upload on its
partner's MISSION_ACK CANCELLED. After an upload, a repeat of its last item
(the final ACK was lost) is ACCEPTED again by PX4 and answered ERROR by
ArduPilot, whose mission is in place all the same.

The flavour decides what the spec leaves open (see flavours.py): PX4 swaps the stored
plan in only when an upload completes; ArduPilot writes items as they
arrive, keeps home in item 0 and answers downloads the way AP_Mission stores
them. A completed upload keeps the current item where the new plan has it
(both real autopilots do, in flight too); `on_change` tells the autopilot
of every change to the flight plan so that a vehicle in flight flies the new one.
"""

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.flavours import (
    ARDUPILOT_FRAME_ECHO,
    ARDUPILOT_KEPT_PARAMS,
    COMMANDS_BY_TYPE,
    GLOBAL_FRAMES,
    MISSION_FRAME,
    NAV_COMMANDS,
    Flavour,
)

MISSION_TYPES = (
    mavlink.MAV_MISSION_TYPE_MISSION,
    mavlink.MAV_MISSION_TYPE_FENCE,
    mavlink.MAV_MISSION_TYPE_RALLY,
)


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


Emit = Callable[[mavlink.MAVLink_message], None]


@dataclass
class _Upload:
    mission_type: int
    count: int
    partner: tuple[int, int]
    received: list[Item]
    last_request_s: float
    last_receive_s: float  # the last message that keeps the upload alive (Flavour.upload_timeout_s)


class MissionServer:
    """Stored plans and the transfer state machine.

    Parameters
    ----------
    flavour : Flavour
        PX4 or ArduPilot behaviour.
    mav : pymavlink MAVLink
        Encodes the answers.
    emit : callable
        Sends one encoded message (through the faulty link).
    home_item : callable
        Returns the home position as an ArduPilot item 0, or None when there is no home.
    executing : callable
        Returns the seq of the item being flown, or None when no mission runs.
    on_change : callable(event, seq), optional
        Told of changes to the flight plan: ("item", seq) when ArduPilot writes an
        uploaded item, ("complete", count) when an upload completes, ("clear", 0).
    """

    def __init__(
        self,
        flavour: Flavour,
        mav: mavlink.MAVLink,
        emit: Emit,
        home_item: Callable[[], Item | None],
        executing: Callable[[], int | None],
        on_change: Callable[[str, int], None] | None = None,
    ) -> None:
        self.flavour = flavour
        self.mav = mav
        self.emit = emit
        self.home_item = home_item
        self.executing = executing
        self.on_change = on_change
        self._stores: dict[int, list[Item]] = {t: [] for t in MISSION_TYPES}
        self.current_seq = 0
        self.upload: _Upload | None = None
        self._last_completed: _Upload | None = None
        self.reject_next_upload: int | None = None
        self.stall_after_items: int | None = None
        self.alter_next_upload_z_m: float | None = None
        self.stalled = False
        self.rerequests = 0
        self.uploads_completed = 0

    # ---- what the rest of the mock reads -------------------------------------------------

    def items(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> list[Item]:
        """The plan as the vehicle would answer a download of it."""
        if mission_type != mavlink.MAV_MISSION_TYPE_MISSION or not self.flavour.home_slot:
            return [self._download_form(i) for i in self._stores[mission_type]]
        home = self.home_item()
        stored = self._stores[mission_type]
        if home is None and not stored:
            return []
        head = [home] if home is not None else stored[:1]
        return [self._download_form(i) for i in head + stored[1:]]

    def nav_items(self) -> list[Item]:
        """The stored flight plan as uploaded (what the vehicle flies)."""
        return list(self._stores[mavlink.MAV_MISSION_TYPE_MISSION])

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT: True (and the current item moved) if seq exists."""
        total = len(self.items())
        if not 0 <= seq < total:
            self.emit(self.mav.statustext_encode(
                mavlink.MAV_SEVERITY_WARNING, f"mission: no item {seq} (have {total})".encode()))
            return False
        self.current_seq = seq
        return True

    # ---- the protocol ----------------------------------------------------------------------

    def handle(self, msg: mavlink.MAVLink_message, now_s: float) -> None:
        """Process one mission-protocol message addressed to the vehicle."""
        kind = msg.get_type()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION)
        if kind == "MISSION_COUNT":
            self._on_count(msg.count, mission_type, partner, now_s)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(Item.from_message(msg), partner, now_s)
        elif kind == "MISSION_REQUEST_LIST":
            self._on_request_list(mission_type, partner)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._on_request(msg.seq, mission_type, partner)
        elif kind == "MISSION_CLEAR_ALL":
            self._on_clear(mission_type, partner)
        elif kind == "MISSION_ACK":
            self._on_ack(msg.type, partner, now_s)

    def tick(self, now_s: float) -> None:
        """Re-request the missing upload item after the flavour's retry period, or give
        the upload up after its protocol timeout (`Flavour.upload_timeout_s`)."""
        upload = self.upload
        if upload is None:
            return
        if now_s - upload.last_receive_s > self.flavour.upload_timeout_s:
            self.upload = None
            if self.flavour.name == "ardupilot":  # MissionItemProtocol::update
                self._ack(upload.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED,
                          upload.mission_type)
                self._say(b"Mission upload timeout")
            else:  # MavlinkMissionManager::send: no ACK
                self._say(b"Operation timeout")
            return
        if now_s - upload.last_request_s >= self.flavour.request_retry_s:
            self.rerequests += 1
            self._request(upload, now_s)

    def _busy(self, mission_type: int) -> bool:
        """An upload is under way that blocks this request: ArduPilot locks the one mission
        type being uploaded (a MissionItemProtocol each), PX4 its whole mission manager."""
        return self.upload is not None and (self.flavour.atomic_upload
                                            or self.upload.mission_type == mission_type)

    def _on_count(self, count: int, mission_type: int, partner: tuple[int, int],
                  now_s: float) -> None:
        if self.reject_next_upload is not None:
            code, self.reject_next_upload = self.reject_next_upload, None
            self._ack(partner, code, mission_type)
            return
        upload = self.upload
        if self._busy(mission_type):
            if self.flavour.atomic_upload:  # mavlink_mission.cpp, state GETLIST
                upload.last_receive_s = now_s
                if partner != upload.partner:
                    self._ack(partner, mavlink.MAV_MISSION_ERROR, mission_type)
                elif not upload.received:  # "looks like our MISSION_REQUEST was lost"
                    self._request(upload, now_s)
                else:
                    self._say(b"WPM: REJ. CMD: Busy")
                    self._ack(partner, mavlink.MAV_MISSION_ERROR, mission_type)
                return
            if partner != upload.partner:  # ArduPilot: only the uploader may restart
                self._ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)
                return
            self.upload = None  # the same partner starts over (free_upload_resources)
        capacity = self.flavour.capacity.get(mission_type)
        if capacity is None:
            self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if count > capacity:
            self._ack(partner, mavlink.MAV_MISSION_NO_SPACE, mission_type)
            return
        if count == 0:  # the spec: an empty upload clears
            self._clear(mission_type)
            self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, mission_type)
            return
        if not self.flavour.atomic_upload:  # MissionItemProtocol::truncate on MISSION_COUNT
            del self._stores[mission_type][count:]
        self.upload = _Upload(mission_type, count, partner, [], now_s, now_s)
        self._request(self.upload, now_s)

    def _on_item(self, item: Item, partner: tuple[int, int], now_s: float) -> None:
        upload = self.upload
        px4 = self.flavour.atomic_upload
        if upload is None or upload.partner != partner:
            last = self._last_completed
            if upload is not None and not px4:
                self._ack(partner, mavlink.MAV_MISSION_DENIED, item.mission_type)
            elif upload is not None:
                self._say(b"REJ. MIS ITEM: partner id mismatch")
            elif px4 and last is not None and last.partner == partner \
                    and item.seq == last.count - 1:
                # PX4: our final ACK was lost and the sender repeats its last item
                self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, last.mission_type)
            else:
                # ArduPilot (GCS_MAVLINK::handle_mission_item, not receiving): ERROR, even
                # for a repeat of the last item of an upload it completed.
                if px4:
                    self._say(b"IGN MISSION_ITEM: No transfer")
                self._ack(partner, mavlink.MAV_MISSION_ERROR, item.mission_type)
            return
        expected = len(upload.received)
        if px4:
            upload.last_receive_s = now_s
            if item.seq != expected:
                return  # PX4 ignores an item it did not ask for; its retry timer re-asks
        elif item.seq != expected:  # ArduPilot NACKs any other seq, but keeps the session
            self._ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE, upload.mission_type)
            return
        result = self._check(item, upload.mission_type)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            # Both end the transfer on a bad item; PX4's stored plan is unchanged, ArduPilot
            # keeps what it wrote so far.
            self._ack(partner, result, upload.mission_type)
            self.upload = None
            return
        if self.alter_next_upload_z_m is not None:  # the fault: store a z other than the one sent
            item = replace(item, z=item.z + self.alter_next_upload_z_m)
        upload.received.append(item)
        upload.last_receive_s = now_s
        if not px4:
            self._write(item)
            self._changed("item", item.seq, upload.mission_type)
        if self.stall_after_items is not None and len(upload.received) >= self.stall_after_items:
            self.stalled = True
            return
        if len(upload.received) < upload.count:
            self._request(upload, now_s)
            return
        if px4:
            self._stores[upload.mission_type] = list(upload.received)
        self.upload = None
        self._last_completed = upload
        self.uploads_completed += 1
        self.alter_next_upload_z_m = None
        if upload.mission_type == mavlink.MAV_MISSION_TYPE_MISSION \
                and self.current_seq >= upload.count:
            self.current_seq = 0
        self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, upload.mission_type)
        self._changed("complete", upload.count, upload.mission_type)

    def _on_ack(self, result: int, partner: tuple[int, int], now_s: float) -> None:
        """PX4 ends an upload its partner cancels (MISSION_ACK OPERATION_CANCELLED while it
        receives); ArduPilot takes no MISSION_ACK from a ground station."""
        upload = self.upload
        if (self.flavour.atomic_upload and upload is not None and upload.partner == partner
                and result == mavlink.MAV_MISSION_OPERATION_CANCELLED):
            self.upload = None

    def _check(self, item: Item, mission_type: int) -> int:
        if item.mission_type != mission_type:
            return mavlink.MAV_MISSION_ERROR
        if item.command not in COMMANDS_BY_TYPE[mission_type]:
            return mavlink.MAV_MISSION_UNSUPPORTED
        positional = item.command in NAV_COMMANDS or mission_type != mavlink.MAV_MISSION_TYPE_MISSION
        allowed = GLOBAL_FRAMES if positional else GLOBAL_FRAMES | {MISSION_FRAME}
        if item.frame not in allowed:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        return mavlink.MAV_MISSION_ACCEPTED

    def _write(self, item: Item) -> None:
        store = self._stores[item.mission_type]
        if self.flavour.home_slot and item.mission_type == mavlink.MAV_MISSION_TYPE_MISSION \
                and item.seq == 0:
            if not store:  # AP_Mission::replace_cmd ignores index 0; keep a placeholder
                store.append(item)
            return
        if item.seq < len(store):
            store[item.seq] = item
        else:
            store.append(item)

    def _on_request_list(self, mission_type: int, partner: tuple[int, int]) -> None:
        if self._busy(mission_type):
            if self.flavour.atomic_upload:  # PX4 ignores it, and says so
                self._say(b"Mission download request ignored, already active")
            else:
                self._ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)
            return
        if mission_type not in self._stores:
            self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        self.emit(self.mav.mission_count_encode(
            partner[0], partner[1], len(self.items(mission_type)), mission_type))

    def _on_request(self, seq: int, mission_type: int, partner: tuple[int, int]) -> None:
        if self._busy(mission_type):
            if self.flavour.atomic_upload:
                self._say(b"WPM: REJ. CMD: Busy")
            else:
                self._ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)
            return
        if mission_type not in self._stores:
            self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        items = self.items(mission_type)
        if not 0 <= seq < len(items):
            self._ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        i = items[seq]
        self.emit(self.mav.mission_item_int_encode(
            partner[0], partner[1], i.seq, i.frame, i.command, i.current, i.autocontinue,
            i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z, i.mission_type))

    def _on_clear(self, mission_type: int, partner: tuple[int, int]) -> None:
        if self._busy(mission_type):
            if self.flavour.atomic_upload:  # PX4 ignores it, and says so
                self._say(b"WPM: IGN CLEAR CMD: Busy")
            else:  # MissionItemProtocol::handle_mission_clear_all
                self._ack(partner, mavlink.MAV_MISSION_ERROR, mission_type)
            return
        if mission_type not in self._stores:
            self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if (self.flavour.name == "ardupilot" and self.executing() is not None
                and mission_type == mavlink.MAV_MISSION_TYPE_MISSION):
            # mission.md, ArduPilot: "A mission cannot be cleared while it is being executed"
            self._ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)
            return
        self._clear(mission_type)
        self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, mission_type)

    def _clear(self, mission_type: int) -> None:
        self._stores[mission_type] = []
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.current_seq = 0
        self._changed("clear", 0, mission_type)

    def _changed(self, event: str, seq: int, mission_type: int) -> None:
        if self.on_change is not None and mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.on_change(event, seq)

    def _download_form(self, item: Item) -> Item:
        """How the flavour answers a download of a stored item."""
        executing = self.executing()
        if self.flavour.name == "px4":
            current = int(item.mission_type == mavlink.MAV_MISSION_TYPE_MISSION
                          and item.seq == self.current_seq)
            return replace(item, current=current)
        # ArduPilot: AP_Mission packs commands (float32 params, altitude in cm), echoes the
        # float frame numbers, sets current only on the command being flown, autocontinue 1.
        kept = ARDUPILOT_KEPT_PARAMS.get(item.command, (1, 2, 3, 4))
        params = [float(np.float32(getattr(item, f"param{k}"))) if k in kept else 0.0
                  for k in (1, 2, 3, 4)]
        return replace(
            item,
            frame=ARDUPILOT_FRAME_ECHO.get(item.frame, item.frame),
            current=int(executing is not None and item.seq == executing),
            autocontinue=1,
            param1=params[0], param2=params[1], param3=params[2], param4=params[3],
            z=float(np.float32(round(item.z * 100.0) / 100.0)),
        )

    def _request(self, upload: _Upload, now_s: float) -> None:
        upload.last_request_s = now_s
        self.emit(self.mav.mission_request_int_encode(
            upload.partner[0], upload.partner[1], len(upload.received), upload.mission_type))

    def _say(self, text: bytes) -> None:
        self.emit(self.mav.statustext_encode(mavlink.MAV_SEVERITY_WARNING, text))

    def _ack(self, partner: tuple[int, int], result: int, mission_type: int) -> None:
        self.emit(self.mav.mission_ack_encode(partner[0], partner[1], result, mission_type))
