"""Uploads cut short: kill -9 mid-transfer is repaired by the next start; SIGINT and SIGTERM
wait for the transfer to finish. The real ecoflight-upload program (a subprocess, so it
can be killed) against the mock autopilot, ArduPilot flavour (it writes items as they
arrive, so a transfer stopped half-way leaves a mixed mission).
"""

import dataclasses
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ecoflight_companion.vehicle.mission_transfer import compare_missions
from ecoflight_companion.vehicle.upload_intent import Intent, intent_path, pending_intents, write_intent
from sitl_mock import MockAutopilot, free_udp_port

from test_upload import city, held, hold, home_at, previous_mission  # noqa: F401  (a fixture)

pytestmark = pytest.mark.usefixtures("no_stray_processes")
GOAL = "110,70,15"


def _start(tmp_path: Path, url: str, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "ecoflight_companion.cli.upload", "--map",
         str(tmp_path / "city.npz"), "--goal", GOAL, "--connect", url, "--speed", "2",
         "--timeout", "10", "--out", str(out), "--json", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


MID_UPLOAD = re.compile(r"upload ([1-9]\d?)%")  # between the first and the last item


def wait_mid_upload(process: subprocess.Popen, timeout_s: float = 60.0) -> str:
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        line = process.stderr.readline()
        if not line and process.poll() is not None:
            break
        seen.append(line)
        if MID_UPLOAD.search(line):
            return line
    pytest.fail(f"ecoflight-upload was never mid-upload; it said: {''.join(seen)[-2000:]}")


@pytest.fixture
def slow_ardupilot(city, tmp_path):  # noqa: F811
    """An ArduPilot-flavoured mock holding a mission, each datagram 0.1 s late both ways
    (a transfer of a few dozen items takes seconds: long enough to cut)."""
    import shutil

    shutil.copy(city, tmp_path / "city.npz")
    mock = MockAutopilot(("127.0.0.1", free_udp_port()), flavour="ardupilot", speedup=20.0,
                         home=home_at(city, 3.0, 3.0))
    mock.start()
    hold(mock, previous_mission("ardupilot"))
    yield mock
    mock.stop()


def test_kill_9_mid_upload_is_repaired_by_the_next_start(slow_ardupilot, tmp_path):
    mock = slow_ardupilot
    before = held(mock)
    mock.set_faults(latency_s=0.15)
    out = tmp_path / "missions"
    out.mkdir()
    first = _start(tmp_path, mock.mavsdk_url, out / "cut.plan")
    wait_mid_upload(first)
    first.kill()
    first.wait()
    first.stdout.close()
    first.stderr.close()
    time.sleep(1.0)
    assert compare_missions(before, held(mock), "ardupilot"), (
        "the kill came too late or too early: the vehicle's mission did not change")
    assert pending_intents(out), "no upload record was left for the next start"
    mock.set_faults(latency_s=0.0)
    # The next start, with a dry run (it must not upload anything new): it repairs first.
    second = _start(tmp_path, mock.mavsdk_url, out / "next.plan", "--dry-run")
    stdout, stderr = second.communicate(timeout=120)
    assert second.returncode == 0, stderr
    summary = json.loads(stdout)
    assert any("cut short and left a mixed mission" in w for w in summary["warnings"]), summary
    assert not compare_missions(before, held(mock), "ardupilot")  # the previous, whole
    assert not pending_intents(out)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_mid_upload_waits_for_the_transfer_and_says_so(slow_ardupilot, tmp_path,
                                                                 sig):
    mock = slow_ardupilot
    mock.set_faults(latency_s=0.1)
    out = tmp_path / "missions"
    out.mkdir()
    process = _start(tmp_path, mock.mavsdk_url, out / "signalled.plan")
    wait_mid_upload(process)
    process.send_signal(sig)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("error: interrupted") and "finished first" in last, last
    assert "Traceback" not in stderr
    # The vehicle holds the new mission whole (the one in the written file) and no
    # record of an unfinished upload is left.
    written = json.loads((out / "signalled.plan").read_text())["mission"]["items"]
    assert len(mock.mission_items()) == len(written) + 1  # ArduPilot's home item 0
    assert not pending_intents(out)


def test_another_vehicles_record_is_left_alone_and_its_mission_never_put_here(
        slow_ardupilot, tmp_path):
    # Two vehicles, one missions directory: the record of an upload to the other vehicle,
    # cut short there, must not put that vehicle's previous mission on this one.
    mock = slow_ardupilot
    before = held(mock)
    out = tmp_path / "missions"
    out.mkdir()
    theirs = previous_mission("ardupilot")
    theirs = [dataclasses.replace(item, z=item.z + 7.0) if item.seq else item
              for item in theirs]
    record = intent_path(out / "other.plan")
    write_intent(record, Intent(url="udpin://127.0.0.1:14599", flavour="ardupilot",
                                new_items=tuple(theirs[:2]), previous_items=tuple(theirs),
                                new_plan=str(out / "other.plan"),
                                previous_plan=str(out / "other.backup.plan")))
    run = _start(tmp_path, mock.mavsdk_url, out / "next.plan", "--dry-run")
    stdout, stderr = run.communicate(timeout=120)
    assert run.returncode == 0, stderr
    warnings = json.loads(stdout)["warnings"]
    assert any(w.startswith(f"left the record {record}") for w in warnings), warnings
    assert not compare_missions(before, held(mock), "ardupilot")  # untouched
    assert pending_intents(out) == [record]  # kept for its own vehicle's next start
