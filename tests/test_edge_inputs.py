"""Inputs at the edges (issue 18, part 4): every option, map field, profile field and HTTP
field gets its extremes, and each refusal is one sentence and a documented code.

Extremes: 0, negative, NaN, inf, 1e300, 400 (and 5000) digits, deep nesting, bad
UTF-8, text. Nothing may end in a traceback (exit 1), and the daemon's API never
answers 500. ecoflight-upload must refuse every bad input before it connects:
its --connect points at a UDP port nobody sends on with --timeout 2, so a check
that came after the connection would show as a 2 s wait and exit 5, and its
progress line "connecting to ..." would be on stderr.
"""

from __future__ import annotations

import asyncio
import io
import json
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from aiohttp.test_utils import TestServer

from ecoflight_companion import maps

from ecoflight_companion.cli import daemon

from ecoflight_companion.service.prepare import prepare
from ecoflight_companion.service.upload_request import UploadRequest
from ecoflight_companion.service.vehicle_position import height_m
from ecoflight_companion.cli import map as map_cli
from ecoflight_companion.cli import plan as plan_cli
from ecoflight_companion.cli import upload as upload_cli
from ecoflight_companion.checks import TIMEOUT_RANGE_S
from ecoflight_companion.service.api import MAX_BODY_BYTES, make_app
from ecoflight_companion.energy import default_profile, load_profile, shipped_profile_path
from ecoflight_companion.energy.profile import PROFILE_FIELDS
from ecoflight_companion.errors import MapError, ProfileError
from ecoflight_companion.vehicle.link import Battery, VehicleState
from sitl_mock import free_udp_port

pytestmark = pytest.mark.usefixtures("no_stray_processes")
#: A RuntimeWarning would be one more line on a real program's stderr: an error here
#: (not in the test with the mock autopilot, whose thread has arithmetic of its own).
strict = pytest.mark.filterwarnings("error::RuntimeWarning")

ORIGIN = (47.397742, 8.545594, 488.0)
START = "2.5,20.5,4.5"
GOAL = "57.5,20.5,4.5"
#: The extremes every number gets, as typed on a command line.
NUMBERS = ["0", "-1", "nan", "inf", "-inf", "1e300", "-1e300", "1" * 400, "text", ""]
FAST_S = 1.5  # a refusal before connecting takes milliseconds; a connection 2 s (--timeout 2)


@pytest.fixture(scope="module")
def city(tmp_path_factory) -> Path:
    """A 60 x 40 m map at 1 m with an origin: one 25 m block between START and GOAL."""
    heights = np.zeros((40, 60), np.float32)
    heights[10:30, 20:26] = 25.0
    path = tmp_path_factory.mktemp("edge") / "city.npz"
    maps.save(maps.ObstacleMap(heights, 1.0, ceiling_agl=60.0, origin=ORIGIN), path)
    return path


def one_sentence(err: str, *fragments: str, prog: str | None = None) -> str:
    """err is one line, a named refusal (ours or argparse's), with every fragment."""
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ") or (prog and lines[0].startswith(f"{prog}: ")), err
    for fragment in fragments:
        assert fragment in err, (fragment, err)
    return lines[0]


