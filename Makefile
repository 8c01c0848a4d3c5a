# evoworld-build: `make help` lists the targets. Every target that needs the environment
# depends on `setup`, so each works as the first command typed in a fresh clone.
SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
MAKEFLAGS += --warn-undefined-variables --no-builtin-rules
.DELETE_ON_ERROR:
.DEFAULT_GOAL := help

VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
EVOWORLD := $(VENV)/bin/evoworld
STAMP := $(VENV)/.setup-stamp
SCENE ?=
VERSION ?=
SEED_FILE ?=
OUT ?= build
PYTEST_ARGS ?=

.PHONY: help setup test test-slow lint build-scene release clean check-scene

help: ## Show this help
	@grep -E '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-14s %s\n", $$1, $$2}'

setup: $(STAMP) ## Create .venv, install libusb-1.0-0 (for open3d) if missing, install the package with test and release extras

$(STAMP): pyproject.toml
	@bash scripts/ensure-system-deps.sh
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,release]'
	@touch $(STAMP)

test: setup ## Run the test suite (fast tests; `make test-slow` for the heavy ones)
	$(PY) -m pytest $(PYTEST_ARGS)

test-slow: setup ## Run the heavy tests (`pytest -m slow`; installs the ray extra for the Ray executor test)
	$(PY) -m pip install --quiet -e '.[test,release,ray]'
	$(PY) -m pytest -m slow $(PYTEST_ARGS)

lint: setup ## ruff over the library (includes the ban on unseeded numpy.random calls)
	$(VENV)/bin/ruff check evoworld_build adapters audits

check-scene:
	@if [ -z "$(SCENE)" ]; then \
	  echo "make build-scene needs SCENE=<id>. Available scenes:" >&2; \
	  $(PYTHON) scripts/list-scenes.py >&2; exit 2; fi

build-scene: check-scene setup ## Build one scene end to end: make build-scene SCENE=<id> [OUT=build]
	$(EVOWORLD) build-scene $(SCENE) --out $(OUT)

release: setup ## Build, audit and publish a release: make release VERSION=x.y.z SEED_FILE=secret.txt
	@[ -n "$(VERSION)" ] || { echo "make release needs VERSION=x.y.z" >&2; exit 2; }
	@[ -n "$(SEED_FILE)" ] || { echo "make release needs SEED_FILE=<file holding the secret root seed>" >&2; exit 2; }
	$(EVOWORLD) release --version $(VERSION) --out $(OUT) --seed-file $(SEED_FILE) --solvability

clean: ## Remove build outputs and caches (keeps .venv)
	rm -rf $(OUT) .cache .pytest_cache .ruff_cache
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
