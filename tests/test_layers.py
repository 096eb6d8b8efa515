"""The layers of docs/ARCHITECTURE.md, checked on the source: who may import whom.

Read from the files' import statements (ast), not by importing them, so a
lazy import inside a function counts as much as one at the top.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ecoflight_companion"

#: The modules at the bottom, which every layer may use.
BASE = {"errors", "checks", "atomic_file"}
#: Each layer and the layers it may import (besides itself and BASE).
MAY_IMPORT = {
    "base": set(),
    "maps": set(),
    "energy": set(),
    "planning": {"maps", "energy"},
    "vehicle": {"maps", "energy"},
    "service": {"maps", "energy", "planning", "vehicle"},
    "bench": {"maps", "energy", "planning"},
    "cli": {"maps", "energy", "planning", "vehicle", "service", "bench"},
}
#: The core does no I/O with a vehicle or a network (reading a .tlog file through
#: pymavlink, as energy.profile_fit does, is a file like any other).
CORE = ("maps", "energy", "planning")
EDGE_LIBRARIES = ("mavsdk", "aiohttp", "asyncio", "socket")


def layer_of(module: str) -> str:
    """'ecoflight_companion.planning.astar' -> 'planning'; the base modules -> 'base'."""
    parts = module.split(".")
    if len(parts) < 2:
        return "package"
    return "base" if parts[1] in BASE else parts[1]


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in a file, `from a import b` giving 'a.b' too."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
            found += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    return found


def module_name(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


SOURCES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_is_in_a_known_layer():
    layers = {layer_of(module_name(p)) for p in SOURCES} - {"package"}
    assert layers <= set(MAY_IMPORT), layers - set(MAY_IMPORT)
    assert {"maps", "energy", "planning", "vehicle", "service", "bench", "cli"} <= layers


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_a_module_imports_only_its_own_and_lower_layers(path):
    own = layer_of(module_name(path))
    allowed = MAY_IMPORT.get(own, set()) | {own, "base"}
    wrong = [f"line {line}: {name}" for line, name in imports(path)
             if name.startswith("ecoflight_companion.")
             and layer_of(name) not in allowed | {"package"}]
    assert not wrong, f"{own} may import {sorted(allowed)}; {path.name} imports " + ", ".join(wrong)


@pytest.mark.parametrize("path", [p for p in SOURCES if layer_of(module_name(p)) in CORE],
                         ids=lambda p: str(p.relative_to(PACKAGE)))
def test_the_core_talks_to_no_vehicle_and_no_network(path):
    wrong = [f"line {line}: {name}" for line, name in imports(path)
             if name.split(".")[0] in EDGE_LIBRARIES]
    assert not wrong, f"{path.name} is core (pure) but imports " + ", ".join(wrong)


def test_the_mock_stands_alone():
    wrong = [f"{p.name} line {line}: {name}" for p in sorted((ROOT / "sitl_mock").rglob("*.py"))
             for line, name in imports(p) if name.split(".")[0] == "ecoflight_companion"]
    assert not wrong, "sitl_mock must not import the product: " + ", ".join(wrong)


def test_the_rules_would_catch_an_upward_import(tmp_path):
    # The check itself: a planning module importing the vehicle link is refused.
    bad = tmp_path / "bad.py"
    bad.write_text("from ecoflight_companion.vehicle import link\n")
    names = [name for _, name in imports(bad)]
    assert "ecoflight_companion.vehicle.link" in names
    assert layer_of("ecoflight_companion.vehicle.link") not in MAY_IMPORT["planning"]
