"""ecoflight-daemon: the real program over real HTTP (aiohttp client) and real UDP (sitl_mock).

The daemon runs as a subprocess (so it can be killed and restarted); the mock
autopilot runs in this process, at 20x simulated time unless a test needs a
flight long enough to interrupt.
"""

import asyncio
import contextlib
import dataclasses
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import aiohttp
import numpy as np
import pymap3d
import pytest

from ecoflight_companion import maps, planning

from ecoflight_companion.cli import daemon

from ecoflight_companion.vehicle import link
from ecoflight_companion.vehicle.mission_transfer import compare_missions

from ecoflight_companion.service import prepare, upload_request
from ecoflight_companion.service.context import DEFAULT_KEEP_SEARCHES_MB
from ecoflight_companion.service.api import GOAL_BODY, OPENAPI, BadRequest, make_app, parse_goal
from ecoflight_companion.atomic_file import write_json_atomic
from ecoflight_companion.service.state import StateDir
from ecoflight_companion.energy import default_profile, shipped_profile_path
from ecoflight_companion.errors import InputError
from ecoflight_companion.vehicle.mission_item import MissionItem, items_to_json, mav, mission_item
from ecoflight_companion.vehicle.mission_files import parse_plan
from ecoflight_companion.energy.vehicle_limits import PX4_PARAMS
from sitl_mock import DEFAULT_HOME, MockAutopilot, free_udp_port

HOME_LOCAL_M = (20.0, 20.0)  # where the mock's home lies in the test map
GOAL_M = [100.0, 60.0, 11.0]
WIND_MPS = (3.0, -1.0)  # the flight fixture's daemon plans in this wind
IN_BUILDING_M = [60.0, 60.0, 11.0]
OFF_MAP_M = [500.0, 60.0, 11.0]

# Every daemon here runs a planning worker: none of them, nor anything else these tests
# start, may outlive the module (a SIGKILLed daemon's worker used to, for good).
# The tests of a module fixture (`flight`, ...) are one story told in order: one xdist worker
# runs them all (with --dist loadgroup), or a worker would start a daemon half-way through it.
pytestmark = [pytest.mark.usefixtures("no_stray_processes"), pytest.mark.xdist_group("daemon")]


def _free_tcp_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _city(path: Path, nx: int = 60, origin_alt_m: float | None = None) -> Path:
    """120 x 120 m, 2 m cells; a 30 m wall between home and goal, with gaps to the south
    and north. The origin's altitude is the mock's home's unless `origin_alt_m` says
    otherwise (an OSM import's is 0 m: missions never use it)."""
    heights = np.zeros((60, nx), np.float32)
    heights[5:50, 25:35] = 30.0
    lat, lon, alt = pymap3d.enu2geodetic(-HOME_LOCAL_M[0], -HOME_LOCAL_M[1], 0.0, *DEFAULT_HOME)
    city = maps.ObstacleMap(heights=heights, resolution=2.0, ground=None,
                            vertical_resolution=2.0, ceiling_agl=40.0,
                            origin=(float(lat), float(lon),
                                    float(alt if origin_alt_m is None else origin_alt_m)))
    maps.save(city, path)
    return path


def _request(method: str, url: str, **kwargs) -> tuple[int, dict]:
    async def go():
        async with aiohttp.ClientSession(timeout=aiohttp.ClientTimeout(total=60)) as session:
            async with session.request(method, url, **kwargs) as response:
                return response.status, await response.json(content_type=None)
    return asyncio.run(go())