def call(main, capsys, argv) -> tuple[int, str, str]:
    """Run a program's main in-process; argparse's refusals exit through SystemExit."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as stop:
        code = stop.code
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------- ecoflight-plan


def plan(capsys, city, *options, start=START, goal=GOAL):
    return call(plan_cli.main, capsys, ["--map", city, f"--start={start}", f"--goal={goal}",
                                        *options])


def triples(good: str):
    """Each coordinate of `good` replaced by each extreme in turn."""
    for index in range(3):
        for bad in NUMBERS:
            parts = good.split(",")
            parts[index] = bad
            yield ",".join(parts), bad


@strict
@pytest.mark.parametrize("option", ["--start", "--goal"])
def test_plan_start_and_goal_extremes_name_the_right_end(capsys, city, option):
    for value, bad in triples(START if option == "--start" else GOAL):
        kwargs = {option.lstrip("-"): value}
        code, _, err = plan(capsys, city, **kwargs)
        if bad == "0" and code == 0:
            continue  # x or y = 0 is on the map's edge: a plan
        one_sentence(err, option.lstrip("-"))
        assert code == 2, (value, err)
        if option == "--goal":
            assert "start" not in err, err  # the issue: a bad goal reported as the start


WIND = ["nan,0", "0,inf", "-inf,0", "1e300,0", "-1e300,0", "1" * 400 + ",0", "text,0", ",",
        "0", "0,0,0", "30,0", "12,0", "0,-12", "8.5,8.5"]


@strict
def test_plan_wind_extremes_and_winds_at_the_top_speed_are_refused(capsys, city):
    for wind in WIND:
        code, _, err = plan(capsys, city, f"--wind={wind}")
        one_sentence(err, "--wind")
        assert code == 2, (wind, err)
    code, _, err = plan(capsys, city, "--wind", "30,0")
    assert "top speed" in err and "'iris'" in err and "12 m/s" in err
    for calm in ("0,0", "-1,0.5", "11.9,0"):
        code, _, err = plan(capsys, city, f"--wind={calm}")
        assert code == 0, (calm, err)


@strict
def test_plan_speed_extremes(capsys, city):
    for speed in ["0", "-1", "nan", "inf", "1e300", "1" * 400, "text", "", "13", "0.2"]:
        code, _, err = plan(capsys, city, f"--speed={speed}")
        one_sentence(err, "speed")
        assert code == 2, (speed, err)
    assert plan(capsys, city, "--speed", "8")[0] == 0


@strict
@pytest.mark.parametrize("option", ["--clearance", "--margin"])
def test_plan_clearance_and_margin_are_bounded_by_the_map(capsys, city, option):
    for value in ["-1", "nan", "inf", "-inf", "1e300", "1" * 400, "text", "", "1e6", "60",
                  "1e-310" if option == "--margin" else "61"]:
        started = time.monotonic()
        code, _, err = plan(capsys, city, f"{option}={value}")
        if value == "1e-310":  # a margin of 1e-310 m is a margin of nothing: a plan
            assert code == 0, err
            continue
        one_sentence(err, option, prog="ecoflight-plan")
        assert code == 2 and time.monotonic() - started < FAST_S, (value, err)
    code, _, err = plan(capsys, city, option, "1e6")
    expected = "below 60" if option == "--clearance" else "from 0 to 20"  # half of 40 m
    assert expected in err, err
    assert plan(capsys, city, option, "0")[0] == 0


@strict
def test_plan_choices_profile_plot_and_out_refuse_with_their_option(capsys, city, tmp_path):
    for option in ("--algorithm", "--model", "--flavour", "--end"):
        code, _, err = plan(capsys, city, option, "text")
        one_sentence(err, option, prog="ecoflight-plan")
        assert code == 2
    code, _, err = plan(capsys, city, "--profile", tmp_path / "none.toml")
    one_sentence(err, "none.toml", "cannot be read")
    assert code == 2
    for picture in (tmp_path / "paths.xyz", tmp_path, tmp_path / "nowhere" / "p.png"):
        code, _, err = plan(capsys, city, "--plot", picture)
        one_sentence(err, "--plot", str(picture))
        assert code == 2
    notes = tmp_path / "notes.txt"
    notes.write_text("mine")
    code, _, err = plan(capsys, city, "--out", notes)
    one_sentence(err, "--out", "neither .plan nor .waypoints")
    assert code == 2 and notes.read_text() == "mine"


@strict
def test_plan_out_never_overwrites_without_overwrite(capsys, city, tmp_path):
    out = tmp_path / "route_v1.2.plan"
    assert plan(capsys, city, "--out", out)[0] == 0
    first = out.read_bytes()
    started = time.monotonic()
    code, _, err = plan(capsys, city, "--out", out, "--goal", "50.5,30.5,10")
    one_sentence(err, str(out), "exists already", "--overwrite")
    assert code == 2 and out.read_bytes() == first and time.monotonic() - started < FAST_S
    code, _, err = plan(capsys, city, "--out", out, "--goal", "50.5,30.5,10", "--overwrite")
    assert code == 0 and out.read_bytes() != first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["route_v1.2.plan"]
    # A directory: every run a fresh name keeping every digit of the goal.
    for goal in ("57.5,20.5,4.5", "57.5,20.5,4.5", "57.25,20.75,4.5"):
        assert plan(capsys, city, "--out", tmp_path / "dir", "--goal", goal)[0] == 0
    names = sorted(p.name for p in (tmp_path / "dir").iterdir())
    assert len(names) == 3 and all(n.endswith(".plan") for n in names)
    assert sum("city_goal_57.5_20.5_4.5_" in n for n in names) == 2
    assert sum("city_goal_57.25_20.75_4.5_" in n for n in names) == 1


@strict
def test_plan_margin_1e6_is_refused_fast_by_the_real_program(city):
    """The issue's first case: a traceback after trying to allocate 29 TiB."""
    started = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "ecoflight_companion.cli.plan", "--map", str(city),
         "--start", START, "--goal", GOAL, "--margin", "1e6"],
        capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and done.stdout == ""
    one_sentence(done.stderr, "--margin", "1e+06")
    assert time.monotonic() - started < 60


