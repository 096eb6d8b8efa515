# Two commands on a fresh machine: `make demo` and `make test`. Both build .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test doctest test-slow test-sitl lint clean

$(BIN)/activate: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,geo,plot,bench,cluster]'
	touch $(BIN)/activate

demo: $(BIN)/activate
	$(BIN)/python scripts/demo.py

test: $(BIN)/activate
	$(BIN)/python -m pytest
	$(MAKE) doctest

# The docstrings' examples (those that need no vehicle) run as written.
doctest: $(BIN)/activate
	$(BIN)/python -m pytest -q -p no:xdist -o addopts="" --doctest-modules ecoflight_companion sitl_mock

test-slow: $(BIN)/activate
	$(BIN)/python -m pytest -m slow

# The real-autopilot flights alone; a missing SITL binary fails here instead of skipping.
test-sitl: $(BIN)/activate
	ECOFLIGHT_REQUIRE_SITL=1 $(BIN)/python -m pytest -m sitl tests/sitl

# pyflakes and bugbear rules (pyproject's [tool.ruff]).
lint: $(BIN)/activate
	$(BIN)/ruff check ecoflight_companion sitl_mock tests benchmarks scripts

clean:
	rm -rf $(VENV) build *.egg-info
