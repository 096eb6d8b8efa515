"""A pymavlink-scripted autopilot for tests and demos (issue 6).

It speaks MAVLink 2 over real UDP the way PX4 or ArduPilot does, so the real
MAVSDK connects, reads telemetry, uploads, downloads and flies missions.

Python API::

    from sitl_mock import MockAutopilot, free_udp_port
    port = free_udp_port()
    with MockAutopilot(("127.0.0.1", port), flavour="px4", speedup=20) as mock:
        ...  # MAVSDK: add_any_connection(f"udpin://0.0.0.0:{port}")
        mock.snapshot(); mock.mission_items(); mock.set_faults(loss=0.2)

Command line: ``sitl-mock --out udp:127.0.0.1:14540 [--flavour px4|ardupilot] ...``
(see ``sitl-mock --help``).

Where the flavours differ (flavours.py): ArduPilot streams only what a link
asks for (MAVSDK's ``telemetry.set_rate_*``), keeps home in mission item 0,
writes items as they arrive, and answers downloads as AP_Mission stores
them: frames 5/6/11 come back as 0/3/10, params it does not store come back
0, the rest rounded to float32, z to the centimetre, ``current`` only on the
item being flown.
"""

import socket

from sitl_mock.autopilot import DEFAULT_HOME, MockAutopilot, Snapshot
from sitl_mock.faults import Faults, LinkStats
from sitl_mock.missions import Item


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


__all__ = ["MockAutopilot", "Snapshot", "Faults", "LinkStats", "Item", "DEFAULT_HOME",
           "free_udp_port"]
