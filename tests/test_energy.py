"""Energy layer: profiles, both models, wind, edge-cost tables, heuristic bound, speeds, battery."""

import dataclasses
import math
from importlib import resources

import numpy as np
import pytest

from ecoflight_companion.energy import (
    G_MPS2,
    BatteryReport,
    PaperModel,
    RotorcraftModel,
    Wind,
    as_wind,
    battery_check,
    best_cruise_speed_mps,
    default_profile,
    energy_model,
    load_profile,
    max_endurance_speed_mps,
    path_best_speed_mps,
)
from ecoflight_companion.errors import InputError, InsufficientBattery, ProfileError
from ecoflight_companion.planning.lattice import MOVES, move_vectors_m
from ecoflight_companion.planning.costs import edge_cost_table

MODEL_NAMES = ("paper", "rotorcraft")
IRIS_TOML = (resources.files("ecoflight_companion") / "profiles" / "iris.toml").read_text()


@pytest.fixture(scope="module")
def rotor() -> RotorcraftModel:
    return energy_model("rotorcraft", default_profile())


# --------------------------------------------------------------------------- profile


def test_default_profile_is_an_iris_class_quad():
    profile = default_profile()
    assert profile.name == "iris"
    assert 1.2 <= profile.mass_kg <= 1.6
    assert profile.rotor_count == 4
    assert 0.11 <= profile.rotor_radius_m <= 0.13  # ~9.5-10 in props
    assert 45 <= profile.battery_capacity_wh <= 60  # 3S ~5 Ah
    assert profile.min_speed_mps < profile.max_speed_mps


def test_every_number_in_the_shipped_profile_has_a_source_comment():
    lines = IRIS_TOML.splitlines()
    assignments = [i for i, line in enumerate(lines) if "=" in line and not line.startswith("#")]
    assert len(assignments) == len(dataclasses.fields(default_profile()))
    for i in assignments:
        assert lines[i - 1].startswith("#"), f"no comment above {lines[i]!r}"


def _write_profile(tmp_path, replace=None, drop=None, extra=""):
    lines = []
    for line in IRIS_TOML.splitlines():
        key = line.split("=")[0].strip() if "=" in line and not line.startswith("#") else None
        if key is not None and key == drop:
            continue
        if key is not None and replace and key in replace:
            line = f"{key} = {replace[key]}"
        lines.append(line)
    path = tmp_path / "drone.toml"
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


def test_load_profile_reads_a_real_file(tmp_path):
    path = _write_profile(tmp_path, replace={"mass_kg": "2.0"})
    assert load_profile(path).mass_kg == 2.0
    assert load_profile(path).rotor_count == 4


@pytest.mark.parametrize(
    ("edit", "needles"),
    [
        ({"drop": "mass_kg"}, ["'mass_kg' is missing", "kilograms"]),
        ({"replace": {"mass_kg": "-1.5"}}, ["'mass_kg' = -1.5", "> 0"]),
        ({"replace": {"mass_kg": "0"}}, ["'mass_kg' = 0", "> 0"]),
        ({"replace": {"rotor_radius_m": '"big"'}}, ["'rotor_radius_m' = 'big'", "not a finite number"]),
        ({"replace": {"max_climb_mps": "true"}}, ["'max_climb_mps' = True", "not a finite number"]),
        ({"replace": {"mass_kg": "nan"}}, ["'mass_kg' = nan", "not a finite number"]),
        ({"replace": {"rotor_count": "3.5"}}, ["'rotor_count' = 3.5", "whole number"]),
        ({"replace": {"electrical_efficiency": "1.2"}}, ["'electrical_efficiency' = 1.2", "(0, 1]"]),
        ({"replace": {"climb_power_factor": "-0.1"}}, ["'climb_power_factor' = -0.1", "(0, 3]"]),
        ({"extra": "wingspan_m = 2.0\n"}, ["unknown field 'wingspan_m'", "mass_kg"]),
        ({"replace": {"max_speed_mps": "0.2"}}, ["'max_speed_mps' = 0.2", "'min_speed_mps'"]),
        ({"replace": {"name": '""'}}, ["'name' = ''", "non-empty string"]),
        ({"extra": "this is not toml\n"}, ["is not valid TOML"]),
    ],
)
def test_profile_refusals_name_file_and_field(tmp_path, edit, needles):
    path = _write_profile(tmp_path, **edit)
    with pytest.raises(ProfileError) as caught:
        load_profile(path)
    message = str(caught.value)
    assert str(path) in message
    for needle in needles:
        assert needle in message
    assert message.count("\n") == 0


