"""The mock autopilot, exercised through the real MAVSDK 4.x over real UDP sockets.

Where a test checks behaviour copied from a real autopilot, the figures are
those the real SITLs showed (see sitl_mock/flavours.py, rules.py, params.py).
"""

import asyncio
import json
import math
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.mission_raw import (
    MissionItem,
    MissionRawAsync,
    MissionRawError,
    MissionRawResult,
)
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError, ParamResult
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from pymavlink.dialects.v20 import ardupilotmega
from pymavlink.dialects.v20 import common as mavlink

from sitl_mock import ARDUCOPTER_SITL_QUAD, IRIS_QUAD, Faults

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


#: What a lossy link makes MAVSDK report: a timed-out item, or (PX4) a new transfer
#: refused with "Busy" while the cut-short one has not timed out on the vehicle yet.
_RETRIED = (MissionRawResult.TIMEOUT, MissionRawResult.PROTOCOL_ERROR)


async def transfer_with_retries(action, attempts: int = 12):
    """What a link layer does: repeat a whole upload/download that failed on the way."""
    for attempt in range(attempts):
        try:
            return await action()
        except MissionRawError as error:
            if error.result not in _RETRIED or attempt == attempts - 1:
                raise
            if error.result == MissionRawResult.PROTOCOL_ERROR:
                # PX4 holds a cut-short transfer until its 5 s timeout; MAVSDK cannot
                # cancel it for us (the product's link sends MISSION_ACK CANCELLED).
                await asyncio.sleep(5.5)


async def wait_for(predicate, timeout_s: float = 10.0, what: str = "condition"):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


async def wait_ready(mock, timeout_s: float = 15.0):
    """Until the mock's "EKF" is ready (ArduPilot: 41 simulated seconds after boot)."""
    await wait_for(lambda: mock.snapshot().ready, timeout_s, "the vehicle to be ready to arm")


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
        # ArduPilot streams nothing it was not asked for (its STATUSTEXTs come unasked)
        assert quiet - {"STATUSTEXT"} == {"HEARTBEAT"}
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
    assert mock.missions.receiver.rerequests > 0  # and the vehicle's re-requests repaired it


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
            await wait_for(lambda: ardupilot_mock.telemetry.has_home, 10, "home (item 0)")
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


class _Ground:
    """A ground station's side of the wire for MissionServer alone, on a clock the test
    sets: what it sends in, and what the vehicle answered."""

    def __init__(self, flavour: str):
        from sitl_mock.flavours import FLAVOURS
        from sitl_mock.missions import MissionServer
        from sitl_mock.plans import Item

        self.sent: list[tuple[float, object]] = []
        self.now_s = 0.0
        vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.gcs = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.server = MissionServer(
            FLAVOURS[flavour], vehicle, lambda msg: self.sent.append((self.now_s, msg)),
            lambda: Item(0, 0, 16, 0, 1, 0, 0, 0, 0, 473977420, 85455940, 488.0),
            lambda: None)

    def send(self, msg) -> None:
        msg.pack(self.gcs)  # sets the sender's ids, as the wire would
        self.server.handle(msg, self.now_s)

    def run_until(self, t_s: float, step_s: float = 0.01) -> None:
        while self.now_s < t_s:
            self.now_s = round(self.now_s + step_s, 6)
            self.server.tick(self.now_s)

    def answers(self, kind: str) -> list:
        return [(t, m) for t, m in self.sent if m.get_type() == kind]

    def item(self, seq: int):
        return self.gcs.mission_item_int_encode(1, 1, seq, 6, 16, 0, 1, 0, 0, 0, 0,
                                                473977420 + seq, 85455940, 20.0, 0)


@pytest.mark.parametrize("flavour, retry_s, gives_up_s", [("ardupilot", 1.0, 8.0),
                                                          ("px4", 0.25, 5.0)])
def test_an_upload_left_unanswered_is_re_requested_and_given_up_on_the_real_timers(
        flavour, retry_s, gives_up_s):
    """ArduPilot MissionItemProtocol::update: the item again after 1 s, cancelled 8 s
    after the last item; PX4 mavlink_mission.cpp: again after 250 ms, given up 5 s after
    the last mission message, "Operation timeout", no ACK."""
    ground = _Ground(flavour)
    ground.send(ground.gcs.mission_count_encode(1, 1, 3, 0))
    ground.run_until(0.5)
    ground.send(ground.item(0))  # the last message that keeps it alive
    ground.run_until(0.5 + gives_up_s + 0.5)
    requests = [t for t, m in ground.answers("MISSION_REQUEST_INT") if m.seq == 1]
    gaps = np.diff(requests)
    assert requests[0] == 0.5 and np.allclose(gaps, retry_s, atol=0.011), gaps
    assert abs(requests[-1] - (0.5 + gives_up_s)) <= retry_s + 0.02
    assert ground.server.receiver.upload is None
    acks = [m.type for _, m in ground.answers("MISSION_ACK")]
    texts = [m.text for _, m in ground.answers("STATUSTEXT")]
    if flavour == "ardupilot":
        assert acks == [mavlink.MAV_MISSION_OPERATION_CANCELLED]
        assert texts == ["Mission upload timeout"]
    else:
        assert acks == [] and texts == ["Operation timeout"]


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_while_it_receives_a_vehicle_answers_as_its_firmware_does(flavour):
    ground = _Ground(flavour)
    ground.send(ground.gcs.mission_count_encode(1, 1, 2, 0))
    ground.send(ground.item(0))
    ground.send(ground.gcs.mission_request_list_encode(1, 1, 0))  # a download mid-upload
    ground.send(ground.item(0))  # a repeat, as after a lost request
    ground.send(ground.gcs.mission_count_encode(1, 1, 2, 0))  # the sender starts over
    acks = [m.type for _, m in ground.answers("MISSION_ACK")]
    if flavour == "ardupilot":
        # DENIED to the download, INVALID_SEQUENCE to the repeat; the restart is taken.
        assert acks == [mavlink.MAV_MISSION_DENIED, mavlink.MAV_MISSION_INVALID_SEQUENCE]
        assert ground.answers("MISSION_REQUEST_INT")[-1][1].seq == 0
    else:
        # The download ignored, the repeat ignored, the restart refused: busy.
        assert acks == [mavlink.MAV_MISSION_ERROR]
        assert "Mission download request ignored, already active" in [
            m.text for _, m in ground.answers("STATUSTEXT")]
        upload = ground.server.receiver.upload
        assert upload is not None and len(upload.received) == 1
        ground.send(ground.gcs.mission_ack_encode(1, 1, mavlink.MAV_MISSION_OPERATION_CANCELLED, 0))
        assert ground.server.receiver.upload is None  # its partner's cancel ends it


