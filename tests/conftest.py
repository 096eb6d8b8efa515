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
"""

import contextlib
import subprocess
import sys
from collections.abc import AsyncIterator, Callable, Iterator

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
