"""Shared test fixtures: the mock autopilot on a free UDP port, and a MAVSDK client for it.

Fixtures (use them from any test module):

``mock_factory``
    ``mock_factory(flavour="px4", speedup=20.0, **kwargs) -> MockAutopilot``: starts a
    `sitl_mock.MockAutopilot` sending to a fresh free port on 127.0.0.1 and stops it
    when the test ends. Keyword arguments go to MockAutopilot (home, sysid, seed,
    faults=sitl_mock.Faults(...), track_path, ...). The port MAVSDK must listen on is
    ``mock.out[1]``; the URL to give MAVSDK is ``mock.mavsdk_url``
    (``udpin://127.0.0.1:PORT``). Change faults during a test with
    ``mock.set_faults(loss=0.2)``; read the true state with ``mock.snapshot()`` and
    the stored plan with ``mock.mission_items()``.
``px4_mock`` / ``ardupilot_mock``
    One started mock of that flavour (speedup 20).
``mock_process``
    ``mock_process(*cli_args) -> (subprocess.Popen, port)``: runs the real
    ``sitl-mock`` program (``--out udp:127.0.0.1:PORT`` is added) and terminates it
    at teardown; for tests of programs that expect an external autopilot.

``mavsdk_system``
    ``async with mavsdk_system(port) as system:`` a MAVSDK 4.x `System` connected
    to the mock listening on ``port`` (fails the test if none appears in 10 s).

``descendants``
    ``descendants(pid) -> dict[(pid, start_ticks), (state, command line)]``: every
    process below ``pid`` now, read from /proc (Linux; the test is skipped elsewhere).
``no_stray_processes``
    Module scope (``pytestmark = pytest.mark.usefixtures("no_stray_processes")``):
    makes this pytest process the child subreaper, so that a process orphaned by
    anything the module starts (a killed daemon's planning worker, say) is adopted
    here instead of by init, and fails the module if any such process is still
    alive at its end (the survivors are killed, then listed).
"""

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path

import pytest

from sitl_mock import MockAutopilot, free_udp_port


@pytest.fixture
def mock_factory() -> Iterator[Callable[..., MockAutopilot]]:
    mocks: list[MockAutopilot] = []

    def start(flavour: str = "px4", speedup: float = 20.0, **kwargs) -> MockAutopilot:
        mock = MockAutopilot(("127.0.0.1", free_udp_port()), flavour=flavour,
                             speedup=speedup, **kwargs)
        mocks.append(mock)
        return mock.start()

    yield start
    for mock in mocks:
        mock.stop()


@pytest.fixture
def px4_mock(mock_factory) -> MockAutopilot:
    return mock_factory("px4")


@pytest.fixture
def ardupilot_mock(mock_factory) -> MockAutopilot:
    return mock_factory("ardupilot")


@pytest.fixture
def mock_process() -> Iterator[Callable[..., tuple[subprocess.Popen, int]]]:
    procs: list[subprocess.Popen] = []

    def start(*args: str) -> tuple[subprocess.Popen, int]:
        port = free_udp_port()
        proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_mock", "--out", f"udp:127.0.0.1:{port}", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(proc)
        return proc, port

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def mavsdk_system() -> Callable[[int], contextlib.AbstractAsyncContextManager]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    @contextlib.asynccontextmanager
    async def connect(port: int, timeout_s: float = 10.0) -> AsyncIterator[object]:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mavsdk.first_autopilot(timeout_s=timeout_s)
            if system is None:
                pytest.fail(f"no autopilot appeared on udp port {port} within {timeout_s} s")
            yield system

    return connect


# ---------------------------------------------------------------- processes left behind

_PR_SET_CHILD_SUBREAPER, _PR_GET_CHILD_SUBREAPER = 36, 37  # <linux/prctl.h>


def _processes() -> dict[int, tuple[int, int, str, str]]:
    """pid -> (parent pid, start time in clock ticks, state letter, command line)."""
    table = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            stat = Path(entry.path, "stat").read_text()
            command = Path(entry.path, "cmdline").read_bytes()
        except OSError:  # ended while we looked
            continue
        # "pid (comm) state ppid ... starttime(22) ...": comm may hold spaces and parentheses
        fields = stat[stat.rindex(")") + 2:].split()
        table[int(entry.name)] = (int(fields[1]), int(fields[19]), fields[0],
                                  command.replace(b"\0", b" ").decode(errors="replace").strip())
    return table


def _descendants(root: int) -> dict[tuple[int, int], tuple[str, str]]:
    table = _processes()
    below, todo = {}, [root]
    while todo:
        parent = todo.pop()
        for pid, (ppid, started, state, command) in table.items():
            if ppid == parent:
                below[(pid, started)] = (state, command)
                todo.append(pid)
    return below


@pytest.fixture
def descendants() -> Callable[[int], dict[tuple[int, int], tuple[str, str]]]:
    if not sys.platform.startswith("linux"):
        pytest.skip("reads the process tree from Linux's /proc")
    return _descendants


def _reap(pids) -> None:
    """Collect the exit status of those of `pids` that are finished children of ours."""
    for pid in pids:
        try:
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            pass


@pytest.fixture(scope="module")
def no_stray_processes() -> Iterator[None]:
    if not sys.platform.startswith("linux"):
        yield
        return
    libc = ctypes.CDLL(None, use_errno=True)
    was = ctypes.c_int(0)
    libc.prctl(_PR_GET_CHILD_SUBREAPER, ctypes.byref(was), 0, 0, 0)
    if libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
        pytest.fail(f"prctl(PR_SET_CHILD_SUBREAPER) failed: {os.strerror(ctypes.get_errno())}")
    before = set(_descendants(os.getpid()))
    try:
        yield
        deadline = time.monotonic() + 10.0  # a daemon's resource tracker ends just after it
        while True:
            found = {key: value for key, value in _descendants(os.getpid()).items()
                     if key not in before}
            _reap(pid for (pid, _), (state, _) in found.items() if state == "Z")
            alive = {key: value for key, value in found.items() if value[0] != "Z"}
            if not alive or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        if alive:
            for pid, _ in alive:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            time.sleep(0.5)
            _reap(pid for pid, _ in alive)
            listing = "\n".join(f"  pid {pid}: {command[:160]}"
                                 for (pid, _), (_, command) in sorted(alive.items()))
            pytest.fail(f"{len(alive)} process(es) started by this module outlived its tests "
                        f"(killed now):\n{listing}", pytrace=False)
    finally:
        libc.prctl(_PR_SET_CHILD_SUBREAPER, was.value, 0, 0, 0)
