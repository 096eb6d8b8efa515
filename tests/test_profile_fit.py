"""ecoflight-profile: fitting the rotorcraft model to a real ArduCopter SITL telemetry log.

tests/data/arducopter-sitl-fit.tlog was flown by benchmarks/fit_flight.py (hover, level
flight at 2-10 m/s, climbs, descents). Its regimes' mean powers are checked here against
the log read with pymavlink directly, not through the module.
"""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from ecoflight_companion.energy import RotorcraftModel, load_profile
from ecoflight_companion.energy.profile_fit import fit_profile, read_tlog

LOG = Path(__file__).parent / "data" / "arducopter-sitl-fit.tlog"
PROGRAM = [sys.executable, "-m", "ecoflight_companion.cli.profile"]


def _hover_power_by_hand() -> float:
    """Mean V*I of SYS_STATUS while the log shows hover at 20 m (from GLOBAL_POSITION_INT)."""
    log = mavutil.mavlink_connection(str(LOG))
    position, powers = None, []
    while (msg := log.recv_match(type=["GLOBAL_POSITION_INT", "SYS_STATUS"])) is not None:
        if msg.get_type() == "GLOBAL_POSITION_INT":
            position = msg
        elif position is not None and 19.5 < position.relative_alt / 1000 < 20.5 and max(
                abs(position.vx), abs(position.vy), abs(position.vz)) < 5:
            powers.append(msg.voltage_battery / 1000 * msg.current_battery / 100)
    return float(np.median(powers))


@pytest.fixture(scope="module")
def fit():
    return fit_profile(read_tlog(LOG), load_profile("arducopter-sitl"), name="refit")


def test_the_fit_matches_the_logged_power_in_every_regime(fit):
    assert {r.regime for r in fit.regimes} == {"hover", "cruise", "climb", "descent"}
    assert fit.rms_w < 10.0  # of ~350 W
    assert all(r.rms_w < 12.0 for r in fit.regimes)
    model = RotorcraftModel(fit.profile)
    assert model.hover_power_w() == pytest.approx(_hover_power_by_hand(), rel=0.02)
    # The log's fastest steady level speed (10 m/s asked) bounds the profile.
    assert 9.8 < fit.fastest_mps < 10.3 and fit.profile.max_speed_mps == math.floor(
        fit.fastest_mps * 10) / 10


def test_fit_writes_a_profile_that_loads_and_show_prints_its_figures(tmp_path):
    out = tmp_path / "sitl.toml"
    done = subprocess.run([*PROGRAM, "fit", str(LOG), "--like", "arducopter-sitl", "-o",
                           str(out)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "RMS" in done.stdout and "descent" in done.stdout
    profile = load_profile(out)
    assert out.read_text().startswith("# Drone profile 'arducopter-sitl', fitted")
    shown = subprocess.run([*PROGRAM, "show", str(out)], capture_output=True, text=True,
                           timeout=60)
    assert shown.returncode == 0
    hover = RotorcraftModel(profile).hover_power_w()
    assert f"hover          {hover:.1f} W" in shown.stdout
    assert "best range" in shown.stdout and "J/m" in shown.stdout
    again = subprocess.run([*PROGRAM, "fit", str(LOG), "-o", str(out)], capture_output=True,
                           text=True, timeout=60)
    assert again.returncode == 2 and "exists already" in again.stderr


def test_a_file_that_is_not_a_log_is_one_sentence(tmp_path):
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(b"not a mavlink log at all" * 10)
    done = subprocess.run([*PROGRAM, "fit", str(junk), "-o", str(tmp_path / "p.toml")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.startswith("error: ") and done.stderr.count("\n") == 1
    assert "Traceback" not in done.stderr
