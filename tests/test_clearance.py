"""Issue 15: flown segments and corner cuts keep the margin and clearance, proven by distance.

The judge here is independent of the planner: a brute-force geometric
distance in NumPy between each flown segment (and each corner's cut chord)
and every building column (the cell's square footprint from the ground up to
`heights[iy, ix]`). A part of the segment lower than top + clearance must stay
at least the margin away from the footprint horizontally: the least
horizontal distance is found by ternary search of that (convex) distance
along the part, for every column at once. Nothing of `waypoints` is used to
decide.
"""

from pathlib import Path

import numpy as np
import pytest

from ecoflight_companion import energy, maps
from ecoflight_companion.bench.judge import flown_lines
from ecoflight_companion.planning import ALGORITHMS, make_problem, plan
from ecoflight_companion.planning.clearance import keepout, segment_is_clear
from ecoflight_companion.planning.corners import COLLINEAR_DEG, corner_chord, is_collinear
from ecoflight_companion.planning.waypoints import simplify

CITY = Path(__file__).resolve().parents[1] / "missions" / "city.npz"
MODEL = energy.energy_model("rotorcraft")
RADIUS = 2.0
TOLERANCE_M = 1e-6  # of the judge (its search converges to ~1e-12 of a segment's length)


# ----------------------------------------------------------------- the independent judge


def columns(city):
    """Every cell as a column: x0, x1, y0, y1, top (float64 [ny*nx, 5])."""
    ny, nx = city.heights.shape
    iy, ix = (a.ravel() for a in np.mgrid[0:ny, 0:nx])
    r = city.resolution
    return np.column_stack([ix * r, (ix + 1) * r, iy * r, (iy + 1) * r,
                            city.heights.astype(np.float64).ravel()])


def _to_squares(px, py, boxes):
    dx = np.maximum(np.maximum(boxes[:, 0] - px, px - boxes[:, 1]), 0.0)
    dy = np.maximum(np.maximum(boxes[:, 2] - py, py - boxes[:, 3]), 0.0)
    return np.hypot(dx, dy)