def test_missing_profile_file_is_one_sentence(tmp_path):
    with pytest.raises(ProfileError, match=r"drone\.toml cannot be read"):
        load_profile(tmp_path / "drone.toml")


def test_profile_constructed_in_code_is_checked_too():
    with pytest.raises(ProfileError, match="'mass_kg' = -1.0"):
        dataclasses.replace(default_profile(), mass_kg=-1.0)


# --------------------------------------------------------------------------- wind


def test_wind_power_law_and_constant():
    sheared = Wind(3.0, 4.0, reference_height_m=10.0, shear_exponent=0.2)
    np.testing.assert_allclose(sheared.at(40.0), np.array([3.0, 4.0]) * 4.0**0.2, rtol=1e-12)
    np.testing.assert_allclose(sheared.at(10.0), [3.0, 4.0])
    np.testing.assert_array_equal(sheared.at(-5.0), [0.0, 0.0])
    assert sheared.at(np.array([[5.0, 20.0]])).shape == (1, 2, 2)
    assert sheared.varies_with_height and not Wind(3.0, 4.0).varies_with_height
    np.testing.assert_array_equal(Wind(3.0, 4.0).at(500.0), [3.0, 4.0])
    assert as_wind((1, -2)) == Wind(1.0, -2.0)
    assert as_wind(None) == Wind()
    with pytest.raises(InputError, match="not a Wind or an"):
        as_wind("strong")
    with pytest.raises(InputError, match="reference_height_m = 0"):
        Wind(1.0, 0.0, reference_height_m=0.0)


# --------------------------------------------------------------------------- rotorcraft power


def test_hover_power_is_that_of_an_iris(rotor):
    # 3DR Iris+: 3S 5100 mAh (56.6 Wh) and 16-22 min of hover, i.e. 154-212 W
    # drawing the whole pack (124-170 W on 80 % of it).
    hover_w = rotor.hover_power_w()
    assert 130.0 <= hover_w <= 220.0
    minutes = 0.9 * rotor.profile.battery_capacity_wh / hover_w * 60
    assert 16.0 <= minutes <= 22.0


def test_power_is_positive_in_the_whole_envelope(rotor):
    p = rotor.profile
    airspeed = np.linspace(0.0, p.max_speed_mps + 10.0, 60)  # ground speed plus a 10 m/s wind
    climb = np.linspace(-p.max_descent_mps, p.max_climb_mps, 25)
    power = rotor.power_w(airspeed[:, None], climb[None, :])
    assert power.shape == (60, 25)
    assert np.all(power > 0)
    # a climb costs more than the level flight at the same air speed, a descent less
    assert np.all(np.diff(power, axis=1) > 0)


def test_energy_is_power_times_time(rotor):
    start, end, speed, wind = (0.0, 0.0, 10.0), (40.0, 30.0, 12.0), 5.0, (2.0, -1.0)
    duration = rotor.segment_duration_s(start, end, speed, wind)
    assert duration == pytest.approx(10.0)  # 50 m at 5 m/s; 2 m at 0.2 m/s is within limits
    airspeed = math.hypot(4.0 - 2.0, 3.0 + 1.0)  # ground velocity (4, 3) minus wind
    expected_j = rotor.power_w(airspeed, 0.2) * duration
    assert rotor.segment_energy_j(start, end, speed, wind) == pytest.approx(expected_j, rel=1e-12)


def test_rate_limits_stretch_a_steep_segment(rotor):
    p = rotor.profile
    up = rotor.segment_duration_s((0, 0, 0), (3, 0, 30), 5.0)
    down = rotor.segment_duration_s((0, 0, 30), (3, 0, 0), 5.0)
    assert up == pytest.approx(30.0 / p.max_climb_mps)
    assert down == pytest.approx(30.0 / p.max_descent_mps)
    expected_j = rotor.power_w(3.0 / up, p.max_climb_mps) * up
    assert rotor.segment_energy_j((0, 0, 0), (3, 0, 30), 5.0) == pytest.approx(expected_j)