class Daemon:
    """The real ecoflight-daemon program on a free port."""

    def __init__(self, tmp: Path, url: str, *extra: str, state_dir: Path | None = None):
        self.port = _free_tcp_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.state_dir = state_dir or tmp / "state"
        self.map_path = tmp / "city.npz"
        self.args = [sys.executable, "-m", "ecoflight_companion.cli.daemon", "--connect", url,
                     "--map", str(self.map_path), "--listen", f"127.0.0.1:{self.port}",
                     "--state-dir", str(self.state_dir), "--timeout", "5", *extra]
        self.log = open(tmp / f"daemon-{self.port}.log", "w")
        self.proc = subprocess.Popen(self.args, stdout=self.log, stderr=subprocess.STDOUT)

    def get(self, path: str, **kwargs) -> tuple[int, dict]:
        return _request("GET", self.base + path, **kwargs)

    def post(self, path: str, **kwargs) -> tuple[int, dict]:
        return _request("POST", self.base + path, **kwargs)

    def wait_for(self, predicate, what: str, timeout_s: float = 30.0, **kwargs) -> dict:
        deadline = time.monotonic() + timeout_s
        status = None
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"the daemon exited: {Path(self.log.name).read_text()}"
            try:
                code, status = self.get("/v1/status", **kwargs)
                if code == 200 and predicate(status):
                    return status
            except aiohttp.ClientConnectionError:
                pass
            time.sleep(0.2)
        pytest.fail(f"timed out waiting for {what}; last status {status}")

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


def _link_up(status: dict) -> bool:
    return status["link"]["up"] and status["vehicle"]["position"] is not None


def _alt_rel_m(status: dict) -> float:
    position = status["vehicle"]["position"]
    return -1.0 if position is None else position["alt_rel"]


def _loitering_at_the_end_of(mission_id: str):
    """A status predicate: the vehicle holds on the last item of `mission_id` (an
    unlimited loiter at its goal), above 5 m, and stays there until told otherwise."""
    def predicate(status: dict) -> bool:
        mission = status["mission"] or {}
        progress = mission.get("progress")
        return (mission.get("id") == mission_id and progress is not None
                and progress["total"] > 0 and progress["current"] == progress["total"] - 1
                and _alt_rel_m(status) > 5.0)
    return predicate


# ---------------------------------------------------------------- schema, OpenAPI, options


def test_goal_bodies_are_parsed_strictly():
    assert parse_goal({"goal": [1, 2, 3.5]}).goal_m == (1.0, 2.0, 3.5)
    geo = parse_goal({"goal": {"lat": 47.1, "lon": 8.5, "alt_rel": 20}, "speed": 7,
                      "end": "rtl", "start_mission": True})
    assert (geo.goal_geodetic, geo.speed, geo.end, geo.start_mission) == (
        (47.1, 8.5, 20.0), 7.0, "rtl", True)
    assert (geo.clearance_m, geo.margin_m) == (None, None)  # the daemon's --clearance, --margin
    keep = parse_goal({"goal": [1, 2, 3], "clearance": 3, "margin": 0.5})
    assert (keep.clearance_m, keep.margin_m) == (3.0, 0.5)
    bad = {
        "unknown key 'path'": {"goal": [1, 2, 3], "path": "/etc/passwd"},
        "'goal' is missing": {"speed": 5},
        "three finite numbers": {"goal": [1, 2]},
        "must be {": {"goal": {"lat": 1, "lon": 2}},
        "goal lat 91 must be a number of degrees from -90 to 90.":
            {"goal": {"lat": 91, "lon": 2, "alt_rel": 3}},
        "speed 0": {"goal": [1, 2, 3], "speed": 0},
        "end 'hover'": {"goal": [1, 2, 3], "end": "hover"},
        "start_mission 1": {"goal": [1, 2, 3], "start_mission": 1},
        "margin -1 must be a number of metres from 0 to 50": {"goal": [1, 2, 3], "margin": -1},
        "clearance 'x' must be": {"goal": [1, 2, 3], "clearance": "x"},
        "clearance 100000.0 must be": {"goal": [1, 2, 3], "clearance": 1e5},
        "JSON object": [1, 2, 3],
    }
    for fragment, body in bad.items():
        with pytest.raises(BadRequest, match=fragment.replace("{", r"\{")):
            parse_goal(body)
    with pytest.raises(BadRequest, match="three finite numbers"):
        parse_goal({"goal": [1, True, 3]})  # a bool is not a number here


def test_openapi_describes_every_route_and_nothing_else():
    app = make_app(service=None)
    routed = {(r.method.lower(), r.resource.canonical) for r in app.router.routes()}
    described = {(method, path) for path, ops in OPENAPI["paths"].items() for method in ops}
    assert routed == described
    assert OPENAPI["openapi"].startswith("3.")
    # The body parse_goal validates with is the body described: one table.
    assert OPENAPI["components"]["schemas"]["Goal"] == GOAL_BODY.openapi()
    for path, ops in OPENAPI["paths"].items():
        for op in ops.values():
            assert "200" in op["responses"] and "401" in op["responses"], path
            refs = json.dumps(op).count("#/components/schemas/")
            assert refs == 0 or all(name in OPENAPI["components"]["schemas"] for name in
                                    ("Error", "Goal", "Status"))


