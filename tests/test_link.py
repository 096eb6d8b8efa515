"""The link (link.py, mission_transfer.py): equal-meaning comparison, and real MAVSDK against
the mock over UDP."""

import asyncio
import dataclasses
import time

import pytest

from ecoflight_companion.errors import LinkError
from ecoflight_companion.vehicle import link, mission_transfer
from ecoflight_companion.vehicle.mission_item import MissionItem, mission_item
from sitl_mock import free_udp_port

NAN = float("nan")


def _waypoint(seq: int, z: float = 30.0, frame: int = 6, current: int = 0) -> MissionItem:
    return mission_item(16, seq=seq, frame=frame, current=current, param2=2.0, param4=NAN,
                        x=473977420 + 100 * seq, y=85455940, z=z)


def _mission() -> list[MissionItem]:
    home = mission_item(16, frame=0, current=1, x=473977420, y=85455940, z=488.0)
    speed = mission_item(178, seq=1, frame=2, param1=1.0, param2=9.5, param3=-1.0)
    land = mission_item(21, seq=4, frame=6, param4=NAN, x=473977720, y=85455940)
    return [home, speed, _waypoint(2), _waypoint(3, z=41.5), land]


# -- comparison --------------------------------------------------------------


def test_echoed_frames_dropped_current_and_float32_rounding_are_equal():
    sent = _mission()
    back = [dataclasses.replace(item, current=0) for item in sent]
    # the INT frame echoed as its float twin, the altitude through float32
    back[2] = dataclasses.replace(back[2], frame=3, z=30.0 + 1e-6)
    back[1] = dataclasses.replace(back[1], frame=0)  # a DO command's frame carries nothing
    assert mission_transfer.compare_missions(sent, back, "px4") == []


def test_a_moved_waypoint_a_changed_command_and_a_missing_item_are_differences():
    sent = _mission()
    moved = list(sent)
    moved[3] = dataclasses.replace(sent[3], z=42.5)
    assert mission_transfer.compare_missions(sent, moved, "px4") == ["item 3 z: 41.5 != 42.5"]
    other = list(sent)
    other[4] = dataclasses.replace(sent[4], command=20)
    assert any("command" in d for d in mission_transfer.compare_missions(sent, other, "px4"))
    assert mission_transfer.compare_missions(sent, sent[:-1], "px4") == [
        "the vehicle holds 4 items, 5 were sent"]
    shifted = list(sent)
    shifted[2] = dataclasses.replace(sent[2], x=sent[2].x + 1)
    assert mission_transfer.compare_missions(sent, shifted, "ardupilot") == [
        f"item 2 x: {sent[2].x} != {sent[2].x + 1}"]


def test_ardupilot_home_item_and_unstored_params_are_aside_but_px4_compares_them():
    sent = _mission()
    back = list(sent)
    back[0] = dataclasses.replace(sent[0], x=sent[0].x + 5000, z=492.0)  # its own home
    back[2] = dataclasses.replace(sent[2], param2=0.0, param4=0.0)  # ArduCopter keeps param1 only
    back[3] = dataclasses.replace(sent[3], z=41.504)  # centimetre storage
    assert mission_transfer.compare_missions(sent, back, "ardupilot") == []
    px4 = mission_transfer.compare_missions(sent, back, "px4")
    assert any(d.startswith("item 0 ") for d in px4)
    assert "item 2 param2: 2.0 != 0.0" in px4


def test_items_convert_to_mavsdk_and_back_unchanged():
    for item in _mission():
        assert mission_transfer.from_mavsdk(mission_transfer.to_mavsdk(item)) == item


# -- no autopilot ------------------------------------------------------------


def test_no_autopilot_is_a_link_error_naming_the_url_within_the_timeout():
    url = f"udpin://127.0.0.1:{free_udp_port()}"
    started = time.monotonic()
    with pytest.raises(LinkError, match=f"no autopilot answered at {url} within 1 s"):
        asyncio.run(link.connect(url, timeout_s=1.0))
    assert time.monotonic() - started < 2.0


def test_a_malformed_url_is_a_link_error_saying_what_was_expected():
    with pytest.raises(LinkError, match="cannot open connection 'nonsense://x'.*udpin://"):
        asyncio.run(link.connect("nonsense://x", timeout_s=1.0))


# -- against the mock, over UDP ------------------------------------------------


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_telemetry_upload_download_and_clear_against_the_mock(mock_factory, flavour):
    mock = mock_factory(flavour, home=(47.3980000, 8.5460000, 500.0))
    sent = _mission() if flavour == "ardupilot" else _mission()[1:]
    sent = [dataclasses.replace(item, seq=seq, current=int(seq == 0))
            for seq, item in enumerate(sent)]
    fractions = []

    async def session():
        async with await link.connect(f"udpin://127.0.0.1:{mock.out[1]}", timeout_s=5) as vehicle:
            state = await vehicle.state()
            await vehicle.missions.upload(sent, fractions.append)
            back = await vehicle.missions.download()
            await vehicle.missions.clear()
            return vehicle.flavour, state, back, await vehicle.missions.download()

    flavour_seen, state, back, cleared = asyncio.run(session())
    assert flavour_seen == flavour
    assert state.home[:2] == pytest.approx((47.398, 8.546), abs=1e-7)
    assert state.home[2] == pytest.approx(500.0, abs=0.01)
    assert state.position[:2] == pytest.approx(state.home[:2], abs=1e-6)
    assert state.relative_alt_m == pytest.approx(0.0, abs=0.05)
    assert state.battery.remaining_fraction == pytest.approx(mock.snapshot().battery_pct / 100)
    assert fractions[-1] == pytest.approx(1.0) and fractions == sorted(fractions)
    assert mission_transfer.compare_missions(sent, back, flavour) == []
    # ArduPilot keeps its home in item 0 even when cleared.
    assert len(cleared) == (1 if flavour == "ardupilot" else 0)


def test_ardupilot_streams_position_only_once_asked(mock_factory):
    mock = mock_factory("ardupilot")

    async def session():
        async with await link.connect(f"udpin://127.0.0.1:{mock.out[1]}", timeout_s=5) as vehicle:
            with pytest.raises(LinkError, match="no position .* within 1.5 s"):
                await vehicle.position(timeout_s=1.5)
            answered = await vehicle.request_rates()
            return answered, await vehicle.position(timeout_s=3)

    answered, position = asyncio.run(session())
    assert answered["position"] and answered["battery"]
    assert position[:2] == pytest.approx(mock.snapshot().home[:2], abs=1e-6)


def test_a_lost_rate_request_is_sent_again_while_the_wait_lasts(mock_factory):
    """ArduPilot streams only what it is asked for: with every request of the first
    seconds lost, the wait for a position asks again (STREAM_REREQUEST_S) and gets one."""
    mock = mock_factory("ardupilot")

    async def session():
        async with await link.connect(f"udpin://127.0.0.1:{mock.out[1]}", timeout_s=5) as vehicle:
            mock.set_faults(loss=1.0)  # the link goes dead before anything was asked for
            asyncio.get_running_loop().call_later(1.0, lambda: mock.set_faults(loss=0.0))
            started = time.monotonic()
            position = await vehicle.position(timeout_s=8)
            return position, time.monotonic() - started

    position, waited_s = asyncio.run(session())
    assert position[:2] == pytest.approx(mock.snapshot().home[:2], abs=1e-6)
    # Not the first window (every datagram of it was dropped), but a later one.
    assert link.STREAM_REREQUEST_S <= waited_s < 8.0