# --------------------------------------------------------------------------- both models


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize(("run_m", "rise_m"), [(100.0, 10.0), (10.0, 10.0), (0.0, 5.0)])
def test_climbing_costs_at_least_the_work_against_gravity(name, run_m, rise_m):
    model = energy_model(name)
    weight_n = model.profile.mass_kg * G_MPS2
    level = model.segment_energy_j((0, 0, 20), (run_m, 0, 20), 5.0) if run_m else 0.0
    climb = model.segment_energy_j((0, 0, 20), (run_m, 0, 20 + rise_m), 5.0)
    assert climb - level >= weight_n * rise_m


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("wind", [(0.0, 0.0), (4.0, -3.0)])
def test_descending_costs_less_than_climbing_and_more_than_nothing(name, wind):
    # gentle enough that no rate limit binds, so both legs take the same time
    model = energy_model(name)
    climb = model.segment_energy_j((0, 0, 20), (100, 0, 30), 5.0, wind)
    descent = model.segment_energy_j((0, 0, 30), (100, 0, 20), 5.0, wind)
    assert 0.0 < descent < climb


def test_paper_descent_is_cheaper_even_when_steep():
    paper = energy_model("paper")
    assert 0 < paper.segment_energy_j((0, 0, 30), (1, 0, 0), 3.0) < paper.segment_energy_j(
        (0, 0, 0), (1, 0, 30), 3.0
    )


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("wind", [(0.0, 0.0), Wind(3.0, -2.0, 10.0, 0.0)])
def test_doubling_a_segment_doubles_its_energy(name, wind):
    model = energy_model(name)
    start = np.array([5.0, -3.0, 15.0])
    step = np.array([30.0, 20.0, 4.0])
    once = model.segment_energy_j(start, start + step, 6.0, wind)
    twice = model.segment_energy_j(start, start + 2 * step, 6.0, wind)
    assert once > 0
    assert twice == pytest.approx(2 * once, rel=1e-12)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_tail_wind_is_cheaper_than_head_wind(name):
    # At cruise speeds. (A rotorcraft holding a low ground speed in a tail wind
    # sees so little air speed that its induced power rises: no translational
    # lift. The model keeps that, so the claim holds from about 8 m/s up.)
    model = energy_model(name)
    east = model.segment_energy_j((0, 0, 10), (100, 0, 10), 10.0, (4.0, 0.0))
    west = model.segment_energy_j((100, 0, 10), (0, 0, 10), 10.0, (4.0, 0.0))
    assert east < west


def test_paper_model_reproduces_the_seeds_equations_by_hand():
    # a deliberately simple airframe so the arithmetic below can be checked on paper
    profile = dataclasses.replace(
        default_profile(), mass_kg=2.0, drag_coefficient=1.1, frontal_area_m2=0.05,
        air_density_kg_m3=1.2,
    )
    model = PaperModel(profile)
    m, g, cd, area, rho = 2.0, G_MPS2, 1.1, 0.05, 1.2
    wind_e, wind_n = 1.5, -0.5
    points = [(0.0, 0.0, 10.0), (30.0, 40.0, 10.0), (30.0, 40.0, 22.0), (30.0, 10.0, 18.0)]
    speeds = [3.0, 3.0, 5.0]  # one speed change, at the second corner
    expected, expected_s = 0.0, 0.0
    for (x0, y0, z0), (x1, y1, z1), v in zip(points[:-1], points[1:], speeds, strict=True):
        dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        t = d / v  # hovering time d_t
        e_h = m * g * t  # (eq. e_h), N*s taken as "J"
        air = (v * dx / d - wind_e, v * dy / d - wind_n, v * dz / d)
        f_d = 0.5 * cd * area * rho * (air[0] ** 2 + air[1] ** 2 + air[2] ** 2)  # (eq. drag)
        e_d = f_d * d  # (eq. e_d)
        work = m * g * max(dz, 0.0)  # gravity part of W = F_net . d, climbing only
        expected += e_h + e_d + work
        expected_s += t
    # (eq. e_a): rest -> 3 m/s, 3 -> 5 m/s; slowing to rest at the end is free
    expected += 0.5 * m * (3.0**2 - 0.0**2) + 0.5 * m * (5.0**2 - 3.0**2)
    got = model.path_energy_j(np.array(points), speeds, (wind_e, wind_n))
    assert got == pytest.approx(expected, rel=1e-9, abs=1e-9)
    assert model.path_duration_s(np.array(points), speeds) == pytest.approx(expected_s, rel=1e-12)