@strict
def test_bad_utf8_on_the_command_line_is_one_sentence(city, tmp_path):
    """Arguments that are not UTF-8 arrive as surrogates; they must still print."""
    runs = [
        [b"--map", str(city).encode(), b"--start", b"\xff\xfe,1,2", b"--goal", GOAL.encode()],
        [b"--map", str(tmp_path).encode() + b"/caf\xe9.npz", b"--start", START.encode(),
         b"--goal", GOAL.encode()],
        [b"--map", str(city).encode(), b"--start", START.encode(), b"--goal", GOAL.encode(),
         b"--profile", b"\xe9\xff"],
    ]
    for argv in runs:
        done = subprocess.run([sys.executable.encode(), b"-m", b"ecoflight_companion.cli.plan",
                               *argv], capture_output=True, timeout=120)
        err = done.stderr.decode("utf-8", "replace")
        assert done.returncode == 2, err
        one_sentence(err)


# --------------------------------------------------------------------------- ecoflight-upload


def upload(capsys, city, *options, goal=GOAL):
    """ecoflight-upload against a port nobody sends on: (code, err, seconds taken)."""
    started = time.monotonic()
    code, out, err = call(upload_cli.main, capsys, [
        "--map", city, f"--goal={goal}", "--connect", f"udpin://127.0.0.1:{free_udp_port()}",
        "--timeout", "2", "--dry-run", *options])
    assert out == ""
    return code, err, time.monotonic() - started


def refused_before_connecting(result, *fragments):
    code, err, elapsed_s = result
    one_sentence(err, *fragments, prog="ecoflight-upload")
    assert "connecting" not in err
    assert code == 2 and elapsed_s < FAST_S, (code, elapsed_s, err)


@strict
def test_upload_goal_and_start_extremes_are_refused_before_connecting(capsys, city, tmp_path):
    for value, bad in triples(GOAL):
        result = upload(capsys, city, "--out", tmp_path, goal=value)
        if bad == "0" and result[0] == 5:
            continue  # a goal on the map's edge is fine: then the vehicle is waited for
        refused_before_connecting(result, "goal")
        assert "start" not in result[1]
    for value, bad in triples(START):
        result = upload(capsys, city, f"--start={value}", "--out", tmp_path)
        if bad == "0" and result[0] == 5:
            continue
        refused_before_connecting(result, "start")
    result = upload(capsys, city, goal="700,700,30")
    refused_before_connecting(result, "The goal (700, 700, 30) m is outside the map")


@strict
def test_upload_number_options_are_refused_before_connecting(capsys, city, tmp_path):
    cases = {
        "--timeout": ["inf", "nan", "0", "-1", "1e300", "1" * 400, "0.05", "3601", "-inf"],
        "--reserve": ["nan", "inf", "-1", "100", "1e300", "1" * 400, "-inf"],
        "--speed": ["0", "-1", "nan", "inf", "1e300", "1" * 400, "text", "", "13", "0.2"],
        "--wind": WIND,
    }
    for option, values in cases.items():
        for value in values:
            result = upload(capsys, city, f"{option}={value}", "--out", tmp_path)
            refused_before_connecting(result, option if option != "--speed" else "speed")
    code, err, _ = upload(capsys, city, "--timeout", "inf")
    assert f"from {TIMEOUT_RANGE_S[0]:g} to {TIMEOUT_RANGE_S[1]:g}" in err and "inf" in err
    for option in ("--timeout", "--reserve"):
        result = upload(capsys, city, option, "text")
        refused_before_connecting(result, option, "invalid float value")
    refused_before_connecting(upload(capsys, city, "--end", "text"), "--end")


@strict
def test_upload_connect_urls_are_refused_before_connecting(capsys, city):
    for url in ("bogus://x", "udpin://0.0.0.0:99999", "udpin://0.0.0.0:" + "1" * 400,
                "tcpout://host:-1", "serial://", "text", "", "udpin//0.0.0.0:14540",
                "udpin://0.0.0.0:14540 extra"):
        result = upload(capsys, city, f"--connect={url}")
        refused_before_connecting(result, "--connect")


@strict
def test_upload_profile_and_map_are_refused_before_connecting(capsys, city, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b'name = "\xff"\n')
    refused_before_connecting(upload(capsys, city, "--profile", bad), "bad.toml", "UTF-8")
    refused_before_connecting(upload(capsys, city, "--profile", tmp_path / "no.toml"),
                              "no.toml")
    bare = tmp_path / "bare.npz"
    np.savez(bare, heights=np.zeros((10, 10), np.float32), resolution=np.float64(1.0))
    refused_before_connecting(upload(capsys, bare, goal="5,5,10"), "bare.npz", "origin")


