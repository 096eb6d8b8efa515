"""Start the real SITL autopilots of ../shared (ArduCopter SITL, PX4 with SIH) for tests and
benchmarks: each in its own scratch directory, on free ports, stopped by its PID.

    with start_arducopter(tmp_path, home) as sitl:   # or start_px4(...)
        ...  # MAVSDK / ecoflight-upload --connect sitl.url

Where the binaries are: $ECOFLIGHT_ARDUCOPTER (the arducopter binary) and
$ECOFLIGHT_PX4 (the PX4 directory with bin/ and etc/), else ../shared/ardupilot/
and ../shared/px4/ beside the project. `missing()` says in one line what is
absent, for a skip.

PX4's bin/px4-* module links arrive in ../shared as plain files (the copy
flattened the symlinks), so PX4 is started from a private tree in the scratch
directory: the px4 binary copied, the px4-* names linked to it again, etc/
linked to ../shared.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SPEEDUP = 5  # reliable on 2 cores (../shared/ardupilot/README.md)
CITY = ROOT / "missions" / "city.npz"
HOME_LOCAL_M = (4.5, 4.5)  # a cell centre on open ground in the bundled city's south-west corner


def home_of(city_path: Path = CITY) -> tuple[float, float, float]:
    """(lat, lon, alt AMSL) of HOME_LOCAL_M on the map's ground."""
    import pymap3d

    from ecoflight_companion import maps

    city = maps.load(city_path)
    lat, lon, alt = pymap3d.enu2geodetic(*HOME_LOCAL_M, 0.0, *city.origin)
    return float(lat), float(lon), float(alt)


def arducopter_binary() -> Path:
    return Path(os.environ.get("ECOFLIGHT_ARDUCOPTER",
                               ROOT.parent / "shared" / "ardupilot" / "arducopter"))


def px4_dir() -> Path:
    return Path(os.environ.get("ECOFLIGHT_PX4", ROOT.parent / "shared" / "px4"))


def missing(flavour: str) -> str | None:
    """Why the SITL of `flavour` cannot run here (one line), or None if it can."""
    if flavour == "ardupilot":
        binary = arducopter_binary()
        return None if os.access(binary, os.X_OK) else (
            f"no ArduCopter SITL at {binary} (set ECOFLIGHT_ARDUCOPTER)")
    binary = px4_dir() / "bin" / "px4"
    return None if os.access(binary, os.X_OK) else (
        f"no PX4 SITL at {binary} (set ECOFLIGHT_PX4 to the directory with bin/px4)")


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _tcp_free(port: int) -> bool:
    with socket.socket() as probe:
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@dataclass
class RunningSITL:
    """One started SITL: where MAVSDK listens for it, its home, its process."""

    flavour: str
    url: str
    home: tuple[float, float, float]
    workdir: Path
    process: subprocess.Popen
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:]

    def stop(self) -> None:
        """SIGTERM to its PID (the README's way), SIGKILL if it does not end in 10 s."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def _params_file(workdir: Path, params: Mapping[str, float]) -> Path:
    path = workdir / "test.parm"
    path.write_text("".join(f"{name} {value}\n" for name, value in params.items()))
    return path


@contextlib.contextmanager
def start_arducopter(workdir: Path, home: tuple[float, float, float],
                     params: Mapping[str, float] | None = None) -> Iterator[RunningSITL]:
    """ArduCopter SITL at `home` (lat, lon, alt AMSL) sending MAVLink to a free UDP port.

    params override copter.parm (an extra --defaults file).
    """
    workdir.mkdir(parents=True, exist_ok=True)
    instance = next(n for n in range(1, 30)
                    if all(_tcp_free(5760 + 10 * n + k) for k in range(4))
                    and all(_udp_free(5501 + 10 * n + k) for k in range(3)))
    port = _free_udp_port()
    defaults = str(arducopter_binary().parent / "copter.parm")
    if params:
        defaults += "," + str(_params_file(workdir, params))
    log_path = workdir / "arducopter.log"
    lat, lon, alt = home
    with log_path.open("w") as log:
        process = subprocess.Popen(
            [str(arducopter_binary()), "--model", "+", "--speedup", str(SPEEDUP),
             "-I", str(instance), "--wipe", "--defaults", defaults,
             "--home", f"{lat:.8f},{lon:.8f},{alt:.2f},0",
             "--serial0", f"udpclient:127.0.0.1:{port}"],
            cwd=workdir, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    sitl = RunningSITL("ardupilot", f"udpin://127.0.0.1:{port}", home, workdir, process,
                       log_path)
    try:
        yield sitl
    finally:
        sitl.stop()


def _px4_tree(workdir: Path) -> Path:
    """A private PX4 tree: bin/px4 copied, bin/px4-* linked to it, etc -> the shared etc."""
    source = px4_dir()
    root = workdir / "px4"
    (root / "bin").mkdir(parents=True, exist_ok=True)
    shutil.copy2(source / "bin" / "px4", root / "bin" / "px4")
    for entry in (source / "bin").iterdir():
        target = root / "bin" / entry.name
        if entry.name == "px4" or target.exists():
            continue
        if entry.suffix == ".sh":
            shutil.copy2(entry, target)
        else:
            target.symlink_to("px4")
    (root / "etc").symlink_to(source / "etc")
    return root


@contextlib.contextmanager
def start_px4(workdir: Path, home: tuple[float, float, float],
              params: Mapping[str, float] | None = None) -> Iterator[RunningSITL]:
    """PX4 SITL with SIH (airframe 10040) at `home`, its API link on a free instance's port.

    PX4 sends its API link to UDP 14540 + instance; the instance is the first
    whose ports are free. Its socket and lock go to a private TMPDIR.
    """
    workdir.mkdir(parents=True, exist_ok=True)
    instance = next(n for n in range(0, 10)
                    if all(_udp_free(p + n) for p in (14540, 14580, 18570, 14280, 13030,
                                                      19450)))
    root = _px4_tree(workdir)
    tmp = workdir / "tmp"
    tmp.mkdir(exist_ok=True)
    lat, lon, alt = home
    env = {**os.environ, "TMPDIR": str(tmp), "PX4_SYS_AUTOSTART": "10040",
           "PX4_SIM_MODEL": "sihsim_quadx", "PX4_HOME_LAT": f"{lat:.8f}",
           "PX4_HOME_LON": f"{lon:.8f}", "PX4_HOME_ALT": f"{alt:.2f}",
           "PX4_PARAM_SDLOG_MODE": "-1", "PX4_SIM_SPEED_FACTOR": str(SPEEDUP),
           **{f"PX4_PARAM_{name}": str(value) for name, value in (params or {}).items()}}
    log_path = workdir / "px4.log"
    with log_path.open("w") as log:
        process = subprocess.Popen(
            [str(root / "bin" / "px4"), "-i", str(instance), "-d",
             "-s", str(root / "etc" / "init.d-posix" / "rcS"), "-w", str(workdir / "w"),
             str(root / "etc")],
            cwd=workdir, env=env, stdout=log, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL)
    sitl = RunningSITL("px4", f"udpin://127.0.0.1:{14540 + instance}", home, workdir,
                       process, log_path)
    try:
        yield sitl
    finally:
        sitl.stop()


STARTERS = {"ardupilot": start_arducopter, "px4": start_px4}