def test_a_non_loopback_bind_without_a_token_refuses_to_start(tmp_path, capsys):
    _city(tmp_path / "city.npz")
    code = daemon.main(["--map", str(tmp_path / "city.npz"), "--listen", "0.0.0.0:8750",
                        "--state-dir", str(tmp_path / "state")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "not loopback" in err and "--token-file" in err
    assert not (tmp_path / "state").exists()  # refused before touching anything


def test_bad_options_are_one_sentence_and_exit_2(tmp_path, capsys):
    _city(tmp_path / "city.npz")
    short = tmp_path / "token"
    short.write_text("abc\n")
    (tmp_path / "notamap.npz").write_text("hello")
    cases = [
        (["--map", str(tmp_path / "city.npz"), "--listen", "nowhere"], "--listen takes HOST:PORT"),
        (["--map", str(tmp_path / "city.npz"), "--token-file", str(short)], "at least 16"),
        (["--map", str(tmp_path / "city.npz"), "--token-file", str(tmp_path / "missing")],
         "cannot be read"),
        (["--map", str(tmp_path / "notamap.npz"), "--state-dir", str(tmp_path / "s")],
         "notamap.npz"),
        (["--map", str(tmp_path / "city.npz"), "--state-dir", str(tmp_path / "s"),
          "--margin", "70"], "--margin takes metres from 0 to 50, got 70."),
        (["--map", str(tmp_path / "city.npz"), "--state-dir", str(tmp_path / "s"),
          "--clearance", "40"], "--clearance takes metres from 0 to below 40, got 40."),
        (["--map", str(tmp_path / "city.npz"), "--wind", "3"],
         "--wind takes 2 comma-separated numbers"),
    ]
    for argv, fragment in cases:
        assert daemon.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert fragment in err and "Traceback" not in err and err.count("\n") == 1, err


def test_state_dir_writes_atomically_reloads_and_never_reuses_ids(tmp_path):
    state = StateDir(tmp_path)
    first = state.new_goal({"goal": [1.0, 2.0, 3.0]})
    first.status = "verified"
    state.save_goal(first)
    assert not list(tmp_path.glob("goals/.*.tmp"))  # the temporary file was renamed
    again = StateDir(tmp_path)
    assert again.load_goals()[first.id].status == "verified"
    assert again.new_goal({"goal": [4.0, 5.0, 6.0]}).id == "g000002"
    write_json_atomic(tmp_path / "goals" / "g000009.json", {"not": "a goal"})
    with pytest.raises(InputError, match="g000009.json is not a GoalRecord"):
        StateDir(tmp_path).load_goals()


def test_a_stored_item_field_of_400_digits_is_unreadable_not_a_crash(tmp_path):
    state = StateDir(tmp_path)
    item = items_to_json([mission_item(mav.MAV_CMD_NAV_WAYPOINT, frame=6, x=473977420,
                                       y=85455940, z=30.0)])[0]
    item["x"] = 10**400  # a float overflows on it: it is no coordinate
    write_json_atomic(state.missions_dir / "m000001.json", {
        "id": "m000001", "goal_id": "g000001", "flavour": "px4",
        "home": list(DEFAULT_HOME), "goal_m": [1.0, 2.0, 3.0], "start_m": [20.0, 20.0, 3.0],
        "waypoints_m": [], "items": [item], "summary": {}, "plan": {},
        "status": "verified"})
    record = StateDir(tmp_path).load_missions()["m000001"]
    assert record.status == "unreadable" and record.items == []
    assert "item 0 has x 1000000000000000000000000000000000000000... (401 characters), " \
           "not a number" in record.error, record.error


# ---------------------------------------------------------------- against the mock


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A mock (20x time) and a daemon connected to it, shared by the tests below in order."""
    tmp = tmp_path_factory.mktemp("daemon")
    _city(tmp / "city.npz")
    port = free_udp_port()
    mocks = [MockAutopilot(("127.0.0.1", port), speedup=20.0).start()]
    running = Daemon(tmp, f"udpin://127.0.0.1:{port}", "--wind", ",".join(map(str, WIND_MPS)))
    try:
        running.wait_for(_link_up, "the link to come up")
        yield running, mocks, port
    finally:
        running.stop()
        for mock in mocks:
            mock.stop()


def test_bad_goals_are_4xx_sentences_and_send_nothing(flight):
    running, mocks, _ = flight
    cases = [
        (dict(data=b"{not json"), 400, "not valid JSON"),
        (dict(json={"goal": IN_BUILDING_M}), 422, None),
        (dict(json={"goal": OFF_MAP_M}), 422, None),
        (dict(json={"goal": GOAL_M, "pad": "x" * 20000}), 413, "larger than"),
        (dict(json={"goal": GOAL_M, "file": "/etc/passwd"}), 400, "unknown key 'file'"),
        (dict(json={"goal": GOAL_M, "clearance": 45}), 400,
         "clearance takes metres from 0 to below 40, got 45."),  # the map's ceiling: 40 m
    ]
    for kwargs, code, fragment in cases:
        status, body = running.post("/v1/goals", **kwargs)
        assert status == code, (kwargs.get("json"), body)
        assert set(body) == {"error"} and body["error"].endswith(".")
        if fragment:
            assert fragment in body["error"]
    assert mocks[-1].mission_items() == []
    assert running.get("/v1/missions") == (200, {"missions": []})
    status, body = running.get("/v1/nothing")
    assert status == 404 and "openapi" in body["error"]
    for method, path in (("GET", "/v1/missions/m999999"), ("POST", "/v1/missions/m999999/start")):
        status, body = _request(method, running.base + path)
        assert status == 404 and "no mission 'm999999'" in body["error"]
    status, body = _request("PUT", running.base + "/v1/goals")
    assert status == 405 and body["error"].endswith(".")


def _as_the_daemon_plans(make, *args):
    """`make(*args)` in this process keeping searches from empty, as the daemon's planning worker
    does (`service.worker`): its first plan to a goal grows the goal's tree backwards, whose
    least-cost path may be another of equal cost than a plain search's, and so fly a
    little differently."""
    planning.keep_searches(DEFAULT_KEEP_SEARCHES_MB)
    try:
        return make(*args)
    finally:
        planning.keep_searches(0)


def test_a_goal_is_uploaded_verified_shown_and_flown_to_the_end(flight):
    running, mocks, _ = flight
    status, body = running.post("/v1/goals", json={"goal": GOAL_M})
    assert status == 200, body
    mission_id = body["mission_id"]
    code, mission = running.get(f"/v1/missions/{mission_id}")
    assert code == 200 and mission["status"] == "verified"
    # The mock holds exactly the planned mission (the .plan served), item by item.
    held = [MissionItem(**dataclasses.asdict(item)) for item in mocks[-1].mission_items()]
    planned = parse_plan(json.dumps(mission["plan"]))
    assert len(held) == body["summary"]["mission_items"] > 3
    assert held == list(planned.items)
    plan_items = mission["plan"]["mission"]["items"]
    last_nav = [i for i in plan_items if i["command"] == 16][-1]["params"]
    local = maps.geodetic_to_enu(maps.load(running.map_path), last_nav[4], last_nav[5],
                                 DEFAULT_HOME[2] + last_nav[6])
    assert np.allclose(local, GOAL_M, atol=1.5)  # the last waypoint is the goal's voxel
    # Planned in the daemon's --wind: the very flow of ecoflight-upload gives the same figure.
    # ... for the vehicle as the daemon read it: its parameters limit the plan.
    params = {name: float(mocks[-1].params[name]) for name in PX4_PARAMS
              if name in mocks[-1].params}
    assert params, "the mock serves no limiting parameters"
    state = link.VehicleState(url="", flavour="px4", home=DEFAULT_HOME, position=DEFAULT_HOME,
                              relative_alt_m=0.0, battery=link.Battery(1.0, None, None),
                              landed=True, params=params)
    city = maps.load(running.map_path)
    expected = {wind: _as_the_daemon_plans(prepare.prepare, city, default_profile(), state,
                                           upload_request.UploadRequest(
                                               map_path=running.map_path, goal_m=tuple(GOAL_M),
                                               wind=wind)).energy_j
                for wind in (WIND_MPS, (0.0, 0.0))}
    assert body["summary"]["energy_j"] == pytest.approx(expected[WIND_MPS], abs=0.1)
    assert abs(expected[WIND_MPS] - expected[(0.0, 0.0)]) > 1.0
    shown = running.get("/v1/status")[1]
    assert shown["mission"]["id"] == mission_id and shown["vehicle_mission"]["matches"]

    code, started = running.post(f"/v1/missions/{mission_id}/start")
    assert code == 200 and started["status"] == "started"
    done = running.wait_for(lambda s: s["mission"]["status"] == "completed",
                            "the flight to end", timeout_s=60)
    assert done["mission"]["progress"]["finished"]
    assert mocks[-1].snapshot().landed


def test_the_link_goes_down_and_comes_back_without_a_restart(flight):
    running, mocks, port = flight
    mocks[-1].stop()
    down = running.wait_for(lambda s: not s["link"]["up"], "the link to go down", timeout_s=30)
    assert down["link"]["drops"] >= 1
    # Slower time from here on, so that the next test can redirect a flight.
    mocks.append(MockAutopilot(("127.0.0.1", port), speedup=4.0).start())
    # vehicle_mission is None from the reconnect until the vehicle's mission has been read
    up = running.wait_for(lambda s: _link_up(s) and (s["vehicle_mission"] or {}).get("matches")
                          is not None, "the link to come back", timeout_s=40)
    assert up["link"]["connects"] >= 2 and running.proc.poll() is None
    # The restarted mock lost its mission, and the daemon says so.
    assert up["vehicle_mission"]["matches"] is False
    assert any("does not hold mission" in alert for alert in up["alerts"])


def test_a_new_goal_while_flying_replans_from_where_the_vehicle_is(flight):
    running, mocks, _ = flight
    # The way to GOAL_M cruises at 3 m (take-off overshoots to ~5 m) and climbs to 11 m
    # only on its last leg, just before landing: "above 5 m" is a moment there, not a
    # state, and a replan a poll later starts at 3 m. Ending with a loiter at the goal
    # holds the vehicle at 11 m until the new mission, at any mock speed.
    code, first = running.post("/v1/goals", json={"goal": GOAL_M, "end": "loiter",
                                                  "start_mission": True})
    assert code == 200 and first["started"], first
    running.wait_for(_loitering_at_the_end_of(first["mission_id"]), "the loiter at the goal")
    second_goal = [20.0, 100.0, 15.0]
    code, second = running.post("/v1/goals", json={"goal": second_goal, "end": "land"})
    assert code == 200 and second["started"], second  # flown at once: no separate start
    start = second["summary"]["start_m"]
    assert start[2] > 5.0  # from the air, not from home on the ground
    commands = [i["command"] for i in running.get(f"/v1/missions/{second['mission_id']}")[1]
                ["plan"]["mission"]["items"]]
    assert 22 not in commands  # no take-off in a mission that starts in flight
    done = running.wait_for(lambda s: s["mission"]["id"] == second["mission_id"]
                            and s["mission"]["status"] == "completed", "the new goal", 60)
    assert done["vehicle_mission"]["mission_id"] == second["mission_id"]
    assert running.get(f"/v1/missions/{first['mission_id']}")[1]["status"] == "superseded"
    snap = mocks[-1].snapshot()
    local = maps.geodetic_to_enu(maps.load(running.map_path), snap.lat_deg, snap.lon_deg,
                                 snap.alt_amsl_m)
    assert snap.landed and np.hypot(local[0] - 20.0, local[1] - 100.0) < 3.0

    code, cleared = _request("DELETE", running.base + "/v1/mission")
    assert code == 200 and cleared == {"cleared": True}
    assert mocks[-1].mission_items() == []
    assert running.get(f"/v1/missions/{second['mission_id']}")[1]["status"] == "cleared"


def test_killed_mid_flight_the_daemon_recovers_and_the_vehicle_mission_matches(tmp_path):
    _city(tmp_path / "city.npz")
    port = free_udp_port()
    with MockAutopilot(("127.0.0.1", port), speedup=3.0) as mock:
        first = Daemon(tmp_path, f"udpin://127.0.0.1:{port}")
        try:
            first.wait_for(_link_up, "the link to come up")
            code, body = first.post("/v1/goals", json={"goal": GOAL_M, "start_mission": True})
            assert code == 200 and body["started"], body
            first.wait_for(lambda s: _alt_rel_m(s) > 3.0, "take-off")
        finally:
            first.stop(signal.SIGKILL)
        assert mock.snapshot().armed  # still flying: the kill was mid-flight
        second = Daemon(tmp_path, f"udpin://127.0.0.1:{port}", state_dir=first.state_dir)
        try:
            status = second.wait_for(lambda s: _link_up(s) and s["vehicle_mission"] is not None,
                                     "the recovered daemon to check the vehicle")
            assert status["vehicle_mission"] == {"mission_id": body["mission_id"],
                                                 "matches": True, "differences": []}
            assert status["goals"]["last"]["mission_id"] == body["mission_id"]
            recovered = second.get("/v1/missions")[1]["missions"]
            assert [m["id"] for m in recovered] == [body["mission_id"]]
            # (the flight may have ended while the new daemon started: it sees that too)
            assert status["mission"]["status"] in ("started", "completed")
            second.wait_for(lambda s: s["mission"]["status"] == "completed",
                            "the recovered daemon to see the flight end", timeout_s=90)
        finally:
            second.stop()


def test_a_daemon_killed_with_sigkill_leaves_no_process_behind(tmp_path, descendants):
    _city(tmp_path / "city.npz")
    running = Daemon(tmp_path, f"udpin://127.0.0.1:{free_udp_port()}")
    try:
        running.wait_for(lambda s: True, "the API")  # it answers once its worker is up
        below = descendants(running.proc.pid)
        assert any("multiprocessing" in command for _, command in below.values()), below
    finally:
        running.stop(signal.SIGKILL)
    deadline = time.monotonic() + 10.0
    while True:
        now = descendants(1)  # wherever they went: init, or the subreaper above them
        alive = {key: value for key, value in now.items() if key in below and value[0] != "Z"}
        if not alive or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert not alive, f"the killed daemon's processes live on: {alive}"


TOKEN = "s3cret-token-0123456789"
GOOD = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def idle(tmp_path_factory):
    """A daemon with a token and no vehicle (nothing answers on its UDP port)."""
    tmp = tmp_path_factory.mktemp("idle")
    _city(tmp / "city.npz")
    token = tmp / "token"
    token.write_text(TOKEN + "\n")
    os.chmod(token, 0o600)
    running = Daemon(tmp, f"udpin://127.0.0.1:{free_udp_port()}", "--token-file", str(token))
    try:
        running.wait_for(lambda s: True, "the API", headers=GOOD)
        yield running
    finally:
        running.stop()


def test_with_a_token_requests_without_it_or_with_another_are_401(idle):
    for headers in ({}, {"Authorization": f"Bearer {TOKEN[:-1]}0"}, {"Authorization": TOKEN}):
        for method, path in (("GET", "/v1/status"), ("POST", "/v1/goals"),
                             ("GET", "/v1/openapi.json")):
            code, body = _request(method, idle.base + path, headers=headers,
                                  json={"goal": GOAL_M})
            assert code == 401 and "bearer token" in body["error"], (headers, path)
    code, status = idle.get("/v1/status", headers=GOOD)
    assert code == 200 and status["link"]["up"] is False  # nothing answers on that port
    code, body = idle.post("/v1/goals", headers=GOOD, json={"goal": GOAL_M})
    assert code == 503 and "link" in body["error"]  # past the token, the link is down


def test_sighup_reloads_the_map_and_refuses_a_bad_one_keeping_the_old(idle):
    before = idle.get("/v1/status", headers=GOOD)[1]["map"]
    assert before["nx"] == 60
    idle.map_path.write_bytes(b"not a map")
    idle.proc.send_signal(signal.SIGHUP)
    status = idle.wait_for(lambda s: any("map reload refused" in a for a in s["alerts"]),
                           "the refusal", headers=GOOD)
    assert status["map"] == before
    _city(idle.map_path, nx=70)
    idle.proc.send_signal(signal.SIGHUP)
    reloaded = idle.wait_for(lambda s: s["map"]["nx"] == 70, "the reload", headers=GOOD)
    assert reloaded["map"]["loaded_utc"] > before["loaded_utc"]


# ---------------------------------------------------------------- low battery, on the mock

SMALL_WH = 5.0  # the mock's battery and the daemon's profile: a flight here draws ~8 kJ
MALFORMED_ID = "m000001"


def _away_from_home(mock, metres: float):
    """A status predicate: the vehicle is in the air, `metres` or more from home."""
    def predicate(status: dict) -> bool:
        position = status["vehicle"]["position"]
        return (status["vehicle"].get("landed") is False and position is not None
                and np.hypot(*np.subtract(position["local_m"][:2], HOME_LOCAL_M)) >= metres)
    return predicate


@contextlib.contextmanager
def _battery_at(mock, charge_fraction: float):
    """Hold the mock's battery at `charge_fraction` of full (as a failing cell reads),
    not draining, while the body runs: what the daemon decides is then not a race with
    the battery it measures."""
    stop = threading.Event()

    def hold() -> None:
        while not stop.is_set():
            mock.vehicle.energy_used_j = mock.vehicle.capacity_j * (1.0 - charge_fraction)
            stop.wait(0.01)

    holder = threading.Thread(target=hold, daemon=True)
    holder.start()
    try:
        yield
    finally:
        stop.set()
        holder.join()


@pytest.fixture(scope="module")
def low_battery(tmp_path_factory):
    """A mock (3x time) with a small battery and a daemon whose profile knows it, returning
    home on low battery (the default). The map's origin altitude is 0 m, hundreds of
    metres off the mock's home (488 m AMSL), as an OSM import's is. The state dir holds
    a mission record whose items are malformed (no 'seq')."""
    tmp = tmp_path_factory.mktemp("low-battery")
    _city(tmp / "city.npz", origin_alt_m=0.0)
    profile = tmp / "small.toml"
    profile.write_text(re.sub(r"(?m)^battery_capacity_wh = .*$",
                              f"battery_capacity_wh = {SMALL_WH}",
                              shipped_profile_path("iris").read_text()))
    state = StateDir(tmp / "state")
    write_json_atomic(state.missions_dir / f"{MALFORMED_ID}.json", {
        "id": MALFORMED_ID, "goal_id": "g000001", "flavour": "px4",
        "home": list(DEFAULT_HOME), "goal_m": GOAL_M, "start_m": [20.0, 20.0, 3.0],
        "waypoints_m": [], "items": [{"frame": 6, "command": 16}], "summary": {}, "plan": {},
        "status": "verified"})
    port = free_udp_port()
    mock = MockAutopilot(("127.0.0.1", port), speedup=3.0, battery_wh=SMALL_WH).start()
    running = Daemon(tmp, f"udpin://127.0.0.1:{port}", "--profile", str(profile),
                     "--reserve", "20", state_dir=state.root)
    try:
        running.wait_for(_link_up, "the link to come up")
        yield running, mock
    finally:
        running.stop()
        mock.stop()


def test_a_stored_mission_with_malformed_items_is_unknown_not_a_reconnect_loop(low_battery):
    running, _ = low_battery
    time.sleep(2.0)  # four polls: a failing check would have reconnected by now
    status = running.get("/v1/status")[1]
    assert status["link"]["up"] and status["link"]["connects"] == 1, status["link"]
    assert status["vehicle_mission"] is None  # what the vehicle holds is unknown
    shown = running.get(f"/v1/missions/{MALFORMED_ID}")[1]
    assert shown["status"] == "unreadable" and "item 0 has no 'seq'" in shown["error"]
    log = Path(running.log.name).read_text()
    assert log.count("malformed mission items") == 1 and "Traceback" not in log, log


def test_low_battery_flies_a_planned_return_home_in_auto(low_battery):
    running, mock = low_battery
    code, body = running.post("/v1/goals", json={"goal": GOAL_M, "start_mission": True,
                                                 "margin": 1.5})
    assert code == 200 and body["started"], body
    assert body["summary"]["margin_m"] == 1.5  # the goal's, not the daemon's 1 m
    outbound = body["mission_id"]
    running.wait_for(_away_from_home(mock, 8.0), "the vehicle on its way")
    # 3.3 kJ above the 20 % reserve: the rest of the flight (~4.3 kJ as the daemon costs
    # it) no longer fits, the way home (2.0-2.6 kJ, most of it the landing) does.
    with _battery_at(mock, 0.20 + 3300.0 / (SMALL_WH * 3600.0)):
        returning = running.wait_for(
            lambda s: (s["low_battery"] or {}).get("state") in ("returning", "returned", "rtl"),
            "the planned return", timeout_s=30)
    low = returning["low_battery"]
    assert low["state"] != "rtl", (returning["alerts"], mock.texts[-8:])
    assert "no longer fits the battery" in low["reason"]
    assert 0 < low["energy_j"] < 4500.0
    back = low["mission_id"]
    assert back != outbound
    record = running.get(f"/v1/missions/{back}")[1]
    assert record["summary"]["energy_j"] == low["energy_j"]
    assert np.hypot(*np.subtract(record["start_m"][:2], HOME_LOCAL_M)) >= 10.0  # from the air
    assert record["summary"]["margin_m"] == 1.5  # kept as the flight was planned
    city = maps.load(running.map_path)
    # The vehicle holds the return: no take-off, its last item a LAND over home.
    held = mock.mission_items()
    assert 22 not in [i.command for i in held] and held[-1].command == 21
    land = maps.geodetic_to_enu(city, held[-1].x / 1e7, held[-1].y / 1e7, 0.0)
    assert np.hypot(land[0] - HOME_LOCAL_M[0], land[1] - HOME_LOCAL_M[1]) < 2.0
    modes = set()
    deadline = time.monotonic() + 60.0
    while not (mock.snapshot().landed and not mock.snapshot().armed):
        assert time.monotonic() < deadline, "the vehicle did not land"
        modes.add(mock.snapshot().mode)
        time.sleep(0.05)
    assert modes <= {"MISSION", "LAND"}, modes  # flown as our mission, never RTL
    snap = mock.snapshot()
    x, y, _ = maps.geodetic_to_enu(city, snap.lat_deg, snap.lon_deg, snap.alt_amsl_m)
    assert np.hypot(x - HOME_LOCAL_M[0], y - HOME_LOCAL_M[1]) < 3.0, (x, y)
    done = running.wait_for(lambda s: s["low_battery"]["state"] == "returned",
                            "the daemon to see the return land")
    assert done["mission"]["id"] == back and done["mission"]["status"] == "completed"
    assert running.get(f"/v1/missions/{outbound}")[1]["status"] == "superseded"


def test_low_battery_with_no_return_that_fits_commands_rtl_and_says_why(low_battery):
    running, mock = low_battery
    mock.vehicle.energy_used_j = 0.0  # a fresh battery for a new flight
    running.wait_for(lambda s: s["battery"]["remaining_pct"] == 100.0, "the fresh battery")
    code, body = running.post("/v1/goals", json={"goal": GOAL_M, "start_mission": True})
    assert code == 200 and body["started"], body
    outbound = [MissionItem(**dataclasses.asdict(i)) for i in mock.mission_items()]
    running.wait_for(_away_from_home(mock, 10.0), "the vehicle on its way")
    with _battery_at(mock, 0.21):  # 1 % above the reserve: not even the way home fits
        status = running.wait_for(lambda s: (s["low_battery"] or {}).get("state") == "rtl",
                                  "the RTL", timeout_s=30)
    reason = status["low_battery"]["reason"]
    assert reason.startswith("no planned return home: The flight needs"), reason
    assert reason.endswith("RTL commanded.") and reason in status["alerts"]
    assert mock.snapshot().mode == "RTL"
    # The return that did not fit was never uploaded: the vehicle's mission is the outbound.
    held = [MissionItem(**dataclasses.asdict(i)) for i in mock.mission_items()]
    assert compare_missions(outbound, held, "px4") == []
    assert status["goals"]["last"]["status"] == "rejected"
    assert status["goals"]["last"]["request"]["goal"] == "home"
