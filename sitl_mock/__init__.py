"""A pymavlink-scripted autopilot for tests and demos (issue 6).

It speaks MAVLink 2 over real UDP the way PX4 or ArduPilot does, so the real
MAVSDK connects, reads telemetry and parameters, uploads, downloads and flies
missions. It stands alone: nothing here imports ecoflight_companion (its
battery follows its own power model, sitl_mock.power, not the planner's).

Python API::

    from sitl_mock import MockAutopilot, free_udp_port
    port = free_udp_port()
    with MockAutopilot(("127.0.0.1", port), flavour="px4", speedup=20) as mock:
        ...  # MAVSDK: add_any_connection(f"udpin://0.0.0.0:{port}")
        mock.snapshot(); mock.mission_items(); mock.set_faults(loss=0.2)
        mock.params["MPC_XY_CRUISE"]; mock.set_param("MPC_XY_VEL_MAX", 8.0)

Keywords beyond the basics: params={name: value} (vehicle parameters at boot,
in the autopilot's units), ekf_ready_after_s (simulated seconds until it may
be armed in any mode and fly AUTO; default 41 ArduPilot, 4.5 PX4; ArduPilot
boots in STABILIZE, which arms sooner), airframe, battery_wh (profile= with a
battery_capacity_wh still works). Besides snapshot(): mock.reached (items
the vehicle completed), mock.reached_sent (the MISSION_ITEM_REACHED it sent),
mock.texts (its STATUSTEXTs: simulated time, severity, text).

Command line: ``sitl-mock --out udp:127.0.0.1:14540 [--flavour px4|ardupilot] ...``
(see ``sitl-mock --help``).

Beside the mock, for tests and benchmarks: ``sitl_mock.mission_client`` reads and
writes a vehicle's mission in plain pymavlink (an independent check of what it
holds), and ``sitl_mock.relay`` puts the mock's faults between a ground station
and a real SITL.

How closely it follows the real autopilots, and what was checked on which
(ArduCopter V4.7.0-dev SITL and PX4 v1.17.0-alpha1 SIH SITL, ../shared):

- flavours.py (acted on by readiness.py, commands.py, modes.py and reports.py):
  start-up and arming (EKF ready after ~41 s / ~4.5 s, the pre-arm bit,
  refusal results and texts), mode changes, MISSION_ITEM_REACHED and
  MISSION_CURRENT habits, the end of a mission, a mission replaced in flight,
  MISSION_SET_CURRENT and DO_SET_MISSION_CURRENT.
- params.py: parameter protocol, defaults, units, types and encodings.
- rules.py: how each flies: cruise caps, climb, descent and landing rates,
  accelerations, corner speeds, land detection, auto-disarm.
- power.py: the airframes and their power (ArduPilot SITL's quad against its
  real battery readings).
- telemetry.py: what the streamed messages carry.
- missions.py and mission_upload.py: the mission protocol's download and
  upload sides (ArduPilot stores and echoes items the way AP_Mission does:
  frames 5/6/11 come back as 0/3/10, params it does not store come back 0,
  the rest rounded to float32, z to the centimetre, ``current`` only on the
  item being flown; ArduPilot streams only what a link asks for).
"""

import socket

from sitl_mock.autopilot import DEFAULT_HOME, MockAutopilot, Snapshot
from sitl_mock.cli import MockInputError
from sitl_mock.faults import Faults, LinkStats
from sitl_mock.plans import Item
from sitl_mock.power import ARDUCOPTER_SITL_QUAD, IRIS_QUAD, Airframe


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


__all__ = ["MockAutopilot", "Snapshot", "Faults", "LinkStats", "Item", "DEFAULT_HOME",
           "free_udp_port", "MockInputError", "Airframe", "ARDUCOPTER_SITL_QUAD", "IRIS_QUAD"]
