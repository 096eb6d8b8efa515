"""ecoflight-upload end to end: the real program, real MAVSDK, the mock autopilot over UDP."""

import asyncio
import json
import re
import time

import numpy as np
import pytest
from pymavlink import mavwp
from pymavlink.dialects.v20 import common as mav

from ecoflight_companion import maps

from ecoflight_companion.vehicle import link
from ecoflight_companion.vehicle.mission_transfer import compare_missions

from ecoflight_companion.service import upload_flow
from ecoflight_companion.service.upload_request import Step, UploadRequest
from ecoflight_companion.cli.upload import main
from ecoflight_companion.errors import LinkError
from ecoflight_companion.vehicle.mission_item import MISSION_ITEM_FIELDS, MissionItem, to_dege7
from ecoflight_companion.vehicle.mission_files import read_plan
from sitl_mock import Faults, free_udp_port

ORIGIN = (47.3970000, 8.5450000, 488.0)
HOME_M = (3.0, 3.0)  # open ground in the south-west corner of the test city
GOAL = "110,70,15"


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    """A 120 x 80 m city at 2 m: two blocks between home and goal, a hill in a corner."""
    heights = np.zeros((40, 60), np.float32)
    ground = np.zeros_like(heights)
    heights[10:20, 15:25] = 30.0  # x 30..50, y 20..40
    heights[25:35, 35:45] = 20.0  # x 70..90, y 50..70
    # A 10 m hill: the lattice then reaches above the ceiling of the flat part, so a goal
    # at z = 65 there is "above the ceiling", not "outside the map".
    ground[32:40, 0:8] = heights[32:40, 0:8] = 10.0
    path = tmp_path_factory.mktemp("city") / "city.npz"
    maps.save(maps.ObstacleMap(heights, 2.0, ground=ground, ceiling_agl=60.0, origin=ORIGIN), path)
    return path


def home_at(city_path, x_m: float, y_m: float) -> tuple[float, float, float]:
    """Where the mock must stand to be at (x_m, y_m) on the ground of the map."""
    return tuple(maps.enu_to_geodetic(maps.load(city_path), x_m, y_m, 0.0))


def url(mock) -> str:
    return f"udpin://127.0.0.1:{mock.out[1]}"


def upload(capsys, city_path, mock_or_url, *options: str) -> tuple[int, dict | None, str]:
    """Run ecoflight-upload in-process: (exit code, the --json summary or None, stderr)."""
    target = mock_or_url if isinstance(mock_or_url, str) else url(mock_or_url)
    code = main(["--map", str(city_path), "--connect", target, "--timeout", "5", "--json",
                 *options])
    captured = capsys.readouterr()
    return code, json.loads(captured.out) if captured.out.strip() else None, captured.err


def previous_mission(flavour: str) -> list[MissionItem]:
    """A mission for the vehicle to hold before the upload (ArduPilot's item 0 is home)."""
    lat, lon, alt = ORIGIN[0] + 1e-4, ORIGIN[1] + 1e-4, ORIGIN[2]
    waypoints = [MissionItem(i, 6, 16, 0, 1, 0.0, 2.0, 0.0, float("nan"),
                             to_dege7(lat + 1e-5 * i), to_dege7(lon), 20.0 + i)
                 for i in range(1, 4)]
    first = MissionItem(0, 0, 16, 1, 1, 0, 0, 0, 0, to_dege7(lat), to_dege7(lon), alt) \
        if flavour == "ardupilot" else MissionItem(0, 6, 22, 1, 1, 0, 0, 0, float("nan"),
                                                   to_dege7(lat), to_dege7(lon), 10.0)
    return [first, *waypoints]


def hold(mock, items: list[MissionItem]) -> None:
    """Give the mock a mission through our own link (real MAVSDK)."""
    async def put():
        async with await link.connect(url(mock), timeout_s=5) as vehicle:
            await vehicle.missions.upload(items)

    asyncio.run(put())
    assert not compare_missions(items, held(mock), mock.flavour.name)


