"""Load check of ecoflight-daemon: concurrent GET /v1/status served while a plan runs.

Starts the mock autopilot (in this process) and the real daemon (a subprocess)
on missions/city.npz, then for each phase keeps N clients asking GET
/v1/status back to back, and prints requests per second and latencies:

- idle: nothing else happening;
- planning: while one POST /v1/goals plans corner to corner across the
  city, uploads and verifies (the planner runs in the daemon's worker
  process, so the event loop keeps answering).

Usage: python benchmarks/daemon_load.py [--clients N] [--idle-s S]
       (prints figures; no assertions)
"""

import argparse
import asyncio
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import aiohttp

from ecoflight_companion import maps
from sitl_mock import MockAutopilot, free_udp_port

CITY = Path(__file__).resolve().parent.parent / "missions" / "city.npz"
HOME_M = (5.5, 5.5)
GOAL_M = [590.5, 590.5, 40.5]


def _free_tcp_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


async def _hammer(session: aiohttp.ClientSession, url: str, clients: int,
                  stop: asyncio.Event) -> list[float]:
    """Latencies (s) of status requests made by `clients` loops until `stop`."""
    latencies: list[float] = []

    async def client() -> None:
        while not stop.is_set():
            t0 = time.perf_counter()
            async with session.get(url) as response:
                await response.read()
                if response.status != 200:
                    raise RuntimeError(f"status answered {response.status}")
            latencies.append(time.perf_counter() - t0)

    await asyncio.gather(*(client() for _ in range(clients)))
    return latencies


def _report(phase: str, latencies: list[float], seconds: float) -> None:
    ms = sorted(1000 * v for v in latencies)
    p95 = ms[int(0.95 * (len(ms) - 1))]
    print(f"{phase:9s} {len(ms):6d} requests in {seconds:5.1f} s = {len(ms) / seconds:7.0f} /s, "
          f"latency p50 {statistics.median(ms):6.1f} ms, p95 {p95:6.1f} ms, max {ms[-1]:6.1f} ms")


async def _run(base: str, clients: int, idle_s: float) -> None:
    connector = aiohttp.TCPConnector(limit=clients + 1)  # one more for the POST
    async with aiohttp.ClientSession(connector=connector) as session:
        while True:  # until the link is up
            try:
                async with session.get(base + "/v1/status") as response:
                    if (await response.json())["link"]["up"]:
                        break
            except aiohttp.ClientConnectionError:
                pass
            await asyncio.sleep(0.2)
        stop = asyncio.Event()
        t0 = time.perf_counter()
        load = asyncio.create_task(_hammer(session, base + "/v1/status", clients, stop))
        await asyncio.sleep(idle_s)
        stop.set()
        _report("idle", await load, time.perf_counter() - t0)

        stop = asyncio.Event()
        t0 = time.perf_counter()
        load = asyncio.create_task(_hammer(session, base + "/v1/status", clients, stop))
        async with session.post(base + "/v1/goals", json={"goal": GOAL_M}) as response:
            answer = await response.json()
        seconds = time.perf_counter() - t0
        stop.set()
        _report("planning", await load, seconds)
        if response.status != 200:
            print(f"the goal was refused ({response.status}): {answer['error']}")
            return
        s = answer["summary"]
        print(f"the goal: {s['distance_m']:.0f} m, {s['energy_wh']:.2f} Wh, planning "
              f"{s['planning_ms']:.0f} ms in the worker, POST answered in {seconds:.2f} s "
              f"(plan + upload + verify of {s['mission_items']} items)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=20, help="concurrent clients (20)")
    parser.add_argument("--idle-s", type=float, default=3.0, help="idle phase length (3 s)")
    args = parser.parse_args()
    city = maps.load(CITY)
    home = maps.enu_to_geodetic(city, *HOME_M, 0.0)
    port, http_port = free_udp_port(), _free_tcp_port()
    with tempfile.TemporaryDirectory() as state, \
            MockAutopilot(("127.0.0.1", port), speedup=20.0, home=home):
        daemon = subprocess.Popen(
            [sys.executable, "-m", "ecoflight_companion.cli.daemon", "--connect",
             f"udpin://127.0.0.1:{port}", "--map", str(CITY), "--listen",
             f"127.0.0.1:{http_port}", "--state-dir", state, "--log-level", "WARNING"])
        try:
            print(f"map {CITY.name}: {city.nx} x {city.ny} x {city.nz} voxels; "
                  f"{args.clients} concurrent status clients")
            asyncio.run(_run(f"http://127.0.0.1:{http_port}", args.clients, args.idle_s))
        finally:
            daemon.terminate()
            daemon.wait(timeout=20)


if __name__ == "__main__":
    main()
