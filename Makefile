# The two commands a newcomer runs: `make demo` and `make test`. Each installs into .venv itself.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
WORLD ?= data/world
RUNS ?= runs/demo

.PHONY: demo demo-full test test-fast lint install clean-demo

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt torch==2.13.0
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)  # also part of `make test` (tests/test_lint.py)
	$(BIN)/python -m ruff check src tests benchmarks scripts

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

demo: $(STAMP)
	WORLD=$(WORLD) RUNS=$(RUNS) PATH="$(abspath $(BIN)):$$PATH" bash scripts/demo.sh

demo-full: $(STAMP)
	DEMO_PROFILE=full WORLD=$(WORLD) RUNS=runs/demo-full PATH="$(abspath $(BIN)):$$PATH" bash scripts/demo.sh

clean-demo:
	rm -rf $(RUNS) $(WORLD)