def test_rotorcraft_path_charges_starts_and_corners_not_straight_joins(rotor):
    p = rotor.profile
    kinetic_j = 0.5 * p.mass_kg * 8.0**2 / p.electrical_efficiency
    straight = np.array([[0, 0, 10], [50, 0, 10], [100, 0, 10]], float)
    one_leg = rotor.segment_energy_j(straight[0], straight[-1], 8.0)
    assert rotor.path_energy_j(straight, 8.0) == pytest.approx(one_leg + kinetic_j)
    corner = np.array([[0, 0, 10], [50, 0, 10], [50, 50, 10]], float)
    legs = rotor.segment_energy_j(corner[0], corner[1], 8.0) + rotor.segment_energy_j(
        corner[1], corner[2], 8.0
    )
    assert rotor.path_energy_j(corner, 8.0) == pytest.approx(legs + 2 * kinetic_j)
    # a repeated waypoint is not a stop
    doubled = np.array([[0, 0, 10], [50, 0, 10], [50, 0, 10], [100, 0, 10]], float)
    assert rotor.path_energy_j(doubled, 8.0) == pytest.approx(rotor.path_energy_j(straight, 8.0))
    assert rotor.path_duration_s(corner, 8.0) == pytest.approx(100 / 8)


# --------------------------------------------------------------------------- tables and bound


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_edge_cost_table_is_the_segment_energy_of_each_move(name):
    model = energy_model(name)
    wind = (3.0, -1.0)
    table = edge_cost_table(model, 2.0, 1.5, 10.0, wind)
    assert table.shape == (26,) and table.dtype == np.float64
    assert np.all(table > 0)
    start = np.array([0.0, 0.0, 0.75])
    for k, move in enumerate(move_vectors_m(2.0, 1.5)):
        assert table[k] == pytest.approx(
            model.segment_energy_j(start, start + move, 10.0, wind), rel=1e-12
        )
    east = int(np.flatnonzero((MOVES == (1, 0, 0)).all(axis=1))[0])
    west = int(np.flatnonzero((MOVES == (-1, 0, 0)).all(axis=1))[0])
    assert table[east] < table[west]  # the table is no longer symmetric


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_edge_cost_table_varies_with_height_in_sheared_wind(name):
    model = energy_model(name)
    wind = Wind(-6.0, 0.0, reference_height_m=10.0, shear_exponent=0.3)
    nz, vres = 12, 2.0
    table = edge_cost_table(model, 1.0, vres, 5.0, wind, nz=nz)
    assert table.shape == (nz, 26) and np.all(table > 0)
    for iz in (0, 5, nz - 1):
        start = np.array([3.0, 4.0, (iz + 0.5) * vres])
        for k, move in enumerate(move_vectors_m(1.0, vres)):
            assert table[iz, k] == pytest.approx(
                model.segment_energy_j(start, start + move, 5.0, wind), rel=1e-12
            )
    east = int(np.flatnonzero((MOVES == (1, 0, 0)).all(axis=1))[0])
    assert np.all(np.diff(table[:, east]) > 0)  # stronger head wind higher up
    with pytest.raises(InputError, match="needs the number of layers"):
        edge_cost_table(model, 1.0, vres, 5.0, wind)


# --------------------------------------------------------------------------- speeds


def test_max_range_beats_max_endurance_speed(rotor):
    endurance = max_endurance_speed_mps(rotor)
    max_range = best_cruise_speed_mps(rotor)
    assert 0 < endurance < max_range
    assert rotor.profile.min_speed_mps <= endurance and max_range <= rotor.profile.max_speed_mps
    assert 9.0 <= max_range <= 12.0 and 5.0 <= endurance <= 9.0  # Iris-class figures


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_head_wind_raises_the_max_range_air_speed(name):
    model = energy_model(name)
    calm = best_cruise_speed_mps(model, (0.0, 0.0), heading_deg=0.0)
    # flying north into air moving south at 5 m/s: air speed = ground speed + 5
    head = best_cruise_speed_mps(model, (0.0, -5.0), heading_deg=0.0)
    tail = best_cruise_speed_mps(model, (0.0, 5.0), heading_deg=0.0)
    assert head + 5.0 > calm
    assert tail - 5.0 < calm  # and a tail wind lowers it


def _sweep(cost, profile):
    speeds = np.arange(profile.min_speed_mps, profile.max_speed_mps + 1e-9, 0.01)
    return speeds[int(np.argmin([cost(v) for v in speeds]))]


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize(("wind", "heading"), [((0.0, 0.0), 0.0), ((0.0, -5.0), 0.0),
                                                ((3.0, 3.0), 250.0)])