def horizontal_gaps(a, b, boxes, margin, clearance):
    """Per column, the least horizontal distance from its footprint to the part of the
    segment a-b lower than its top + clearance (inf where no part is that low; columns
    surely farther than `margin` are left out)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    # Only columns that can matter: tall enough, and whose centre is near the segment's line.
    boxes = boxes[boxes[:, 4] + clearance > min(a[2], b[2])]
    centre = np.column_stack([(boxes[:, 0] + boxes[:, 1]) / 2, (boxes[:, 2] + boxes[:, 3]) / 2])
    half_diagonal = np.hypot(boxes[:, 1] - boxes[:, 0], boxes[:, 3] - boxes[:, 2]) / 2
    length2 = float(d[:2] @ d[:2])
    t = np.zeros(len(boxes)) if length2 == 0 else np.clip(
        (centre - a[:2]) @ d[:2] / length2, 0.0, 1.0)
    nearest = a[:2] + t[:, None] * d[:2]
    boxes = boxes[np.linalg.norm(centre - nearest, axis=1) < margin + half_diagonal + 1e-6]
    limit = boxes[:, 4] + clearance
    if d[2] == 0:
        low = a[2] < limit
        t0, t1 = np.where(low, 0.0, 1.0), np.where(low, 1.0, 0.0)
    elif d[2] > 0:
        t0, t1 = np.zeros(len(boxes)), np.clip((limit - a[2]) / d[2], 0.0, 1.0)
    else:
        t0, t1 = np.clip((limit - a[2]) / d[2], 0.0, 1.0), np.ones(len(boxes))
    some = t1 > t0
    gaps = np.full(len(boxes), np.inf)
    if not some.any():
        return gaps
    boxes, lo, hi = boxes[some], t0[some], t1[some]

    def f(t):
        return _to_squares(a[0] + t * d[0], a[1] + t * d[1], boxes)

    start, end = lo.copy(), hi.copy()
    for _ in range(100):  # the distance to a convex set is convex along a line
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        left = f(m1) <= f(m2)
        hi, lo = np.where(left, m2, hi), np.where(left, lo, m1)
    gaps[some] = np.minimum(f((lo + hi) / 2), np.minimum(f(start), f(end)))
    return gaps


def least_gap(a, b, boxes, margin, clearance):
    """The least horizontal gap of segment a-b to any column it passes lower than top +
    clearance, if it is below `margin` or near it (else at least that, or inf)."""
    gaps = horizontal_gaps(a, b, boxes, margin, clearance)
    return float(gaps.min()) if len(gaps) else np.inf


def worst_gap(waypoints_m, boxes, margin, clearance, radius=RADIUS):
    """The least gap over every leg and every corner chord of a flight."""
    return min((least_gap(a, b, boxes, margin, clearance) for a, b in
                flown_lines(waypoints_m, radius)), default=np.inf)


def assert_flight_keeps(result, city, margin, clearance, radius=RADIUS, boxes=None):
    boxes = columns(city) if boxes is None else boxes
    gap = worst_gap(result.waypoints_m, boxes, margin, clearance, radius)
    assert gap >= margin - TOLERANCE_M, (
        f"{result.algorithm}: a leg or corner cut passes {gap:.4f} m from a building "
        f"(margin {margin} m, clearance {clearance} m)")
    return gap


def centre(city, cell):
    return np.array(maps.cell_to_enu(city, *(int(c) for c in cell)), dtype=float)


# ----------------------------------------------------------------- the judge itself


def test_the_judge_measures_simple_distances():
    heights = np.zeros((10, 10), np.float32)
    heights[4, 4] = 10.0  # one column on [4, 5] x [4, 5]
    boxes = columns(maps.ObstacleMap(heights, 1.0, ceiling_agl=30.0))
    tall = boxes[boxes[:, 4] > 0]
    # passing beside it at 1.5 m, low
    assert least_gap((0, 6.5, 3), (9, 6.5, 3), tall, 5.0, 2.0) == pytest.approx(1.5)
    # passing its corner diagonally: nearest at the corner (5, 5), 1/sqrt(2) from x + y = 11
    assert least_gap((7, 4, 3), (4, 7, 3), tall, 5.0, 2.0) == pytest.approx(0.5 ** 0.5)
    # above top + clearance: no low part at all
    assert least_gap((0, 4.5, 12.5), (9, 4.5, 12.5), tall, 5.0, 2.0) == np.inf
    # climbing towards it: below 12 m (top + clearance) only up to x = 12/14 * 4
    assert least_gap((0, 4.5, 0.0), (4.0, 4.5, 14.0), tall, 5.0, 2.0) == pytest.approx(
        4.0 - 12.0 / 14.0 * 4.0, abs=1e-9)
    # through it
    assert least_gap((0, 4.5, 3), (9, 4.7, 3), tall, 5.0, 2.0) == 0.0


# ----------------------------------------------------------------- the issue's two cases


def issue_city_2m():
    """2 m cells; one tall building cell at (49, 1) beside the row the segment follows."""
    heights = np.zeros((10, 110), np.float32)
    heights[1, 49] = 30.0
    return maps.ObstacleMap(heights, 2.0, ceiling_agl=40.0)


def issue_city_5m_layers(roof=10.4):
    """1 m cells, 5 m layers; a low block whose roof lies just under a free layer's bottom."""
    heights = np.zeros((12, 40), np.float32)
    heights[4:8, 15:25] = roof
    return maps.ObstacleMap(heights, 1.0, vertical_resolution=5.0, ceiling_agl=40.0)


def test_issue_case_2m_cells_the_voxel_rule_passes_1_cm_from_a_building():
    city = issue_city_2m()
    occ = maps.occupancy(city, clearance_m=2.0, margin_m=1.0)
    a, b = (0, 0, 3), (100, 1, 3)
    assert segment_is_clear(occ, a, b)  # the voxel rule (voxel centres) calls it clear
    gap = least_gap(centre(city, a), centre(city, b), columns(city), 1.0, 2.0)
    assert gap == pytest.approx(0.01, abs=1e-4)  # yet it passes 1 cm from the building
    assert not keepout(city, 2.0, 1.0).segment_is_clear(centre(city, a), centre(city, b))


def test_issue_case_2m_cells_the_plan_keeps_the_margin():
    city = issue_city_2m()
    for speed in (4.0, 8.0, 12.0):
        result = plan(city, centre(city, (0, 0, 3)), centre(city, (100, 1, 3)), MODEL,
                      speed=speed, clearance_m=2.0, margin_m=1.0)
        assert assert_flight_keeps(result, city, 1.0, 2.0) >= 1.0 - TOLERANCE_M


