"""Does `ecoflight-upload` ever lose or half-replace a mission on a lossy link?

Runs the real program (a subprocess, as a person would) against the mock
autopilot (in this process, its own thread) with packet loss both ways, one
run per seed and flavour. Before each run the mock is given a previous
mission (over plain pymavlink, no loss); after it, the mission the mock holds
is read from the mock's own state (not through our link code) and classed:

- new: the planned mission (the .plan the program wrote), whole;
- old: the previous mission, whole;
- mixed: anything else with items in it (half-replaced);
- empty: nothing (the previous mission lost).

With the exit code, whether the program's last sentence told the truth
(exit 0 only with the new mission held; a failure never claims a restore
that did not happen, nor denies one that did), and the wall time.

    .venv/bin/python benchmarks/lossy_upload.py [--seeds 30] [--loss 0.3] \
        [--flavours ardupilot px4] [--timeout 10] [--jobs 1] [--out docs/results/lossy_upload]

Writes OUT.jsonl (one row per run) and OUT.md (the table and the medians).
"""

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]

from ecoflight_companion import maps  # noqa: E402
from ecoflight_companion.vehicle.mission_files import read_plan  # noqa: E402
from sitl_mock import Item, MockAutopilot, free_udp_port  # noqa: E402
from sitl_mock.mission_client import MissionClient, same_mission  # noqa: E402

CITY = ROOT / "missions" / "city.npz"
HOME_LOCAL_M = (4.5, 4.5)  # open ground in the bundled city's south-west corner
GOAL_M = (300.0, 300.0, 30.0)
CLASSES = ("new", "old", "mixed", "empty")


def previous_mission(home: tuple[float, float, float], home_slot: bool) -> list[Item]:
    """Three waypoints north of home, after home (ArduPilot) or a take-off (PX4)."""
    lat, lon, alt = (round(home[0] * 1e7), round(home[1] * 1e7), home[2])
    first = (Item(0, 0, 16, 1, 1, 0, 0, 0, 0, lat, lon, alt) if home_slot
             else Item(0, 6, 22, 1, 1, 0, 0, 0, 0, lat, lon, 10.0))
    return [first] + [Item(i, 6, 16, 0, 1, 0, 2, 0, 0, lat + 100 * i, lon, 20.0 + i)
                      for i in range(1, 4)]


def classify(held: list, new: list, old: list, home_slot: bool) -> str:
    if same_mission(held, new, home_slot=home_slot):
        return "new"
    if same_mission(held, old, home_slot=home_slot):
        return "old"
    return "empty" if len(held) <= (1 if home_slot else 0) else "mixed"


def truthful(outcome: str, code: int, last_line: str) -> bool:
    """The program's word matches the vehicle: exit 0 only with the new mission; a failure
    that says the previous mission is back (or 'could NOT' be put back) is right."""
    if code == 0:
        return outcome == "new"
    if "could NOT" in last_line:
        return outcome not in ("old", "new")
    if "previous mission" in last_line and ("put back" in last_line or "holds" in last_line):
        return outcome == "old"
    return outcome in ("old", "new")  # a failure before the upload changed nothing


def one_run(flavour: str, seed: int, loss: float, timeout_s: float, scratch: Path) -> dict:
    city = maps.load(CITY)
    home = tuple(maps.enu_to_geodetic(city, *HOME_LOCAL_M, maps.ground_at(city, *HOME_LOCAL_M)))
    home_slot = flavour == "ardupilot"
    with MockAutopilot(("127.0.0.1", free_udp_port()), flavour=flavour, home=home,
                       speedup=20.0, seed=seed) as mock:
        host, port = mock.local_address
        with MissionClient(f"udpout:{host}:{port}") as client:
            if home_slot:  # its item 0 is home: wait until it has one
                deadline = time.monotonic() + 10.0
                while not mock.mission_items() and time.monotonic() < deadline:
                    time.sleep(0.1)
            client.upload(previous_mission(home, home_slot))
        old = mock.mission_items()
        mock.set_faults(loss=loss)
        # A directory per run: the next start of the program repairs the interrupted
        # uploads it finds beside its files, which must be this vehicle's own.
        plan = scratch / f"{flavour}-{seed}" / "mission.plan"
        plan.parent.mkdir()
        started = time.perf_counter()
        done = subprocess.run(
            [sys.executable, "-m", "ecoflight_companion.cli.upload", "--map", str(CITY),
             "--goal", ",".join(map(str, GOAL_M)), "--connect", mock.mavsdk_url,
             "--timeout", str(timeout_s), "--out", str(plan), "--json"],
            capture_output=True, text=True, timeout=3600)
        wall_s = time.perf_counter() - started
        mock.set_faults(loss=0.0)
        time.sleep(0.5)  # a last datagram in flight lands
        held = mock.mission_items()
        stats = mock.stats
    new = list(read_plan(plan).items) if plan.exists() and plan.stat().st_size else []
    outcome = classify(held, new, old, home_slot)
    try:
        summary = json.loads(done.stdout)
    except ValueError:
        summary = {}  # a failure prints its sentence on stderr, no summary
    parts_s = {name: round(summary[f"{name}_ms"] / 1000.0, 2)
               for name in ("connect", "upload") if f"{name}_ms" in summary}
    lines = [line for line in done.stderr.strip().splitlines() if line.strip()]
    last = lines[-1] if lines else ""
    return {"flavour": flavour, "seed": seed, "loss": loss, "outcome": outcome,
            "exit": done.returncode, "truthful": truthful(outcome, done.returncode, last),
            "wall_s": round(wall_s, 2), **{f"{k}_s": v for k, v in parts_s.items()},
            "warnings": summary.get("warnings", []), "items_new": len(new), "items_held": len(held),
            "traceback": "Traceback" in done.stderr, "dropped": stats.dropped_in
            + stats.dropped_out, "last_line": last[:400]}