def test_cruise_optimiser_agrees_with_a_sweep(name, wind, heading):
    model = energy_model(name)
    p = model.profile
    speeds = np.arange(p.min_speed_mps, p.max_speed_mps + 1e-9, 0.01)
    sweep = speeds[np.argmin(model.level_energy_per_m(speeds, wind, heading))]
    assert abs(best_cruise_speed_mps(model, wind, heading) - sweep) <= 0.05


def test_endurance_optimiser_agrees_with_a_sweep(rotor):
    p = rotor.profile
    speeds = np.arange(p.min_speed_mps, p.max_speed_mps + 1e-9, 0.01)
    sweep = speeds[np.argmin(rotor.level_power_w(speeds))]
    assert abs(max_endurance_speed_mps(rotor) - sweep) <= 0.05


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_path_speed_optimiser_agrees_with_a_sweep(name):
    model = energy_model(name)
    path = np.array([[0, 0, 5], [60, 0, 5], [60, 40, 25], [120, 80, 25]], float)
    wind = Wind(2.0, -3.0, 10.0, 0.2)
    best = path_best_speed_mps(model, path, wind)
    sweep = _sweep(lambda v: model.path_energy_j(path, v, wind), model.profile)
    assert abs(best - sweep) <= 0.05
    assert model.path_energy_j(path, best, wind) <= model.path_energy_j(path, 5.0, wind)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_path_energies_at_several_speeds_are_each_speeds_path_energy(name):
    model = energy_model(name)
    path = np.array([[0, 0, 5], [60, 0, 5], [60, 0, 5], [60, 40, 25], [120, 80, 2]], float)
    wind = Wind(2.0, -3.0, 10.0, 0.2)
    speeds = np.array([1.0, 4.5, 9.0, 13.0])
    one_by_one = [model.path_energy_j(path, v, wind) for v in speeds]
    np.testing.assert_allclose(model.path_energies_j(path, speeds, wind), one_by_one,
                               rtol=1e-12)


# --------------------------------------------------------------------------- battery, names


def test_battery_check_report_and_refusal():
    profile = default_profile()
    report = battery_check(36_000.0, profile)  # 10 Wh
    assert isinstance(report, BatteryReport)
    assert report.energy_wh == pytest.approx(10.0)
    assert report.usable_wh == pytest.approx(profile.battery_capacity_wh * 0.8)
    assert report.share_of_usable == pytest.approx(10.0 / report.usable_wh)
    half = battery_check(36_000.0, profile, charge_fraction=0.5, reserve_pct=10.0)
    assert half.usable_wh == pytest.approx(profile.battery_capacity_wh * 0.4)
    with pytest.raises(InsufficientBattery) as caught:
        battery_check(3600.0 * 30.0, profile, charge_fraction=0.6)
    usable = profile.battery_capacity_wh * 0.4
    assert "30.00 Wh" in str(caught.value) and f"{usable:.2f} Wh" in str(caught.value)
    assert caught.value.exit_code == 4
    with pytest.raises(InputError, match="reserve_pct 100"):
        battery_check(1.0, profile, reserve_pct=100)


def test_model_names_and_bad_inputs(rotor):
    assert isinstance(energy_model("paper", default_profile()), PaperModel)
    assert energy_model("rotorcraft").name == "rotorcraft"
    with pytest.raises(InputError, match="'jet' is unknown"):
        energy_model("jet")
    with pytest.raises(InputError, match="Cruise speed 0"):
        rotor.segment_energy_j((0, 0, 0), (1, 0, 0), 0.0)
    with pytest.raises(InputError, match="at least 2 waypoints"):
        rotor.path_energy_j(np.zeros((1, 3)), 5.0)
    with pytest.raises(InputError, match="2 given for 3 legs"):
        rotor.path_energy_j(np.zeros((4, 3)), [5.0, 6.0])
    with pytest.raises(InputError, match="resolution_m = -1"):
        edge_cost_table(rotor, -1.0, 1.0, 5.0)
    assert rotor.segment_energy_j((1, 2, 3), (1, 2, 3), 5.0) == 0.0


# --------------------------------------------------------------------------- climb and descent


