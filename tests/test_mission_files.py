""".plan and .waypoints files (ecoflight_companion.vehicle.mission_files), read back by the real readers."""

import dataclasses
import datetime
import json
import math
import time

import pytest
from mavsdk.component_type import ComponentType
from mavsdk.mavsdk import Configuration, Mavsdk
from mavsdk.plugins.mission_raw import MissionRaw
from pymavlink import mavwp
from pymavlink.dialects.v20 import common as mavlink2
from test_mission import SPEED_MPS, WAYPOINTS, city, home  # noqa: F401, F811 (a fixture)

from ecoflight_companion.errors import MissionError
from ecoflight_companion.vehicle.mission import build_mission, home_item
from ecoflight_companion.vehicle.mission_files import (
    parse_plan,
    parse_waypoints,
    plan_text,
    read_mission_file,
    read_plan,
    read_waypoints,
    waypoints_text,
    write_mission_file,
    write_plan,
    write_waypoints,
)
from ecoflight_companion.vehicle.mission_item import MISSION_ITEM_FIELDS, MissionItem
from ecoflight_companion.vehicle.mission_paths import (
    default_mission_path,
    goal_text,
    mission_file_names,
    reserve_mission_path,
)

mav = mavlink2
CASES = [(flavour, end) for flavour in ("px4", "ardupilot") for end in ("land", "loiter", "rtl")]


@pytest.fixture(scope="module")
def the_map():
    return city()


@pytest.fixture(scope="module")
def missions(the_map, home):  # noqa: F811 (the imported fixture)
    return {
        (flavour, end): build_mission(WAYPOINTS, the_map, home, SPEED_MPS, flavour=flavour,
                                      end=end, energy_j=5000.0)
        for flavour, end in CASES
    }


def same_mission(a, b):
    return (a.items, a.home, a.flavour) == (b.items, b.home, b.flavour)


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("case", CASES)
def test_plan_round_trip(tmp_path, missions, case):
    mission = missions[case]
    path = tmp_path / "m.plan"
    write_plan(mission, path)
    back = read_plan(path)
    assert same_mission(back, mission)
    assert back.summary.cruise_speed_mps == SPEED_MPS
    assert back.summary.distance_m == pytest.approx(mission.summary.distance_m, abs=0.01)
    assert back.summary.energy_j is None    # files do not carry the planner's figures


@pytest.mark.parametrize("case", CASES)
def test_waypoints_round_trip(tmp_path, missions, case):
    mission = missions[case]
    path = tmp_path / "m.waypoints"
    write_waypoints(mission, path)
    assert same_mission(read_waypoints(path, flavour=mission.flavour), mission)


def test_plan_is_what_qgroundcontrol_writes(missions, home):  # noqa: F811
    for flavour, firmware in (("px4", 12), ("ardupilot", 3)):
        mission = missions[(flavour, "land")]
        plan = json.loads(plan_text(mission))
        assert plan["fileType"] == "Plan" and plan["version"] == 1
        assert plan["groundStation"] == "EcoFlight Companion"
        assert plan["geoFence"] == {"circles": [], "polygons": [], "version": 2}
        assert plan["rallyPoints"] == {"points": [], "version": 2}
        body = plan["mission"]
        assert (body["version"], body["firmwareType"], body["vehicleType"]) == (2, firmware, 2)
        assert body["cruiseSpeed"] == body["hoverSpeed"] == SPEED_MPS
        assert body["plannedHomePosition"] == pytest.approx(list(home), abs=1e-4)
        # Home is never an item in a .plan, for either autopilot.
        items = body["items"]
        assert [i["command"] for i in items] == [22, 178, 16, 16, 16, 21]
        assert [i["doJumpId"] for i in items] == [1, 2, 3, 4, 5, 6]
        take_off, speed = items[0], items[1]
        assert set(take_off) == {"AMSLAltAboveTerrain", "Altitude", "AltitudeMode",
                                 "autoContinue", "command", "doJumpId", "frame", "params", "type"}
        assert take_off["type"] == "SimpleItem" and take_off["autoContinue"] is True
        assert take_off["params"][3] is None                  # NaN yaw -> null
        assert (take_off["AltitudeMode"], take_off["AMSLAltAboveTerrain"]) == (1, None)
        assert take_off["Altitude"] == take_off["params"][6] == 7.0
        assert set(speed) == {"autoContinue", "command", "doJumpId", "frame", "params", "type"}
        assert speed["params"] == [1.0, SPEED_MPS, -1.0, 0.0, 0, 0, 0.0]