@strict
def test_upload_out_files_are_never_overwritten_without_overwrite(capsys, city, tmp_path):
    for name in ("m.plan", "m.waypoints", "m.backup.plan"):
        existing = tmp_path / name
        existing.write_text("kept")
        result = upload(capsys, city, "--out", tmp_path / "m.plan")
        refused_before_connecting(result, str(existing), "exists already", "--overwrite")
        assert existing.read_text() == "kept"
        existing.unlink()
    notes = tmp_path / "notes.txt"
    notes.write_text("kept")
    refused_before_connecting(upload(capsys, city, "--out", notes), "neither .plan")
    # With --overwrite the files may go: the run goes on to the (absent) vehicle.
    (tmp_path / "m.plan").write_text("kept")
    code, err, elapsed_s = upload(capsys, city, "--out", tmp_path / "m.plan", "--overwrite")
    assert code == 5 and "no autopilot answered" in err and 1.5 < elapsed_s < 5.0


@strict
def test_upload_help_states_the_worst_case_run_time(capsys):
    code, out, _ = call(upload_cli.main, capsys, ["--help"])
    assert code == 0
    text = " ".join(out.split())
    assert "run time:" in text and f"{upload_cli.WORST_CASE_TIMEOUTS} x --timeout" in text
    assert "--overwrite" in text and "--start-mission the flight" in text
    assert upload_cli.worst_case_s(10.0) == 13 * 10.0 + upload_cli.WORST_CASE_EXTRA_S


@strict
def test_a_valid_dry_run_reaches_the_connection_and_gives_up_within_the_timeout(
        capsys, city, tmp_path):
    """The other side of the checks: good input costs the --timeout wait, then exit 5."""
    code, err, elapsed_s = upload(capsys, city, "--out", tmp_path)
    assert code == 5 and "connecting to" in err and "no autopilot answered" in err
    assert 1.5 < elapsed_s < 5.0


def test_upload_writes_dotted_names_whole_and_a_second_run_refuses(
        capsys, city, tmp_path, mock_factory):
    """--out route_v1.2.plan writes route_v1.2.{plan,waypoints,backup.plan} (not route_v1.*),
    and default names keep every digit of the goal (not city_goal_57.5_20.plan)."""
    home = tuple(maps.enu_to_geodetic(maps.load(city), 3.0, 3.0, 0.0))
    mock = mock_factory("px4", home=home)
    target = f"udpin://127.0.0.1:{mock.out[1]}"
    out = tmp_path / "route_v1.2.plan"
    common = ["--map", city, "--goal", GOAL, "--connect", target, "--timeout", "5", "--json"]
    code, _, err = call(upload_cli.main, capsys, [*common, "--out", out])
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "route_v1.2.backup.plan", "route_v1.2.plan", "route_v1.2.waypoints"]
    before = out.read_bytes()
    code, _, err = call(upload_cli.main, capsys, [*common, "--out", out])
    one_sentence(err, "exists already")
    assert code == 2 and out.read_bytes() == before
    for _ in range(2):
        code, _, err = call(upload_cli.main, capsys, [*common, "--out", tmp_path / "d"])
        assert code == 0, err
    names = sorted(p.name for p in (tmp_path / "d").iterdir())
    assert len(names) == 6 and all(n.startswith("city_goal_57.5_20.5_4.5_") for n in names)


# --------------------------------------------------------------------------- map fields


def header_only(path: Path, huge: dict[str, tuple[tuple[int, ...], str]], **arrays) -> Path:
    """An .npz whose `huge` keys are only .npy headers announcing gigabytes (never data)."""
    with zipfile.ZipFile(path, "w") as archive:
        for key, (shape, descr) in huge.items():
            header = io.BytesIO()
            np.lib.format.write_array_header_1_0(
                header, {"descr": descr, "fortran_order": False, "shape": shape})
            archive.writestr(f"{key}.npy", header.getvalue())
        for key, value in arrays.items():
            stream = io.BytesIO()
            np.save(stream, value)
            archive.writestr(f"{key}.npy", stream.getvalue())
    return path