@pytest.mark.parametrize("flavour, answer", [("ardupilot", mavlink.MAV_MISSION_ERROR),
                                             ("px4", mavlink.MAV_MISSION_ACCEPTED)])
def test_a_last_item_repeated_after_its_ack_was_lost(flavour, answer):
    """The final ACK lost, the sender repeats the last item: PX4 ACKs again, ArduPilot
    (not receiving any more) answers ERROR, though the mission is whole on it."""
    ground = _Ground(flavour)
    ground.send(ground.gcs.mission_count_encode(1, 1, 2, 0))
    ground.send(ground.item(0))
    ground.send(ground.item(1))
    ground.send(ground.item(1))
    acks = [m.type for _, m in ground.answers("MISSION_ACK")]
    assert acks == [mavlink.MAV_MISSION_ACCEPTED, answer]
    assert [i.x for i in ground.server.nav_items()][1:] == [473977421]


# ---- the vehicle's parts, alone -----------------------------------------------------------


def _rules(flavour: str):
    from sitl_mock.params import ParamStore
    from sitl_mock.power import AIRFRAMES
    from sitl_mock.rules import rules_for

    return rules_for(flavour, ParamStore(flavour), AIRFRAMES[flavour])


def _item(seq: int, command: int, north_m: float = 0.0, east_m: float = 0.0, z: float = 20.0):
    from sitl_mock.plans import Item

    lat, lon = int(round((HOME[0] + north_m / 111_320.0) * 1e7)), \
        int(round((HOME[1] + east_m / (111_320.0 * math.cos(math.radians(HOME[0])))) * 1e7))
    return Item(seq, 6, command, 0, 1, 0.0, 0.0, 0.0, 0.0, lat, lon, z)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_the_vehicle_alone_flies_a_mission_through_its_phases_and_lands(flavour):
    from sitl_mock.flight import AIRBORNE, GROUND, LANDING, TAKING_OFF, TOUCHDOWN
    from sitl_mock.power import AIRFRAMES
    from sitl_mock.vehicle import Vehicle

    vehicle = Vehicle(HOME, _rules(flavour), AIRFRAMES[flavour])
    items = [_item(0, 22, z=15.0), _item(1, 16, 60.0), _item(2, 16, 60.0, 60.0), _item(3, 21)]
    vehicle.arm()
    events = vehicle.start_mission(items, 0)
    reached, phases, disarmed = list(events.reached), [vehicle.flight.phase], None
    while disarmed is None and vehicle.time_s < 600.0:
        events = vehicle.step(0.05)
        reached += events.reached
        disarmed = events.disarmed
        if vehicle.flight.phase != phases[-1]:
            phases.append(vehicle.flight.phase)
    assert reached == [0, 1, 2, 3] and disarmed == "landed" and vehicle.landed
    assert phases == [GROUND, TAKING_OFF, AIRBORNE, LANDING, TOUCHDOWN, GROUND]
    assert 0.0 < vehicle.energy_used_j < vehicle.capacity_j
    used = vehicle.energy_used_j / vehicle.capacity_j
    assert vehicle.battery.remaining == pytest.approx(1 - used)


def test_the_executor_keeps_speed_only_through_a_waypoint_where_the_path_goes_on():
    from sitl_mock.executor import MissionExecutor
    from sitl_mock.flight import Flight

    rules = _rules("px4")
    executor = MissionExecutor(HOME, rules, Flight(rules))
    executor.items = [_item(0, 16, 50.0), _item(1, 16, 100.0), _item(2, 16, 100.0, 50.0)]
    executor.begin(0)  # straight on through item 0
    assert executor.flight.guide.exit_mps == pytest.approx(rules.corner_speed_mps(0.0, 2.0))
    executor.begin(1)  # a right-angle turn at item 1
    assert 0.0 < executor.flight.guide.exit_mps < rules.corner_speed_mps(0.0, 2.0)
    executor.begin(2)  # the last item: a stop
    assert executor.flight.guide.exit_mps == 0.0
    assert executor.begin(3).mission_done and executor.complete