@pytest.mark.parametrize("roof, cells, depth", [
    (10.4, ((3, 6, 0), (32, 6, 4)), 0.031),   # 3 cm over the roof's edge
    (10.5, ((2, 6, 0), (35, 6, 4)), -0.424),  # into the block's wall, 0.42 m under its roof
])
def test_issue_case_5m_layers_the_voxel_rule_passes_over_a_roof_by_centimetres(roof, cells,
                                                                                depth):
    city = issue_city_5m_layers(roof)
    occ = maps.occupancy(city, clearance_m=2.0, margin_m=0.0)
    a, b = (centre(city, c) for c in cells)
    assert segment_is_clear(occ, *cells)
    # the segment's height where it enters the footprint (x = 15), above the roof
    t = (15.0 - a[0]) / (b[0] - a[0])
    assert a[2] + t * (b[2] - a[2]) - roof == pytest.approx(depth, abs=1e-3)
    assert least_gap(a, b, columns(city), 1e-9, 2.0) == 0.0  # over the footprint, too low
    assert not keepout(city, 2.0, 0.0).segment_is_clear(a, b)


@pytest.mark.parametrize("margin", [0.0, 1.0])
def test_issue_case_5m_layers_the_plan_keeps_the_clearance(margin):
    city = issue_city_5m_layers(10.5)
    boxes = columns(city)
    for cells in (((2, 6, 0), (35, 6, 4)), ((3, 6, 0), (32, 6, 4)), ((1, 2, 1), (38, 9, 4))):
        a, b = (centre(city, c) for c in cells)
        for speed in (3.0, 8.0):
            result = plan(city, a, b, MODEL, speed=speed, clearance_m=2.0, margin_m=margin)
            if margin == 0.0:
                # no margin: nothing of the flight may be over a footprint lower than
                # top + clearance (to the judge's tolerance)
                for p, q in flown_lines(result.waypoints_m, RADIUS):
                    assert least_gap(p, q, boxes, 1e-9, 2.0 - TOLERANCE_M) > 0.0
            else:
                assert_flight_keeps(result, city, margin, 2.0, boxes=boxes)


# ----------------------------------------------------------------- the rule against the judge


def test_keepout_agrees_with_the_judge_on_random_segments():
    rng = np.random.default_rng(7)
    checked = 0
    for trial in range(16):
        res = float(rng.choice([0.5, 1.0, 2.0, 5.0]))
        vres = float(rng.choice([1.0, 2.0, 3.0, 5.0]))
        margin = float(rng.choice([0.5, 1.0, 2.0, 3.0]))
        clearance = float(rng.choice([1.0, 2.0, 5.0]))
        city = maps.random_city(24, 20, 8, 0.4, resolution=res, vertical_resolution=vres,
                                seed=trial, footprint_cells=(1, 4))
        rule, boxes = keepout(city, clearance, margin), columns(city)
        width, depth, _ = city.extent_m
        for _ in range(60):
            a = rng.uniform((0, 0, 0), (width, depth, 10 * vres))
            b = rng.uniform((0, 0, 0), (width, depth, 10 * vres))
            if rng.random() < 0.3:
                b[2] = a[2]
            gap = least_gap(a, b, boxes, margin, clearance)
            if abs(gap - margin) < 1e-6:
                continue  # on the boundary: either answer is right
            assert rule.segment_is_clear(a, b) == (gap >= margin), (res, vres, margin, a, b)
            checked += 1
    assert checked > 900