GRID = np.zeros((40, 60), np.float32)
OK = {"heights": GRID, "resolution": np.float64(1.0), "origin": np.array(ORIGIN)}
GIANT_1D = ((10**10,), "<f4")  # 37 GiB of float32
MAP_CASES = [
    # key, the map's arrays (None: the key left out), a header-only key, what the refusal names
    ("heights", {"heights": None}, {"heights": GIANT_1D}, "key 'heights' has shape (10000000000,)"),
    ("heights", {"heights": None}, {"heights": ((10**5, 10**5), "<f4")}, "voxels"),
    ("heights", {"heights": None}, {"heights": ((2, 2, 2), "<f4")}, "key 'heights' has shape"),
    ("heights", {"heights": None}, {"heights": ((10**6, 10), "<c16")}, "key 'heights' has dtype"),
    ("heights", {"heights": np.full((40, 60), np.nan, np.float32)}, {}, "key 'heights' is nan"),
    ("heights", {"heights": np.full((40, 60), np.inf, np.float32)}, {}, "key 'heights' is inf"),
    ("heights", {"heights": np.full((40, 60), 1e30, np.float32)}, {}, "key 'heights' is 1e+30"),
    ("heights", {"heights": np.full((40, 60), -1e30, np.float32),
                 "ground": np.full((40, 60), -1e30, np.float32)}, {}, "key 'heights' is -1e+30"),
    ("heights", {"heights": np.array([["a"] * 60] * 40)}, {}, "key 'heights' has dtype"),
    ("heights", {"heights": np.zeros((0, 60), np.float32)}, {}, "key 'heights' has shape (0, 60)"),
    ("ground", {}, {"ground": GIANT_1D}, "key 'ground' has shape (10000000000,)"),
    ("ground", {}, {"ground": ((10**5, 10**5), "<f4")}, "key 'ground' has shape (100000, 100000)"),
    ("ground", {"ground": np.full((40, 60), np.nan, np.float32)}, {}, "key 'ground' is nan"),
    ("ground", {"heights": np.full((40, 60), 1e30, np.float32),
                "ground": np.full((40, 60), 1e30, np.float32)}, {}, "key 'ground' up to 1e+30"),
    ("ground", {"ground": np.zeros((60, 40), np.float32)}, {}, "key 'ground' has shape (60, 40)"),
]
for _key, _extent in (("resolution", "0.01 to 1000"), ("vertical_resolution", "0.01 to 1000"),
                      ("ceiling_agl", "0.01 to 10000")):
    for _value, _fragment in ((0.0, "> 0"), (-1.0, "> 0"), (np.nan, "nan"), (np.inf, "inf"),
                              (1e300, _extent), (1e308, None), (1e-310, None), (1e6, _extent),
                              ("text", "'text'")):
        MAP_CASES.append((_key, {_key: np.float64(_value) if _value != "text" else
                                 np.array(_value)}, {}, _fragment))
    MAP_CASES.append((_key, {_key: None}, {_key: GIANT_1D}, f"key '{_key}' has shape"))
MAP_CASES += [
    ("origin", {"origin": np.array([91.0, 0.0, 0.0])}, {}, "latitude 91"),
    ("origin", {"origin": np.array([0.0, 181.0, 0.0])}, {}, "longitude 181"),
    ("origin", {"origin": np.array([0.0, 0.0, 1e300])}, {}, "altitude 1e+300"),
    ("origin", {"origin": np.array([0.0, 0.0, -1e4])}, {}, "altitude -10000"),
    ("origin", {"origin": np.array([np.nan, 0.0, 0.0])}, {}, "three finite numbers"),
    ("origin", {"origin": np.array([0.0, 0.0])}, {}, "three finite numbers"),
    ("origin", {"origin": np.array(["text"])}, {}, "three finite numbers"),
    ("origin", {"origin": None}, {"origin": GIANT_1D}, "key 'origin' has shape"),
]


def map_file(tmp_path: Path, index: int, arrays: dict, huge: dict) -> Path:
    values = {k: v for k, v in {**OK, **arrays}.items() if v is not None}
    return header_only(tmp_path / f"map{index}.npz", huge, **values)


@strict
def test_every_map_field_extreme_is_one_sentence_naming_file_and_key(tmp_path):
    for index, (key, arrays, huge, fragment) in enumerate(MAP_CASES):
        path = map_file(tmp_path, index, arrays, huge)
        with pytest.raises(MapError) as caught:
            maps.load(path)
        message = str(caught.value)
        assert message.startswith(f"{path}: ") and "\n" not in message, message
        assert key in message or "voxels" in message, (key, message)
        if fragment:
            assert fragment in message, (fragment, message)


@strict
def test_map_refusals_reach_every_program_as_exit_2(capsys, tmp_path):
    for index, (_, arrays, huge, _) in enumerate(MAP_CASES):
        path = map_file(tmp_path, index, arrays, huge)
        code, _, err = plan(capsys, path)
        one_sentence(err, str(path))
        assert code == 2
        refused_before_connecting(upload(capsys, path), str(path))
        code, _, err = call(map_cli.main, capsys, ["info", path])
        one_sentence(err, str(path))
        assert code == 2


@strict
def test_files_that_are_no_map_at_all(capsys, tmp_path):
    cases = {"empty.npz": b"", "text.npz": b"hello", "utf8.npz": b"\xff\xfe\x00",
             "zip.npz": None}
    for name, data in cases.items():
        path = tmp_path / name
        if data is None:
            with zipfile.ZipFile(path, "w") as archive:
                archive.writestr("heights.npy", b"not an array")
        else:
            path.write_bytes(data)
        with pytest.raises(MapError, match=rf"^{path}: "):
            maps.load(path)
        code, _, err = plan(capsys, path)
        one_sentence(err, str(path))
        assert code == 2


