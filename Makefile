# lightslab: every target bootstraps its own virtualenv in .venv/ (Python >= 3.12, uv).
SHELL := /bin/bash
PYTHON := $(shell scripts/find-python.sh)
UV := $(shell scripts/find-uv.sh)
export UV_PYTHON_DOWNLOADS := never
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
VENV := .venv
BIN := $(VENV)/bin
OUT ?= out
PYTEST_WORKERS ?= 2

.PHONY: setup test lint typecheck layers demo bench clean

$(VENV)/.synced: pyproject.toml uv.lock
	$(UV) sync --frozen --python $(PYTHON)
	@touch $@

setup: $(VENV)/.synced ## create .venv with everything (CLI: .venv/bin/lightslab)

lint: setup
	$(BIN)/ruff check lightslab tests benchmarks

typecheck: setup
	$(BIN)/pyright lightslab

layers: setup
	$(BIN)/lint-imports

test: lint layers typecheck ## lint, layer contracts, types, then the test suite
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS) -q --durations=10 -m "not serial"
	$(BIN)/python -m pytest -q -m serial  # timing: scan time under load, estimate_duration

demo: setup ## the main job on the built-in data; prints where the outputs are
	$(BIN)/lightslab demo --out $(OUT)/demo

bench: setup ## all benchmarks (each prints its table last), then the accuracy-vs-time report
	@mkdir -p $(OUT)/bench
	$(BIN)/python benchmarks/render.py --json $(OUT)/bench/render.json
	$(BIN)/python benchmarks/sim.py --json $(OUT)/bench/sim.json
	$(BIN)/python benchmarks/calibration.py --sim --json $(OUT)/bench/calibration.json
	$(BIN)/python benchmarks/compression.py --json $(OUT)/bench/compression.json
	$(BIN)/python benchmarks/compression_views.py --json $(OUT)/bench/compression_views.json
	$(BIN)/python benchmarks/drivers.py --json $(OUT)/bench/drivers.json
	$(BIN)/python benchmarks/scan.py --json $(OUT)/bench/scan.json
	$(BIN)/python benchmarks/report.py --dir $(OUT)/bench

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
