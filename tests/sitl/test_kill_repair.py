"""kill -9 of ecoflight-upload mid-transfer on real ArduCopter SITL is repaired by the next start.

ArduCopter writes mission items as they arrive, so a transfer stopped
half-way leaves a mix of the old and the new mission. The SITL's link passes
through a relay that delays each datagram (sitl_mock.relay), so that the
upload lasts seconds and can be cut; what the vehicle holds is read with
plain pymavlink (sitl_mock.mission_client), never through our MAVSDK link.
"""

import json
import subprocess
import sys
import time
from pathlib import Path

from autopilots import CITY

from ecoflight_companion.vehicle.mission_files import read_plan
from ecoflight_companion.vehicle.upload_intent import pending_intents
from sitl_mock import Item, free_udp_port
from sitl_mock.mission_client import MissionClient, MissionClientError, same_mission
from sitl_mock.relay import Relay

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from test_interrupted_upload import wait_mid_upload  # noqa: E402  (the same cut point)

GOAL_M = (300.0, 300.0, 30.0)
#: Each way. Through the relay, ArduCopter SITL takes no whole upload from MAVSDK at any
#: latency from 0.1 s (INVALID_SEQUENCE on every try, the issue 14 note): at 0.1 s each try
#: gets the first items in (25 % of an 8-item mission), so there is a mid-upload to cut; at
#: 0.15-0.25 s, with that mission, no try got past 0 % (the test was 0.25 s while the
#: missions were longer).
LATENCY_S = 0.1


def _previous(home: tuple[float, float, float], count: int = 12) -> list[Item]:
    """Home, then waypoints north of it: what the vehicle holds before the upload."""
    lat, lon = round(home[0] * 1e7), round(home[1] * 1e7)
    return [Item(0, 0, 16, 1, 1, 0, 0, 0, 0, lat, lon, home[2])] + [
        Item(i, 3, 16, 0, 1, 0, 0, 0, 0, lat + 50 * i, lon, 20.0 + i) for i in range(1, count)]


def _hold(client: MissionClient, items: list[Item], within_s: float = 30.0) -> None:
    """Upload `items`; ArduCopter answers NO_SPACE until its mission storage is up."""
    deadline = time.monotonic() + within_s
    while True:
        try:
            return client.upload(items)
        except MissionClientError:
            if time.monotonic() > deadline:
                raise
            time.sleep(1.0)


def _read(port: int) -> list[Item]:
    with MissionClient(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=20.0) as client:
        return client.download()


def _upload(port: int, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "ecoflight_companion.cli.upload", "--map", str(CITY),
         "--goal", ",".join(map(str, GOAL_M)), "--connect", f"udpin://127.0.0.1:{port}",
         "--profile", "arducopter-sitl", "--timeout", "30", "--out", str(out), "--json",
         *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_kill_9_mid_upload_leaves_a_whole_mission_after_the_next_start(sitl, tmp_path):
    vehicle = sitl("ardupilot")
    vehicle_port = int(vehicle.url.rsplit(":", 1)[1])
    ground_port = free_udp_port()
    out = tmp_path / "missions"
    out.mkdir()
    with Relay(vehicle_port, ("127.0.0.1", ground_port)) as relay:
        with MissionClient(f"udpin:127.0.0.1:{ground_port}", heartbeat_timeout_s=30.0) as client:
            _hold(client, _previous(vehicle.home))
            before = client.download()
        relay.set_faults(latency_s=LATENCY_S)
        first = _upload(ground_port, out / "cut.plan")
        wait_mid_upload(first, timeout_s=60.0)
        first.kill()
        first.communicate()
        assert pending_intents(out), "no upload record was left for the next start"
        relay.set_faults(latency_s=0.0)
        time.sleep(2.5)  # ArduPilot's 8 s upload timeout, on its 5x clock
        cut = _read(ground_port)
        new = read_plan(out / "cut.plan").items
        assert not same_mission(cut, before, home_slot=True), (
            "the kill came too late or too early: the vehicle's mission did not change")
        # The next start (a dry run: it uploads nothing new) repairs first.
        second = _upload(ground_port, out / "next.plan", "--dry-run")
        stdout, stderr = second.communicate(timeout=120)
        assert second.returncode == 0, stderr[-2000:]
        assert "cut short" in " ".join(json.loads(stdout)["warnings"]), stdout
        after = _read(ground_port)
    whole = [same_mission(after, before, home_slot=True), same_mission(after, new, home_slot=True)]
    assert any(whole), f"the vehicle holds a mix: {len(after)} items, neither mission whole"
    if not same_mission(cut, new, home_slot=True):
        assert whole[0], "a mixed mission was repaired into something other than the previous"
    assert not pending_intents(out)