def _median(rows: list[dict], key: str) -> str:
    values = [r[key] for r in rows if key in r]
    return f"{statistics.median(values):.1f}" if values else "-"


def table(rows: list[dict], flavours: list[str]) -> str:
    head = ("| flavour | runs | new | old | mixed | empty | exit codes | untruthful | "
            "median wall s | max wall s | median connect s | median upload s |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    body = ""
    for flavour in flavours:
        mine = [r for r in rows if r["flavour"] == flavour]
        if not mine:
            continue
        counts = {c: sum(r["outcome"] == c for r in mine) for c in CLASSES}
        codes = {}
        for r in mine:
            codes[r["exit"]] = codes.get(r["exit"], 0) + 1
        walls = [r["wall_s"] for r in mine]
        body += (f"| {flavour} | {len(mine)} | " + " | ".join(str(counts[c]) for c in CLASSES)
                 + f" | {', '.join(f'{k}: {v}' for k, v in sorted(codes.items()))} | "
                 f"{sum(not r['truthful'] for r in mine)} | {statistics.median(walls):.1f} | "
                 f"{max(walls):.1f} | {_median(mine, 'connect_s')} | "
                 f"{_median(mine, 'upload_s')} |\n")
    return head + body


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--loss", type=float, default=0.3)
    parser.add_argument("--flavours", nargs="+", default=["ardupilot", "px4"])
    parser.add_argument("--timeout", type=float, default=10.0)
    parser.add_argument("--jobs", type=int, default=1,
                        help="runs at once (wall times grow with it on 2 cores)")
    parser.add_argument("--out", default=str(ROOT / "docs" / "results" / "lossy_upload"))
    args = parser.parse_args()

    runs = [(f, s) for f in args.flavours for s in range(args.first_seed,
                                                         args.first_seed + args.seeds)]
    rows = []
    with tempfile.TemporaryDirectory() as scratch, ThreadPoolExecutor(args.jobs) as pool, \
            tqdm(total=len(runs), unit="run", file=sys.stderr) as bar:
        futures = [pool.submit(one_run, f, s, args.loss, args.timeout, Path(scratch))
                   for f, s in runs]
        for future in futures:
            row = future.result()
            rows.append(row)
            bar.set_postfix_str(f"{row['flavour']} seed {row['seed']}: {row['outcome']}, "
                                f"exit {row['exit']}")
            bar.update()
    text = (f"ecoflight-upload against sitl_mock, {args.loss:.0%} loss both ways, "
            f"--timeout {args.timeout:g}, {args.seeds} seeds per flavour, {args.jobs} at once; "
            f"{CITY.name} from {HOME_LOCAL_M} to {GOAL_M}\n\n" + table(rows, args.flavours))
    bad = [r for r in rows if r["outcome"] in ("mixed", "empty") or not r["truthful"]
           or r["traceback"]]
    text += "\nruns to look at: " + (", ".join(
        f"{r['flavour']} seed {r['seed']} ({r['outcome']}, exit {r['exit']}: {r['last_line']!r})"
        for r in bad) or "none") + "\n"
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    out.with_suffix(".md").write_text(
        "# Lossy upload\n\nCommand: `.venv/bin/python benchmarks/lossy_upload.py "
        + " ".join(sys.argv[1:]) + "`\n\n" + text)


if __name__ == "__main__":
    main()