def test_keepout_passing_blocks_at_once_agrees_with_the_judge_on_long_sloped_segments():
    # Low roofs, a few towers: long segments, climbing or descending over them, pass whole
    # blocks of 8 and 64 columns a side at once where the part of them above the block is
    # high enough (`Keepout.block_tops`); the judge looks at every column.
    rng = np.random.default_rng(12)
    heights = np.where(rng.random((150, 170)) < 0.35, rng.uniform(2.0, 12.0, (150, 170)), 0.0)
    heights[rng.integers(0, 150, 10), rng.integers(0, 170, 10)] = 40.0
    city = maps.ObstacleMap(heights.astype(np.float32), 1.0, ceiling_agl=60.0)
    rule, boxes = keepout(city, 2.0, 1.0), columns(city)
    verdicts = []
    for _ in range(400):
        a = rng.uniform((0, 0, 0), (170, 150, 50))
        b = rng.uniform((0, 0, 0), (170, 150, 50))
        if np.hypot(*(b - a)[:2]) < 64:
            continue
        gap = least_gap(a, b, boxes, 1.0, 2.0)
        if abs(gap - 1.0) < 1e-6:
            continue  # on the boundary: either answer is right
        assert rule.segment_is_clear(a, b) == (gap >= 1.0), (a, b)
        verdicts.append(gap >= 1.0)
    assert 40 < sum(verdicts) < len(verdicts) - 40


def test_every_lattice_move_keeps_the_clearance_by_distance():
    """What the simplifier relies on: a legal lattice move passes the distance rule."""
    from ecoflight_companion.planning.lattice import MOVES

    rng = np.random.default_rng(3)
    for trial, (res, vres, margin, clearance) in enumerate(
            [(1.0, 1.0, 1.0, 2.0), (2.0, 5.0, 1.0, 2.0), (0.5, 1.0, 1.3, 1.1),
             (5.0, 2.0, 3.0, 4.0)]):
        city = maps.random_city(14, 12, 8, 0.45, resolution=res, vertical_resolution=vres,
                                seed=trial, footprint_cells=(1, 3))
        city = maps.ObstacleMap(city.heights, res, vertical_resolution=vres,
                                ceiling_agl=city.ceiling_agl + 3 * vres)
        occ, rule = maps.occupancy(city, clearance, margin), keepout(city, clearance, margin)
        boxes = columns(city)
        grid = np.meshgrid(np.arange(occ.nx), np.arange(occ.ny), np.arange(occ.nz),
                           indexing="ij")
        free = np.column_stack([g[occ.is_free(*grid)] for g in grid])
        for cell in free[rng.choice(len(free), 60, replace=False)]:
            for move in MOVES.astype(int):
                other = cell + move
                if not segment_is_clear(occ, cell, other):
                    continue
                a, b = centre(city, cell), centre(city, other)
                assert rule.segment_is_clear(a, b)
                assert least_gap(a, b, boxes, margin, clearance) >= margin - TOLERANCE_M


# ----------------------------------------------------------------- planned flights


def open_sky(city, extra_layers=4):
    return maps.ObstacleMap(city.heights, city.resolution,
                            vertical_resolution=city.vertical_resolution,
                            ceiling_agl=city.ceiling_agl + extra_layers * city.vertical_resolution)


def low_point(city, occ, x0, x1, y0, y1):
    """The centre of the lowest free voxel among columns [x0, x1) x [y0, y1)."""
    window = np.where(occ.max_free_iz >= occ.min_free_iz, occ.min_free_iz, 10**6)[y0:y1, x0:x1]
    iy, ix = np.unravel_index(np.argmin(window), window.shape)
    return centre(city, (ix + x0, iy + y0, window[iy, ix]))


# (resolution, vertical resolution, margin, clearance): 0.5-5 m cells, 1-5 m layers,
# 0.5-3 m margins, 1-5 m clearances, the issue's two settings among them.
SETTINGS = [
    (0.5, 1.0, 0.5, 1.0),
    (0.5, 0.5, 1.0, 2.0),
    (1.0, 1.0, 1.0, 2.0),
    (1.0, 2.0, 3.0, 1.0),
    (1.0, 5.0, 2.0, 2.0),
    (2.0, 1.0, 1.0, 2.0),
    (2.0, 4.0, 1.5, 3.0),
    (2.0, 5.0, 0.5, 5.0),
    (5.0, 5.0, 2.0, 2.0),
    (5.0, 3.0, 3.0, 4.0),
]


def metric_city(res, vres, seed, size_m=(120.0, 100.0), height_m=40.0, density=0.3,
                block_m=(6.0, 24.0)):
    """A random city of the same size in metres at any resolution: blocks 6-24 m wide,
    up to 40 m tall, with room above."""
    city = maps.random_city(int(size_m[0] / res), int(size_m[1] / res),
                            int(np.ceil(height_m / vres)), density, resolution=res,
                            vertical_resolution=vres, seed=seed,
                            footprint_cells=(max(1, int(block_m[0] / res)),
                                             max(1, int(block_m[1] / res))))
    return open_sky(city, int(np.ceil(8.0 / vres)))


