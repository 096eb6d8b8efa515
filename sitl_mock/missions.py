"""The vehicle's side of the MAVLink mission protocol, for mission, fence and rally.

Follows mavlink.io/en/services/mission.html: upload (MISSION_COUNT ->
MISSION_REQUEST_INT ... -> MISSION_ACK, in sitl_mock.mission_upload with its
timers and faults), download (MISSION_REQUEST_LIST -> MISSION_COUNT ->
MISSION_REQUEST_INT -> MISSION_ITEM_INT ...; stateless on the vehicle's
side, the ground station re-requests), MISSION_CLEAR_ALL,
MISSION_SET_CURRENT (handled by the autopilot, which flies it).

While it receives, ArduPilot answers downloads and clears of that mission
type DENIED / ERROR; PX4 ignores downloads and clears (saying "Busy" in a
STATUSTEXT), as their GCS_MAVLink/MissionItemProtocol.cpp and
mavlink_mission.cpp do.

The flavour decides what the spec leaves open (see flavours.py): ArduPilot
keeps home in item 0 and answers downloads the way AP_Mission stores them. A
completed upload keeps the current item where the new plan has it (both real
autopilots do, in flight too); `on_change` tells the autopilot of every
change to the flight plan so that a vehicle in flight flies the new one.
"""

from collections.abc import Callable
from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.flavours import ARDUPILOT_FRAME_ECHO, ARDUPILOT_KEPT_PARAMS, Flavour
from sitl_mock.mission_upload import UploadReceiver
from sitl_mock.plans import Emit, Item, Plans, Replies


class MissionServer:
    """Stored plans, the download side, and the upload state machine (`receiver`).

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
        self.plans = Plans(flavour.home_slot, on_change)
        self.replies = Replies(mav, emit)
        self.receiver = UploadReceiver(flavour, self.plans, self.replies)

    @property
    def current_seq(self) -> int:
        """The mission item in force (MISSION_CURRENT's seq)."""
        return self.plans.current_seq

    @current_seq.setter
    def current_seq(self, seq: int) -> None:
        self.plans.current_seq = seq

    # ---- what the rest of the mock reads -------------------------------------------------

    def items(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> list[Item]:
        """The plan as the vehicle would answer a download of it."""
        stored = self.plans.by_type[mission_type]
        if mission_type != mavlink.MAV_MISSION_TYPE_MISSION or not self.flavour.home_slot:
            return [self._download_form(i) for i in stored]
        home = self.home_item()
        if home is None and not stored:
            return []
        head = [home] if home is not None else stored[:1]
        return [self._download_form(i) for i in head + stored[1:]]

    def nav_items(self) -> list[Item]:
        """The stored flight plan as uploaded (what the vehicle flies)."""
        return list(self.plans.by_type[mavlink.MAV_MISSION_TYPE_MISSION])

    def has_flight_plan(self) -> bool:
        """A flight plan is stored (beyond ArduPilot's home in item 0)."""
        first = 1 if self.flavour.home_slot else 0
        return len(self.nav_items()) > first

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT: True (and the current item moved) if seq exists."""
        total = len(self.items())
        if not 0 <= seq < total:
            self.replies.say(f"mission: no item {seq} (have {total})".encode())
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
            self.receiver.on_count(msg.count, mission_type, partner, now_s)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self.receiver.on_item(Item.from_message(msg), partner, now_s)
        elif kind == "MISSION_REQUEST_LIST":
            self._on_request_list(mission_type, partner)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._on_request(msg.seq, mission_type, partner)
        elif kind == "MISSION_CLEAR_ALL":
            self._on_clear(mission_type, partner)
        elif kind == "MISSION_ACK":
            self.receiver.on_ack(msg.type, partner)

    def tick(self, now_s: float) -> None:
        """Run the upload's timers (see `UploadReceiver.tick`)."""
        self.receiver.tick(now_s)

    def _refused(self, mission_type: int, partner: tuple[int, int], px4_text: bytes,
                 ardupilot_result: int) -> bool:
        """Refuse a download or clear (True) while an upload blocks it, PX4 saying `px4_text`
        in a STATUSTEXT and ArduPilot acking `ardupilot_result`, or of an unknown mission
        type (ack UNSUPPORTED)."""
        if self.receiver.busy(mission_type):
            if self.flavour.atomic_upload:
                self.replies.say(px4_text)
            else:
                self.replies.ack(partner, ardupilot_result, mission_type)
            return True
        if mission_type not in self.plans.by_type:
            self.replies.ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return True
        return False

    def _on_request_list(self, mission_type: int, partner: tuple[int, int]) -> None:
        # PX4 ignores it while busy, and says so
        if self._refused(mission_type, partner,
                         b"Mission download request ignored, already active",
                         mavlink.MAV_MISSION_DENIED):
            return
        self.emit(self.mav.mission_count_encode(
            partner[0], partner[1], len(self.items(mission_type)), mission_type))

    def _on_request(self, seq: int, mission_type: int, partner: tuple[int, int]) -> None:
        if self._refused(mission_type, partner, b"WPM: REJ. CMD: Busy",
                         mavlink.MAV_MISSION_DENIED):
            return
        items = self.items(mission_type)
        if not 0 <= seq < len(items):
            self.replies.ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        i = items[seq]
        self.emit(self.mav.mission_item_int_encode(
            partner[0], partner[1], i.seq, i.frame, i.command, i.current, i.autocontinue,
            i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z, i.mission_type))

    def _on_clear(self, mission_type: int, partner: tuple[int, int]) -> None:
        # PX4 ignores it while busy, and says so; ArduPilot's result as in
        # MissionItemProtocol::handle_mission_clear_all
        if self._refused(mission_type, partner, b"WPM: IGN CLEAR CMD: Busy",
                         mavlink.MAV_MISSION_ERROR):
            return
        if (self.flavour.name == "ardupilot" and self.executing() is not None
                and mission_type == mavlink.MAV_MISSION_TYPE_MISSION):
            # mission.md, ArduPilot: "A mission cannot be cleared while it is being executed"
            self.replies.ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)
            return
        self.plans.clear(mission_type)
        self.replies.ack(partner, mavlink.MAV_MISSION_ACCEPTED, mission_type)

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


__all__ = ["MissionServer"]