def test_readiness_alone_times_home_and_the_ardupilot_prearm_texts():
    from sitl_mock.faults import Faults
    from sitl_mock.flavours import FLAVOURS, MANUAL
    from sitl_mock.power import AIRFRAMES
    from sitl_mock.readiness import Readiness
    from sitl_mock.telemetry import Telemetry
    from sitl_mock.vehicle import Vehicle

    class Link:
        faults = Faults()

    flavour = FLAVOURS["ardupilot"]
    vehicle = Vehicle(HOME, _rules("ardupilot"), AIRFRAMES["ardupilot"])  # in LOITER
    telemetry = Telemetry(mavlink.MAVLink(None), flavour, vehicle)
    said = []
    readiness = Readiness(flavour, vehicle, telemetry, Link(),
                          lambda *text: said.append((vehicle.time_s, *text)), 41.0)
    home_s = None
    while vehicle.time_s < 45.0:
        readiness.update()
        if telemetry.has_home and home_s is None:
            home_s = vehicle.time_s
        assert telemetry.ready == readiness.ekf_ready() == (vehicle.time_s >= 41.0)
        vehicle.time_s = round(vehicle.time_s + 0.5, 6)
    assert home_s == 20.0  # 48 % of the 41 s
    assert said == [(30.0, mavlink.MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate"),
                    (41.0, mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")]
    vehicle.mode = MANUAL  # STABILIZE arms once the AHRS is ready, at 58 % of the 41 s
    vehicle.time_s = 23.5
    assert not readiness.armable() and readiness.not_ready_reason() == "Gyros inconsistent"
    vehicle.time_s = 24.0
    assert readiness.armable() and readiness.not_ready_reason() is None


# ---- commands and flight ----------------------------------------------------------------


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_arm_is_refused_on_fault_with_the_flavours_answer_then_accepted(mock_factory,
                                                                       mavsdk_system, flavour):
    """--refuse-arm and --no-position (ArduPilot in LOITER: its boot mode STABILIZE needs no
    position); with neither it arms, mission or not (as both do)."""
    mock = mock_factory(flavour)
    gcs = RawGcs(mock)

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            action = ActionAsync(system)
            await wait_ready(mock)
            if flavour == "ardupilot":
                assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 5).result == 0  # LOITER
            results = []
            for fault in ({"refuse_arm": True}, {"no_position": True}):
                mock.set_faults(**fault)
                with pytest.raises(ActionError) as refused:
                    await action.arm()
                results.append(refused.value.result)
                mock.set_faults(refuse_arm=False, no_position=False)
            await action.arm()  # no mission: both real autopilots arm in HOLD/LOITER
            armed = mock.snapshot().armed
            await action.disarm()
            return results, armed, mock.snapshot().armed

    try:
        results, armed, after = run(scenario())
    finally:
        gcs.close()
    assert (armed, after) == (True, False)
    texts = [t for _, _, t in mock.texts]
    if flavour == "ardupilot":  # MAV_RESULT_FAILED, and a STATUSTEXT saying why
        assert results == [ActionResult.FAILED, ActionResult.FAILED]
        assert "Arm: Safety switch" in texts and "Arm: Need Position Estimate" in texts
    else:  # TEMPORARILY_REJECTED (MAVSDK: COMMAND_DENIED), and PX4 says nothing
        assert results == [ActionResult.COMMAND_DENIED, ActionResult.COMMAND_DENIED]
        assert not [t for t in texts
                    if "arm" in t.lower() and not t.startswith(("Armed by", "Disarmed by"))]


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
            await wait_ready(mock)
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
    speeds = [row["speed_mps"] for row in track]
    assert 7.9 <= max(speeds) <= 8.0 + 1e-6  # DO_CHANGE_SPEED 8 (under MPC_XY_VEL_MAX)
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
            await wait_ready(mock)
            await ActionAsync(system).arm()
            await missions.start_mission()  # MAVSDK: DO_SET_MODE AUTO, then MISSION_START
            await wait_for(lambda: mock.snapshot().landed and not mock.snapshot().armed,
                           timeout_s=30, what="landing")
            return position

    position = run(scenario(), timeout_s=60)
    assert abs(position.latitude_deg - HOME[0]) <= 1e-7
    assert mock.reached == list(range(1, len(items)))  # it flew every item after home
    # ... but reported them as ArduCopter does: the take-off's slot taken by the DO item
    # completing in the same loop, and the final LAND not at all
    assert mock.reached_sent == list(range(2, len(items) - 1))


def test_ardupilot_refuses_auto_without_a_takeoff_first(ardupilot_mock, mavsdk_system):
    no_takeoff = [MissionItem(0, 6, 16, 1, 1, 0, 0, 0, 0, 0, 0, 0.0, 0)] + [
        MissionItem(i, 6, 16, 0, 1, 0, 0, 0, 0, int(HOME[0] * 1e7) + 100 * i,
                    int(HOME[1] * 1e7), 10.0, 0) for i in (1, 2)]

    async def scenario():
        async with mavsdk_system(ardupilot_mock.out[1]) as system:
            missions = MissionRawAsync(system)
            await missions.upload_mission(no_takeoff)
            await wait_ready(ardupilot_mock)
            await ActionAsync(system).arm()
            with pytest.raises(MissionRawError):
                await missions.start_mission()
            return ardupilot_mock.snapshot()

    state = run(scenario())
    assert state.mode != "MISSION" and state.landed
    assert "Auto: Missing Takeoff Cmd" in [t for _, _, t in ardupilot_mock.texts]


# ---- the program ------------------------------------------------------------------------


def test_help_documents_every_option():
    done = subprocess.run([sys.executable, "-m", "sitl_mock", "--help"], capture_output=True,
                          text=True, timeout=30)
    assert done.returncode == 0
    for option in ("--out", "--flavour", "--home", "--loss", "--seed", "--speedup", "--sysid",
                   "--compid", "--track", "--latency", "--duplicate", "--reject-upload",
                   "--stall-after", "--alter-upload-z", "--refuse-arm", "--no-position",
                   "--ekf-ready-after", "--param", "--battery-wh"):
        assert option in done.stdout
    # the help says what follows the real autopilots, and which were checked
    for words in ("ArduCopter V4.7.0-dev", "PX4 v1.17", "PARAM_SET", "lean", "landed_state",
                  "energy_consumed", "TEMPORARILY_REJECTED", "MISSION_START"):
        assert words in done.stdout


@pytest.mark.parametrize("args, word", [
    (["--loss", "1.5"], "loss"),
    (["--out", "udp:127.0.0.1:notaport"], "--out"),
    (["--home", "47.0,8.0"], "--home"),
    (["--flavour", "inav"], "flavour"),
    (["--speedup", "0"], "speedup"),
    (["--alter-upload-z", "nan"], "alter_upload_z_m"),
    (["--home", "95,8,400"], "--home"),
    (["--param", "WPNAV_SPEED"], "--param"),
    (["--flavour", "ardupilot", "--param", "MPC_XY_CRUISE=3"], "MPC_XY_CRUISE"),
    (["--ekf-ready-after", "-1"], "ekf_ready_after_s"),
    (["--battery-wh", "0"], "battery_wh"),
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


# ---- like the real autopilots: helpers ------------------------------------------------------


class RawGcs:
    """A second ground station on raw UDP (pymavlink): it says hello, so the mock sends to it
    too, and it records every message with its arrival time."""

    def __init__(self, mock):
        self.mock = mock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = ardupilotmega.MAVLink(None, srcSystem=254, srcComponent=190)  # + common
        self.mav.robust_parsing = True
        self.messages: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._listen, daemon=True)
        self._thread.start()
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                            0, 0, 0))

    def _listen(self):
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(4096)
            except (socket.timeout, OSError):
                continue
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA":
                    self.messages.append(msg)

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.mock.local_address)

    def of(self, kind: str) -> list:
        return [m for m in list(self.messages) if m.get_type() == kind]

    def ask(self, message_id: int, hz: float):
        self.send(self.mav.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                               message_id, 1e6 / hz, 0, 0, 0, 0, 0))

    def command(self, command: int, *params: float):
        """Send a COMMAND_LONG; its COMMAND_ACK, or None."""
        before = len([m for m in self.of("COMMAND_ACK") if m.command == command])
        self.send(self.mav.command_long_encode(1, 1, command, 0, *params,
                                               *[0.0] * (7 - len(params))))
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            acks = [m for m in self.of("COMMAND_ACK") if m.command == command]
            if len(acks) > before:
                return acks[-1]
            time.sleep(0.02)
        return None

    def wait(self, predicate, timeout_s: float = 5.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = [m for m in list(self.messages) if predicate(m)]
            if found:
                return found[0]
            time.sleep(0.02)
        return None

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


def at(north_m: float, east_m: float) -> tuple[int, int]:
    """(x, y) in 1e-7 degrees, north_m and east_m from HOME."""
    lat = HOME[0] + north_m / 111_320.0
    lon = HOME[1] + east_m / (111_320.0 * math.cos(math.radians(HOME[0])))
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def build(flavour: str, body) -> list[MissionItem]:
    """Items from (command, north_m, east_m, alt_m, params) rows; ArduPilot gets home first."""
    items = [MissionItem(0, 0, 16, 1, 1, 0, 0, 0, 0, 0, 0, 0.0, 0)] if flavour == "ardupilot" \
        else []
    for command, north, east, alt, params in body:
        x, y = (0, 0) if command == 178 else at(north, east)
        frame = 2 if command == 178 else 6
        items.append(MissionItem(len(items), frame, command, int(not items), 1, *params, x, y,
                                 float(alt), 0))
    return items


NONE = (0.0, 0.0, 0.0, 0.0)


def speed(mps: float):
    return (178, 0, 0, 0, (1.0, mps, -1.0, 0.0))


async def fly(system, mock, items, *, timeout_s: float = 60.0, during=None, missions=None):
    """Upload, wait until armable, arm, start, and wait until landed and disarmed."""
    missions = missions or MissionRawAsync(system)
    await missions.upload_mission(items)
    await wait_ready(mock)
    await ActionAsync(system).arm()  # (MAVSDK also sets EXTENDED_SYS_STATE to 1 Hz here)
    await missions.start_mission()
    await TelemetryAsync(system).set_rate_landed_state(10.0)
    deadline = time.monotonic() + timeout_s
    while True:
        snap = mock.snapshot()
        if snap.landed and not snap.armed and mock.reached:
            return
        if during is not None:
            await during(snap)
        if time.monotonic() > deadline:
            pytest.fail(f"the flight did not end in {timeout_s} s: {snap}")
        await asyncio.sleep(0.02)


async def collect(stream, into: list):
    """Append a subscription's values to `into` (run as a task; cancel it to stop)."""
    async for value in stream:
        into.append(value)


def track_of(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def on_item(track, seq: int) -> list[dict]:
    return [r for r in track if r["mission_seq"] == seq and r["armed"]]


# ---- it stands alone, and its power model --------------------------------------------------


def test_sitl_mock_imports_nothing_of_the_planner():
    code = ("import sys, sitl_mock, sitl_mock.__main__; "
            "print(sorted(m for m in sys.modules if m.startswith('ecoflight')))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize("airspeed, climb, seen_w", [
    (0.0, 0.0, 345.0), (10.0, 0.0, 385.0), (0.0, 2.5, 387.0), (0.0, -1.5, 338.0),
    (5.0, 0.0, 368.0),
])
def test_the_ardupilot_airframe_draws_what_arducopter_sitl_showed(airspeed, climb, seen_w):
    """ArduCopter SITL's BATTERY_STATUS (12.6 V x current) in hover, cruise, climb, descent."""
    assert ARDUCOPTER_SITL_QUAD.power_w(airspeed, climb) == pytest.approx(seen_w, rel=0.15)


def test_the_airframes_lean_limits_and_hover_power():
    assert ARDUCOPTER_SITL_QUAD.disc_area_m2 == pytest.approx(0.385, abs=0.001)
    assert ARDUCOPTER_SITL_QUAD.lean_limit_mps(30.0) == pytest.approx(10.3, abs=0.02)
    assert ARDUCOPTER_SITL_QUAD.lean_limit_mps(45.0) == pytest.approx(15.08, abs=0.02)
    assert 160.0 <= IRIS_QUAD.power_w(0.0, 0.0) <= 200.0
    assert IRIS_QUAD.lean_limit_mps(45.0) > 12.0  # PX4's MPC_XY_VEL_MAX caps the Iris first
    # cruise costs less than hover at the best speed, and more near the top speed
    assert IRIS_QUAD.power_w(7.0, 0.0) < IRIS_QUAD.power_w(0.0, 0.0) < IRIS_QUAD.power_w(14.0, 0)


# ---- parameters --------------------------------------------------------------------------

REAL_DEFAULTS = {  # (floats, ints) as read with MAVSDK from the real SITLs
    "ardupilot": ({"WPNAV_SPEED": 1000.0, "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0,
                   "WPNAV_ACCEL": 250.0, "WPNAV_RADIUS": 200.0},
                  {"LAND_SPEED": 50, "LAND_SPEED_HIGH": 0, "LAND_ALT_LOW": 1000,
                   "ANGLE_MAX": 3000, "RTL_ALT": 1500, "BATT_CAPACITY": 3300}),
    "px4": ({"MPC_XY_VEL_MAX": 12.0, "MPC_XY_CRUISE": 5.0, "MPC_Z_VEL_MAX_UP": 3.0,
             "MPC_Z_VEL_MAX_DN": 1.5, "MPC_LAND_SPEED": 0.7, "MPC_ACC_HOR": 3.0,
             "NAV_ACC_RAD": 2.0, "MIS_TAKEOFF_ALT": 2.5, "RTL_RETURN_ALT": 30.0},
            {"BAT1_N_CELLS": 4}),
}


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_parameters_through_the_mavsdk_param_plugin(mock_factory, mavsdk_system, flavour):
    mock = mock_factory(flavour)
    floats, ints = REAL_DEFAULTS[flavour]
    int_name = next(iter(ints))
    set_float = ("WPNAV_SPEED", 800.0) if flavour == "ardupilot" else ("MPC_XY_CRUISE", 7.5)

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            param = ParamAsync(system)
            got_f = {n: await param.get_param_float(n) for n in floats}
            got_i = {n: await param.get_param_int(n) for n in ints}
            with pytest.raises(ParamError) as wrong:  # as on the real ones
                await param.get_param_float(int_name)
            everything = await param.get_all_params()
            await param.set_param_float(*set_float)
            echoed = await param.get_param_float(set_float[0])
            await param.set_param_int(int_name, ints[int_name] + 2)
            return got_f, got_i, wrong.value.result, everything, echoed

    got_f, got_i, wrong, everything, echoed = run(scenario())
    assert got_f == pytest.approx(floats) and got_i == ints
    assert wrong == ParamResult.WRONG_TYPE
    names = {p.name for p in everything.float_params} | {p.name for p in everything.int_params}
    assert names >= set(floats) | set(ints) and len(names) == len(mock.params)
    assert echoed == pytest.approx(set_float[1]) and mock.params[set_float[0]] == set_float[1]
    assert mock.params[int_name] == ints[int_name] + 2


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_parameter_protocol_over_raw_mavlink(mock_factory, flavour):
    """Index in answers, encodings, silence about unknown names, PARAM_SET echo and casts."""
    mock = mock_factory(flavour)
    gcs = RawGcs(mock)
    int_name = "LAND_SPEED" if flavour == "ardupilot" else "BAT1_N_CELLS"
    try:
        gcs.send(gcs.mav.param_request_read_encode(1, 1, int_name.encode(), -1))
        gcs.send(gcs.mav.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
        gcs.send(gcs.mav.param_request_read_encode(1, 1, b"", 2))
        by_name = gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == int_name)
        by_index = gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_index == 2)
        time.sleep(0.5)
        assert not [m for m in gcs.of("PARAM_VALUE") if m.param_id == "NO_SUCH_PARAM"]
        if flavour == "ardupilot":  # C-cast value, INT16, index 65535 for a read by name
            assert (by_name.param_value, by_name.param_type, by_name.param_index) == (
                50.0, mavlink.MAV_PARAM_TYPE_INT16, 65535)
            assert by_name.param_count == len(mock.params)
            # a REAL32 set of an INT16 is stored as the integer and echoed as such
            gcs.send(gcs.mav.param_set_encode(1, 1, b"LAND_SPEED", 60.7,
                                              mavlink.MAV_PARAM_TYPE_REAL32))
            echo = gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == int_name
                            and m.param_value != 50.0)
            assert (echo.param_value, echo.param_type) == (60.0, mavlink.MAV_PARAM_TYPE_INT16)
        else:  # PX4 sends an INT32's bits in the float, and the real index
            raw = int.from_bytes(np.float32(by_name.param_value).tobytes(), "little")
            assert (raw, by_name.param_type) == (4, mavlink.MAV_PARAM_TYPE_INT32)
            assert by_name.param_index == mock.params.index("BAT1_N_CELLS")
        assert by_index.param_id == mock.params.at(2).name
        gcs.send(gcs.mav.param_request_list_encode(1, 1))
        assert gcs.wait(lambda m: m.get_type() == "PARAM_VALUE"
                        and m.param_index == len(mock.params) - 1)
        listed = {m.param_index for m in gcs.of("PARAM_VALUE") if m.param_index != 65535}
        assert listed == set(range(len(mock.params)))
    finally:
        gcs.close()


