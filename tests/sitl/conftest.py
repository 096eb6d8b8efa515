"""Fixtures for the real-autopilot tests: a map whose origin is the SITL's home, and the SITLs.

Every test here is marked ``sitl``. Where a binary is absent the test skips
with a one-line reason; with ECOFLIGHT_REQUIRE_SITL=1 (``make test-sitl``) it
fails instead.
"""

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from autopilots import STARTERS, home_of, missing  # noqa: E402


def pytest_collection_modifyitems(items):
    for item in items:
        if Path(str(item.fspath)).parent == Path(__file__).parent:
            item.add_marker(pytest.mark.sitl)
            # With pytest-xdist (make test): every SITL on one worker, one at a time, so two
            # real autopilots never compete for the cores and their instance numbers.
            item.add_marker(pytest.mark.xdist_group("sitl"))


@pytest.fixture
def sitl(request, tmp_path):
    """``sitl(flavour, params=None)``: a started SITL (context-managed, stopped at teardown)."""
    stack = []

    def start(flavour: str, params=None):
        reason = missing(flavour)
        if reason is not None:
            if os.environ.get("ECOFLIGHT_REQUIRE_SITL"):
                pytest.fail(reason)
            pytest.skip(reason)
        manager = STARTERS[flavour](tmp_path / f"{flavour}-sitl", home_of(), params)
        running = manager.__enter__()
        stack.append(manager)
        return running

    yield start
    for manager in reversed(stack):
        manager.__exit__(None, None, None)
