# carma: two commands do all set-up.
#   make demo       creates .venv if missing, installs carma with what the demo needs (the perception
#                   extra), runs the pipeline offline on the sample scene
#   make test       creates .venv if missing, installs carma with every extra and the dev tools, starts
#                   PostgreSQL and installs Chromium where possible (root), runs the default test tier
#                   on two xdist workers
#   make test-all   the same set-up, then every test (the full tier) on two xdist workers; prints
#                   the 25 slowest (CI must stay well under its 90 minutes)
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
export CARMA_DATA ?= $(abspath ../shared/datasets/carma)
DEMO_OUT ?= out/demo
# Workers of the full tier; Ray, the browser and PostgreSQL tests keep to one worker each (xdist_group).
WORKERS ?= 2
PYTEST := $(BIN)/python -m pytest

.PHONY: install demo test test-all lint bench clean

# The demo's install: the core and the perception extra (MediaPipe for the offline reasoner).
$(BIN)/carma: pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "make: $(PYTHON) not found (carma needs Python 3.10 to 3.12: make PYTHON=python3.12 ...)"; exit 2; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[perception]'
	@touch $(BIN)/carma

# Everything else: every backend's extra and the dev tools (tests, lint).
$(VENV)/.all-extras: $(BIN)/carma
	$(BIN)/python -m pip install --quiet -e '.[dev,perception,ros,postgres,mongo,view,rerun,ray]'
	@touch $@

install: $(VENV)/.all-extras

demo: $(BIN)/carma
	$(BIN)/carma run scene_009_PsortO --config trigger --reasoner local --out $(DEMO_OUT) --overwrite

# The services the tests use, started as root (Chromium for the report, PostgreSQL for Memory);
# without root they are skipped, and the tests that need them say so.
define services
	if [ "$$(id -u)" = 0 ]; then bash .ci/chromium.sh || echo "make: chromium not installed: the browser tests will skip"; fi; \
	if [ -z "$$CARMA_TEST_POSTGRES_URL" ] && [ "$$(id -u)" = 0 ]; then eval "$$(bash .ci/postgres.sh)"; fi
endef

test: install
	@$(services); \
	$(PYTEST) -q -m "not slow" -n $(WORKERS) --dist loadgroup

test-all: install
	@$(services); \
	CARMA_TEST_TIER=all $(PYTEST) -q -n $(WORKERS) --dist loadgroup --durations=25

lint: install
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy
	$(BIN)/lint-imports

bench: install
	$(BIN)/python benchmarks/bench_prompt.py
	$(BIN)/python benchmarks/bench_memory.py
	$(BIN)/python benchmarks/bench_perception.py --action-detector carma.perception.action:pose_frame_detector
	$(BIN)/python benchmarks/bench_local.py
	$(BIN)/python benchmarks/bench_live.py
	$(BIN)/python benchmarks/bench_batch.py

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