CRUISE = [(22, 0, 0, 10, NONE), (16, 200, 0, 10, NONE), (21, 200, 0, 0, NONE)]


@pytest.mark.parametrize("flavour, name, value, body, flown", [
    # ArduPilot: no DO_CHANGE_SPEED, WPNAV_SPEED (1000 cm/s) set to 500 -> 5 m/s
    ("ardupilot", "WPNAV_SPEED", 500.0, CRUISE, 5.0),
    # PX4: DO_CHANGE_SPEED 8 capped by MPC_XY_VEL_MAX set to 4
    ("px4", "MPC_XY_VEL_MAX", 4.0, CRUISE[:1] + [speed(8.0)] + CRUISE[1:], 4.0),
])
def test_a_param_set_changes_the_flown_cruise_speed(mock_factory, mavsdk_system, tmp_path,
                                                    flavour, name, value, body, flown):
    mock = mock_factory(flavour, speedup=40.0, track_path=tmp_path / "t.jsonl")
    items = build(flavour, body)

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            before = mock.snapshot().cruise_mps
            await ParamAsync(system).set_param_float(name, value)
            await fly(system, mock, items)
            return before

    before = run(scenario())
    assert before == (10.0 if flavour == "ardupilot" else 5.0)  # the defaults' cruise
    track = track_of(tmp_path / "t.jsonl")
    leg = on_item(track, len(items) - 2)
    assert max(r["speed_mps"] for r in leg) == pytest.approx(flown, abs=0.02)
    # it got there at the horizontal acceleration the parameters give
    accel = 2.5 if flavour == "ardupilot" else 3.0
    rates = [(b["speed_mps"] - a["speed_mps"]) / (b["t_s"] - a["t_s"])
             for a, b in zip(leg, leg[1:]) if b["t_s"] > a["t_s"] and b["speed_mps"] < flown - 0.3]
    assert max(rates) == pytest.approx(accel, rel=0.1)


