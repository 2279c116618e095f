# carma: two commands do all set-up.
#   make demo   creates .venv if missing, installs carma, runs the pipeline offline on the sample scene
#   make test   creates .venv if missing, installs carma, starts PostgreSQL and installs Chromium where
#               possible (root), runs the tests
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
export CARMA_DATA ?= $(abspath ../shared/datasets/carma)
DEMO_OUT ?= out/demo

.PHONY: install demo test lint bench clean

$(BIN)/carma: pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "make: $(PYTHON) not found (carma needs Python 3.10 to 3.12: make PYTHON=python3.12 ...)"; exit 2; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,perception,ros,postgres,mongo,view,rerun,ray]'
	@touch $(BIN)/carma

install: $(BIN)/carma

demo: install
	$(BIN)/carma run scene_009_PsortO --config trigger --reasoner local --out $(DEMO_OUT) --overwrite

test: install
	@if [ "$$(id -u)" = 0 ]; then bash .ci/chromium.sh || echo "make: chromium not installed: the browser tests will skip"; fi
	@if [ -z "$$CARMA_TEST_POSTGRES_URL" ] && [ "$$(id -u)" = 0 ]; then \
		eval "$$(bash .ci/postgres.sh)"; fi; \
	$(BIN)/python -m pytest -q

lint: install
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy

bench: install
	$(BIN)/python benchmarks/bench_prompt.py
	$(BIN)/python benchmarks/bench_memory.py
	$(BIN)/python benchmarks/bench_perception.py --action-detector carma.perception.action:pose_frame_detector
	$(BIN)/python benchmarks/bench_local.py
	$(BIN)/python benchmarks/bench_live.py
	$(BIN)/python benchmarks/bench_batch.py

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