def test_waypoints_line_0_is_home_for_both_flavours(missions):
    for flavour in ("px4", "ardupilot"):
        mission = missions[(flavour, "rtl")]
        lines = waypoints_text(mission).splitlines()
        assert lines[0] == "QGC WPL 110"
        rows = [line.split("\t") for line in lines[1:]]
        assert all(len(row) == 12 for row in rows)
        assert [int(row[0]) for row in rows] == list(range(len(rows)))
        assert rows[0][:4] == ["0", "1", "0", "16"]           # home, current, frame GLOBAL
        assert float(rows[0][10]) == pytest.approx(mission.home[2])
        assert len(rows) == len(mission.items) + (1 if flavour == "px4" else 0)


# --------------------------------------------------------------------------- real readers


def mavsdk_importer(autopilot: int):
    """MAVSDK's mission_raw on a System made from one heartbeat, no vehicle, no socket."""
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection("raw://")
    encoder = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    heartbeat = encoder.heartbeat_encode(
        mav.MAV_TYPE_QUADROTOR, autopilot, 0, 0, mav.MAV_STATE_STANDBY
    ).pack(encoder)
    deadline = time.monotonic() + 10.0
    while sdk.system_count() == 0:
        assert time.monotonic() < deadline, "MAVSDK made no System from a heartbeat"
        sdk.pass_received_raw_bytes(heartbeat)
        time.sleep(0.02)
    return sdk, MissionRaw(sdk.get_systems()[0])


@pytest.fixture(scope="module")
def importers():
    made = {flavour: mavsdk_importer(autopilot) for flavour, autopilot in
            (("px4", mav.MAV_AUTOPILOT_PX4), ("ardupilot", mav.MAV_AUTOPILOT_ARDUPILOTMEGA))}
    yield {flavour: plugin for flavour, (_, plugin) in made.items()}
    for sdk, plugin in made.values():
        plugin.destroy()
        sdk.destroy()


def ours(mavsdk_items):
    return [MissionItem(**{name: getattr(i, name) for name in MISSION_ITEM_FIELDS})
            for i in mavsdk_items]


def without(item, *names):
    """The item with the fields `names` zeroed (MissionItem equality: NaN == NaN)."""
    return dataclasses.replace(item, **{name: 0 for name in names})


@pytest.mark.parametrize("case", CASES)
def test_mavsdk_imports_our_plan(tmp_path, missions, importers, case):
    mission = missions[case]
    path = tmp_path / "m.plan"
    write_plan(mission, path)
    plugin = importers[mission.flavour]
    imported = ours(plugin.import_qgroundcontrol_mission(str(path)).mission_items)
    if mission.flavour == "px4":
        # Exactly our items: commands, frames, params, degE7 x/y, float32 z, seq, current.
        assert imported == list(mission.items)
    else:
        # MAVSDK adds home from plannedHomePosition itself, in MAV_FRAME_GLOBAL_INT (the INT
        # twin of our MAV_FRAME_GLOBAL), and marks the take-off current rather than home.
        assert len(imported) == len(mission.items)
        assert imported[0].frame == mav.MAV_FRAME_GLOBAL_INT
        assert without(imported[0], "frame", "current") == without(
            mission.items[0], "frame", "current")
        assert [without(i, "current") for i in imported[1:]] == [
            without(i, "current") for i in mission.items[1:]]


@pytest.mark.parametrize("case", CASES)
def test_mavsdk_imports_our_waypoints(tmp_path, missions, importers, case):
    mission = missions[case]
    path = tmp_path / "m.waypoints"
    write_waypoints(mission, path)
    # With a PX4 system MAVSDK takes every line as an item, home line included.
    imported = ours(importers["px4"].import_mission_planner_mission(str(path)).mission_items)
    if mission.flavour == "ardupilot":
        assert imported == list(mission.items)
    else:
        assert [without(i, "seq", "current") for i in imported] == [
            without(i, "seq", "current") for i in (home_item(mission.home),) + mission.items]
    # With an ArduPilot system it puts one more home (a copy of line 0) in front.
    if mission.flavour == "ardupilot":
        twice = ours(importers["ardupilot"].import_mission_planner_mission(str(path)).mission_items)
        assert [without(i, "seq", "current") for i in twice[1:]] == [
            without(i, "seq", "current") for i in mission.items]
        assert (twice[0].command, twice[0].x, twice[0].z) == (16, mission.items[0].x,
                                                             mission.items[0].z)