def corner_ends(city, occ, reach_m=10.0):
    """(start, goal) pairs: the lowest free voxels near opposite corners, both diagonals."""
    nx, ny = city.nx, city.ny
    e = max(2, int(reach_m / city.resolution))
    return [(low_point(city, occ, 0, e, 0, e), low_point(city, occ, nx - e, nx, ny - e, ny)),
            (low_point(city, occ, 0, e, ny - e, ny), low_point(city, occ, nx - e, nx, 0, e))]


@pytest.mark.parametrize("res, vres, margin, clearance", SETTINGS)
def test_random_cities_every_leg_and_corner_cut_keeps_the_margin(res, vres, margin, clearance):
    aware = [a for a in ALGORITHMS if a != "direct"]
    for seed in range(2):
        city = metric_city(res, vres, seed)
        occ = maps.occupancy(city, clearance, margin)
        boxes = columns(city)
        for k, (start, goal) in enumerate(corner_ends(city, occ)):
            for speed in (5.0, 11.0):
                algorithm = aware[(seed * 4 + k * 2 + int(speed > 6)) % len(aware)]
                result = plan(city, start, goal, MODEL, algorithm=algorithm, speed=speed,
                              clearance_m=clearance, margin_m=margin)
                assert_flight_keeps(result, city, margin, clearance, boxes=boxes)
                assert result.unresolved["segments"] == 0
                assert result.unresolved["chords"] == 0, result.unresolved
                assert result.unresolved["close"] == 0, result.unresolved
                back = np.column_stack(maps.enu_to_cell(city, *result.waypoints_m.T))
                assert np.allclose(np.column_stack(maps.cell_to_enu(city, *back.T)),
                                   result.waypoints_m)  # still voxel centres
                for a, b in zip(back[:-1], back[1:], strict=False):
                    assert segment_is_clear(occ, a, b)  # and the voxel rule still holds


def test_a_turn_too_tight_for_the_acceptance_radius_is_planned_around():
    """Two 3 m streets meeting at a right angle between 25 m blocks, 1 m margin: the
    autopilot's 2 m corner cut cannot keep the margin in the turn, so the plan is made
    again on the widened lattice (`Problem.widened`) and goes over the blocks."""
    heights = np.full((60, 60), 25.0, np.float32)
    heights[10:13, 5:30] = 0.0   # an east-west street, y 10-13 m, 3 m wide
    heights[10:50, 27:30] = 0.0  # a north-south street, x 27-30 m, from it to the north
    city = maps.ObstacleMap(heights, 1.0, ceiling_agl=45.0)
    start, goal = (6.5, 11.5, 2.5), (28.5, 48.5, 2.5)
    boxes = columns(city)
    for speed in (4.0, 10.0):
        result = plan(city, start, goal, MODEL, speed=speed, clearance_m=2.0, margin_m=1.0)
        assert result.unresolved == {"segments": 0, "chords": 0, "close": 0, "collinear": 0}
        assert_flight_keeps(result, city, 1.0, 2.0, boxes=boxes)
        assert result.waypoints_m[:, 2].max() > 25.0  # over the blocks
        assert result.widened
    # with a radius small enough for the turn, the street is flown
    low = plan(city, start, goal, MODEL, speed=4.0, acceptance_radius_m=0.3)
    assert low.waypoints_m[:, 2].max() < 25.0 and not low.widened
    assert_flight_keeps(low, city, 1.0, 2.0, radius=0.3, boxes=boxes)


def test_every_algorithm_keeps_the_margin_with_a_larger_acceptance_radius():
    city = metric_city(1.0, 1.0, 11)
    occ = maps.occupancy(city)
    boxes = columns(city)
    start, goal = corner_ends(city, occ)[0]
    for name in ALGORITHMS:
        if name == "direct":
            continue
        result = plan(city, start, goal, MODEL, algorithm=name, acceptance_radius_m=3.5)
        assert result.acceptance_radius_m == 3.5
        assert_flight_keeps(result, city, 1.0, 2.0, radius=3.5, boxes=boxes)
        legs = np.linalg.norm(np.diff(result.waypoints_m, axis=0), axis=1)
        assert legs.min() >= 3.5 or len(legs) == 1


