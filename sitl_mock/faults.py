"""Faults on demand, and the thin lossy wrapper between the UDP socket and the protocol.

The wrapper drops, delays and duplicates whole datagrams (one MAVLink packet
each), in both directions. The draws are seeded, with one generator per
direction and message id, so the fate of, say, the n-th MISSION_ITEM_INT does
not depend on how many heartbeats happened to go out before it: a seed
repeats a run.
"""

import heapq
import math
import random
import socket
import time
from dataclasses import dataclass, field, replace

from sitl_mock.cli import Address, MockInputError


@dataclass(frozen=True)
class Faults:
    """What the mock does wrong, on purpose.

    loss: probability of dropping each datagram, applied to both directions.
    latency_s: extra one-way delay added to each datagram, both directions.
    duplicate: probability of delivering a datagram twice.
    reject_upload: a MAV_MISSION_RESULT code answered to the next upload's
        MISSION_COUNT (one upload only; then cleared), or None.
    stall_after_items: stop answering an upload after this many items have been
        received (the link "dies"); `set_faults(stall_after_items=None)` brings it back.
    alter_upload_z_m: the vehicle stores the next completed upload with every item's z
        raised by this many metres (one upload only; then cleared), or None: what it
        echoes then differs from what was sent.
    refuse_arm: refuse every arm command, as the flavour refuses one: ArduPilot
        MAV_RESULT_FAILED with STATUSTEXT "Arm: Safety switch" (the hardware safety
        switch is on), PX4 MAV_RESULT_TEMPORARILY_REJECTED (PX4 says why only in an
        EVENT message).
    no_position: the vehicle has no GPS fix: no position, no home, the pre-arm bit
        clear and no arming in a mode that needs a position (ArduPilot: "Arm: Need
        Position Estimate", and "PreArm: ..." every 30 s; like the real one it still
        arms in STABILIZE, its boot mode, but then refuses AUTO), no AUTO while armed.
    """

    loss: float = 0.0
    latency_s: float = 0.0
    duplicate: float = 0.0
    reject_upload: int | None = None
    stall_after_items: int | None = None
    alter_upload_z_m: float | None = None
    refuse_arm: bool = False
    no_position: bool = False

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise MockInputError(f"fault {name} must be a probability in [0, 1], got {value}.")
        if self.latency_s < 0.0:
            raise MockInputError(f"fault latency_s must be >= 0 seconds, got {self.latency_s}.")
        if self.stall_after_items is not None and self.stall_after_items < 0:
            raise MockInputError(
                f"fault stall_after_items must be >= 0 items, got {self.stall_after_items}."
            )
        if self.alter_upload_z_m is not None and not math.isfinite(self.alter_upload_z_m):
            raise MockInputError(
                f"fault alter_upload_z_m must be finite metres, got {self.alter_upload_z_m}."
            )

    def updated(self, **changes: object) -> "Faults":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)  # type: ignore[arg-type]


@dataclass
class LinkStats:
    """Datagram counts, so tests can show that faults really happened."""

    sent: int = 0
    received: int = 0
    dropped_out: int = 0
    dropped_in: int = 0
    duplicated: int = 0


@dataclass(order=True)
class _Pending:
    due: float
    order: int
    data: bytes = field(compare=False)
    address: Address = field(compare=False)


class FaultyLink:
    """A non-blocking UDP socket whose traffic passes through `Faults`.

    Parameters
    ----------
    sock : socket.socket
        A bound UDP socket (the wrapper makes it non-blocking).
    seed : int
        Seeds the loss and duplication draws, one generator per direction.
    """

    def __init__(self, sock: socket.socket, seed: int = 0) -> None:
        self.sock = sock
        self.sock.setblocking(False)
        self.faults = Faults()
        self.stats = LinkStats()
        self._seed = seed
        self._rng: dict[tuple[bool, int], random.Random] = {}
        self._pending: dict[bool, list[_Pending]] = {True: [], False: []}
        self._order = 0

    def send(self, data: bytes, address: Address) -> None:
        """Send one datagram to `address`, subject to the faults."""
        self._admit(data, address, inbound=False)
        self.flush()

    def flush(self) -> None:
        """Transmit the outbound datagrams whose delay has passed."""
        for data, address in self._due(inbound=False):
            try:
                self.sock.sendto(data, address)
                self.stats.sent += 1
            except OSError:
                pass  # UDP: a datagram the kernel will not take is a lost datagram

    def receive(self) -> list[tuple[bytes, Address]]:
        """Read what the socket holds and return the inbound datagrams now due, in order."""
        while True:
            try:
                data, address = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue  # ICMP "port unreachable" from a peer that is not listening yet
            self._admit(data, address, inbound=True)
        due = self._due(inbound=True)
        self.stats.received += len(due)
        return due

    def _admit(self, data: bytes, address: Address, inbound: bool) -> None:
        key = (inbound, _message_id(data))
        rng = self._rng.get(key)
        if rng is None:
            rng = self._rng[key] = random.Random(f"{self._seed}/{inbound}/{key[1]}")
        faults = self.faults
        if faults.loss and rng.random() < faults.loss:
            if inbound:
                self.stats.dropped_in += 1
            else:
                self.stats.dropped_out += 1
            return
        copies = 2 if faults.duplicate and rng.random() < faults.duplicate else 1
        self.stats.duplicated += copies - 1
        due = time.monotonic() + faults.latency_s
        for _ in range(copies):
            self._order += 1
            heapq.heappush(self._pending[inbound], _Pending(due, self._order, data, address))

    def _due(self, inbound: bool) -> list[tuple[bytes, Address]]:
        queue = self._pending[inbound]
        now = time.monotonic()
        out = []
        while queue and queue[0].due <= now:
            item = heapq.heappop(queue)
            out.append((item.data, item.address))
        return out


def _message_id(data: bytes) -> int:
    """The MAVLink message id in a datagram's first packet header (-1 if not MAVLink)."""
    if len(data) >= 10 and data[0] == 0xFD:  # MAVLink 2: 24-bit id at bytes 7..9
        return data[7] | data[8] << 8 | data[9] << 16
    if len(data) >= 6 and data[0] == 0xFE:  # MAVLink 1: 8-bit id at byte 5
        return data[5]
    return -1
