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

.PHONY: setup test lint typecheck layers demo stability bench clean

$(VENV)/.synced: pyproject.toml uv.lock
	$(UV) sync --frozen --python $(PYTHON)
	@touch $@

WEB_BUNDLE := lightslab/viewer/static/viewer.js
NPM := $(shell command -v npm 2>/dev/null)

web/node_modules/.installed: web/package.json web/package-lock.json
ifdef NPM
	$(NPM) ci --prefix web --no-audit --no-fund --loglevel=error
	@touch $@
else
	@echo "setup: npm not found; the browser viewer (lightslab view) needs Node 20 and npm" >&2
endif

$(WEB_BUNDLE): web/node_modules/.installed web/build.mjs web/tsconfig.json $(wildcard web/src/*.ts)
ifdef NPM
	$(NPM) run --prefix web --silent build
else
	@echo "setup: npm not found; the browser viewer's bundle is not built" >&2
endif

setup: $(VENV)/.synced $(WEB_BUNDLE) ## create .venv with everything (CLI: .venv/bin/lightslab), build the web viewer

lint: setup
	$(BIN)/ruff check lightslab tests benchmarks

typecheck: setup
	$(BIN)/pyright lightslab
	$(NPM) run --prefix web --silent typecheck

layers: setup
	$(BIN)/lint-imports

test: lint layers typecheck ## lint, layer contracts, types, then the test suite
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS) -q --durations=10 -m "not serial"
	$(BIN)/python -m pytest -q -m serial  # timing: scan time under load, estimate_duration

demo: setup ## the main job on the built-in data; prints where the outputs are
	$(BIN)/lightslab demo --out $(OUT)/demo

stability: setup ## the numerical hard cases: each one's measured worst error against its bound
	$(BIN)/python -m pytest -m stability -n $(PYTEST_WORKERS) -q --stability-report

bench: setup ## every benchmark (each prints its table last), then the accuracy-vs-time report
	$(BIN)/lightslab report --out $(OUT)/bench

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache web/node_modules $(WEB_BUNDLE) $(WEB_BUNDLE).map