@pytest.fixture(scope="module")
def city():
    return maps.load(CITY)


@pytest.fixture(scope="module")
def city_boxes(city):
    return columns(city)


GOALS = [(125.5, 101.5, 20.0), (330.5, 331.5, 30.0), (230.5, 101.5, 45.0), (125.5, 331.5, 25.0),
         (450.5, 442.5, 35.0)]


@pytest.mark.parametrize("clearance, margin", [(2.0, 1.0), (3.0, 2.5)])
def test_bundled_city_flights_keep_the_margin(city, city_boxes, clearance, margin):
    start = (4.5, 4.5, 4.5)
    for goal in GOALS[:3]:
        result = plan(city, start, goal, MODEL, clearance_m=clearance, margin_m=margin)
        gap = assert_flight_keeps(result, city, margin, clearance, boxes=city_boxes)
        assert result.clearance_m == clearance and result.margin_m == margin
        assert gap >= margin - TOLERANCE_M


# ----------------------------------------------------------------- issue 14: waypoints that fly


def test_bundled_city_waypoints_are_spaced_not_collinear_and_stable_in_speed(city, city_boxes):
    """At 4-12 m/s: no pair nearer than the acceptance radius, no collinear triple, counts
    within a factor of 2 of each other, every leg and cut clear; and the energy against
    the old simplification of the same lattice path (voxel rule, string pulling alone,
    which grazes buildings): at most 6 % more where a shortcut was unsafe, 1 % more on
    average."""
    start = (4.5, 4.5, 2.5)
    ratios = []
    for goal in GOALS:
        counts = []
        problem = make_problem(city, start, goal, MODEL)
        for speed in (4.0, 6.0, 8.0, 10.0, 12.0):
            result = plan(city, start, goal, MODEL, speed=speed)
            w = result.waypoints_m
            counts.append(len(w))
            legs = np.linalg.norm(np.diff(w, axis=0), axis=1)
            assert legs.min() >= RADIUS, (goal, speed, legs.min())
            for k in range(1, len(w) - 1):
                assert not is_collinear(w[k - 1], w[k], w[k + 1]), (goal, speed, k)
            assert result.unresolved == {"segments": 0, "chords": 0, "close": 0,
                                         "collinear": 0}
            assert_flight_keeps(result, city, 1.0, 2.0, boxes=city_boxes)

            def energy_j(points, speed=speed):
                return MODEL.path_energy_j(points, speed)

            old = simplify(result.cells, problem.occ, energy_j, problem.to_metres)
            # like with like: result.energy_j is the flight model's (issue 14), this the sum
            ratios.append(energy_j(w) / energy_j(problem.to_metres(result.cells[old])))
            assert ratios[-1] <= 1.06, (goal, speed)
        assert max(counts) <= 2 * min(counts), (goal, counts)
    assert np.mean(ratios) <= 1.01


def test_a_corner_chord_is_the_line_radius_before_to_radius_after():
    a, b = corner_chord((0, 0, 0), (10, 0, 0), (10, 1, 0), 2.0)
    assert a.tolist() == [8.0, 0.0, 0.0] and b.tolist() == [10.0, 1.0, 0.0]  # short leg: 1 m
    assert COLLINEAR_DEG > 0
    assert is_collinear((0, 0, 0), (10, 0.05, 0), (20, 0, 0))
    assert not is_collinear((0, 0, 0), (10, 1.0, 0), (20, 0, 0))


# ----------------------------------------------------------------- flown tracks (issue 15)


