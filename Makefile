# Quick start: `make run` (paper scenario, figures and results) and `make test` (test suite).
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
STAMP_TEST := $(VENV)/.installed-test

.PHONY: run test lint format bench clean

$(PY):
	$(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet --no-compile -e .
	touch $@

# ampyc (the cross-check of the stochastic tube's PRS, tests/test_ampyc.py) without its declared
# jupyter and PyQt6, which its PRS never imports: --no-deps, with the one package it needs
$(STAMP_TEST): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet --no-compile -e '.[test]'
	$(PY) -m pip install --quiet --no-compile --no-deps ampyc==0.0.3 polytope==0.2.5
	touch $@ $(STAMP)

run: $(STAMP)
	$(VENV)/bin/tiltrotor run
	$(VENV)/bin/tiltrotor report results/results.nc
	$(VENV)/bin/tiltrotor animate results/results.nc --out results/flight.mp4

# the tests in parallel, one worker per core (at most 4: each holds about 1 GB); the workers
# share one cache, so a design or a library is built once
test: $(STAMP_TEST)
	$(PY) -m pytest -q -n auto --maxprocesses 4 --dist worksteal

lint: $(STAMP_TEST)
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks

format: $(STAMP_TEST)
	$(VENV)/bin/ruff format src tests benchmarks
	$(VENV)/bin/ruff check --fix src tests benchmarks

bench: $(STAMP_TEST)
	$(PY) benchmarks/plant.py

clean:
	rm -rf $(VENV) results build *.egg-info src/*.egg-info