@pytest.mark.parametrize("angle_cd, limit_mps", [(3000, 10.3), (2000, 7.33)])
def test_do_change_speed_above_the_ardupilot_lean_limit_is_flown_at_the_limit(
        mock_factory, mavsdk_system, tmp_path, angle_cd, limit_mps):
    """ArduCopter takes any DO_CHANGE_SPEED; its lean limit ANGLE_MAX caps the speed flown."""
    mock = mock_factory("ardupilot", speedup=40.0, track_path=tmp_path / "t.jsonl",
                        params={"ANGLE_MAX": angle_cd})
    body = [(22, 0, 0, 10, NONE), speed(12.0), (16, 300, 0, 10, NONE), (21, 300, 0, 0, NONE)]
    items = build("ardupilot", body)

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            await fly(system, mock, items)

    run(scenario(), timeout_s=90)
    leg = on_item(track_of(tmp_path / "t.jsonl"), 3)
    assert max(r["speed_mps"] for r in leg) == pytest.approx(limit_mps, abs=0.05)


RATES = {  # (take-off climb, climb, descent, land above 10 m, land low) as the SITLs flew
    "ardupilot": (2.5, 2.5, 1.5, 1.5, 0.5),
    "px4": (1.5, 3.0, 1.5, 1.5, 0.7),
}


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_climb_descent_and_landing_rates_in_the_track(mock_factory, mavsdk_system, tmp_path,
                                                      flavour):
    mock = mock_factory(flavour, speedup=40.0, track_path=tmp_path / "t.jsonl")
    body = [(22, 0, 0, 20, NONE), (16, 0, 0, 40, NONE), (16, 0, 0, 15, NONE),
            (21, 0, 0, 0, NONE)]
    items = build(flavour, body)
    first = 1 if flavour == "ardupilot" else 0

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            await fly(system, mock, items, timeout_s=90)

    run(scenario(), timeout_s=120)
    track = track_of(tmp_path / "t.jsonl")
    takeoff, climb, descent, land_high, land_low = RATES[flavour]
    climbs = lambda seq: [r["climb_mps"] for r in on_item(track, seq)]  # noqa: E731
    assert max(climbs(first)) == pytest.approx(takeoff, abs=0.02)
    assert max(climbs(first + 1)) == pytest.approx(climb, abs=0.02)
    assert min(climbs(first + 2)) == pytest.approx(-descent, abs=0.02)
    landing = on_item(track, first + 3)
    high = [r["climb_mps"] for r in landing if r["alt_rel_m"] > 11.0]
    low = [r["climb_mps"] for r in landing if 0.3 < r["alt_rel_m"] < 4.0]
    assert min(high) == pytest.approx(-land_high, abs=0.02)
    assert low and all(c == pytest.approx(-land_low, abs=0.02) for c in low)


