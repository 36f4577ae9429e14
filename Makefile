# Everything a fresh machine needs goes through `make setup` (called by demo and test).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test test-fast lint bench bench-les clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	# torch first, pinned: on these machines 2.13.0 is a local CPU build (a looser pin pulls CUDA)
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	# the dashboard's browser tests drive Debian's chromium (never a downloaded browser)
	command -v chromium >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq chromium) \
		|| echo "chromium could not be installed: the browser tests will be skipped"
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

## Benchmarks (long; not part of the suite). Each prints its figure beside its baseline and
## writes it to bench/out/NAME.json.
BENCH_OUT := bench/out
bench: $(STAMP)
	$(BIN)/pip install --quiet -e '.[bench]'
	mkdir -p $(BENCH_OUT)
	$(BIN)/python bench/nargp_accuracy.py --json $(BENCH_OUT)/nargp_accuracy.json
	$(BIN)/python bench/suggest_latency.py --json $(BENCH_OUT)/suggest_latency.json
	$(BIN)/python bench/floris_throughput.py --json $(BENCH_OUT)/floris_throughput.json
	$(BIN)/python bench/orchestration_overhead.py --json $(BENCH_OUT)/orchestration_overhead.json
	$(BIN)/python bench/wake_steering.py two-turbines --json $(BENCH_OUT)/wake_two_turbines.json
	$(BIN)/python bench/wake_steering.py row --json $(BENCH_OUT)/wake_row.json
	$(BIN)/python bench/wake_steering.py mf --json $(BENCH_OUT)/wake_mf.json

## LES throughput and physics validations (hours on one core): every figure of docs/validation.md,
## its plots in docs/validation/ and the per-part JSON in bench/out/les_validation/
bench-les: $(STAMP)
	$(BIN)/pip install --quiet -e '.[bench]'
	mkdir -p $(BENCH_OUT)
	$(BIN)/python bench/les_validation.py --out $(BENCH_OUT)/les_validation --json $(BENCH_OUT)/les_validation.json

clean:
	rm -rf $(VENV) var .pytest_cache
