"""ecoflight-plan: text, table, JSON, plot, and exit codes without tracebacks."""

import json
import subprocess
import sys

import numpy as np
import pytest

from ecoflight_companion.cli.plan import main
from ecoflight_companion.planning import ALGORITHMS

FIELDS = ("algorithm", "cells", "waypoints_m", "cruise_speed_mps", "energy_j", "length_m",
          "duration_s", "expansions", "planning_s")


@pytest.fixture(scope="module")
def city_file(tmp_path_factory):
    """A bare map file (heights and resolution only): two blocks between start and goal."""
    heights = np.zeros((40, 60), np.float32)
    heights[10:30, 20:26] = 25.0
    heights[0:25, 38:44] = 15.0
    path = tmp_path_factory.mktemp("maps") / "bare.npz"
    np.savez(path, heights=heights, resolution=np.float64(1.0))
    return path


def run_main(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_one_plan_as_text(capsys, city_file):
    code, out, err = run_main(capsys, "--map", city_file, "--start", "2.5,20.5,4.5",
                              "--goal", "57.5,20.5,4.5")
    assert code == 0 and err == ""
    for words in ("ecoflight", " J = ", " Wh = ", "% of the", "m/s", "waypoints", "planning"):
        assert words in out


def test_json_has_the_plan_result_fields(capsys, city_file):
    code, out, _ = run_main(capsys, "--map", city_file, "--start", "2.5,20.5,4.5",
                            "--goal", "57.5,20.5,4.5", "--algorithm", "shortest", "--json",
                            "--speed", "6", "--wind", "2,1", "--model", "paper")
    assert code == 0
    result = json.loads(out)
    assert set(FIELDS) <= set(result)
    assert result["algorithm"] == "shortest" and result["cruise_speed_mps"] == 6.0
    assert all(len(c) == 3 for c in result["cells"])
    assert all(len(w) == 3 for w in result["waypoints_m"])
    assert result["waypoints_m"][0] == [2.5, 20.5, 4.5]
    # The paper model's cost is an impulse plus energies: never shown as Wh or battery share.
    assert result["cost_unit"] == "paper units (N*s + J)"
    assert result["energy_wh"] is None and result["battery_pct"] is None


def test_the_paper_models_score_is_not_printed_as_an_energy(capsys, city_file):
    code, out, _ = run_main(capsys, "--map", city_file, "--start", "2.5,20.5,4.5",
                            "--goal", "57.5,20.5,4.5", "--model", "paper", "--speed", "6")
    assert code == 0
    assert "paper units (N*s + J)" in out and " Wh =" not in out and "% of the" not in out
    code, out, _ = run_main(capsys, "--map", city_file, "--start", "2.5,20.5,4.5",
                            "--goal", "57.5,20.5,4.5", "--model", "paper", "--compare")
    assert code == 0 and "batt %" not in out and "not an energy" in out


def test_compare_json_and_plot(capsys, city_file, tmp_path):
    png = tmp_path / "paths.png"
    code, out, _ = run_main(capsys, "--map", city_file, "--start", "2.5,20.5,4.5",
                            "--goal", "57.5,20.5,4.5", "--compare", "--json", "--plot", png,
                            "--speed", "5")
    assert code == 0
    results = json.loads(out)
    assert [r["algorithm"] for r in results] == list(ALGORITHMS)
    by_name = {r["algorithm"]: r for r in results}
    assert by_name["direct"]["is_bound"] is True
    # the same speed and judge: EcoFlight's mission flies cheapest here (its cells are the
    # route it flies, not always its least-cost lattice path: `planning.candidates`)
    for name in ALGORITHMS:
        if name != "direct":
            assert by_name["ecoflight"]["energy_j"] <= by_name[name]["energy_j"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_compare_table(capsys, city_file):
    code, out, _ = run_main(capsys, "--map", city_file, "--start", "2.5,20.5,4.5",
                            "--goal", "57.5,20.5,4.5", "--compare", "--speed", "5")
    assert code == 0
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["algorithm", "energy", "J"]
    assert [line.split()[0].rstrip("*") for line in lines[2:7]] == list(ALGORITHMS)


@pytest.mark.parametrize("args, words", [
    (["--start", "2.5,20.5"], "--start takes 3"),
    (["--start=-4,20.5,4.5"], "outside the map"),
    (["--start", "22.5,20.5,10"], "inside an obstacle"),
    (["--speed", "fast"], "--speed takes 1"),
    (["--speed", "40"], "cruise speed"),
    (["--wind", "3"], "--wind takes 2"),
    (["--clearance", "-1"], "--clearance"),
])
def test_bad_input_exits_2_with_one_sentence(capsys, city_file, args, words):
    argv = ["--map", city_file, "--start", "2.5,20.5,4.5", "--goal", "57.5,20.5,4.5"] + args
    code, out, err = run_main(capsys, *argv)
    assert code == 2 and out == ""
    assert err.startswith("error: ") and words in err and err.count("\n") == 1


def test_missing_map_and_unknown_algorithm_exit_2(capsys, tmp_path):
    code, _, err = run_main(capsys, "--map", tmp_path / "nope.npz", "--start", "1,1,1",
                            "--goal", "2,2,2")
    assert code == 2 and "nope.npz" in err
    with pytest.raises(SystemExit) as stop:
        main(["--map", "x.npz", "--start", "1,1,1", "--goal", "2,2,2", "--algorithm", "warp"])
    assert stop.value.code == 2


def test_the_console_program_exits_3_when_no_path(tmp_path):
    heights = np.zeros((20, 30), np.float32)
    heights[:, 14:16] = 50.0  # a wall above the ceiling
    path = tmp_path / "wall.npz"
    np.savez(path, heights=heights, resolution=np.float64(1.0), ceiling_agl=np.float64(20.0))
    done = subprocess.run(
        [sys.executable, "-m", "ecoflight_companion.cli.plan", "--map", str(path),
         "--start", "3.5,3.5,3.5", "--goal", "25.5,15.5,3.5"],
        capture_output=True, text=True, timeout=120,
    )
    assert done.returncode == 3
    assert done.stderr.startswith("error: No path") and "Traceback" not in done.stderr
    assert "ceiling" in done.stderr


@pytest.fixture(scope="module")
def georeferenced_file(tmp_path_factory):
    """The same kind of city with an origin, so that a mission can be written."""
    heights = np.zeros((40, 60), np.float32)
    heights[10:30, 20:26] = 25.0
    path = tmp_path_factory.mktemp("maps") / "geo.npz"
    np.savez(path, heights=heights, resolution=np.float64(1.0),
             origin=np.array([47.397742, 8.545594, 488.0]))
    return path


def test_out_writes_missions_that_the_real_readers_open_and_never_overwrites(
        capsys, georeferenced_file, tmp_path):
    from pymavlink import mavutil, mavwp

    from ecoflight_companion.vehicle.mission_files import read_plan

    common = ("--map", georeferenced_file, "--start", "2.5,20.5,4.5", "--goal", "57.5,20.5,4.5")
    code, out, _ = run_main(capsys, *common, "--out", tmp_path)
    assert code == 0
    written = sorted(tmp_path.glob("geo_goal_*.plan"))
    assert len(written) == 1 and f"mission written to {written[0]}" in out
    mission = read_plan(written[0])
    commands = [item.command for item in mission.items]
    mav = mavutil.mavlink
    assert commands[:2] == [mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_DO_CHANGE_SPEED]
    assert commands[-1] == mav.MAV_CMD_NAV_LAND
    assert mission.summary.waypoint_count >= 2

    waypoints = tmp_path / "ardu.waypoints"
    code, _, _ = run_main(capsys, *common, "--out", waypoints, "--flavour", "ardupilot",
                          "--end", "rtl")
    assert code == 0
    loader = mavwp.MAVWPLoader()
    loader.load(str(waypoints))
    assert loader.wp(loader.count() - 1).command == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH
    before = waypoints.read_bytes()
    code, _, err = run_main(capsys, *common, "--out", waypoints)
    assert code == 2 and "exists already" in err and waypoints.read_bytes() == before


def test_out_refuses_a_map_without_origin_and_the_direct_bound(capsys, city_file, tmp_path):
    common = ("--map", city_file, "--start", "2.5,20.5,4.5", "--goal", "57.5,20.5,4.5",
              "--out", tmp_path / "m.plan")
    code, _, err = run_main(capsys, *common)
    assert code == 2 and "origin" in err and "Traceback" not in err
    code, _, err = run_main(capsys, *common, "--algorithm", "direct")
    assert code == 2 and "never a mission" in err
    assert not (tmp_path / "m.plan").exists()
