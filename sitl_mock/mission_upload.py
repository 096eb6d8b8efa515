"""The vehicle's side of a mission upload, with its own retry and give-up timers.

MISSION_COUNT -> MISSION_REQUEST_INT ... -> MISSION_ACK (mavlink.io/en/services/
mission.html), the vehicle re-requesting a missing item on its own timer. On
a lossy link it answers as the real ones do (ArduPilot's
GCS_MAVLink/MissionItemProtocol.cpp and GCS_Common.cpp, PX4's
mavlink_mission.cpp): it re-requests the missing item every 1 s (ArduPilot)
or 250 ms (PX4) and gives up 8 s after the last item (ArduPilot, MISSION_ACK
CANCELLED) or 5 s after the last mission message (PX4, "Operation timeout",
no ACK). While it receives, ArduPilot lets only the uploader start over with
a new MISSION_COUNT and NACKs an item out of sequence (INVALID_SEQUENCE)
without ending the upload; PX4 ignores unexpected items, answers a new
MISSION_COUNT ERROR once an item has arrived, and ends the upload on its
partner's MISSION_ACK CANCELLED. After an upload, a repeat of its last item
(the final ACK was lost) is ACCEPTED again by PX4 and answered ERROR by
ArduPilot, whose mission is in place all the same. PX4 swaps the stored plan
in only when an upload completes; ArduPilot writes items as they arrive.

The upload faults (sitl_mock.faults) act here: reject the next upload,
stall after some items, store a z other than the one sent.
"""

from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.flavours import COMMANDS_BY_TYPE, GLOBAL_FRAMES, MISSION_FRAME, NAV_COMMANDS, Flavour
from sitl_mock.plans import Item, Plans, Replies


@dataclass
class Upload:
    """One upload under way: what was asked for, from whom, and what has arrived."""

    mission_type: int
    count: int
    partner: tuple[int, int]
    received: list[Item]
    last_request_s: float
    last_receive_s: float  # the last message that keeps the upload alive (Flavour.upload_timeout_s)