def held(mock) -> list[MissionItem]:
    """What the mock would answer to a download now."""
    return [MissionItem(*(getattr(i, f) for f in MISSION_ITEM_FIELDS))
            for i in mock.mission_items()]


# -- the happy path ------------------------------------------------------------


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_verified_upload_the_vehicle_and_the_files_hold_the_planned_items(
        capsys, city, mock_factory, tmp_path, flavour):
    mock = mock_factory(flavour, home=home_at(city, *HOME_M))
    code, summary, err = upload(capsys, city, mock, "--goal", GOAL,
                                "--out", str(tmp_path / "m.plan"))
    assert code == 0, err
    assert summary["verified"] and summary["flavour"] == flavour
    planned = read_plan(tmp_path / "m.plan")
    assert planned.flavour == flavour
    assert len(planned.items) == summary["mission_items"] == len(mock.mission_items())
    assert compare_missions(planned.items, held(mock), flavour) == []
    # WPL line 0 is home: ArduPilot's item 0 itself, for PX4 a line before the items.
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(tmp_path / "m.waypoints")) == len(planned.items) + (flavour == "px4")
    assert (tmp_path / "m.backup.plan").exists()
    assert "upload" in err  # the progress line
    assert summary["energy_wh"] > 0 and 0 < summary["battery_pct"] < 100


def test_the_start_comes_from_the_vehicle(capsys, city, mock_factory, tmp_path):
    starts = []
    for x_m, y_m in (HOME_M, (5.0, 50.0)):
        mock = mock_factory("px4", home=home_at(city, x_m, y_m))
        code, summary, err = upload(capsys, city, mock, "--goal", GOAL, "--out", str(tmp_path))
        assert code == 0, err
        starts.append(summary["start_m"])
        first_waypoint = next(i for i in mock.mission_items() if i.command == 16)
        lat, lon, _ = home_at(city, x_m, y_m)
        assert abs(first_waypoint.x / 1e7 - lat) < 2e-5 and abs(first_waypoint.y / 1e7 - lon) < 2e-5
    (x0, y0, _), (x1, y1, _) = starts
    assert abs(x0 - 3.0) <= 1.0 and abs(y0 - 3.0) <= 1.0
    assert abs(x1 - 5.0) <= 1.0 and abs(y1 - 50.0) <= 1.0


def test_dry_run_plans_writes_and_backs_up_but_uploads_nothing(
        capsys, city, mock_factory, tmp_path):
    mock = mock_factory("px4", home=home_at(city, *HOME_M))
    code = main(["--map", str(city), "--goal", GOAL, "--connect", url(mock), "--dry-run",
                 "--out", str(tmp_path / "dry.plan")])
    out = capsys.readouterr().out
    assert code == 0 and out.startswith("dry run: mission planned for px4")
    assert " Wh (" in out and "waypoints" in out and str(tmp_path / "dry.plan") in out
    assert len(read_plan(tmp_path / "dry.plan").items) > 3
    assert (tmp_path / "dry.backup.plan").exists() and mock.mission_items() == []


