"""Mission upload/download time through MAVSDK 4.x against sitl_mock, by packet loss.

Run: .venv/bin/python benchmarks/mission_transfer.py [ITEMS] [LOSS ...]
Prints, per loss, the seconds and whole-transfer attempts an upload and a
download took (a transfer that times out is repeated, as a link layer would).
"""

import asyncio
import sys
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync, MissionRawError

from sitl_mock import DEFAULT_HOME, MockAutopilot, free_udp_port


def items(count: int) -> list[MissionItem]:
    lat, lon = int(DEFAULT_HOME[0] * 1e7), int(DEFAULT_HOME[1] * 1e7)
    return [MissionItem(i, 6, 16, int(i == 0), 1, 0.0, 2.0, 0.0, 0.0, lat + 10 * i, lon, 20.0, 0)
            for i in range(count)]


async def timed(action, attempts: int = 10) -> tuple[float, int]:
    start = time.monotonic()
    for attempt in range(1, attempts + 1):
        try:
            await action()
            return time.monotonic() - start, attempt
        except MissionRawError:
            continue
    return float("nan"), attempts


async def measure(count: int, loss: float, seed: int = 1) -> None:
    port = free_udp_port()
    with MockAutopilot(("127.0.0.1", port), seed=seed) as mock:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            missions = MissionRawAsync(await mavsdk.first_autopilot(timeout_s=10))
            mock.set_faults(loss=loss)
            up_s, up_n = await timed(lambda: missions.upload_mission(items(count)))
            down_s, down_n = await timed(missions.download_mission)
    print(f"{count} items, loss {loss:.0%} both ways: upload {up_s:6.1f} s ({up_n} attempts), "
          f"download {down_s:6.1f} s ({down_n} attempts)", flush=True)


def main() -> None:
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    for loss in [float(x) for x in sys.argv[2:]] or [0.0, 0.1, 0.2]:
        asyncio.run(measure(count, loss))


if __name__ == "__main__":
    main()