# --------------------------------------------------------------------------- profile fields


IRIS = shipped_profile_path("iris").read_text()
TOML_EXTREMES = ["0", "-1", "nan", "inf", "-inf", "1e300", "-1e300", "1e-300", "1" * 400,
                 '"text"', "true", "[1]", "{ a = 1 }", '""']


def profile_with(tmp_path: Path, key: str, value: str, name: str = "drone.toml") -> Path:
    lines = [f"{key} = {value}" if line.split("=")[0].strip() == key and not
             line.startswith("#") else line for line in IRIS.splitlines()]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


@strict
def test_every_profile_field_extreme_is_refused_naming_file_and_field(tmp_path):
    for key, spec in PROFILE_FIELDS.items():
        for value in TOML_EXTREMES + (['"' + "x" * 500 + '"'] if key == "name" else []):
            path = profile_with(tmp_path, key, value)
            try:
                profile = load_profile(path)
            except ProfileError as error:
                message = str(error)
                assert str(path) in message and f"'{key}'" in message and "\n" not in message
                assert len(message) < 400, message
                continue
            # Accepted: only a value that is physical for that field.
            number = getattr(profile, key)
            assert value in ("0", "-1", "1e-300") or key == "name", (key, value)
            if spec.physical is not None:
                assert spec.physical[0] <= number <= spec.physical[1], (key, value)


@strict
def test_profile_files_at_the_edges(tmp_path):
    cases = {
        "bad UTF-8": (IRIS.encode() + b'\n# caf\xe9\n', ["not UTF-8", "line"]),
        "5000 digits": (IRIS.replace("mass_kg = 1.5", "mass_kg = " + "9" * 5000).encode(),
                        ["'mass_kg'", "4300 digits"]),
        "deep arrays": (IRIS.replace("mass_kg = 1.5", "mass_kg = " + "[" * 5000 + "]" * 5000)
                        .encode(), ["'mass_kg'", "too deeply"]),
        "deep tables": (IRIS.replace("mass_kg = 1.5", "mass_kg = " + "{ a = " * 2000 + "1"
                                     + " }" * 2000).encode(), ["too deeply"]),
        "1 MB": (IRIS.encode() + b"#" * 2**20, ["larger than 64 KiB"]),
        "empty": (b"", ["'name' is missing"]),
        "not TOML": (b"[[[", ["not valid TOML"]),
        "tips past sound": (IRIS.replace("rotor_speed_rad_s = 600.0", "rotor_speed_rad_s = 3000.0")
                            .encode(), ["'rotor_speed_rad_s'", "speed of sound"]),
        "unknown field": (IRIS.encode() + b"\nwings = 2\n", ["unknown field 'wings'"]),
    }
    for label, (data, fragments) in cases.items():
        path = tmp_path / "p.toml"
        path.write_bytes(data)
        with pytest.raises(ProfileError) as caught:
            load_profile(path)
        message = str(caught.value)
        assert str(path) in message and "\n" not in message and len(message) < 600, label
        for fragment in fragments:
            assert fragment in message, (label, message)
    with pytest.raises(ProfileError, match="cannot be read"):
        load_profile(tmp_path)  # a directory


@strict
def test_shipped_profiles_stay_within_the_physical_ranges():
    from ecoflight_companion.energy import SHIPPED_PROFILES

    for name in SHIPPED_PROFILES:
        assert load_profile(name).name == name


@strict
def test_profile_refusals_reach_every_program_as_exit_2(capsys, city, tmp_path):
    bad = profile_with(tmp_path, "mass_kg", "1" * 401, "huge.toml")
    code, _, err = plan(capsys, city, "--profile", bad)
    one_sentence(err, "huge.toml", "'mass_kg'")
    assert code == 2
    refused_before_connecting(upload(capsys, city, "--profile", bad), "huge.toml", "'mass_kg'")
    code, _, err = call(daemon.main, capsys, ["--map", city, "--profile", bad,
                                              "--state-dir", tmp_path / "state"])
    one_sentence(err, "huge.toml", "'mass_kg'")
    assert code == 2 and not (tmp_path / "state").exists()


# --------------------------------------------------------------------------- ecoflight-daemon options


