"""ecoflight-daemon: the real program over real HTTP (aiohttp client) and real UDP (sitl_mock).

The daemon runs as a subprocess (so it can be killed and restarted); the mock
autopilot runs in this process, at 20x simulated time unless a test needs a
flight long enough to interrupt.
"""

import asyncio
import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import aiohttp
import numpy as np
import pymap3d
import pytest

from ecoflight_companion import daemon, link, maps, pipeline
from ecoflight_companion.daemon_api import OPENAPI, BadRequest, make_app, parse_goal
from ecoflight_companion.daemon_state import StateDir, write_json_atomic
from ecoflight_companion.energy import default_profile
from ecoflight_companion.errors import InputError
from ecoflight_companion.mission import MissionItem
from ecoflight_companion.missionfiles import parse_plan
from ecoflight_companion.vehicle_limits import PX4_PARAMS
from sitl_mock import DEFAULT_HOME, MockAutopilot, free_udp_port

HOME_LOCAL_M = (20.0, 20.0)  # where the mock's home lies in the test map
GOAL_M = [100.0, 60.0, 11.0]
WIND_MPS = (3.0, -1.0)  # the flight fixture's daemon plans in this wind
IN_BUILDING_M = [60.0, 60.0, 11.0]
OFF_MAP_M = [500.0, 60.0, 11.0]

# Every daemon here runs a planning worker: none of them, nor anything else these tests
# start, may outlive the module (a SIGKILLed daemon's worker used to, for good).
pytestmark = pytest.mark.usefixtures("no_stray_processes")


def _free_tcp_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _city(path: Path, nx: int = 60) -> Path:
    """120 x 120 m, 2 m cells; a 30 m wall between home and goal, with a gap to the north."""
    heights = np.zeros((60, nx), np.float32)
    heights[5:50, 25:35] = 30.0
    lat, lon, alt = pymap3d.enu2geodetic(-HOME_LOCAL_M[0], -HOME_LOCAL_M[1], 0.0, *DEFAULT_HOME)
    city = maps.ObstacleMap(heights=heights, resolution=2.0, ground=None,
                            vertical_resolution=2.0, ceiling_agl=40.0,
                            origin=(float(lat), float(lon), float(alt)))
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
        self.args = [sys.executable, "-m", "ecoflight_companion.daemon", "--connect", url,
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
    bad = {
        "unknown key 'path'": {"goal": [1, 2, 3], "path": "/etc/passwd"},
        "'goal' is missing": {"speed": 5},
        "three finite numbers": {"goal": [1, 2]},
        "must be {": {"goal": {"lat": 1, "lon": 2}},
        "not a latitude": {"goal": {"lat": 91, "lon": 2, "alt_rel": 3}},
        "speed 0": {"goal": [1, 2, 3], "speed": 0},
        "end 'hover'": {"goal": [1, 2, 3], "end": "hover"},
        "start_mission 1": {"goal": [1, 2, 3], "start_mission": 1},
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
    expected = {wind: pipeline.prepare(city, default_profile(), state, pipeline.UploadRequest(
        map_path=running.map_path, goal_m=tuple(GOAL_M), wind=wind)).energy_j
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
    up = running.wait_for(lambda s: _link_up(s) and s["vehicle_mission"]["matches"] is not None,
                          "the link to come back", timeout_s=40)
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


@pytest.mark.slow
def test_when_the_rest_no_longer_fits_the_battery_and_no_replan_does_it_commands_rtl(tmp_path):
    _city(tmp_path / "city.npz")
    port = free_udp_port()
    # The mock's battery holds about 1.4 times what the flight draws (4.5 kJ), and the
    # daemon keeps half of its capacity in reserve: past ~70 % of the flight the rest
    # no longer fits, and from there no replan does either.
    small = dataclasses.replace(default_profile(), battery_capacity_wh=1.75)
    with MockAutopilot(("127.0.0.1", port), speedup=5.0, profile=small) as mock:
        running = Daemon(tmp_path, f"udpin://127.0.0.1:{port}", "--reserve", "50",
                         "--on-low-battery", "rtl")
        try:
            running.wait_for(_link_up, "the link to come up")
            code, body = running.post("/v1/goals", json={"goal": GOAL_M, "start_mission": True})
            assert code == 200 and body["started"], body
            status = running.wait_for(lambda s: any("RTL commanded" in a for a in s["alerts"]),
                                      "the low-battery action", timeout_s=60)
            assert any("no longer fits the battery" in a for a in status["alerts"])
            assert mock.snapshot().mode == "RTL"
            assert mock.mission_items()  # the refused replan sent nothing: its mission stays
            assert status["goals"]["last"]["status"] == "rejected"
        finally:
            running.stop()