class UploadReceiver:
    """The upload state machine and its faults.

    Parameters
    ----------
    flavour : Flavour
        PX4 or ArduPilot behaviour.
    plans : Plans
        Where the uploaded items are stored.
    replies : Replies
        Sends the answers (through the faulty link).

    Example
    -------
    >>> from sitl_mock.flavours import FLAVOURS
    >>> sent = []
    >>> mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    >>> receiver = UploadReceiver(FLAVOURS["px4"], Plans(False), Replies(mav, sent.append))
    >>> receiver.on_count(3, mavlink.MAV_MISSION_TYPE_MISSION, (245, 190), 0.0)
    >>> sent[-1].get_type(), sent[-1].seq
    ('MISSION_REQUEST_INT', 0)
    """

    def __init__(self, flavour: Flavour, plans: Plans, replies: Replies) -> None:
        self.flavour = flavour
        self.plans = plans
        self.replies = replies
        self.upload: Upload | None = None
        self._last_completed: Upload | None = None
        self.reject_next_upload: int | None = None
        self.stall_after_items: int | None = None
        self.alter_next_upload_z_m: float | None = None
        self.stalled = False
        self.rerequests = 0

    def busy(self, mission_type: int) -> bool:
        """An upload is under way that blocks this request: ArduPilot locks the one mission
        type being uploaded (a MissionItemProtocol each), PX4 its whole mission manager."""
        return self.upload is not None and (self.flavour.atomic_upload
                                            or self.upload.mission_type == mission_type)

    def tick(self, now_s: float) -> None:
        """Re-request the missing upload item after the flavour's retry period, or give
        the upload up after its protocol timeout (`Flavour.upload_timeout_s`)."""
        upload = self.upload
        if upload is None:
            return
        if now_s - upload.last_receive_s > self.flavour.upload_timeout_s:
            self.upload = None
            if self.flavour.name == "ardupilot":  # MissionItemProtocol::update
                self.replies.ack(upload.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED,
                                 upload.mission_type)
                self.replies.say(b"Mission upload timeout")
            else:  # MavlinkMissionManager::send: no ACK
                self.replies.say(b"Operation timeout")
            return
        if now_s - upload.last_request_s >= self.flavour.request_retry_s:
            self.rerequests += 1
            self._request(upload, now_s)

    def on_count(self, count: int, mission_type: int, partner: tuple[int, int],
                 now_s: float) -> None:
        """MISSION_COUNT: an upload begins (or starts over, or is refused)."""
        if self.reject_next_upload is not None:
            code, self.reject_next_upload = self.reject_next_upload, None
            self.replies.ack(partner, code, mission_type)
            return
        upload = self.upload
        if self.busy(mission_type):
            if self.flavour.atomic_upload:  # mavlink_mission.cpp, state GETLIST
                upload.last_receive_s = now_s
                if partner != upload.partner:
                    self.replies.ack(partner, mavlink.MAV_MISSION_ERROR, mission_type)
                elif not upload.received:  # "looks like our MISSION_REQUEST was lost"
                    self._request(upload, now_s)
                else:
                    self.replies.say(b"WPM: REJ. CMD: Busy")
                    self.replies.ack(partner, mavlink.MAV_MISSION_ERROR, mission_type)
                return
            if partner != upload.partner:  # ArduPilot: only the uploader may restart
                self.replies.ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)
                return
            self.upload = None  # the same partner starts over (free_upload_resources)
        capacity = self.flavour.capacity.get(mission_type)
        if capacity is None:
            self.replies.ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if count > capacity:
            self.replies.ack(partner, mavlink.MAV_MISSION_NO_SPACE, mission_type)
            return
        if count == 0:  # the spec: an empty upload clears
            self.plans.clear(mission_type)
            self.replies.ack(partner, mavlink.MAV_MISSION_ACCEPTED, mission_type)
            return
        if not self.flavour.atomic_upload:  # MissionItemProtocol::truncate on MISSION_COUNT
            del self.plans.by_type[mission_type][count:]
        self.upload = Upload(mission_type, count, partner, [], now_s, now_s)
        self._request(self.upload, now_s)

    def on_item(self, item: Item, partner: tuple[int, int], now_s: float) -> None:
        """MISSION_ITEM_INT (or MISSION_ITEM): one item of the upload, or one out of turn."""
        upload = self.upload
        px4 = self.flavour.atomic_upload
        if upload is None or upload.partner != partner:
            last = self._last_completed
            if upload is not None and not px4:
                self.replies.ack(partner, mavlink.MAV_MISSION_DENIED, item.mission_type)
            elif upload is not None:
                self.replies.say(b"REJ. MIS ITEM: partner id mismatch")
            elif px4 and last is not None and last.partner == partner \
                    and item.seq == last.count - 1:
                # PX4: our final ACK was lost and the sender repeats its last item
                self.replies.ack(partner, mavlink.MAV_MISSION_ACCEPTED, last.mission_type)
            else:
                # ArduPilot (GCS_MAVLINK::handle_mission_item, not receiving): ERROR, even
                # for a repeat of the last item of an upload it completed.
                if px4:
                    self.replies.say(b"IGN MISSION_ITEM: No transfer")
                self.replies.ack(partner, mavlink.MAV_MISSION_ERROR, item.mission_type)
            return
        expected = len(upload.received)
        if px4:
            upload.last_receive_s = now_s
            if item.seq != expected:
                return  # PX4 ignores an item it did not ask for; its retry timer re-asks
        elif item.seq != expected:  # ArduPilot NACKs any other seq, but keeps the session
            self.replies.ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE, upload.mission_type)
            return
        result = _check(item, upload.mission_type)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            # Both end the transfer on a bad item; PX4's stored plan is unchanged, ArduPilot
            # keeps what it wrote so far.
            self.replies.ack(partner, result, upload.mission_type)
            self.upload = None
            return
        if self.alter_next_upload_z_m is not None:  # the fault: store a z other than the one sent
            item = replace(item, z=item.z + self.alter_next_upload_z_m)
        upload.received.append(item)
        upload.last_receive_s = now_s
        if not px4:
            self.plans.write(item)
            self.plans.changed("item", item.seq, upload.mission_type)
        if self.stall_after_items is not None and len(upload.received) >= self.stall_after_items:
            self.stalled = True
            return
        if len(upload.received) < upload.count:
            self._request(upload, now_s)
            return
        if px4:
            self.plans.by_type[upload.mission_type] = list(upload.received)
        self.upload = None
        self._last_completed = upload
        self.alter_next_upload_z_m = None
        self.replies.ack(partner, mavlink.MAV_MISSION_ACCEPTED, upload.mission_type)
        self.plans.completed(upload.mission_type, upload.count)

    def on_ack(self, result: int, partner: tuple[int, int]) -> None:
        """PX4 ends an upload its partner cancels (MISSION_ACK OPERATION_CANCELLED while it
        receives); ArduPilot takes no MISSION_ACK from a ground station."""
        upload = self.upload
        if (self.flavour.atomic_upload and upload is not None and upload.partner == partner
                and result == mavlink.MAV_MISSION_OPERATION_CANCELLED):
            self.upload = None

    def _request(self, upload: Upload, now_s: float) -> None:
        upload.last_request_s = now_s
        self.replies.request(upload.partner, len(upload.received), upload.mission_type)


def _check(item: Item, mission_type: int) -> int:
    """MAV_MISSION_RESULT for storing `item` in a plan of `mission_type`."""
    if item.mission_type != mission_type:
        return mavlink.MAV_MISSION_ERROR
    if item.command not in COMMANDS_BY_TYPE[mission_type]:
        return mavlink.MAV_MISSION_UNSUPPORTED
    positional = item.command in NAV_COMMANDS or mission_type != mavlink.MAV_MISSION_TYPE_MISSION
    allowed = GLOBAL_FRAMES if positional else GLOBAL_FRAMES | {MISSION_FRAME}
    if item.frame not in allowed:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    return mavlink.MAV_MISSION_ACCEPTED


__all__ = ["UploadReceiver", "Upload"]
