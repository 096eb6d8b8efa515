"""A UDP relay with the mock's faults, to put between a ground station and a real autopilot.

The vehicle (a SITL sending to a UDP port) talks to the relay's vehicle side;
the relay forwards everything to a ground-station port and back, each
datagram passing `FaultyLink` on the ground side: loss, latency and
duplicates, both ways, as with the mock itself. Tests use it to slow a real
ArduCopter SITL's mission transfer down enough to cut it mid-way.

Example
-------
>>> with Relay(vehicle_port=14550, ground=("127.0.0.1", 14560)) as relay:  # doctest: +SKIP
...     relay.set_faults(latency_s=0.15)   # a MAVSDK on udpin://127.0.0.1:14560 now lags
"""

import select
import socket
import threading

from sitl_mock.cli import Address
from sitl_mock.faults import Faults, FaultyLink


class Relay:
    """Forward datagrams between a vehicle and a ground station, with faults on the way.

    Parameters
    ----------
    vehicle_port : int
        The 127.0.0.1 UDP port the vehicle sends to (it must be free: the relay binds it).
    ground : (host, port)
        Where the ground station listens.
    seed : int
        Seeds the fault draws.
    """

    def __init__(self, vehicle_port: int, ground: Address, seed: int = 0) -> None:
        self._vehicle_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_sock.bind(("127.0.0.1", vehicle_port))
        self._vehicle_sock.setblocking(False)
        ground_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ground_sock.bind(("127.0.0.1", 0))
        self._ground = FaultyLink(ground_sock, seed)
        self._ground_address = ground
        self._vehicle_address: Address | None = None  # learnt from its first datagram
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sitl-relay", daemon=True)

    def set_faults(self, **changes: object) -> Faults:
        """Change the faults on the ground side (loss, latency_s, duplicate)."""
        self._ground.faults = self._ground.faults.updated(**changes)
        return self._ground.faults

    def __enter__(self) -> "Relay":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._vehicle_sock.close()
        self._ground.sock.close()

    def _run(self) -> None:
        sockets = [self._vehicle_sock, self._ground.sock]
        while not self._stop.is_set():
            select.select(sockets, [], [], 0.005)
            while True:
                try:
                    data, address = self._vehicle_sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                    break
                self._vehicle_address = address
                self._ground.send(data, self._ground_address)
            for data, _ in self._ground.receive():
                if self._vehicle_address is not None:
                    try:
                        self._vehicle_sock.sendto(data, self._vehicle_address)
                    except OSError:
                        pass  # UDP: a datagram the kernel will not take is lost
            self._ground.flush()


__all__ = ["Relay"]