@pytest.mark.parametrize("case", CASES)
def test_mavwp_reads_our_waypoints(tmp_path, missions, case):
    mission = missions[case]
    path = tmp_path / "m.waypoints"
    write_waypoints(mission, path)
    loader = mavwp.MAVWPLoader()
    rows = (home_item(mission.home),) + mission.items if mission.flavour == "px4" else mission.items
    assert loader.load(str(path)) == len(rows)
    for index, item in enumerate(rows):
        w = loader.wp(index)
        assert (w.seq, w.command, w.frame, w.autocontinue) == (
            index, item.command, item.frame, item.autocontinue)
        if item.frame == mav.MAV_FRAME_MISSION:
            assert (w.x, w.y) == (0, 0)
        else:
            assert abs(w.x - item.x / 1e7) <= 1e-7 and abs(w.y - item.y / 1e7) <= 1e-7
        assert abs(w.z - item.z) <= 0.01
        got_params = (w.param1, w.param2, w.param3, w.param4)
        for got, sent in zip(got_params, item.params, strict=True):
            assert (math.isnan(got) and math.isnan(sent)) or got == sent


# --------------------------------------------------------------------------- malformed files


def plan_refused(tmp_path, text, match):
    path = tmp_path / "bad.plan"
    path.write_text(text)
    with pytest.raises(MissionError, match=match):
        read_plan(path)


def edited_plan(mission, edit):
    plan = json.loads(plan_text(mission))
    edit(plan)
    return json.dumps(plan)


def test_refuses_plan_that_is_not_json(tmp_path):
    plan_refused(tmp_path, '{\n  "fileType": "Plan",\n  oops\n}',
                 r"bad\.plan is not JSON: Expecting property name enclosed in double quotes "
                 r"at line 3, column 3\.")


@pytest.mark.parametrize("edit, match", [
    (lambda p: p.update(fileType="Mission"),
     r"JSON key 'fileType' is \"Mission\"; expected \"Plan\"\."),
    (lambda p: p.update(version=2), r"JSON key 'version' is 2; expected 1\."),
    (lambda p: p.pop("mission"), r"JSON key 'mission' is missing; expected an object\."),
    (lambda p: p["mission"].update(version=1), r"JSON key 'mission\.version' is 1; expected 2\."),
    (lambda p: p["mission"].update(firmwareType=0),
     r"JSON key 'mission\.firmwareType' is 0; expected 12 \(PX4\) or 3 \(ArduPilot\)\."),
    (lambda p: p["mission"].update(plannedHomePosition=[47.0, 8.0]),
     r"JSON key 'mission\.plannedHomePosition' is \[47\.0, 8\.0\]; expected \[lat_deg, lon_deg"),
    (lambda p: p["mission"].update(items=[]),
     r"JSON key 'mission\.items' is \[\]; expected a non-empty list\."),
    (lambda p: p["mission"]["items"][2].update(type="ComplexItem"),
     r"JSON key 'mission\.items\[2\]\.type' is \"ComplexItem\"; expected \"SimpleItem\" \(survey"),
    (lambda p: p["mission"]["items"][1].pop("command"),
     r"JSON key 'mission\.items\[1\]\.command' is missing; expected an integer \(MAV_CMD\)\."),
    (lambda p: p["mission"]["items"][3].update(frame="relative"),
     r"JSON key 'mission\.items\[3\]\.frame' is \"relative\"; expected an integer \(MAV_FRAME\)"),
    (lambda p: p["mission"]["items"][3].update(autoContinue=1),
     r"JSON key 'mission\.items\[3\]\.autoContinue' is 1; expected true or false\."),
    (lambda p: p["mission"]["items"][2]["params"].pop(),
     r"JSON key 'mission\.items\[2\]\.params' is \[.*\]; expected a list of 7 numbers or nulls\."),
    (lambda p: p["mission"]["items"][2]["params"].__setitem__(4, None),
     r"JSON key 'mission\.items\[2\]\.params' is .*; expected a latitude and longitude"),
    (lambda p: p["mission"]["items"][4].update(Altitude=99.0),
     r"JSON key 'mission\.items\[4\]\.Altitude' is 99\.0; expected the altitude in params\[6\] "
     r"\(42\.5\)\."),
])
def test_refuses_malformed_plan_naming_the_key(tmp_path, missions, edit, match):
    plan_refused(tmp_path, edited_plan(missions[("px4", "land")], edit), r"bad\.plan: " + match)


def waypoints_refused(text, match, flavour="ardupilot"):
    with pytest.raises(MissionError, match=match):
        parse_waypoints(text, "bad.waypoints", flavour=flavour)