def least_height_over_roofs(a, b, boxes, margin, step_m=0.1):
    """The least height above a column's top of the segment a-b where it is within
    `margin` horizontally of that column's footprint (inf if never), sampled every
    `step_m` along it."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    count = max(2, int(np.ceil(np.linalg.norm(b - a) / step_m)) + 1)
    points = a + np.linspace(0.0, 1.0, count)[:, None] * (b - a)
    lo, hi = points.min(axis=0) - margin, points.max(axis=0) + margin
    near = boxes[(boxes[:, 1] >= lo[0]) & (boxes[:, 0] <= hi[0])
                 & (boxes[:, 3] >= lo[1]) & (boxes[:, 2] <= hi[1])]
    least = np.inf
    for p in points:
        within = _to_squares(p[0], p[1], near) < margin
        if within.any():
            least = min(least, float(p[2] - near[within, 4].max()))
    return least


def track_distances(track_m, boxes, margin, clearance):
    """How close a flown track (float [N, 3] ENU metres, linearly interpolated between
    samples) came to the buildings: (least horizontal distance to a footprint from a
    part lower than its top + clearance, least height over a top within the margin)."""
    track = np.asarray(track_m, float)
    tall = boxes[boxes[:, 4] > 0]
    pairs = [(a, b) for a, b in zip(track[:-1], track[1:], strict=False)]
    return (min(least_gap(a, b, tall, margin, clearance) for a, b in pairs),
            min(least_height_over_roofs(a, b, tall, margin) for a, b in pairs))


def enu_track(city, rows, home_alt_rel_ground_m=0.0):
    """(lat, lon, alt_rel) rows of a flown track as the map's ENU metres: pymap3d for x, y
    (not the product's conversion), z = the ground under home + alt_rel."""
    import pymap3d

    lat, lon, rel = (np.asarray(v, float) for v in zip(*rows, strict=False))
    x, y, _ = pymap3d.geodetic2enu(lat, lon, city.origin[2], *city.origin)
    return np.column_stack([x, y, home_alt_rel_ground_m + rel])


def test_the_track_judge_finds_a_pass_beside_and_over_a_column():
    heights = np.zeros((10, 10), np.float32)
    heights[4, 4] = 10.0  # one column on [4, 5] x [4, 5], 10 m tall
    boxes = columns(maps.ObstacleMap(heights, 1.0, ceiling_agl=30.0))
    beside = [(0, 6.5, 3), (4.5, 6.5, 3), (9, 6.5, 3)]  # 1.5 m north of it, low
    assert track_distances(beside, boxes, 2.0, 2.0) == pytest.approx((1.5, 3 - 10.0))
    over = [(0, 4.5, 11.5), (9, 4.5, 11.5)]  # straight over it, 1.5 m above its top
    gap, height = track_distances(over, boxes, 1.0, 2.0)
    assert gap == 0.0 and height == pytest.approx(1.5)
    high = [(0, 4.5, 12.5), (9, 4.5, 12.5)]
    assert track_distances(high, boxes, 1.0, 2.0) == (np.inf, pytest.approx(2.5))


#: The bundled city's flight that tests/sitl flies on ArduCopter SITL too: its first leg
#: climbs past a building 1.2 m from it (the margin is 1 m).
FLOWN_GOAL_M = (300.0, 300.0, 30.0)
FLOWN_HOME_M = (4.5, 4.5)


def test_the_mocks_flown_track_keeps_the_margin_and_clearance(city, city_boxes, tmp_path):
    """The mock flies its own kinematics (corners cut within the acceptance radius,
    speed changes): its true track, sampled every 0.5 simulated seconds and at each item
    reached, keeps 1 m beside and 2 m over every building."""
    import json

    import pymap3d

    from ecoflight_companion.service import upload_flow, upload_request
    from sitl_mock import MockAutopilot, free_udp_port

    home = pymap3d.enu2geodetic(*FLOWN_HOME_M, 0.0, *city.origin)
    track_path = tmp_path / "track.jsonl"
    with MockAutopilot(("127.0.0.1", free_udp_port()), flavour="ardupilot", speedup=20.0,
                       home=tuple(map(float, home)), track_path=track_path) as mock:
        result = upload_flow.run(upload_request.UploadRequest(
            map_path=CITY, goal_m=FLOWN_GOAL_M, url=mock.mavsdk_url, profile_path=
            "arducopter-sitl", out=tmp_path / "m.plan", start_mission=True, timeout_s=10.0))
    assert result.verified and result.flight is not None
    rows = [json.loads(line) for line in track_path.read_text().splitlines()]
    flown = [(r["lat_deg"], r["lon_deg"], r["alt_rel_m"]) for r in rows]
    assert len(flown) > 50
    gap, height = track_distances(enu_track(city, flown), city_boxes, 1.0, 2.0)
    print(f"mock track: {len(flown)} samples, least horizontal distance {gap:.2f} m "
          f"(margin 1 m), least height over a roof within it {height:.2f} m (clearance 2 m)")
    assert gap >= 1.0 and height >= 2.0, (gap, height)