@strict
def test_daemon_options_are_refused_before_it_starts(capsys, city, tmp_path):
    state = tmp_path / "state"
    giant = header_only(tmp_path / "giant.npz", {"heights": GIANT_1D},
                        resolution=np.float64(1.0), origin=np.array(ORIGIN))
    cases = [(["--timeout", v], "--timeout") for v in ("inf", "nan", "0", "-1", "1e300", "4000")]
    cases += [(["--reserve", v], "--reserve") for v in ("nan", "inf", "-1", "100", "1e300")]
    cases += [(["--wind", v], "--wind") for v in ("nan,0", "30,0", "1e300,0", "inf,0", "0,12")]
    cases += [(["--connect", "bogus://x"], "--connect"), (["--timeout", "text"], "--timeout"),
              (["--listen", "127.0.0.1:" + "9" * 5000], "--listen"),
              (["--map", giant], "key 'heights' has shape (10000000000,)")]
    for extra, fragment in cases:
        argv = ["--map", city, "--state-dir", state, *extra]
        code, _, err = call(daemon.main, capsys, argv)
        one_sentence(err, fragment, prog="ecoflight-daemon")
        assert code == 2, (extra, err)
        assert not state.exists(), extra


# --------------------------------------------------------------------------- the daemon's HTTP API


HOME = tuple(float(v) for v in maps.enu_to_geodetic(
    maps.ObstacleMap(GRID, 1.0, ceiling_agl=60.0, origin=ORIGIN), 3.0, 3.0, 0.0))


class PlanningService:
    """The routes' service, planning for real on the test city as daemon.Service does
    before it touches the link: the goal in map metres, then `prepare.prepare`."""

    def __init__(self, city: Path) -> None:
        self.map = maps.load(city)
        self.profile = default_profile()

    async def submit_goal(self, goal) -> dict:
        goal_m = goal.goal_m
        if goal_m is None:
            lat, lon, alt_rel = goal.goal_geodetic
            x, y, _ = maps.geodetic_to_enu(self.map, lat, lon, HOME[2])
            goal_m = (float(x), float(y), float(height_m(self.map, HOME, alt_rel)))
        state = VehicleState(url="test", flavour="px4", home=HOME, position=HOME,
                             relative_alt_m=0.0, battery=Battery(1.0, None, None), landed=True)
        request = UploadRequest(map_path="city.npz", goal_m=goal_m, speed=goal.speed,
                                         end=goal.end)
        prepared = prepare(self.map, self.profile, state, request)
        return {"goal_id": "g000001", "mission_id": "m000001", "started": False,
                "summary": {"energy_j": round(prepared.energy_j, 1)}}

    def status(self) -> dict:
        return {"link": {"up": False}, "vehicle": {}, "battery": {}, "mission": {}, "map": {}}

    def missions(self) -> list:
        return []

    def mission(self, mission_id: str):
        return None

    async def start_mission(self, mission_id: str) -> dict:
        return {}

    async def clear_mission(self) -> dict:
        return {}


async def _raw(server: TestServer, request: bytes) -> tuple[int, dict]:
    """Send exact bytes (bad UTF-8 headers included) and read the JSON answer."""
    reader, writer = await asyncio.open_connection(server.host, server.port)
    writer.write(request)
    await writer.drain()
    answer = await reader.read()
    writer.close()
    head, _, body = answer.partition(b"\r\n\r\n")
    status = int(head.split(b" ", 2)[1])
    return status, json.loads(body) if body.strip() else {}


