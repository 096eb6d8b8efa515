"""Real flights on real autopilot software: ArduCopter SITL and PX4 SITL (SIH), from ../shared.

Each test boots its own SITL at 5x simulated time in a scratch directory, on
free ports, and stops it by its PID. What is checked is what the vehicle
did (its own telemetry: landed state, position, speed, mission item), never
what our planner predicted it would do.
"""

import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pymap3d
import pytest

from autopilots import CITY, HOME_LOCAL_M

from ecoflight_companion import maps

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from test_daemon import Daemon  # noqa: E402  (the real ecoflight-daemon program)

GOAL_M = (300.0, 300.0, 30.0)  # across the city's first blocks, about 410 m of flight
PROFILES = {"ardupilot": "arducopter-sitl", "px4": "px4-sih"}


def _upload(sitl, tmp_path: Path, *extra: str, timeout_s: float = 60.0):
    """Run the real ecoflight-upload against `sitl` (a SITL, or the mock: anything with
    .url or .mavsdk_url and, for the profile, a flavour); (exit code, stdout, stderr, wall s)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    url = getattr(sitl, "url", None) or sitl.mavsdk_url
    flavour = sitl.flavour if isinstance(sitl.flavour, str) else sitl.flavour.name
    started = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "ecoflight_companion.cli.upload", "--map", str(CITY),
         "--goal", ",".join(map(str, GOAL_M)), "--connect", url,
         "--profile", PROFILES[flavour], "--out", str(tmp_path / "flight.plan"),
         "--timeout", str(timeout_s), *extra],
        capture_output=True, text=True, timeout=400)
    return done.returncode, done.stdout, done.stderr, time.monotonic() - started


def _local_m(lat: float, lon: float) -> tuple[float, float]:
    city = maps.load(CITY)
    x, y, _ = pymap3d.geodetic2enu(lat, lon, city.origin[2], *city.origin)
    return float(x), float(y)


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_start_mission_right_after_boot_flies_to_touchdown_and_exits_0(sitl, tmp_path,
                                                                        flavour):
    vehicle = sitl(flavour)
    code, out, err, wall_s = _upload(vehicle, tmp_path, "--start-mission", "--json")
    assert code == 0, f"exit {code}: {err[-2000:]}\n{vehicle.log()}"
    summary = json.loads(out)
    flight = summary["flight"]
    # It flew every item after home and reported the end from the vehicle's own state.
    first = 1 if flavour == "ardupilot" else 0
    assert flight["items_reached"] == list(range(first, summary["mission_items"]))
    # The program ended at touchdown, not minutes later: what it spent besides the
    # flight itself (boot, EKF, planning, upload) is well under a minute.
    assert wall_s - flight["wall_s"] < 60.0, (wall_s, flight)
    # Touchdown at the goal, on the ground.
    last = flight["last_position"]
    x, y = _local_m(last["lat"], last["lon"])
    assert math.hypot(x - GOAL_M[0], y - GOAL_M[1]) < 3.0, (x, y)
    # On the ground: PX4 SIH's height estimate drifts by a metre or so in a flight.
    assert abs(last["alt_rel"]) < 2.5
    # The planned cruise speed is the flown one: the lean limit is planned with.
    # (ArduCopter: the lean limit, 10.3 m/s, or the fitted profile's 10 m/s top speed,
    # the fastest its log flew, whichever is lower)
    assert summary["vehicle_limits"]["speed_limited_by"].startswith(
        ("ANGLE_MAX", "profile") if flavour == "ardupilot" else "MPC_TILTMAX_AIR")
    assert abs(flight["cruise_speed_mps"] - summary["cruise_speed_mps"]) <= 0.5, flight
    # The mission's predicted duration (flight_model) is the flown one, on the vehicle's clock.
    assert abs(summary["duration_s"] - flight["duration_s"]) <= 0.10 * flight["duration_s"], (
        summary["duration_s"], flight["duration_s"])


def test_a_refused_arm_is_one_sentence_with_the_autopilots_reason(sitl, tmp_path):
    # SITL's battery sits at 12.6 V: asking for 20 V to arm fails its pre-arm checks.
    vehicle = sitl("ardupilot", {"BATT_ARM_VOLT": 20.0})
    code, out, err, _ = _upload(vehicle, tmp_path, "--start-mission", timeout_s=15.0)
    assert code == 5, err
    message = err.strip().splitlines()[-1]
    assert message.startswith("error: ") and "arm" in message
    assert "Battery" in message and "arming voltage" in message, message
    assert "Traceback" not in err
    # Nothing was lost: the verified mission is on disk and still on the vehicle.
    assert (tmp_path / "flight.plan").exists()


def _daemon(vehicle, tmp_path: Path, *extra: str) -> Daemon:
    shutil.copy(CITY, tmp_path / "city.npz")
    daemon = Daemon(tmp_path, vehicle.url, "--profile", PROFILES[vehicle.flavour], *extra)
    daemon.wait_for(lambda s: s["link"]["up"] and s["vehicle"]["position"] is not None,
                    "the link to the SITL", timeout_s=60)
    return daemon


def _local_xy(status: dict) -> tuple[float, float]:
    x, y, _ = status["vehicle"]["position"]["local_m"]
    return x, y


def test_a_goal_posted_in_flight_is_flown_from_where_the_vehicle_is(sitl, tmp_path):
    vehicle = sitl("ardupilot")
    daemon = _daemon(vehicle, tmp_path)
    try:
        code, first = daemon.post("/v1/goals", json={"goal": list(GOAL_M),
                                                     "start_mission": True})
        assert code == 200, first
        flying = daemon.wait_for(
            lambda s: s["vehicle"].get("landed") is False
            and s["vehicle"]["position"]["alt_rel"] > 15.0
            and math.dist(_local_xy(s), HOME_LOCAL_M) > 40.0,
            "the vehicle cruising on the first mission", timeout_s=120)
        new_goal = (120.0, 280.0, 25.0)
        code, second = daemon.post("/v1/goals", json={"goal": list(new_goal)})
        assert code == 200 and second["started"], second
        # The new mission starts where the vehicle was, in the air (no take-off).
        record = daemon.get(f"/v1/missions/{second['mission_id']}")[1]
        assert math.dist(record["start_m"][:2], _local_xy(flying)) < 60.0
        assert record["start_m"][2] > 10.0
        done = daemon.wait_for(
            lambda s: s["mission"] and s["mission"]["id"] == second["mission_id"]
            and s["mission"]["status"] == "completed",
            "the new mission to end", timeout_s=180)
        assert done["mission"]["status"] == "completed", done["mission"]
        x, y = _local_xy(done)
        assert math.hypot(x - new_goal[0], y - new_goal[1]) < 3.0, (x, y)
        assert done["vehicle"]["landed"] is True
    finally:
        daemon.stop()


def test_low_battery_in_flight_flies_a_planned_return_home_in_auto(sitl, tmp_path):
    # A 400 mAh pack (the SITL quad draws ~28 A: 2 % a second) read against the profile's
    # 3300 mAh: the charge falls 8 times faster than planned, and with half of it kept in
    # reserve the rest of the flight stops fitting some 15 s after take-off, on the
    # first leg, while the way home still fits.
    vehicle = sitl("ardupilot", {"BATT_CAPACITY": 400})
    daemon = _daemon(vehicle, tmp_path, "--reserve", "50")  # --on-low-battery return
    try:
        code, body = daemon.post("/v1/goals", json={"goal": list(GOAL_M),
                                                    "start_mission": True})
        assert code == 200, body
        returning = daemon.wait_for(
            lambda s: (s["low_battery"] or {}).get("state") in ("returning", "returned", "rtl",
                                                                "rtl failed"),
            "the low-battery return", timeout_s=120)
        low = returning["low_battery"]
        assert low["state"] in ("returning", "returned"), returning["alerts"]
        assert "no longer fits the battery" in low["reason"] and low["energy_j"] > 0
        record = daemon.get(f"/v1/missions/{low['mission_id']}")[1]
        commands = [i["command"] for i in record["plan"]["mission"]["items"]]
        assert commands[-1] == 21 and 22 not in commands  # from the air, ending in LAND
        home = daemon.wait_for(
            lambda s: s["low_battery"]["state"] == "returned", "the return to land",
            timeout_s=180)
        # Landed by our mission in AUTO (the daemon saw it end on its LAND item), not RTL.
        assert home["mission"]["id"] == low["mission_id"]
        assert home["mission"]["status"] == "completed" and home["vehicle"]["landed"]
        assert math.dist(_local_xy(home), HOME_LOCAL_M) < 3.0, _local_xy(home)
        assert not any("RTL commanded" in a for a in home["alerts"])
    finally:
        daemon.stop()


def test_the_mock_flies_a_mission_as_long_as_arducopter_sitl_does(sitl, tmp_path):
    """The same goal from the same home on sitl_mock (ArduPilot flavour, its own
    kinematics and parameters) and on ArduCopter SITL: flight durations within 10 %.

    And the track ArduCopter flew (its own position reports, every 0.25 simulated s,
    linearly interpolated) keeps the asked 1 m beside and 2 m over every building, by
    the distance judge of tests/test_clearance.py: its first leg climbs past a building
    1.2 m away as planned, and the autopilot's corner cut and overshoot stay in the
    margin. (The mock's own track: test_clearance.py.)
    """
    from autopilots import home_of
    from test_clearance import columns, enu_track, track_distances

    from ecoflight_companion.service import upload_flow, upload_request
    from sitl_mock import MockAutopilot, free_udp_port

    vehicle = sitl("ardupilot")
    # In this process, to keep the track: the one ecoflight-upload flow, sampled finely.
    (tmp_path / "sitl").mkdir()
    result = upload_flow.run(upload_request.UploadRequest(
        map_path=CITY, goal_m=GOAL_M, url=vehicle.url, profile_path=PROFILES["ardupilot"],
        out=tmp_path / "sitl" / "flight.plan", start_mission=True, timeout_s=60.0,
        track_sample_s=0.05))
    assert result.verified and result.flight is not None
    on_sitl = result.flight.duration_s
    city = maps.load(CITY)
    flown = [(p.lat_deg, p.lon_deg, p.alt_rel_m) for p in result.flight.track]
    gap, height = track_distances(enu_track(city, flown), columns(city), 1.0, 2.0)
    print(f"ArduCopter SITL track: {len(flown)} samples, least horizontal distance "
          f"{gap:.2f} m (margin 1 m), least height over a roof within it {height:.2f} m "
          "(clearance 2 m)")
    assert gap >= 1.0 and height >= 2.0, (gap, height)
    with MockAutopilot(("127.0.0.1", free_udp_port()), flavour="ardupilot", speedup=10.0,
                       home=home_of()) as mock:
        code, out, err, _ = _upload(mock, tmp_path / "mock", "--start-mission", "--json")
    assert code == 0, err
    on_mock = json.loads(out)["flight"]["duration_s"]
    assert abs(on_mock - on_sitl) <= 0.10 * on_sitl, (on_mock, on_sitl)