def test_help_lists_every_exit_code(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    text = capsys.readouterr().out
    assert done.value.code == 0
    for line in ("0  verified", "2  bad input", "3  no path", "4  battery", "5  link",
                 "6  the mission"):
        assert line in text


# -- refusals before anything is sent -------------------------------------------


@pytest.mark.parametrize("goal, words", [
    ("40,30,10", "inside an obstacle"),
    ("500,10,10", "outside the map"),
    ("110,70,65", "above the ceiling"),
])
def test_a_bad_goal_exits_2_and_sends_nothing(capsys, city, px4_mock, goal, words):
    code, summary, err = upload(capsys, city, px4_mock, "--goal", goal)
    assert code == 2 and summary is None
    assert words in err and err.startswith("error: ") and "Traceback" not in err
    assert px4_mock.stats.received == 0 and px4_mock.mission_items() == []


def test_no_autopilot_exits_5_within_the_timeout_plus_a_second(capsys, city):
    target = f"udpin://127.0.0.1:{free_udp_port()}"
    started = time.monotonic()
    code = main(["--map", str(city), "--goal", GOAL, "--connect", target, "--timeout", "1.5"])
    elapsed_s = time.monotonic() - started
    err = capsys.readouterr().err
    assert code == 5 and elapsed_s < 2.5
    assert f"no autopilot answered at {target}" in err


def test_battery_too_low_exits_4_with_both_figures_and_uploads_nothing(
        capsys, city, mock_factory, tmp_path):
    mock = mock_factory("px4", home=home_at(city, *HOME_M))
    mock.vehicle.energy_used_j = 0.79 * mock.vehicle.capacity_j  # 21 % left, 20 % reserve
    code, _, err = upload(capsys, city, mock, "--goal", GOAL, "--out", str(tmp_path / "low.plan"))
    assert code == 4
    assert err.count(" Wh") >= 2 and "21%" in err and str(tmp_path / "low.plan") in err
    assert (tmp_path / "low.plan").exists() and mock.mission_items() == []


@pytest.fixture(scope="module")
def walled(tmp_path_factory):
    """A 60 x 60 m map at 2 m with a courtyard walled in up to the ceiling (x, y 34..54 m)."""
    heights = np.zeros((30, 30), np.float32)
    heights[16:28, 16:28] = 40.0  # walls 2 m thick around the courtyard, as high as the ceiling
    heights[17:27, 17:27] = 0.0
    path = tmp_path_factory.mktemp("walled") / "walled.npz"
    maps.save(maps.ObstacleMap(heights, 2.0, ceiling_agl=40.0, origin=ORIGIN), path)
    return path


def test_a_goal_walled_in_exits_3_with_one_sentence_and_uploads_nothing(
        capsys, walled, mock_factory, tmp_path):
    mock = mock_factory("px4", home=home_at(walled, *HOME_M))
    before = previous_mission("px4")
    hold(mock, before)
    out = tmp_path / "out"
    code, summary, err = upload(capsys, walled, mock, "--goal", "44,44,10", "--out", str(out))
    assert code == 3 and summary is None
    errors = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in err
    assert errors[0].startswith("error: No path from start to goal: the goal at (45, 45, 11) m "
                                "is enclosed by obstacles") and errors[0].endswith(".")
    assert compare_missions(before, held(mock), "px4") == []  # nothing was sent
    assert not out.exists()  # and nothing planned, so no mission files


# -- failures on the link: the previous mission survives --------------------------


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_a_rejected_upload_exits_5_keeps_the_files_and_the_previous_mission(
        capsys, city, mock_factory, tmp_path, flavour):
    mock = mock_factory(flavour, home=home_at(city, *HOME_M))
    before = previous_mission(flavour)
    hold(mock, before)
    mock.set_faults(reject_upload=mav.MAV_MISSION_NO_SPACE)
    code, _, err = upload(capsys, city, mock, "--goal", GOAL, "--out", str(tmp_path / "r.plan"))
    assert code == 5, err
    assert str(tmp_path / "r.plan") in err and str(tmp_path / "r.backup.plan") in err
    assert (tmp_path / "r.plan").exists() and (tmp_path / "r.waypoints").exists()
    assert compare_missions(before, read_plan(tmp_path / "r.backup.plan").items, flavour) == []
    assert compare_missions(before, held(mock), flavour) == []


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_a_link_dying_mid_upload_is_a_link_error_and_the_previous_mission_is_back_once_it_answers(
        city, mock_factory, tmp_path, flavour):
    mock = mock_factory(flavour, home=home_at(city, *HOME_M))
    before = previous_mission(flavour)
    hold(mock, before)
    mock.set_faults(stall_after_items=2)
    steps = []

    def revive_when_restoring(step: Step) -> None:
        steps.append(step.name)
        if step.name == "restore":  # the upload has been given up: the link comes back
            mock.set_faults(stall_after_items=None)

    request = UploadRequest(map_path=city, goal_m=(110.0, 70.0, 15.0), url=url(mock),
                                     out=tmp_path / "d.plan", timeout_s=1.0)
    with pytest.raises(LinkError) as caught:
        upload_flow.run(request, revive_when_restoring)
    message = str(caught.value)
    assert caught.value.exit_code == 5 and "stopped taking mission items" in message
    assert "previous mission" in message and "NOT" not in message
    assert str(tmp_path / "d.plan") in message and str(tmp_path / "d.backup.plan") in message
    assert (tmp_path / "d.plan").exists() and (tmp_path / "d.backup.plan").exists()
    assert "upload" in steps and "verify" not in steps
    assert compare_missions(before, held(mock), flavour) == []


def test_twenty_percent_packet_loss_still_verifies(capsys, city, mock_factory, tmp_path):
    mock = mock_factory("ardupilot", home=home_at(city, *HOME_M), faults=Faults(loss=0.2))
    code, summary, err = upload(capsys, city, mock, "--goal", GOAL, "--timeout", "10",
                                "--out", str(tmp_path))
    assert code == 0, err
    assert summary["verified"]
    assert compare_missions(read_plan(summary["plan_file"]).items, held(mock),
                                 "ardupilot") == []
    assert mock.stats.dropped_in > 0 and mock.stats.dropped_out > 0


# -- flying it -------------------------------------------------------------------


def test_start_mission_flies_every_item_for_the_planned_energy(
        capsys, city, mock_factory, tmp_path):
    # The ArduPilot flavour: the mock follows ArduCopter SITL's timing within 10 %
    # (tests/sitl), while its PX4 flavour takes off and brakes faster than PX4 does.
    mock = mock_factory("ardupilot", home=home_at(city, *HOME_M), speedup=40.0)
    code, summary, err = upload(capsys, city, mock, "--goal", GOAL, "--start-mission",
                                "--profile", "arducopter-sitl", "--out", str(tmp_path))
    assert code == 0, err
    items = len(mock.mission_items())  # item 0 is ArduPilot's home slot, never flown
    assert summary["flight"]["items_reached"] == list(range(1, items))
    assert sorted(set(mock.reached) - {0}) == list(range(1, items))
    used_j = mock.snapshot().energy_used_j
    # The mock's power model (sitl_mock.power) is its own, matched to SITL's battery within
    # 13 %; the fitted profile is within 4 % of SITL itself (docs/results/sitl_flights.md),
    # so two independent models of one quad agree to about a quarter, not better.
    assert abs(used_j - summary["energy_j"]) <= 0.25 * summary["energy_j"]
    assert abs(summary["flight"]["energy_j"] - used_j) <= 0.05 * used_j


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_a_mission_read_back_altered_exits_6_keeps_the_files_and_puts_the_previous_one_back(
        capsys, city, mock_factory, tmp_path, flavour):
    mock = mock_factory(flavour, home=home_at(city, *HOME_M))
    before = previous_mission(flavour)
    hold(mock, before)
    mock.set_faults(alter_upload_z_m=1.5)  # the vehicle stores every z of the next upload 1.5 m up
    code, summary, err = upload(capsys, city, mock, "--goal", GOAL,
                                "--out", str(tmp_path / "v.plan"))
    assert code == 6 and summary is None
    errors = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in err and errors[0].endswith(".")
    message = errors[0]
    assert message.startswith(f"error: the mission read back from {url(mock)} differs from the "
                              "one sent (item ")
    altered = re.findall(r"item \d+ z: ([-\d.]+) != ([-\d.]+)", message)
    assert altered and all(float(b) - float(a) == pytest.approx(1.5) for a, b in altered)
    # The docstring's promise: the backup is put back, and the message says so and names files.
    assert "the previous mission was put back and verified" in message
    assert str(tmp_path / "v.plan") in message and str(tmp_path / "v.backup.plan") in message
    sent = read_plan(tmp_path / "v.plan").items
    assert len(sent) > 3 and (tmp_path / "v.waypoints").exists()
    assert compare_missions(before, read_plan(tmp_path / "v.backup.plan").items, flavour) == []
    assert compare_missions(before, held(mock), flavour) == []
    assert mock.faults.alter_upload_z_m is None  # one upload only: the restore was stored as sent


# -- clearance and margin (issue 15) ----------------------------------------------


@pytest.mark.parametrize("options, words", [
    (("--margin", "60"), "--margin takes metres from 0 to 40, got 60."),
    (("--margin", "nan"), "--margin takes metres from 0 to 40, got nan."),
    (("--clearance", "60"), "--clearance takes metres from 0 to below 60, got 60."),
    (("--clearance", "-1"), "--clearance takes metres from 0 to below 60, got -1."),
])
def test_a_bad_clearance_or_margin_exits_2_before_connecting(capsys, city, px4_mock, options,
                                                              words):
    code, summary, err = upload(capsys, city, px4_mock, "--goal", GOAL, *options)
    assert code == 2 and summary is None and err.strip() == f"error: {words}"
    assert px4_mock.stats.received == 0


def test_clearance_and_margin_reach_the_plan_and_the_start_over_home(
        capsys, city, mock_factory, tmp_path):
    from test_clearance import columns, worst_gap

    mock = mock_factory("px4", home=home_at(city, *HOME_M))
    code, wide, err = upload(capsys, city, mock, "--goal", GOAL, "--dry-run",
                             "--out", str(tmp_path / "wide.plan"), "--clearance", "5",
                             "--margin", "4")
    assert code == 0, err
    assert (wide["clearance_m"], wide["margin_m"]) == (5.0, 4.0)
    # The start over home is the lowest layer 5 m over the ground allows (2 m's is 3 m).
    assert wide["start_m"][2] == 5.0
    plan_file = read_plan(tmp_path / "wide.plan")
    city_map = maps.load(city)
    points = [maps.geodetic_to_enu(city_map, i.x / 1e7, i.y / 1e7, ORIGIN[2] + i.z)
              for i in plan_file.items if i.command == 16]
    buildings = columns(city_map)[city_map.heights.ravel() > city_map.ground.ravel()]
    assert worst_gap(points, buildings, 4.0, 5.0) >= 4.0 - 1e-6


def test_a_plan_with_a_corner_it_cannot_cut_clear_exits_3_and_is_not_uploaded(
        capsys, mock_factory, tmp_path):
    """Two 3 m streets meeting at a right angle between blocks as high as the ceiling: the
    autopilot's 2 m corner cut cannot keep 1 m from the walls, and no way over exists."""
    heights = np.full((60, 60), 45.0, np.float32)
    heights[10:13, 5:30] = 0.0
    heights[10:50, 27:30] = 0.0
    path = tmp_path / "streets.npz"
    maps.save(maps.ObstacleMap(heights, 1.0, ceiling_agl=45.0, origin=ORIGIN), path)
    mock = mock_factory("px4", home=home_at(path, 6.5, 11.5))
    before = previous_mission("px4")
    hold(mock, before)
    code, summary, err = upload(capsys, path, mock, "--goal", "28.5,48.5,2.5",
                                "--out", str(tmp_path / "out"))
    assert code == 3 and summary is None
    message = err.strip().splitlines()[-1]
    assert message.startswith("error: the least-energy path has 1 corner(s) whose cut"), message
    assert "could not be kept 1 m beside and 2 m over the buildings" in message
    assert compare_missions(before, held(mock), "px4") == []  # nothing was sent
