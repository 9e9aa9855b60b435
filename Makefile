# `make run` and `make test` set themselves up: the first use creates .venv and installs the
# project with its test extras; later uses reinstall only when pyproject.toml changes.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.installed-bench

.PHONY: run test bench workspace clean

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

test: $(STAMP)
	$(BIN)/python -m pytest -q -rs

bench: $(BENCH_STAMP)
	$(BIN)/python -m bench

workspace: $(STAMP)
	$(BIN)/armctl workspace --out figures

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
