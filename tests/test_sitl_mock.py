"""The mock autopilot, exercised through the real MAVSDK 4.x over real UDP sockets."""

import asyncio
import json
import math
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.mission_raw import (
    MissionItem,
    MissionRawAsync,
    MissionRawError,
    MissionRawResult,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
from pymavlink.dialects.v20 import common as mavlink

from sitl_mock import Faults

HOME = (47.397742, 8.545594, 488.0)
FIELDS = ("seq", "frame", "command", "current", "autocontinue", "param1", "param2", "param3",
          "param4", "x", "y", "z", "mission_type")


def run(coro, timeout_s: float = 60.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


def plan(count: int, *, seed: int = 0, spacing_deg: float = 1e-4) -> list[MissionItem]:
    """take-off, speed change, waypoints, land: count items in all."""
    rng = np.random.default_rng(seed)
    lat0, lon0 = int(HOME[0] * 1e7), int(HOME[1] * 1e7)
    items = [MissionItem(0, 6, 22, 1, 1, 0.0, 0.0, 0.0, 0.0, lat0, lon0, 15.0, 0),
             MissionItem(1, 2, 178, 0, 1, 1.0, 6.5, -1.0, 0.0, 0, 0, 0.0, 0)]
    for seq in range(2, count - 1):
        east, north = rng.integers(-9, 10, size=2) * spacing_deg * 1e7
        items.append(MissionItem(seq, 6, 16, 0, 1, 0.0, 2.0, 0.0, 0.0, lat0 + int(north),
                                 lon0 + int(east), float(np.float32(rng.uniform(10.0, 40.0))), 0))
    items.append(MissionItem(count - 1, 6, 21, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0, 0))
    return items


def rows(items) -> list[tuple]:
    return [tuple(getattr(i, f) for f in FIELDS) for i in items]


async def transfer_with_retries(action, attempts: int = 8):
    """What a link layer does: repeat a whole upload/download that timed out."""
    for attempt in range(attempts):
        try:
            return await action()
        except MissionRawError as error:
            if error.result != MissionRawResult.TIMEOUT or attempt == attempts - 1:
                raise


async def wait_for(predicate, timeout_s: float = 10.0, what: str = "condition"):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


# ---- identity and telemetry -------------------------------------------------------------


def test_mavsdk_discovers_px4_and_telemetry_equals_mock_state(px4_mock, mavsdk_system):
    async def scenario():
        async with mavsdk_system(px4_mock.out[1]) as system:
            telemetry = TelemetryAsync(system)
            truth = px4_mock.snapshot()
            # each stream's next message, all at once (they come at 0.5-5 Hz)
            position, home, battery, armed, mode, in_air = await asyncio.gather(*(
                anext(stream()) for stream in (
                    telemetry.subscribe_position, telemetry.subscribe_home,
                    telemetry.subscribe_battery, telemetry.subscribe_armed,
                    telemetry.subscribe_flight_mode, telemetry.subscribe_in_air)))
            assert abs(position.latitude_deg - truth.lat_deg) <= 1e-7
            assert abs(position.longitude_deg - truth.lon_deg) <= 1e-7
            assert abs(position.absolute_altitude_m - truth.alt_amsl_m) < 0.01
            assert (abs(home.latitude_deg - HOME[0]) <= 1e-7
                    and abs(home.longitude_deg - HOME[1]) <= 1e-7)
            assert abs(home.absolute_altitude_m - HOME[2]) < 0.01
            assert battery.remaining_percent == pytest.approx(truth.battery_pct, abs=1)
            assert armed is False and in_air is False
            assert mode == FlightMode.HOLD
            async for health in telemetry.subscribe_health():  # ok once fix and home are in
                if health.is_global_position_ok and health.is_home_position_ok:
                    break
            version = await InfoAsync(system).get_version()
            assert (version.flight_sw_major, version.flight_sw_minor) == (1, 15)
            return await system.autopilot_type()

    autopilot = run(scenario())
    assert autopilot.name == "PX4"


def test_autopilot_version_and_unknown_command_over_raw_mavlink(ardupilot_mock):
    """A plain pymavlink ground station: capabilities, UNSUPPORTED, ArduPilot's quiet streams."""
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", ardupilot_mock.out[1]))
    gcs.settimeout(0.2)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True

    def collect(seconds: float) -> list:
        got, deadline = [], time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                data, _ = gcs.recvfrom(4096)
            except socket.timeout:
                continue
            got += [m for m in mav.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        return got

    def send(msg) -> None:
        gcs.sendto(msg.pack(mav), ardupilot_mock.local_address)

    try:
        quiet = {m.get_type() for m in collect(1.5)}
        assert quiet == {"HEARTBEAT"}  # ArduPilot streams nothing it was not asked for
        send(mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                     mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
        send(mav.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0))
        send(mav.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 4, 1))
        got = collect(1.5)
        acks = {m.command: m.result for m in got if m.get_type() == "COMMAND_ACK"}
        assert acks[mavlink.MAV_CMD_REQUEST_MESSAGE] == mavlink.MAV_RESULT_ACCEPTED
        assert acks[31999] == mavlink.MAV_RESULT_UNSUPPORTED
        version = next(m for m in got if m.get_type() == "AUTOPILOT_VERSION")
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        heartbeat = next(m for m in got if m.get_type() == "HEARTBEAT")
        assert heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert heartbeat.type == mavlink.MAV_TYPE_QUADROTOR
        assert sum(m.get_type() == "GLOBAL_POSITION_INT" for m in got) >= 3
    finally:
        gcs.close()


# ---- the mission protocol ---------------------------------------------------------------


def test_upload_download_200_items_identical_then_clear(px4_mock, mavsdk_system):
    items = plan(200)

    async def scenario():
        async with mavsdk_system(px4_mock.out[1]) as system:
            missions = MissionRawAsync(system)
            await missions.upload_mission(items)
            downloaded = await missions.download_mission()
            await missions.clear_mission()
            after_clear = px4_mock.mission_items()
            return downloaded, after_clear

    downloaded, after_clear = run(scenario())
    assert rows(downloaded) == rows(items)
    assert after_clear == []


def test_fence_and_rally_are_stored_apart_from_the_mission(px4_mock, mavsdk_system):
    lat0, lon0 = int(HOME[0] * 1e7), int(HOME[1] * 1e7)
    fence = [MissionItem(i, 5, 5001, int(i == 0), 1, 4.0, 0, 0, 0, lat0 + dx, lon0 + dy, 0.0, 1)
             for i, (dx, dy) in enumerate([(-500, -500), (-500, 500), (500, 500), (500, -500)])]
    rally = [MissionItem(0, 6, 5100, 1, 1, 0, 0, 0, 0, lat0 + 100, lon0, 30.0, 2)]

    async def scenario():
        async with mavsdk_system(px4_mock.out[1]) as system:
            missions = MissionRawAsync(system)
            await missions.upload_mission(plan(6))
            await missions.upload_geofence(fence)
            await missions.upload_rally_points(rally)
            return (await missions.download_geofence(), await missions.download_rallypoints(),
                    await missions.download_mission())

    got_fence, got_rally, got_mission = run(scenario())
    # PX4 flags `current` only on flight-plan items when answering a download
    assert rows(got_fence) == [r[:3] + (0,) + r[4:] for r in rows(fence)]
    assert rows(got_rally) == [r[:3] + (0,) + r[4:] for r in rows(rally)]
    assert rows(got_mission) == rows(plan(6))


_LOSSY_200 = [pytest.mark.slow, pytest.mark.timeout(900)]


@pytest.mark.parametrize("seed, count", [
    (1, 30),  # the quick one
    # MAVSDK tries an item 5 times, 0.5 s apart, and never repeats a final item whose
    # ACK was lost: at 20 % loss both ways a 200-item download succeeds in one go only
    # ~30 % of the time, so these take 1-4 minutes of whole-transfer retries each.
    pytest.param(1, 200, marks=_LOSSY_200),
    pytest.param(2, 200, marks=_LOSSY_200),
    pytest.param(3, 200, marks=_LOSSY_200),
])
def test_20_percent_loss_both_ways_still_identical(mock_factory, mavsdk_system, seed, count):
    mock = mock_factory("px4", seed=seed)
    items = plan(count, seed=seed)

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            missions = MissionRawAsync(system)
            mock.set_faults(loss=0.2)
            await transfer_with_retries(lambda: missions.upload_mission(items))
            return await transfer_with_retries(missions.download_mission)

    downloaded = run(scenario(), timeout_s=880)
    assert rows(downloaded) == rows(items)
    stats = mock.stats
    assert stats.dropped_in > count / 10 and stats.dropped_out > count / 10  # loss happened
    assert mock.missions.rerequests > 0  # and the vehicle's re-requests repaired it


def test_latency_and_duplicates_do_not_corrupt_a_transfer(mock_factory, mavsdk_system):
    mock = mock_factory("px4", seed=4, faults=Faults(latency_s=0.03, duplicate=0.3))
    items = plan(30, seed=4)

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            missions = MissionRawAsync(system)
            await missions.upload_mission(items)
            downloaded = await missions.download_mission()
            await missions.set_current_mission_item(3)
            return downloaded

    downloaded = run(scenario())
    assert [r[:3] + r[4:] for r in rows(downloaded)] == [r[:3] + r[4:] for r in rows(items)]
    assert [i.current for i in mock.mission_items()].index(1) == 3  # MISSION_SET_CURRENT
    assert mock.snapshot().mission_current == 3
    assert mock.stats.duplicated > 10


def test_rejected_upload_px4_keeps_previous_mission(px4_mock, mavsdk_system):
    old = plan(12, seed=1)

    async def scenario():
        async with mavsdk_system(px4_mock.out[1]) as system:
            missions = MissionRawAsync(system)
            await missions.upload_mission(old)
            px4_mock.set_faults(reject_upload=mavlink.MAV_MISSION_DENIED)
            with pytest.raises(MissionRawError) as denied:
                await missions.upload_mission(plan(30, seed=2))
            with pytest.raises(MissionRawError) as too_many:
                await missions.upload_mission(plan(2001, seed=3))
            bad_frame = plan(5, seed=4)
            bad_frame[3] = MissionItem(3, 1, 16, 0, 1, 0, 0, 0, 0, 10, 10, 5.0, 0)  # LOCAL_NED
            with pytest.raises(MissionRawError) as unsupported_frame:
                await missions.upload_mission(bad_frame)
            bad_command = plan(5, seed=5)
            bad_command[2] = MissionItem(2, 6, 31999, 0, 1, 0, 0, 0, 0, 10, 10, 5.0, 0)
            with pytest.raises(MissionRawError) as unsupported:
                await missions.upload_mission(bad_command)
            results = [e.value.result for e in (denied, too_many, unsupported_frame, unsupported)]
            return results, await missions.download_mission()

    results, downloaded = run(scenario())
    assert results == [MissionRawResult.DENIED, MissionRawResult.TOO_MANY_MISSION_ITEMS,
                       MissionRawResult.UNSUPPORTED, MissionRawResult.UNSUPPORTED]
    assert rows(downloaded) == rows(old)


def test_abandoned_upload_px4_keeps_previous_mission(px4_mock, mavsdk_system):
    old = plan(12, seed=1)

    async def scenario():
        async with mavsdk_system(px4_mock.out[1]) as system:
            missions = MissionRawAsync(system)
            await missions.upload_mission(old)
            px4_mock.set_faults(stall_after_items=20)
            with pytest.raises(MissionRawError) as abandoned:
                await missions.upload_mission(plan(60, seed=2))
            px4_mock.set_faults(stall_after_items=None)  # the link comes back
            await wait_for(lambda: not px4_mock.upload_in_progress, what="upload to time out")
            return abandoned.value.result, await missions.download_mission()

    result, downloaded = run(scenario())
    assert result == MissionRawResult.TIMEOUT
    assert rows(downloaded) == rows(old)


def ardupilot_form(items, home=HOME):
    """What ArduCopter's AP_Mission hands back for stored items (see sitl_mock docs)."""
    kept = {16: (1,), 21: (1,), 22: (1,), 178: (1, 2, 3)}
    out = [(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, round(home[0] * 1e7), round(home[1] * 1e7),
            home[2], 0)]
    for i in items[1:]:
        params = [float(np.float32(getattr(i, f"param{k}"))) if k in kept.get(i.command, (1, 2, 3, 4))
                  else 0.0 for k in (1, 2, 3, 4)]
        frame = {5: 0, 6: 3, 11: 10}.get(i.frame, i.frame)
        out.append((i.seq, frame, i.command, 0, 1, *params, i.x, i.y,
                    float(np.float32(round(i.z * 100) / 100)), 0))
    return out


def test_ardupilot_upload_round_trip_and_abandoned_upload(ardupilot_mock, mavsdk_system):
    old = plan(12, seed=1)
    new = plan(30, seed=2)

    async def scenario():
        async with mavsdk_system(ardupilot_mock.out[1]) as system:
            missions = MissionRawAsync(system)
            await missions.upload_mission(old)
            first = await missions.download_mission()
            ardupilot_mock.set_faults(stall_after_items=6)
            with pytest.raises(MissionRawError):
                await missions.upload_mission(new)
            ardupilot_mock.set_faults(stall_after_items=None)
            await wait_for(lambda: not ardupilot_mock.upload_in_progress, timeout_s=15,
                           what="ArduPilot's 8 s upload timeout")
            return first, await missions.download_mission()

    first, after = run(scenario())
    assert rows(first) == ardupilot_form(old)
    # items written as they arrived: home, the new 1..5, then the old 6..11
    assert rows(after) == ardupilot_form(new[:6] + old[6:])


# ---- commands and flight ----------------------------------------------------------------


def test_arm_is_refused_without_a_mission_a_position_or_on_fault(px4_mock, mavsdk_system):
    async def scenario():
        async with mavsdk_system(px4_mock.out[1]) as system:
            action = ActionAsync(system)
            with pytest.raises(ActionError):
                await action.arm()
            await MissionRawAsync(system).upload_mission(plan(5))
            for fault in ({"refuse_arm": True}, {"no_position": True}):
                px4_mock.set_faults(**fault)
                with pytest.raises(ActionError):
                    await action.arm()
                px4_mock.set_faults(refuse_arm=False, no_position=False)
            await action.arm()
            armed = px4_mock.snapshot().armed
            await action.disarm()
            return armed, px4_mock.snapshot().armed

    assert run(scenario()) == (True, False)


def five_waypoint_mission() -> list[MissionItem]:
    lat0, lon0 = int(HOME[0] * 1e7), int(HOME[1] * 1e7)
    corners = [(300, 0), (300, 400), (-200, 400), (-200, -300), (0, 0)]  # 1e-7 deg steps
    items = [MissionItem(0, 6, 22, 1, 1, 0, 0, 0, 0, lat0, lon0, 15.0, 0),
             MissionItem(1, 2, 178, 0, 1, 1.0, 8.0, -1.0, 0, 0, 0, 0.0, 0)]
    for k, (dn, de) in enumerate(corners):
        items.append(MissionItem(len(items), 6, 16, 0, 1, 0, 2.0, 0, 0, lat0 + dn * 10,
                                 lon0 + de * 10, 15.0 + 5 * (k % 2), 0))
    items.append(MissionItem(len(items), 6, 21, 0, 1, 0, 0, 0, 0, 0, 0, 0.0, 0))
    return items


def test_arm_and_start_flies_five_waypoints_and_lands(mock_factory, mavsdk_system, tmp_path):
    track_path = tmp_path / "track.jsonl"
    mock = mock_factory("px4", speedup=40.0, track_path=track_path)
    items = five_waypoint_mission()

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            missions = MissionRawAsync(system)
            telemetry = TelemetryAsync(system)
            await missions.upload_mission(items)
            await ActionAsync(system).arm()
            await missions.start_mission()
            progress = []
            async for p in missions.subscribe_mission_progress():
                progress.append(p.current)
                if p.current == p.total:
                    break
            await wait_for(lambda: mock.snapshot().landed and not mock.snapshot().armed,
                           timeout_s=20, what="landing")
            return progress, await anext(telemetry.subscribe_in_air())

    progress, in_air = run(scenario(), timeout_s=90)
    assert mock.reached == list(range(len(items)))
    assert progress == sorted(progress) and progress[-1] == len(items)
    assert in_air is False
    track = [json.loads(line) for line in track_path.read_text().splitlines()]
    energy = [row["energy_used_j"] for row in track]
    assert all(b >= a for a, b in zip(energy, energy[1:]))
    assert energy[-1] > 10 * 160  # at least ten seconds of hover power were drawn
    assert max(row["alt_rel_m"] for row in track) == pytest.approx(20.0, abs=0.5)
    assert max(row["speed_mps"] for row in track) <= 8.0 + 3.1 + 1e-6  # 8 m/s, 3 m/s climb
    assert track[-1]["landed"] and abs(track[-1]["alt_rel_m"]) < 0.1
    lat0, lon0 = HOME[0], HOME[1]
    for item in items[2:7]:  # every waypoint was passed within its acceptance radius
        nearest = min(math.dist(((r["lat_deg"] - item.x / 1e7) * 111_320,
                                 (r["lon_deg"] - item.y / 1e7) * 111_320 * math.cos(
                                     math.radians(lat0))), (0, 0)) for r in track)
        assert nearest < 3.0
    assert abs(track[-1]["lon_deg"] - lon0) < 4e-5  # landed where the last waypoint was reached


def test_ardupilot_flies_from_item_1_and_streams_what_mavsdk_asks_for(mock_factory,
                                                                     mavsdk_system):
    mock = mock_factory("ardupilot", speedup=40.0)
    home = MissionItem(0, 0, 16, 1, 1, 0, 0, 0, 0, 0, 0, 0.0, 0)  # overwritten by the vehicle
    items = [home] + [MissionItem(i.seq + 1, i.frame, i.command, 0, 1, i.param1, i.param2,
                                  i.param3, i.param4, i.x, i.y, i.z, 0)
                      for i in five_waypoint_mission()]

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            telemetry = TelemetryAsync(system)
            await telemetry.set_rate_position(4.0)  # SET_MESSAGE_INTERVAL
            position = await asyncio.wait_for(anext(telemetry.subscribe_position()), 5)
            missions = MissionRawAsync(system)
            await missions.upload_mission(items)
            await ActionAsync(system).arm()
            await missions.start_mission()
            await wait_for(lambda: mock.snapshot().landed and not mock.snapshot().armed,
                           timeout_s=30, what="landing")
            return position

    position = run(scenario(), timeout_s=60)
    assert abs(position.latitude_deg - HOME[0]) <= 1e-7
    assert mock.reached == list(range(1, len(items)))


def test_ardupilot_refuses_auto_without_a_takeoff_first(ardupilot_mock, mavsdk_system):
    no_takeoff = [MissionItem(0, 6, 16, 1, 1, 0, 0, 0, 0, 0, 0, 0.0, 0)] + [
        MissionItem(i, 6, 16, 0, 1, 0, 0, 0, 0, int(HOME[0] * 1e7) + 100 * i,
                    int(HOME[1] * 1e7), 10.0, 0) for i in (1, 2)]

    async def scenario():
        async with mavsdk_system(ardupilot_mock.out[1]) as system:
            missions = MissionRawAsync(system)
            await missions.upload_mission(no_takeoff)
            await ActionAsync(system).arm()
            with pytest.raises(MissionRawError):
                await missions.start_mission()
            return ardupilot_mock.snapshot()

    state = run(scenario())
    assert state.mode != "MISSION" and state.landed


# ---- the program ------------------------------------------------------------------------


def test_help_documents_every_option():
    done = subprocess.run([sys.executable, "-m", "sitl_mock", "--help"], capture_output=True,
                          text=True, timeout=30)
    assert done.returncode == 0
    for option in ("--out", "--flavour", "--home", "--loss", "--seed", "--speedup", "--sysid",
                   "--compid", "--track", "--latency", "--duplicate", "--reject-upload",
                   "--stall-after", "--alter-upload-z", "--refuse-arm", "--no-position"):
        assert option in done.stdout


@pytest.mark.parametrize("args, word", [
    (["--loss", "1.5"], "loss"),
    (["--out", "udp:127.0.0.1:notaport"], "--out"),
    (["--home", "47.0,8.0"], "--home"),
    (["--flavour", "inav"], "flavour"),
    (["--speedup", "0"], "speedup"),
    (["--alter-upload-z", "nan"], "alter_upload_z_m"),
])
def test_bad_options_exit_2_with_one_sentence(args, word):
    done = subprocess.run([sys.executable, "-m", "sitl_mock", *args], capture_output=True,
                          text=True, timeout=30)
    assert done.returncode == 2
    assert word in done.stderr and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) <= 3


def test_program_is_discovered_and_exits_cleanly_on_sigterm(mock_process, mavsdk_system):
    proc, port = mock_process("--flavour", "ardupilot", "--sysid", "7", "--speedup", "5")

    async def scenario():
        async with mavsdk_system(port) as system:
            return await system.get_system_id(), await system.autopilot_type()

    sysid, autopilot = run(scenario())
    assert sysid == 7 and autopilot.name == "ARDUPILOT"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0
    assert "Traceback" not in proc.stderr.read()