def test_refuses_malformed_waypoints_naming_the_line(missions):
    good = waypoints_text(missions[("ardupilot", "land")]).splitlines()

    def text(*lines):
        return "\n".join(lines) + "\n"

    waypoints_refused(text("QGC WPL 100", *good[1:]),
                      r"bad\.waypoints line 1: 'QGC WPL 100'; expected 'QGC WPL 110'\.")
    waypoints_refused("", r"bad\.waypoints line 1: ''; expected 'QGC WPL 110'\.")
    waypoints_refused(text(*good[:2], "1\t0\t6\t22\t0", *good[3:]),
                      r"bad\.waypoints line 3: 5 fields; expected 12 \(index current frame")
    broken = good[3].split("\t")
    broken[5] = "fast"
    waypoints_refused(text(*good[:3], "\t".join(broken), *good[4:]),
                      r"bad\.waypoints line 4: param2 is 'fast'; expected a number\.")
    waypoints_refused(text(*good[:3], *good[4:]),
                      r"bad\.waypoints line 4: index 3; expected 2 \(items are numbered from 0")
    waypoints_refused(text(good[0], *good[2:]).replace("\n1\t", "\n0\t", 1),
                      r"bad\.waypoints line 2: command 22 in frame 6; expected the home position "
                      r"\(command 16 in frame 0\)\.")
    waypoints_refused(text(*good[:2]),
                      r"bad\.waypoints holds no mission item after the home line\.", flavour="px4")
    waypoints_refused(text(*good), r"flavour 'apm' is not one of px4, ardupilot\.", flavour="apm")


def test_reads_waypoints_with_comments_blank_lines_and_crlf(missions):
    mission = missions[("ardupilot", "loiter")]
    lines = waypoints_text(mission).splitlines()
    text = "\r\n".join([lines[0], "# written by hand", "", *lines[1:]]) + "\r\n"
    assert same_mission(parse_waypoints(text, flavour="ardupilot"), mission)


def test_refuses_missing_files_and_other_extensions(tmp_path, missions):
    with pytest.raises(MissionError, match=r"mission file .*nowhere\.plan does not exist\."):
        read_plan(tmp_path / "nowhere.plan")
    with pytest.raises(MissionError, match=r"mission file .*m\.txt must end in \.plan or "
                                           r"\.waypoints, not '\.txt'\."):
        write_mission_file(missions[("px4", "land")], tmp_path / "m.txt")
    (tmp_path / "binary.waypoints").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(MissionError, match=r"binary\.waypoints is not UTF-8 text\."):
        read_waypoints(tmp_path / "binary.waypoints")


# --------------------------------------------------------------------------- names, by extension


NOW = datetime.datetime(2026, 12, 13, 4, 45, 0)


def test_default_names_come_from_map_goal_and_time_and_never_overwrite(tmp_path, missions):
    mission = missions[("px4", "land")]
    first = default_mission_path(tmp_path / "missions", "maps/city.npz", (120.0, 80.25, 30), NOW)
    assert first == tmp_path / "missions" / "city_goal_120_80.25_30_20261213T044500.plan"
    assert write_mission_file(mission, first) == first
    second = default_mission_path(tmp_path / "missions", "maps/city.npz", (120.0, 80.25, 30), NOW)
    assert second.name == "city_goal_120_80.25_30_20261213T044500-2.plan"
    write_mission_file(mission, second)
    third = default_mission_path(tmp_path / "missions", "city.npz", (120, 80.25, 30), NOW,
                                 extension=".waypoints")
    assert third.name == "city_goal_120_80.25_30_20261213T044500.waypoints"
    fourth = default_mission_path(tmp_path / "missions", "city.npz", (120, 80.25, 30), NOW)
    assert fourth.name.endswith("-3.plan")
    with pytest.raises(MissionError, match=r"must end in \.plan or \.waypoints, not '\.kml'"):
        default_mission_path(tmp_path, "city.npz", (1, 2, 3), NOW, extension=".kml")


