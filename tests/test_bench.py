"""ecoflight-bench on a tiny configuration: files, resume, parallel runs, optimality."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from ecoflight_companion import maps
from ecoflight_companion.energy import energy_model
from ecoflight_companion.energy.flight_model import mission_flight
from ecoflight_companion.energy.vehicle_limits import profile_limits
from ecoflight_companion.planning.clearance import keepout
from ecoflight_companion.bench.judge import flown_track_clear
from ecoflight_companion.bench.report import lowest_share
from ecoflight_companion.bench.runner import RUN_FILE, TRIALS_FILE, read_trials
from ecoflight_companion.cli.bench import main
from ecoflight_companion.bench.trial import (
    RunConfig,
    TrialSpec,
    draw_endpoints,
    is_legal,
    make_city,
    run_trial,
    without_timings,
)

TINY = ["--densities", "0.3,0.75", "--speeds", "3,auto", "--trials", "2", "--size", "16x16x8",
        "--model", "both", "--seed", "7", "--quiet"]
TINY_COUNT = 2 * 2 * 2 * 2  # densities x speeds x models x trials


def bench(out: Path, *extra: str) -> int:
    return main([*TINY, "--out", str(out), *extra])


def contents(out: Path) -> list[dict]:
    records, _ = read_trials(out / TRIALS_FILE)
    return [without_timings(r) for r in records]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """One uninterrupted tiny run on a two-process pool."""
    out = tmp_path_factory.mktemp("reference")
    assert bench(out, "--workers", "2") == 0
    return out


def test_run_writes_trials_summary_and_figures(reference):
    records, _ = read_trials(reference / TRIALS_FILE)
    assert len(records) == TINY_COUNT
    assert {(r["model"], r["density"], r["speed"]) for r in records} == {
        (m, d, s) for m in ("paper", "rotorcraft") for d in (0.3, 0.75) for s in ("3", "auto")
    }
    assert json.loads((reference / RUN_FILE).read_text())["seed"] == 7
    summary = (reference / "summary.md").read_text()
    assert "## paper model, density 75%, 3 m/s (2 trials)" in summary
    assert "Rise and Traverse" in summary and "Direct (bound)" in summary
    for name in ("grid_paper", "grid_rotorcraft", "saving_paper", "saving_rotorcraft",
                 "example_city"):
        image = matplotlib.image.imread(reference / f"{name}.png")
        assert image.shape[0] > 200 and image.shape[1] > 200
        assert image.std() > 0.01  # not a blank canvas


def test_every_path_judged_and_legal(reference):
    records, _ = read_trials(reference / TRIALS_FILE)
    for record in records:
        for algorithm, entry in record["results"].items():
            assert entry["status"] == "ok", (algorithm, entry)
            points = np.asarray(entry["waypoints_m"])
            assert np.allclose(points[0], record["start_m"]) and np.allclose(
                points[-1], record["goal_m"])
            assert entry["energy_j"] > 0 and entry["length_m"] > 0
            if algorithm == "direct":
                assert entry["bound"] and entry["legal"] is None
            else:
                assert entry["legal"] is True, (algorithm, record["trial"])
                # where the planner says every segment and corner cut keeps clear, the
                # independent judge agrees
                claimed = not (entry["unresolved"].get("segments")
                               or entry["unresolved"].get("chords"))
                assert entry["track_clear"] is True or not claimed, (algorithm, record["trial"])
            if record["speed"] != "auto":
                assert entry["cruise_speed_mps"] == 3.0


def test_rotorcraft_energy_is_the_flight_model_of_the_waypoints(reference):
    model = energy_model("rotorcraft")
    limits = profile_limits(model.profile)
    records, _ = read_trials(reference / TRIALS_FILE)
    for record in (r for r in records if r["model"] == "rotorcraft"):
        for entry in record["results"].values():
            flight = mission_flight(np.asarray(entry["waypoints_m"]), entry["cruise_speed_mps"],
                                    limits, model)
            # the waypoints are stored rounded to the millimetre
            assert entry["energy_j"] == pytest.approx(flight.energy_j, rel=1e-4)
            assert entry["duration_s"] == pytest.approx(flight.duration_s, rel=1e-4)


def test_interrupted_then_resumed_equals_uninterrupted(reference, tmp_path):
    out = tmp_path / "parts"
    assert bench(out, "--workers", "1", "--max-trials", "5") == 0
    assert len(read_trials(out / TRIALS_FILE)[0]) == 5
    assert bench(out, "--workers", "1", "--resume", "--max-trials", "4") == 0
    # A run killed while writing leaves a torn last line: resume must drop it and go on.
    with (out / TRIALS_FILE).open("a") as file:
        file.write('{"model": "paper", "density": 0.3, "spe')
    assert bench(out, "--workers", "2", "--resume") == 0
    assert contents(out) == contents(reference)


def test_killed_process_resumes_to_the_same_file(reference, tmp_path):
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "ecoflight_companion.cli.bench", *TINY, "--out", str(out),
               "--workers", "1"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    trials = out / TRIALS_FILE
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        if trials.exists() and trials.read_bytes().count(b"\n") >= 2:
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    done = len(read_trials(trials)[0])
    assert 2 <= done < TINY_COUNT
    assert bench(out, "--workers", "1", "--resume") == 0
    assert contents(out) == contents(reference)


def test_existing_run_is_not_overwritten_and_resume_checks_identity(reference, capsys):
    assert bench(reference) == 2
    assert "--resume" in capsys.readouterr().err
    assert main([*TINY, "--out", str(reference), "--resume", "--seed", "8"]) == 2
    message = capsys.readouterr().err
    assert message.count("\n") == 1 and RUN_FILE in message


@pytest.mark.parametrize("option, value", [("--size", "16x16"), ("--speeds", "0,3"),
                                           ("--speeds", "3,40"),
                                           ("--densities", "1.5"), ("--algorithms", "dijkstra")])
def test_bad_options_are_one_sentence(tmp_path, capsys, option, value):
    assert main([*TINY, "--out", str(tmp_path), option, value]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert option in err or value.split(",")[-1] in err
    assert not (tmp_path / TRIALS_FILE).exists()


def test_trial_depends_only_on_seed_density_and_index():
    run = RunConfig(seed=3, size=(24, 24, 10))
    city = make_city(run, 0.5, 4)
    assert np.array_equal(city.heights, make_city(run, 0.5, 4).heights)
    assert not np.array_equal(city.heights, make_city(run, 0.5, 5).heights)
    assert not np.array_equal(city.heights, make_city(RunConfig(seed=4, size=(24, 24, 10)),
                                                      0.5, 4).heights)
    a = run_trial(TrialSpec(run, "paper", 0.5, "3", 4))
    b = run_trial(TrialSpec(run, "rotorcraft", 0.5, "auto", 4))
    assert a["start_m"] == b["start_m"] and a["goal_m"] == b["goal_m"]  # paired across speeds
    assert without_timings(a) == without_timings(run_trial(TrialSpec(run, "paper", 0.5, "3", 4)))


def test_endpoints_are_free_and_at_least_one_unit_above_the_obstacle_beneath():
    run = RunConfig(seed=1, size=(30, 30, 12))
    for trial in range(20):
        city = make_city(run, 0.75, trial)
        occupancy = maps.occupancy(city, clearance_m=run.clearance_m, margin_m=run.margin_m)
        start, goal, _ = draw_endpoints(city, occupancy, run, 0.75, trial)
        for point in (start, goal):
            ix, iy, iz = maps.enu_to_cell(city, *point)
            assert occupancy.is_free(ix, iy, iz)
            assert point[2] - city.heights[iy, ix] >= 1.0


def test_legality_judge_refuses_a_path_through_a_building():
    heights = np.zeros((5, 5), dtype=np.float32)
    heights[:, 2] = 10.0  # a wall across the map at x = 2, below a 12 m ceiling
    city = maps.ObstacleMap(heights, 1.0, ceiling_agl=12.0)
    occupancy = maps.occupancy(city, clearance_m=1.0, margin_m=0.0)
    through = np.array([[0, 2, 3], [1, 2, 3], [2, 2, 3], [3, 2, 3], [4, 2, 3]])
    over = np.array([[0, 2, 10], [1, 2, 11], [2, 2, 11], [3, 2, 11], [4, 2, 10]])

    def centres(cells):
        return np.column_stack(maps.cell_to_enu(city, *cells.T))

    assert not is_legal(city, occupancy, through, centres(through))
    assert is_legal(city, occupancy, over, centres(over))
    # a legal lattice path whose flown shortcut cuts through the wall is refused too
    assert not is_legal(city, occupancy, over, centres(over[[0, -1]]))
    assert not is_legal(city, occupancy, over, centres(over) + 0.25)  # not voxel centres


def test_dask_local_cluster_gives_the_same_results(reference, tmp_path):
    distributed = pytest.importorskip(
        "dask.distributed", reason="dask[distributed] (the 'cluster' extra) is not installed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        assert bench(tmp_path, "--scheduler", cluster.scheduler_address) == 0
    assert contents(tmp_path) == contents(reference)



# ----------------------------------------------------------------- the flown-track judge


def _block_city():
    heights = np.zeros((12, 12))
    heights[4:6, 4:6] = 8.0  # one building of 2 x 2 columns, 8 m tall
    return heights


def test_track_judge_refuses_a_corner_cut_over_a_roof_and_passes_one_around_it():
    heights = _block_city()
    rules = dict(acceptance_radius_m=2.0, clearance_m=1.0, margin_m=0.0)
    # both legs run along the building's outer faces, but the autopilot cuts the corner
    # at (3.5, 6.5) 2 m before it: inside the triangle, over the roof at 5 m
    hugging = [(3.5, 1.0, 5.0), (3.5, 6.5, 5.0), (9.0, 6.5, 5.0)]
    around = [(1.0, 1.0, 5.0), (1.0, 9.0, 5.0), (9.0, 9.0, 5.0)]
    assert flown_track_clear(heights, 1.0, [(3.5, 1.0, 5.0), (3.5, 6.5, 5.0)], **rules)
    assert not flown_track_clear(heights, 1.0, hugging, **rules)
    assert flown_track_clear(heights, 1.0, hugging, **{**rules, "acceptance_radius_m": 0.3})
    assert flown_track_clear(heights, 1.0, around, **rules)
    # above the roof by the clearance, the cut is clear; a hair lower, not
    assert flown_track_clear(heights, 1.0, [(x, y, 9.0) for x, y, _ in hugging], **rules)
    assert not flown_track_clear(heights, 1.0, [(x, y, 8.9) for x, y, _ in hugging], **rules)


def test_track_judge_keeps_the_margin_and_counts_a_shared_roof_edge_as_over_the_roof():
    heights = _block_city()
    rules = dict(acceptance_radius_m=2.0, clearance_m=1.0)
    # along the edge the building's two columns share: over the building, margin or not
    assert not flown_track_clear(heights, 1.0, [(5.0, 0.5, 5.0), (5.0, 11.5, 5.0)],
                                 margin_m=0.0, **rules)
    # along the outer face itself, touching it: not over it, so clear with no margin
    assert flown_track_clear(heights, 1.0, [(4.0, 0.5, 5.0), (4.0, 11.5, 5.0)], margin_m=0.0,
                             **rules)
    # half a metre from the face: clear with no margin, too near with 1 m of it
    face = [(3.5, 0.5, 5.0), (3.5, 11.5, 5.0)]
    assert flown_track_clear(heights, 1.0, face, margin_m=0.0, **rules)
    assert not flown_track_clear(heights, 1.0, face, margin_m=1.0, **rules)
    assert flown_track_clear(heights, 1.0, [(2.9, 0.5, 5.0), (2.9, 11.5, 5.0)], margin_m=1.0,
                             **rules)


def test_track_judge_never_fails_a_segment_the_planners_distance_rule_passes():
    """Against `clearance.Keepout` (exact) on random segments: the sampled judge may miss
    an intrusion thinner than its step, but never refuses a segment that is clear."""
    rng = np.random.default_rng(3)
    city = maps.random_city(30, 30, 12, 0.5, seed=4)
    disagree = 0
    for margin in (0.0, 1.0):
        rule = keepout(city, clearance_m=1.0, margin_m=margin)
        for _ in range(300):
            a, b = rng.uniform([0, 0, 0], [30, 30, 12], size=(2, 3))
            judged = flown_track_clear(city.heights, city.resolution, [a, b],
                                       acceptance_radius_m=2.0, clearance_m=1.0, margin_m=margin)
            exact = rule.segment_is_clear(a, b)
            assert judged or not exact, (margin, a, b)
            disagree += judged != exact
    assert disagree <= 6  # of 600: only intrusions thinner than the sampling step


def test_the_lowest_share_counts_only_rivals_whose_flight_keeps_clear():
    def record(eco: float, rival: float, rival_clear: bool, eco_clear: bool = True) -> dict:
        return {"results": {
            "ecoflight": {"status": "ok", "energy_j": eco, "legal": True,
                          "track_clear": eco_clear},
            "shortest": {"status": "ok", "energy_j": rival, "legal": True,
                         "track_clear": rival_clear}}}

    records = [record(10.0, 9.0, False), record(10.0, 11.0, True), record(10.0, 9.5, True)]
    assert lowest_share(records) == pytest.approx(2 / 3)
    assert lowest_share(records, clear_only=False) == pytest.approx(1 / 3)
    # EcoFlight's own flight must keep clear to count as lowest
    assert lowest_share([record(1.0, 2.0, True, eco_clear=False)]) == 0.0