@pytest.mark.parametrize("flavour, corner_mps", [
    ("ardupilot", 2.46),  # an arc 1 m inside the corner at WPNAV_ACCEL (SITL: 2.5-2.8)
    ("px4", 2.45),  # sqrt(MPC_ACC_HOR * NAV_ACC_RAD * tan(90/2)) (SIH: ~2.0)
])
def test_it_slows_down_only_where_the_path_turns(mock_factory, mavsdk_system, tmp_path,
                                                 flavour, corner_mps):
    mock = mock_factory(flavour, speedup=40.0, track_path=tmp_path / "t.jsonl")
    body = [(22, 0, 0, 10, NONE), speed(8.0), (16, 100, 0, 10, NONE),  # straight on, then
            (16, 200, 0, 10, NONE), (16, 200, 100, 10, NONE),  # a 90 degree turn, then a stop
            (21, 200, 100, 0, NONE)]
    items = build(flavour, body)
    straight, corner, last = (len(items) - 4, len(items) - 3, len(items) - 2)

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            await fly(system, mock, items, timeout_s=90)

    run(scenario(), timeout_s=120)
    track = track_of(tmp_path / "t.jsonl")

    def passing(seq):  # the speed when the item was reached (a track line is written then)
        return next(r["speed_mps"] for r in track if r["mission_seq"] == seq + 1)

    assert passing(straight) == pytest.approx(8.0, abs=0.05)
    assert passing(corner) == pytest.approx(corner_mps, abs=0.6)
    assert passing(last) < 1.05


# ---- landed state, arming, the end of a mission -------------------------------------------------