def test_write_mission_file_goes_by_extension_and_keeps_existing_files(tmp_path, missions):
    mission = missions[("ardupilot", "rtl")]
    plan = write_mission_file(mission, tmp_path / "new" / "dir" / "m.plan")
    wpl = write_mission_file(mission, tmp_path / "m.waypoints")
    assert json.loads(plan.read_text())["fileType"] == "Plan"
    assert wpl.read_text().startswith("QGC WPL 110\n")
    assert same_mission(read_mission_file(plan), mission)
    assert same_mission(read_mission_file(wpl, flavour="ardupilot"), mission)
    before = plan.read_text()
    other = missions[("px4", "land")]
    with pytest.raises(MissionError, match=r"m\.plan exists already and was not overwritten\."):
        write_mission_file(other, plan)
    assert plan.read_text() == before
    write_mission_file(other, plan, overwrite=True)
    assert same_mission(read_plan(plan), other)


def test_parse_plan_accepts_what_plan_text_writes(missions):
    mission = missions[("px4", "loiter")]
    assert same_mission(parse_plan(plan_text(mission)), mission)


# --------------------------------------------------------------------------- names keep every digit


@pytest.mark.parametrize("goal, text", [
    ((574.5, 574.5, 30), "574.5_574.5_30"),
    ((574.5, 574.7, 40), "574.5_574.7_40"),
    ((574.55, 0.125, 30.0), "574.55_0.125_30"),
    ((-4, 1e-3, 12.345678901), "-4_0.001_12.345678901"),
])
def test_goal_text_keeps_every_digit(goal, text):
    assert goal_text(goal) == text


def test_two_goals_a_tenth_apart_get_two_files(tmp_path, missions):
    """The issue's case: 574.5,574.5,30 then 574.5,574.7,40 in the same second."""
    mission = missions[("px4", "land")]
    a = default_mission_path(tmp_path, "city.npz", (574.5, 574.5, 30), NOW)
    write_mission_file(mission, a)
    b = default_mission_path(tmp_path, "city.npz", (574.5, 574.7, 40), NOW)
    assert a.name == "city_goal_574.5_574.5_30_20261213T044500.plan"
    assert b.name == "city_goal_574.5_574.7_40_20261213T044500.plan" and not b.exists()


def test_mission_file_names_keep_every_dot():
    assert [p.name for p in mission_file_names("out/route_v1.2.plan")] == [
        "route_v1.2.plan", "route_v1.2.waypoints", "route_v1.2.backup.plan"]
    assert [p.name for p in mission_file_names("city_goal_574.5_574.5_30_T.waypoints")] == [
        "city_goal_574.5_574.5_30_T.plan", "city_goal_574.5_574.5_30_T.waypoints",
        "city_goal_574.5_574.5_30_T.backup.plan"]


def test_a_name_is_fresh_only_if_its_companions_are_free_too(tmp_path):
    (tmp_path / "city_goal_1_2_3_20261213T044500.backup.plan").write_text("kept")
    path = default_mission_path(tmp_path, "city.npz", (1, 2, 3), NOW,
                                companions=(".waypoints", ".backup.plan"))
    assert path.name == "city_goal_1_2_3_20261213T044500-2.plan"


def test_reserve_creates_the_file_so_two_runs_never_share_a_name(tmp_path, missions):
    names = {reserve_mission_path(tmp_path / "new", "city.npz", (1, 2, 3), NOW,
                                  companions=(".waypoints", ".backup.plan"))
             for _ in range(5)}
    assert len(names) == 5 and all(p.exists() and p.read_text() == "" for p in names)
    assert sorted(p.name for p in names)[0] == "city_goal_1_2_3_20261213T044500-2.plan"
    blocked = tmp_path / "file"
    blocked.write_text("")
    with pytest.raises(MissionError, match=r"cannot create a mission file in .*file/sub"):
        reserve_mission_path(blocked / "sub", "city.npz", (1, 2, 3), NOW)


def test_output_paths_keep_the_dots_of_out_and_of_the_goal(tmp_path):
    from ecoflight_companion.service.upload_request import UploadRequest, output_paths

    named = output_paths(UploadRequest("maps/city.npz", (574.5, 574.5, 30),
                                       out=tmp_path / "route_v1.2.plan"))
    assert [p.name for p in named] == [
        "route_v1.2.plan", "route_v1.2.waypoints", "route_v1.2.backup.plan"]
    first = output_paths(UploadRequest("maps/city.npz", (574.5, 574.5, 30), out=tmp_path))
    second = output_paths(UploadRequest("maps/city.npz", (574.5, 574.5, 30), out=tmp_path))
    assert first[0].name.startswith("city_goal_574.5_574.5_30_")
    assert first[0].name.endswith(".plan") and first[1].name.endswith(".waypoints")
    assert first[2].name == first[0].name.removesuffix(".plan") + ".backup.plan"
    assert first[0].exists() and second[0] != first[0]  # reserved: the next run gets -2
