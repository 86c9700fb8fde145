# navtiles: `make run` serves the demo map, `make test` runs every test. Both set up what they need.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMPS := .stamps
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
SYSTEM_PACKAGES := libusb-1.0-0 chromium nginx postgresql
BENCH_PACKAGES := wrk

.DEFAULT_GOAL := help

help: ## list the targets
	@grep -hE '^[a-z][a-z-]*:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-8s %s\n", $$1, $$2}'

$(STAMPS):
	@mkdir -p $(STAMPS)

system: | $(STAMPS) ## install the Debian packages navtiles needs (libusb for open3d, chromium for browser tests, nginx for the signed-tile test, postgresql for the tests on PostgreSQL)
	@missing=$$(for p in $(SYSTEM_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing $$missing"; \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends $$missing \
	  || { $(SUDO) apt-get update && $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends $$missing; }; \
	fi

$(STAMPS)/venv: pyproject.toml | $(STAMPS)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $@

venv: $(STAMPS)/venv ## create .venv and install navtiles with its development tools

WEB_SOURCES := $(shell find web/src web/index.html web/globe.html web/vite.config.* web/tsconfig*.json -type f 2>/dev/null)

web/node_modules/.package-lock.json: web/package.json web/package-lock.json
	cd web && npm ci --no-audit --no-fund
	@touch $@

web/dist/index.html: web/node_modules/.package-lock.json $(WEB_SOURCES)
	cd web && npm run build
	@touch $@

web: web/dist/index.html ## install the viewer's packages and build it into web/dist

setup: system venv web ## everything the other targets need

run: setup ## serve http://127.0.0.1:8000 with the demo map (prints a login URL)
	$(VENV)/bin/navtiles serve --demo --host 127.0.0.1 --port 8000

test: setup ## run all tests (unit, API, tiles validation, browser)
	$(VENV)/bin/pytest -q --durations=30

$(STAMPS)/bench: $(STAMPS)/venv | system
	@missing=$$(for p in $(BENCH_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing $$missing (the tile-serving benches load navtiles and nginx with wrk)"; \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends $$missing \
	  || { $(SUDO) apt-get update && $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends $$missing; }; \
	fi
	$(PY) -m pip install --quiet -e '.[dev,bench]'
	@touch $@

bench: $(STAMPS)/bench web/node_modules/.package-lock.json ## run the benchmarks (Open3D baselines included; the tile benches validate with the npm glTF validator); each prints one JSON object
	@for b in bench/*.py; do case $$b in bench/_*) continue;; esac; echo "# $$b" >&2; $(PY) $$b --json || exit 1; done

fuzz: venv ## fuzz every parser (atheris) FUZZ_SECONDS each (default 60; FUZZ_HARNESSES="las ply" picks; corpora in var/fuzz), then the API conformance test with CONFORMANCE_EXAMPLES (default 100) per operation
	@status=0; \
	$(PY) -m tests.fuzz.run --seconds $(or $(FUZZ_SECONDS),60) --corpus-root var/fuzz $(FUZZ_HARNESSES) || status=1; \
	NAVTILES_CONFORMANCE_EXAMPLES=$(or $(CONFORMANCE_EXAMPLES),100) $(VENV)/bin/pytest -q tests/test_conformance.py || status=1; \
	exit $$status

SOAK_SECONDS ?= 600
soak: setup ## load the service for SOAK_SECONDS (10 min) and check RSS, open files and that no report is lost
	$(PY) -m tests.loadgen --duration $(SOAK_SECONDS) --soak

lint: venv web/node_modules/.package-lock.json ## ruff on the Python code, tsc on the viewer, then make typecheck
	$(VENV)/bin/ruff check server workers tiles schemas tests bench
	cd web && npx tsc --noEmit
	@$(MAKE) --no-print-directory typecheck

typecheck: venv ## mypy on the Python packages (server workers tiles schemas; settings in pyproject.toml)
	$(VENV)/bin/mypy

schemas: venv ## regenerate schemas/openapi.json and web/src/core/types.ts from the pydantic models
	$(PY) -m server.schemagen

clean: ## remove build outputs (keeps ./var, the data directory)
	rm -rf $(STAMPS) web/dist artifacts .pytest_cache .mypy_cache

.PHONY: help system venv web setup run test bench fuzz soak lint typecheck schemas clean
