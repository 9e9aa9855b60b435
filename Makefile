# `make run` and `make test` set themselves up: the first use creates .venv and installs the
# project with its test extras; later uses reinstall only when pyproject.toml changes.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.installed-bench

.PHONY: run test test-fast lint test-compose bench workspace clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

$(BENCH_STAMP): pyproject.toml $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[test,bench]'
	touch $@

run: $(STAMP)
	$(BIN)/armctl up --sim

# The lint first (seconds): a tree that is not ruff- and mypy-clean fails before the tests run.
# Then the pure tests (marked `unit` by tests/conftest.py) on every core (pytest-xdist), and the
# stack tests one at a time: they run 500 Hz loops and measure the stack, which a second worker
# would disturb on a 2-core machine.
test: lint
	$(BIN)/python -m pytest -q -m unit -n auto
	$(BIN)/python -m pytest -q -m "not unit"

# The pure tests only (marked `unit` by tests/conftest.py: no process, no Zenoh session), with
# hypothesis's short "fast" profile: feedback while editing; `make test` runs everything.
test-fast: $(STAMP)
	HYPOTHESIS_PROFILE=fast $(BIN)/python -m pytest -q -m "not stack" -n auto

# ruff (lint and format, [tool.ruff]) over the tree, mypy over the pure cores ([tool.mypy]).
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# docker-compose.yml on a real Docker engine (started here when none runs; Debian's docker.io,
# docker-compose and debootstrap installed when missing): tests/compose/compose_up.py.
test-compose: $(STAMP)
	$(BIN)/python -m pytest -q -rs -s tests/compose/compose_up.py

bench: $(BENCH_STAMP)
	$(BIN)/python -m bench

workspace: $(STAMP)
	$(BIN)/armctl workspace --out figures

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
