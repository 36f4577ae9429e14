# Everything a fresh machine needs goes through `make setup` (called by demo and test).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test test-fast lint bench les-validate clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	# torch first, pinned: on these machines 2.13.0 is a local CPU build (a looser pin pulls CUDA)
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

## Run a real two-turbine Gauss -> GCH study through the API and worker processes (SQLite + embedded broker)
demo: $(STAMP)
	$(BIN)/mfbo demo

## The whole test suite (needs PostgreSQL and Redis on 127.0.0.1; .ci/run starts them)
test: $(STAMP)
	$(BIN)/pytest

test-fast: $(STAMP)
	$(BIN)/pytest -m "unit"

lint: $(STAMP)
	$(BIN)/ruff check service workers les_solver tests bench
	$(BIN)/ruff format --check service workers les_solver tests bench

## Benchmarks (long; not part of the suite). Each prints its figure and its baseline.
bench: $(STAMP)
	$(BIN)/pip install --quiet -e '.[bench]'
	for b in bench/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) var .pytest_cache
