"""The ground station's side of the mission protocol in plain pymavlink: an independent reader.

Tests and benchmarks use it to see what a vehicle (this mock, or a real SITL)
holds without going through the program under test (ecoflight_companion's
MAVSDK link), so a check never shares the code it checks. It follows
mavlink.io/en/services/mission.html from the other end: download is
MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT / MISSION_ITEM_INT
for each item -> MISSION_ACK; upload is MISSION_COUNT -> the vehicle's
MISSION_REQUEST(_INT) for each item -> MISSION_ITEM_INT -> the vehicle's
MISSION_ACK. Each message is sent again after `item_timeout_s` of silence,
`retries` times at most.

Example
-------
>>> with MissionClient("udpin:127.0.0.1:14550") as client:  # doctest: +SKIP
...     items = client.download()
...     same_mission(items, wanted, home_slot=True)
"""

import math
import time
from collections.abc import Sequence

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.cli import MockInputError
from sitl_mock.flavours import NAV_COMMANDS
from sitl_mock.plans import Item

_MISSION = mavlink.MAV_MISSION_TYPE_MISSION


class MissionClientError(RuntimeError):
    """The vehicle did not answer, or refused; the message is one sentence."""


class MissionClient:
    """A pymavlink link to one vehicle, for reading (and writing) its mission.

    Parameters
    ----------
    connection : str
        A pymavlink connection string: ``udpin:127.0.0.1:PORT`` (listen where the
        vehicle sends, as ArduPilot SITL's ``--serial0 udpclient:...``) or
        ``udpout:HOST:PORT`` (send to the vehicle first, as to the mock's own port).
    heartbeat_timeout_s : float
        How long to wait for the vehicle's first heartbeat.
    item_timeout_s, retries : float, int
        Each request is sent again after this much silence, this many times at most.
    """

    def __init__(self, connection: str, *, heartbeat_timeout_s: float = 10.0,
                 item_timeout_s: float = 1.0, retries: int = 10) -> None:
        if not item_timeout_s > 0 or retries < 0:
            raise MockInputError(f"item_timeout_s must be > 0 and retries >= 0, got "
                                 f"{item_timeout_s} and {retries}.")
        self.item_timeout_s = item_timeout_s
        self.retries = retries
        self._conn = mavutil.mavlink_connection(connection, source_system=253,
                                                source_component=mavlink.MAV_COMP_ID_MISSIONPLANNER,
                                                dialect="common")
        deadline = time.monotonic() + heartbeat_timeout_s
        while True:
            if connection.startswith("udpout"):
                self._conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                              0, 0, 0)
            beat = self._conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if beat is not None and beat.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:
                self.target = (beat.get_srcSystem(), beat.get_srcComponent())
                return
            if time.monotonic() >= deadline:
                self._conn.close()
                raise MissionClientError(f"no heartbeat at {connection} within "
                                         f"{heartbeat_timeout_s:g} s.")

    def __enter__(self) -> "MissionClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection."""
        self._conn.close()

    def _exchange(self, send, accept, what: str):
        """send(), then wait for a message that accept()s (returns it), sending again on
        each timeout; MissionClientError once the retries are spent."""
        for _ in range(self.retries + 1):
            send()
            deadline = time.monotonic() + self.item_timeout_s
            while (left := deadline - time.monotonic()) > 0:
                msg = self._conn.recv_match(blocking=True, timeout=left)
                if msg is None or (msg.get_srcSystem(), msg.get_srcComponent()) != self.target:
                    continue
                answer = accept(msg)
                if answer is not None:
                    return answer
        raise MissionClientError(f"the vehicle did not answer {what} "
                                 f"({self.retries + 1} tries of {self.item_timeout_s:g} s).")

    def download(self) -> list[Item]:
        """The mission the vehicle holds now (ArduPilot: item 0 is its home).

        Raises
        ------
        MissionClientError
            No answer after the retries, or the vehicle refused (its MISSION_ACK).
        """
        system, component = self.target
        mav = self._conn.mav

        def refused(msg):
            if msg.get_type() == "MISSION_ACK" and msg.type != mavlink.MAV_MISSION_ACCEPTED:
                raise MissionClientError(f"the vehicle refused the download (MISSION_ACK "
                                         f"{msg.type}).")

        def count_of(msg):
            refused(msg)
            return msg.count if msg.get_type() == "MISSION_COUNT" else None

        count = self._exchange(lambda: mav.mission_request_list_send(system, component, _MISSION),
                               count_of, "the mission request list")
        items = []
        for seq in range(count):
            def item_of(msg, seq=seq):
                refused(msg)
                if msg.get_type() == "MISSION_ITEM_INT" and msg.seq == seq:
                    return Item.from_message(msg)
                return None

            items.append(self._exchange(
                lambda seq=seq: mav.mission_request_int_send(system, component, seq, _MISSION),
                item_of, f"the request for item {seq} of {count}"))
        mav.mission_ack_send(system, component, mavlink.MAV_MISSION_ACCEPTED, _MISSION)
        return items

    def upload(self, items: Sequence[Item]) -> None:
        """Replace the vehicle's mission with `items` (seq 0..n-1).

        Raises
        ------
        MissionClientError
            No answer after the retries, or the vehicle refused (its MISSION_ACK).
        """
        system, component = self.target
        mav = self._conn.mav
        last_sent: list = [lambda: mav.mission_count_send(system, component, len(items),
                                                          _MISSION)]

        def next_step(msg):
            kind = msg.get_type()
            if kind == "MISSION_ACK":
                if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                    raise MissionClientError(f"the vehicle refused the upload (MISSION_ACK "
                                             f"{msg.type}).")
                return "done"
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and 0 <= msg.seq < len(items):
                i = items[msg.seq]
                last_sent[0] = lambda: mav.mission_item_int_send(
                    system, component, i.seq, i.frame, i.command, i.current, i.autocontinue,
                    i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z, _MISSION)
                return "item"
            return None

        while self._exchange(lambda: last_sent[0](), next_step, "the mission upload") != "done":
            pass


def same_mission(held: Sequence[Item], wanted: Sequence[Item], *, home_slot: bool) -> bool:
    """Whether `held` (a download) is the mission `wanted`, item for item: same count,
    command, and for commands with a position the same x, y and z within a centimetre
    (ArduPilot stores centimetres). With `home_slot` (ArduPilot) item 0 is the vehicle's
    home, whatever was sent there, and is not compared.

    Example
    -------
    >>> same_mission(client.download(), planned, home_slot=True)  # doctest: +SKIP
    True
    """
    if len(held) != len(wanted):
        return False
    for a, b in list(zip(held, wanted))[1 if home_slot else 0:]:
        if int(a.command) != int(b.command):
            return False
        if int(a.command) in NAV_COMMANDS and not (
                int(a.x) == int(b.x) and int(a.y) == int(b.y)
                and (math.isclose(a.z, b.z, abs_tol=0.011))):
            return False
    return True


__all__ = ["MissionClient", "MissionClientError", "same_mission"]