def test_climb_power_is_continuous_at_hover_and_a_slow_climb_costs_half_of_w_vz(rotor):
    p = rotor.profile
    weight, k = p.mass_kg * G_MPS2, p.induced_power_factor
    v0 = math.sqrt(weight / (2 * p.air_density_kg_m3 * p.rotor_count * math.pi
                             * p.rotor_radius_m**2))
    hover = rotor.mechanical_power_w(0.0, 0.0)
    for tiny in (1e-6, -1e-6):
        assert float(rotor.mechanical_power_w(0.0, tiny)) == pytest.approx(float(hover),
                                                                            rel=1e-6)
    # Axial climb by hand (momentum theory): T (v_z + v_i), v_i = -v_z/2 + sqrt(v_z^2/4 + v0^2).
    vz = 0.5
    inflow = -vz / 2 + math.sqrt(vz**2 / 4 + v0**2)
    extra = float(rotor.mechanical_power_w(0.0, vz) - hover)
    assert extra == pytest.approx(weight * vz + (1 + k) * weight * (inflow - v0), rel=1e-9)
    # A slow climb costs about half of W v_z, far from the W v_z of the old model ...
    assert 0.4 * weight * vz < extra < 0.6 * weight * vz
    # ... and a fast forward climb tends to W v_z (little induced change left).
    fast = float(rotor.mechanical_power_w(15.0, vz) - rotor.mechanical_power_w(15.0, 0.0))
    assert 0.9 * weight * vz < fast <= 1.0 * weight * vz


def test_slow_descent_follows_the_vortex_ring_fit_and_saves_little(rotor):
    p = rotor.profile
    weight = p.mass_kg * G_MPS2
    v0 = rotor.hover_induced_velocity_mps
    hover = float(rotor.mechanical_power_w(0.0, 0.0))
    # Leishman's curve at v_z = -v0 (x = -1), divided by kappa = 1.15.
    ring = (1.15 + 1.125 - 1.372 + 1.718 - 0.655) / 1.15
    extra = float(rotor.mechanical_power_w(0.0, -v0)) - hover
    assert extra == pytest.approx(weight * (-v0 + v0 * (ring - 1)), rel=1e-9)
    # Momentum theory alone would save weight * v0 * 0.38 there; the ring state saves less.
    momentum = weight * (-v0 + (v0 / 2 + math.sqrt(v0**2 / 4 + v0**2)) - v0)  # v_z = -v0
    assert momentum < extra < 0
    # With forward speed above v0 the ring state is gone: Glauert's relation holds.
    speed, vz = 2.0 * v0, -1.0
    inflow = float(rotor.induced_velocity_mps(np.array(speed), np.array(vz)))
    assert inflow * math.hypot(speed, vz + inflow) == pytest.approx(v0**2, rel=1e-9)


def test_the_inflow_solves_glauerts_relation_and_meets_its_closed_forms(rotor):
    v0 = rotor.hover_induced_velocity_mps
    speed, vz = np.meshgrid(np.linspace(0.0, 25.0, 26), np.linspace(-1.5 * v0, 1.5 * v0, 31))
    inflow = rotor.induced_velocity_mps(speed, vz)
    assert np.all(inflow > 0)
    np.testing.assert_allclose(inflow * np.hypot(speed, vz + inflow), v0**2, rtol=1e-12)
    # Hovering, the axial root; level, the forward-flight one (the level induced term's).
    axial = -vz[:, 0] / 2 + np.sqrt(vz[:, 0] ** 2 / 4 + v0**2)
    np.testing.assert_allclose(inflow[:, 0], axial, rtol=1e-12)
    ratio = speed[0] ** 2 / (2 * v0**2)
    level = rotor.induced_velocity_mps(speed[0], 0.0)
    np.testing.assert_allclose(level, v0 * np.sqrt(np.sqrt(1 + ratio**2) - ratio), rtol=1e-12)
    # Level flight adds no vertical power, exactly, whatever the air speed.
    assert np.all(rotor.vertical_power_w(speed, np.zeros_like(speed)) == 0.0)


def test_the_climb_factor_scales_only_the_vertical_power(rotor):
    doubled = RotorcraftModel(dataclasses.replace(rotor.profile, climb_power_factor=2.0))
    assert doubled.power_w(8.0, 0.0) == pytest.approx(rotor.power_w(8.0, 0.0))
    base = rotor.power_w(8.0, 0.0)
    assert doubled.power_w(8.0, 2.0) - base == pytest.approx(2 * (rotor.power_w(8.0, 2.0) - base))