SHORT = [(22, 0, 0, 12, NONE), (16, 40, 0, 12, NONE), (21, 40, 0, 0, NONE)]


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_landed_state_in_air_and_battery_through_mavsdk(mock_factory, mavsdk_system, flavour):
    mock = mock_factory(flavour, speedup=20.0)
    items = build(flavour, SHORT)
    gcs = RawGcs(mock)
    for message_id in (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
                       mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
        gcs.ask(message_id, 10.0)

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            telemetry = TelemetryAsync(system)
            await telemetry.set_rate_landed_state(10.0)
            await telemetry.set_rate_battery(2.0)
            states, in_air = [], []

            async def watch(stream, into):
                async for value in stream:
                    if not into or into[-1] != value:
                        into.append(value)

            watchers = [asyncio.ensure_future(watch(telemetry.subscribe_landed_state(), states)),
                        asyncio.ensure_future(watch(telemetry.subscribe_in_air(), in_air))]
            battery = await anext(telemetry.subscribe_battery())
            await fly(system, mock, items, timeout_s=60)
            await asyncio.sleep(1.5)
            for w in watchers:
                w.cancel()
            return states, in_air, battery, await telemetry.armed()

    try:
        states, in_air, battery, armed = run(scenario(), timeout_s=90)
        status = gcs.of("BATTERY_STATUS")[-1]
        flying = [m for m in gcs.of("SYS_STATUS") if m.current_battery > 0]
        first_state = gcs.of("EXTENDED_SYS_STATE")[0].landed_state
    finally:
        gcs.close()
    assert first_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert states[-4:] == [LandedState.TAKING_OFF, LandedState.IN_AIR, LandedState.LANDING,
                           LandedState.ON_GROUND]
    assert in_air == [False, True, False] and armed is False
    snap = mock.snapshot()
    # BATTERY_STATUS: pack voltage, charge and energy used as the mock's own model drew them
    assert status.energy_consumed == pytest.approx(snap.energy_used_j / 100.0, abs=2)
    assert status.current_consumed == pytest.approx(mock.vehicle.battery.consumed_mah, abs=2)
    assert status.battery_remaining == snap.battery_pct < 100
    if flavour == "ardupilot":  # SITL's fixed 12.6 V, ~350 W: ~28 A in flight
        assert battery.voltage_v == pytest.approx(12.6, abs=0.01)
        assert status.voltages[0] == 12600
        assert 2400 <= max(m.current_battery for m in flying) <= 3300
    else:  # 4S between BAT1_V_CHARGED and BAT1_V_EMPTY, an Iris-class ~170 W
        assert 14.4 <= battery.voltage_v <= 16.2 + 1e-5
        assert 900 <= max(m.current_battery for m in flying) <= 1500


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_arming_is_refused_until_the_ekf_is_ready(mock_factory, mavsdk_system, flavour):
    """ArduPilot's default 41 s (2 s at 20x); PX4 given 20 s here (its default 4.5 s is over
    before MAVSDK has connected at 10x)."""
    mock = mock_factory(flavour, speedup=20.0 if flavour == "ardupilot" else 10.0,
                        ekf_ready_after_s=None if flavour == "ardupilot" else 20.0)
    gcs = RawGcs(mock)
    gcs.ask(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 10.0)
    if flavour == "ardupilot":  # LOITER: a mode that needs a position (STABILIZE: see below)
        assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 5).result == 0

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            action, telemetry = ActionAsync(system), TelemetryAsync(system)
            await telemetry.set_rate_health(2.0)
            assert not mock.snapshot().ready
            early = await telemetry.health()
            with pytest.raises(ActionError) as refused:
                await action.arm()
            refused_at = mock.snapshot().time_s
            await wait_ready(mock)
            gcs.ask(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 10.0)  # (MAVSDK asked for 2 Hz)
            await asyncio.sleep(0.6)
            late = await telemetry.health()
            await action.arm()
            return early, refused.value.result, refused_at, late

    try:
        early, refusal, refused_at, late = run(scenario())
        bits = [(m.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_PREARM_CHECK,
                 m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
                for m in gcs.of("SYS_STATUS")]
    finally:
        gcs.close()
    assert mock.snapshot().armed and refused_at < mock.ekf_ready_after_s
    assert bits[0][1] == 0 and bits[-1][1] != 0  # SYS_STATUS's pre-arm bit: clear, then set
    texts = [t for _, _, t in mock.texts]
    if flavour == "ardupilot":
        assert bits[0][0] != 0  # ArduPilot reports the check present
        assert refusal == ActionResult.FAILED
        assert any(t in texts for t in ("Arm: Need Position Estimate",
                                        "Arm: AHRS: waiting for home"))
        prearm = [(t, s) for t, s, text in mock.texts if text.startswith("PreArm: ")]
        assert prearm and all(t < mock.ekf_ready_after_s for t, _ in prearm)  # every 30 s
        assert "EKF3 IMU0 is using GPS" in texts
    else:  # PX4: TEMPORARILY_REJECTED, health bit only, no words; MAVSDK reads is_armable
        assert bits[0][0] == 0
        assert refusal == ActionResult.COMMAND_DENIED
        assert not [t for t in texts if "arm" in t.lower() and not t.startswith("Armed by")]
        assert early.is_armable is False and late.is_armable is True


def test_ardupilot_arms_in_stabilize_before_its_ekf_is_ready_but_refuses_auto(mock_factory,
                                                                            mavsdk_system):
    """As ArduCopter SITL: it boots in STABILIZE, arms there once its AHRS is ready (24 of
    41 s), refuses AUTO until the EKF uses GPS, and disarms after DISARM_DELAY."""
    mock = mock_factory("ardupilot", speedup=20.0, ekf_ready_after_s=80.0)  # AHRS at 46 s
    items = build("ardupilot", SHORT)
    gcs = RawGcs(mock)
    gcs.ask(ardupilotmega.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 10.0)

    def ekf_flags():
        return gcs.of("EKF_STATUS_REPORT")[-1].flags

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            action, missions = ActionAsync(system), MissionRawAsync(system)
            await missions.upload_mission(items)
            assert mock.snapshot().mode == "MANUAL" and mock.snapshot().time_s < 40.0
            with pytest.raises(ActionError) as early:
                await action.arm()
            await wait_for(lambda: mock.snapshot().time_s > 47.0, 10, "the AHRS")
            await action.arm()
            with pytest.raises(MissionRawError):
                await missions.start_mission()
            refused, refused_flags = mock.snapshot(), ekf_flags()
            await wait_for(lambda: not mock.snapshot().armed, 5, "DISARM_DELAY")
            disarmed_after = mock.snapshot().time_s
            await wait_ready(mock)
            await asyncio.sleep(0.3)
            ready_flags = ekf_flags()
            await action.arm()
            await missions.start_mission()
            await wait_for(lambda: mock.snapshot().alt_rel_m > 2.0, 10, "the take-off")
            return early.value.result, refused, disarmed_after, refused_flags, ready_flags

    try:
        early, refused, disarmed_after, refused_flags, ready_flags = run(scenario())
    finally:
        gcs.close()
    # EKF_STATUS_REPORT as ArduCopter SITL's: constant-position mode (167), then GPS (831)
    horizontal_abs, const_pos = ardupilotmega.EKF_POS_HORIZ_ABS, ardupilotmega.EKF_CONST_POS_MODE
    assert refused_flags & const_pos and not refused_flags & horizontal_abs
    assert ready_flags & horizontal_abs and not ready_flags & const_pos
    texts = [t for _, _, t in mock.texts]
    assert early == ActionResult.FAILED and "Arm: Gyros inconsistent" in texts
    assert refused.armed and not refused.ready and refused.mode == "MANUAL"
    assert "Mode change to AUTO failed: requires position" in texts
    assert disarmed_after < 80.0 and "Disarming motors" in texts


def test_ardupilot_arms_outside_auto_and_auto_waits_for_mission_start(mock_factory,
                                                                     mavsdk_system):
    """Any mode while disarmed; AUTO not armable; armed AUTO on the ground waits for
    MAV_CMD_MISSION_START, and without it disarms after DISARM_DELAY."""
    mock = mock_factory("ardupilot", speedup=20.0)
    items = build("ardupilot", SHORT)
    gcs = RawGcs(mock)
    command = gcs.command

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            await MissionRawAsync(system).upload_mission(items)
            await wait_ready(mock)
            auto = command(mavlink.MAV_CMD_DO_SET_MODE, 1, 3)  # AUTO, disarmed: taken
            in_auto = command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            loiter = command(mavlink.MAV_CMD_DO_SET_MODE, 1, 5)
            armed = command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            auto_again = command(mavlink.MAV_CMD_DO_SET_MODE, 1, 3)
            await asyncio.sleep(0.2)
            waiting = mock.snapshot()
            await wait_for(lambda: not mock.snapshot().armed, 5, "DISARM_DELAY")
            return [a.result for a in (auto, in_auto, loiter, armed, auto_again)], waiting

    try:
        results, waiting = run(scenario())
    finally:
        gcs.close()
    ok, failed = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED
    assert results == [ok, failed, ok, ok, ok]
    assert "Arm: AUTO mode not armable" in [t for _, _, t in mock.texts]
    assert waiting.mode == "MISSION" and waiting.armed and waiting.landed
    assert abs(waiting.alt_rel_m) < 1e-6 and mock.reached == []  # never left the ground


def test_ardupilot_end_of_mission_stays_on_the_last_item_lands_and_disarms(
        mock_factory, mavsdk_system, tmp_path):
    mock = mock_factory("ardupilot", speedup=40.0, track_path=tmp_path / "t.jsonl")
    items = build("ardupilot", SHORT)  # home, takeoff, waypoint, land
    last = len(items) - 1
    gcs = RawGcs(mock)
    gcs.ask(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, 10.0)

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            missions = MissionRawAsync(system)
            progress = []
            watcher = asyncio.ensure_future(collect(missions.subscribe_mission_progress(),
                                                    progress))
            await fly(system, mock, items, missions=missions)
            await asyncio.sleep(1.0)
            watcher.cancel()
            telemetry = TelemetryAsync(system)
            return (progress, await anext(telemetry.subscribe_landed_state()),
                    await anext(telemetry.subscribe_armed()))

    try:
        progress, landed_state, armed = run(scenario())
        reached = [m.seq for m in gcs.of("MISSION_ITEM_REACHED")]
        currents = [m.seq for m in gcs.of("MISSION_CURRENT")]
    finally:
        gcs.close()
    assert landed_state == LandedState.ON_GROUND and armed is False
    assert reached == [1, 2]  # take-off and waypoint; the LAND is never "reached"
    # MAVSDK's progress follows the reached items: it ends on the LAND, never past it
    assert max(p.current for p in progress) == last
    assert not [p for p in progress if p.current >= p.total]
    track = track_of(tmp_path / "t.jsonl")
    flown = track[next(i for i, r in enumerate(track) if r["alt_rel_m"] > 1.0):]
    landed = next(r for r in flown if r["landed"])
    assert landed["armed"] and landed["mission_seq"] == last  # landed on the last item ...
    assert currents[-1] == 1 and last in currents  # ... then disarmed: AP_Mission reset to 1
    texts = [t for _, _, t in mock.texts]
    assert texts.index("Disarming motors") < len(texts) - 1
    assert texts[texts.index("Disarming motors") + 1] == "Mission: 1 Takeoff"
    snap = mock.snapshot()
    assert snap.mode == "MISSION" and snap.mission_current == 1


def test_px4_end_of_mission_reports_the_land_reached_and_the_mission_complete(
        mock_factory, mavsdk_system):
    mock = mock_factory("px4", speedup=40.0)
    items = build("px4", SHORT)  # takeoff, waypoint, land
    last = len(items) - 1
    gcs = RawGcs(mock)

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            missions = MissionRawAsync(system)
            progress = []
            watcher = asyncio.ensure_future(collect(missions.subscribe_mission_progress(),
                                                    progress))
            await fly(system, mock, items, missions=missions)
            await asyncio.sleep(3.0)  # PX4 repeats MISSION_ITEM_REACHED once a second
            watcher.cancel()
            return progress[-1]

    try:
        progress = run(scenario())
        reached = [m.seq for m in gcs.of("MISSION_ITEM_REACHED")]
        final = gcs.of("MISSION_CURRENT")[-1]
    finally:
        gcs.close()
    assert (progress.current, progress.total) == (len(items), len(items))
    assert reached.count(last) >= 3 and set(reached) == set(range(len(items)))
    assert (final.seq, final.total, final.mission_state) == (
        last, len(items), mavlink.MISSION_STATE_COMPLETE)
    texts = [t.strip() for _, _, t in mock.texts]
    assert texts[-3:] == ["Landing detected", "Mission finished, landed", "Disarmed by landing"]


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_set_current_jumps_in_flight_and_do_set_mission_current_as_the_flavour_answers(
        mock_factory, mavsdk_system, flavour):
    mock = mock_factory(flavour, speedup=20.0)
    body = [(22, 0, 0, 10, NONE), (16, 30, 0, 10, NONE), (16, 60, 0, 10, NONE),
            (16, 90, 0, 10, NONE), (21, 90, 0, 0, NONE)]
    items = build(flavour, body)
    wp1, wp2, wp3 = (len(items) - 4, len(items) - 3, len(items) - 2)
    gcs = RawGcs(mock)
    jumped = []

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            missions = MissionRawAsync(system)
            await missions.upload_mission(items)
            gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 0,
                                                 wp2, 0, 0, 0, 0, 0, 0))
            ack = gcs.wait(lambda m: m.get_type() == "COMMAND_ACK"
                           and m.command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT)
            on_ground = mock.snapshot().mission_current
            await missions.set_current_mission_item(0 if flavour == "px4" else 1)

            async def during(snap):
                if snap.mission_current == wp1 and not jumped:
                    jumped.append(True)
                    await missions.set_current_mission_item(wp3)  # MISSION_SET_CURRENT

            await fly(system, mock, items, during=during)
            return ack.result, on_ground

    try:
        result, on_ground = run(scenario(), timeout_s=90)
    finally:
        gcs.close()
    if flavour == "ardupilot":
        assert result == mavlink.MAV_RESULT_ACCEPTED and on_ground == wp2
    else:  # PX4 1.17 answers "command 224 unsupported"
        assert result == mavlink.MAV_RESULT_UNSUPPORTED and on_ground == 0
    assert jumped and wp2 not in mock.reached and wp3 in mock.reached


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_a_mission_replaced_in_flight_keeps_the_current_item(mock_factory, mavsdk_system,
                                                             tmp_path, flavour):
    mock = mock_factory(flavour, speedup=10.0, track_path=tmp_path / "t.jsonl")
    old = build(flavour, [(22, 0, 0, 10, NONE), (16, 40, 0, 10, NONE), (16, 80, 0, 10, NONE),
                          (16, 120, 0, 10, NONE), (21, 120, 0, 0, NONE)])
    new = build(flavour, [(22, 0, 0, 10, NONE), (16, 40, 0, 10, NONE), (16, 40, 60, 10, NONE),
                          (16, 0, 60, 10, NONE), (21, 0, 60, 0, NONE)])
    wp2 = len(old) - 3
    kept = []

    async def scenario():
        async with mavsdk_system(mock.out[1]) as system:
            missions = MissionRawAsync(system)

            async def during(snap):
                if snap.mission_current == wp2 and not kept:
                    await missions.upload_mission(new)
                    kept.append(mock.snapshot().mission_current)

            await fly(system, mock, old, during=during)

    run(scenario(), timeout_s=90)
    assert kept == [wp2]  # the upload did not move the current item
    track = track_of(tmp_path / "t.jsonl")

    def nearest(north_m, east_m):
        x, y = at(north_m, east_m)
        return min(math.dist(((r["lat_deg"] - x / 1e7) * 111_320,
                              (r["lon_deg"] - y / 1e7) * 111_320 * math.cos(math.radians(HOME[0]))),
                             (0, 0)) for r in track)

    assert nearest(40, 60) < 2.5  # it flew the new plan's item at that index
    assert nearest(80, 0) > 10 and nearest(120, 0) > 40  # and not the old one's
    assert nearest(0, 60) < 1.0  # and landed where the new plan ends