def http(method: str, path: str, body: bytes = b"", headers: bytes = b"") -> bytes:
    return (f"{method} {path} HTTP/1.1\r\nHost: test\r\nConnection: close\r\n"
            f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n").encode() \
        + headers + b"\r\n" + body


def serve(app, requests: list[bytes]) -> list[tuple[int, dict]]:
    async def main():
        server = TestServer(app)
        await server.start_server()
        try:
            return [await _raw(server, request) for request in requests]
        finally:
            await server.close()

    return asyncio.run(main())


JSON_EXTREMES = ["0", "-1", "NaN", "Infinity", "-Infinity", "1e300", "-1e300", "1e400",
                 "1" * 400, "-" + "1" * 400, "1" * 5000, '"text"', "true", "null", "[]", "{}",
                 "[" * 8000 + "]" * 8000]


def goal_bodies() -> list[tuple[bytes, set[int]]]:
    cases: list[tuple[bytes, set[int]]] = []
    for index in range(3):
        for value in JSON_EXTREMES:
            parts = ["57.5", "20.5", "4.5"]
            parts[index] = value
            allowed = {200, 422} if value in ("0", "-1") else {400}
            cases.append((f'{{"goal": [{", ".join(parts)}]}}'.encode(), allowed))
    for key in ("lat", "lon", "alt_rel"):
        for value in JSON_EXTREMES:
            parts = {"lat": "47.3978", "lon": "8.5457", "alt_rel": "10"}
            parts[key] = value
            text = ", ".join(f'"{k}": {v}' for k, v in parts.items())
            allowed = {200, 422} if value in ("0", "-1") else {400}
            cases.append((f'{{"goal": {{{text}}}}}'.encode(), allowed))
    for key, values in (("speed", JSON_EXTREMES + ['"fast"', "1e-300", "151"]),
                        ("end", JSON_EXTREMES + ['"hover"', '"' + "x" * 10000 + '"']),
                        ("start_mission", JSON_EXTREMES + ['"yes"', "1"])):
        for value in values:
            # A speed below the profile's is the planner's refusal (422); true is a flag.
            allowed = ({422} if value == "1e-300" else
                       {200} if (key, value) == ("start_mission", "true") else {400})
            cases.append((f'{{"goal": [57.5, 20.5, 4.5], "{key}": {value}}}'.encode(), allowed))
    cases += [
        (b"[" * 8000 + b"]" * 8000, {400}),
        (b'{"a": ' * 2000 + b"1" + b"}" * 2000, {400}),
        (b"1" * 5000, {400}),
        (b"\xff\xfe\xfa", {400}),
        (b'{"goal": "\xff"}', {400}),
        (b"", {400}),
        (b"null", {400}),
        (b'"text"', {400}),
        (b"{" + b'"' + b"k" * 10000 + b'": 1}', {400}),
        (b'{"goal": [57.5, 20.5, 4.5], "pad": "' + b"x" * MAX_BODY_BYTES + b'"}', {413}),
        (b'{"goal": [57.5, 20.5, 4.5]}', {200}),
        (b'{"goal": [700, 700, 30]}', {422}),
        (b'{"goal": [99999, -99999, 9999]}', {422}),
        (b'{"goal": {"lat": -90, "lon": 180, "alt_rel": 9999}}', {422}),
    ]
    return cases


def assert_error_sentence(status: int, body: dict) -> None:
    assert set(body) == {"error"}, body
    sentence = body["error"]
    assert sentence.endswith(".") and "\n" not in sentence and len(sentence) < 400, sentence


@strict
def test_every_goal_field_extreme_is_4xx_never_500(city):
    cases = goal_bodies()
    answers = serve(make_app(PlanningService(city)),
                    [http("POST", "/v1/goals", body) for body, _ in cases])
    for (body, allowed), (status, answer) in zip(cases, answers, strict=True):
        assert status in allowed, (body[:80], status, answer)
        if status != 200:
            assert_error_sentence(status, answer)
    by_body = {body: answer for (body, _), (_, answer) in zip(cases, answers, strict=True)}
    assert "goal" in by_body[b'{"goal": [700, 700, 30]}']["error"]
    assert "start" not in by_body[b'{"goal": [700, 700, 30]}']["error"]


@strict
def test_other_routes_and_the_token_header_at_the_edges(city):
    token = "t" * 32
    deep = b"[" * 8000 + b"]" * 8000
    cases = [
        (http("GET", "/v1/status"), {401}),
        (http("GET", "/v1/status", headers="Authorization: Bearer é\r\n".encode()), {401}),
        (http("GET", "/v1/status", headers=b"Authorization: Bearer \xe9\xff\r\n"), {401}),
        (http("GET", "/v1/status", headers=b"Authorization: \xff\r\n"), {401}),
        (http("GET", "/v1/status", headers=b"Authorization: Bearer " + b"t" * 5000 + b"\r\n"),
         {401}),
        (http("GET", "/v1/status", headers=f"Authorization: Bearer {token}\r\n".encode()), {200}),
    ]
    auth = f"Authorization: Bearer {token}\r\n".encode()
    cases += [
        (http("GET", "/v1/missions/" + "x" * 2000, headers=auth), {404}),
        (http("GET", "/v1/missions/%ff%fe", headers=auth), {404}),
        (http("POST", "/v1/missions/m000001/start", deep, headers=auth), {400}),
        (http("POST", "/v1/missions/m000001/start", b"1" * 5000, headers=auth), {400}),
        (http("POST", "/v1/missions/m000001/start", b"\xff", headers=auth), {400}),
        (http("POST", "/v1/missions/m000001/start", b"{}", headers=auth), {404}),
        (http("POST", "/v1/goals", b'{"goal": [1e400, 0, 0]}', headers=auth), {400}),
        (http("PUT", "/v1/goals", headers=auth), {405}),
        (http("DELETE", "/v1/mission", headers=auth), {200}),
    ]
    answers = serve(make_app(PlanningService(city), token=token), [r for r, _ in cases])
    for (request, allowed), (status, answer) in zip(cases, answers, strict=True):
        assert status in allowed, (request[:60], status, answer)
        if status >= 400:
            assert_error_sentence(status, answer)
