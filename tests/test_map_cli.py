"""ecoflight-map as a person runs it: the installed console script, in a subprocess."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ecoflight_companion import maps
from ecoflight_companion.cli import map as map_cli

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = Path(sys.executable).parent / "ecoflight-map"
COMMAND = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m", "ecoflight_companion.cli.map"]


def ecoflight_map(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([*COMMAND, *args], cwd=cwd, capture_output=True, text=True, timeout=60)


def assert_refused(result: subprocess.CompletedProcess, *fragments: str) -> None:
    assert result.returncode == 2, result
    assert "Traceback" not in result.stderr and result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1
    for fragment in fragments:
        assert fragment in result.stderr


def test_info_prints_the_figures_of_the_sample_city():
    result = ecoflight_map("info", "missions/city.npz")
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert "600 x 600 cells, 600 x 600 m; 120 layers" in out
    assert "1 m per cell, 1 m per layer" in out
    assert "41.876500 N, 87.634000 W, 181 m AMSL" in out
    assert "max 80.0 m" in out and "min 5.0" in out
    density = maps.density(maps.load(ROOT / "missions" / "city.npz"))
    assert f"density     {density:.1%} of the volume" in out
    assert "ceiling     120 m above ground" in out


def test_generate_writes_the_city_the_library_makes(tmp_path):
    result = ecoflight_map("generate", "--density", "0.5", "--size", "200x200x40", "--seed", "1",
                           "-o", "out.npz", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "wrote out.npz: 200 x 200 x 40, density 50.0%, seed 1" in result.stdout
    written = maps.load(tmp_path / "out.npz")
    assert np.array_equal(written.heights, maps.random_city(200, 200, 40, 0.5, seed=1).heights)
    assert abs(maps.density(written) - 0.5) < 0.02 and written.origin is None


def test_generate_is_reproducible_and_takes_an_origin(tmp_path):
    args = ("generate", "--density", "0.3", "--size", "60x40x20", "--seed", "9", "--resolution", "2",
            "--origin", "48.8566,2.3522,35")
    assert ecoflight_map(*args, "-o", str(tmp_path / "a.npz")).returncode == 0
    assert ecoflight_map(*args, "-o", str(tmp_path / "b.npz")).returncode == 0
    a, b = maps.load(tmp_path / "a.npz"), maps.load(tmp_path / "b.npz")
    assert np.array_equal(a.heights, b.heights)
    assert a.origin == (48.8566, 2.3522, 35.0) and a.resolution == 2.0 and (a.nx, a.ny) == (60, 40)
    info = ecoflight_map("info", str(tmp_path / "a.npz"))
    assert "48.856600 N, 2.352200 E, 35 m AMSL" in info.stdout and "30.0% of the volume" in info.stdout


def test_info_refuses_a_missing_file(tmp_path):
    assert_refused(ecoflight_map("info", str(tmp_path / "none.npz")), "none.npz: no such map file")


def test_info_refuses_a_text_file(tmp_path):
    (tmp_path / "notes.npz").write_text("not a map")
    assert_refused(ecoflight_map("info", str(tmp_path / "notes.npz")), "notes.npz: not an .npz map")


def test_info_refuses_a_malformed_map(tmp_path):
    np.savez(tmp_path / "nan.npz", heights=np.array([[np.nan]]), resolution=1.0)
    assert_refused(ecoflight_map("info", str(tmp_path / "nan.npz")), "key 'heights' is nan at cell (ix=0, iy=0)")


@pytest.mark.parametrize(
    "args, fragment",
    [
        (("--size", "200x200"), "--size takes NXxNYxNZ"),
        (("--size", "0x10x10"), "got '0x10x10'"),
        (("--density", "1.5"), "density is 1.5; expected 0 to 0.95"),
        (("--origin", "1,2"), "--origin takes 3 comma-separated numbers"),
        (("--origin", "95,2,0"), "key 'origin' has latitude 95"),
        (("--resolution", "-1"), "key 'resolution' is -1.0"),
        (("--density", "half"), "argument --density: invalid float value: 'half'"),
    ],
)
def test_generate_refuses_bad_input(tmp_path, args, fragment):
    options = {"--density": "0.5", "--size": "20x20x10", "-o": str(tmp_path / "out.npz")}
    options.update(dict(zip(args[::2], args[1::2], strict=True)))
    result = ecoflight_map("generate", *[item for pair in options.items() for item in pair])
    assert_refused(result, fragment)
    assert not (tmp_path / "out.npz").exists()


def test_generate_refuses_an_unwritable_output(tmp_path):
    result = ecoflight_map("generate", "--density", "0.3", "--size", "10x10x5",
                           "-o", str(tmp_path / "no" / "dir.npz"))
    assert_refused(result, "cannot write the map")


def test_unknown_or_missing_subcommand_is_exit_2():
    assert ecoflight_map("frobnicate").returncode == 2
    assert "required: COMMAND" in ecoflight_map().stderr


def test_another_module_can_register_a_subcommand(tmp_path, monkeypatch, capsys):
    # An extension module registers itself on import, the way cli.map's own
    # subcommands do; listing it in EXTENSION_MODULES is the only change needed.
    (tmp_path / "map_extension_for_test.py").write_text(
        "from ecoflight_companion.cli.map import subcommand\n"
        "@subcommand('hello', 'say hello')\n"
        "def configure(parser):\n"
        "    parser.add_argument('--name', default='world')\n"
        "    return lambda args: print('hello', args.name) or 7\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(map_cli, "_SUBCOMMANDS", dict(map_cli._SUBCOMMANDS))
    monkeypatch.setattr(map_cli, "EXTENSION_MODULES", ("map_extension_for_test",))
    assert map_cli.main(["hello", "--name", "city"]) == 7
    assert capsys.readouterr().out == "hello city\n"
    assert map_cli.main(["info", str(ROOT / "missions" / "city.npz")]) == 0


@pytest.mark.parametrize(
    "args, fragment",
    [
        (("--seed", "-1"), "--seed takes a whole number from 0"),
        (("--seed", "1" * 400), "--seed takes a whole number from 0"),
        (("--size", "\u00b2x2x2"), "--size takes NXxNYxNZ"),
        (("--size", "1" * 400 + "x2x2"), "--size takes NXxNYxNZ"),
        (("--size", "100000x100000x1000"), "more than"),
        (("--resolution", "1e-310"), "key 'resolution' is 1e-310; expected 0.01 to 1000"),
        (("--resolution", "nan"), "key 'resolution' is nan"),
        (("--vertical-resolution", "1e300"), "key 'vertical_resolution' is 1e+300"),
        (("--density", "nan"), "density is nan"),
        (("--origin", "0,0,1e300"), "key 'origin' has altitude 1e+300"),
        (("--origin", "nan,0,0"), "--origin takes 3 comma-separated finite numbers"),
    ],
)
def test_generate_refuses_extremes_in_one_sentence(tmp_path, args, fragment):
    options = {"--density": "0.5", "--size": "20x20x10", "-o": str(tmp_path / "out.npz")}
    options.update(dict(zip(args[::2], args[1::2], strict=True)))
    result = ecoflight_map("generate", *[item for pair in options.items() for item in pair])
    assert_refused(result, fragment)
    assert not (tmp_path / "out.npz").exists()


@pytest.mark.parametrize(
    "args, fragment",
    [
        (("--vertical-resolution", "1e-310"), "--vertical-resolution takes metres per layer"),
        (("--ceiling-agl", "1e308"), "--ceiling-agl takes metres above the ground"),
        (("--resolution", "inf"), "--resolution takes metres per cell"),
        (("--default-height", "1e300"), "--default-height takes metres"),
        (("--level-height", "0"), "--level-height takes metres"),
        (("--margin", "-1"), "--margin takes metres"),
        (("--datum-alt", "1e300"), "--datum-alt takes metres AMSL"),
    ],
)
def test_from_geojson_options_are_bounded_before_the_file_is_read(tmp_path, args, fragment):
    # The file does not even exist: the options are refused first.
    result = ecoflight_map("from-geojson", str(tmp_path / "none.geojson"), *args,
                           "-o", str(tmp_path / "out.npz"))
    assert_refused(result, fragment)
