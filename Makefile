# Phalanx: the two commands of the quick start, and a few more.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: demo test test-fast dev lint format types bench clean

$(BIN)/phalanx: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	@touch $@

# dev on a fresh clone: one install of the dev extra (it holds the test extra), not the test
# extra first and then the same editable package built again for the dev tools
$(BIN)/ruff: pyproject.toml
	test -x $(BIN)/pip || { $(PYTHON) -m venv $(VENV) && $(BIN)/pip install -q --upgrade pip; }
	$(BIN)/pip install -q -e '.[dev]'
	@touch $(BIN)/phalanx $@

## demo: set up and run the paper's 4-robot calibrated square; writes runs/paper_static_calibrated/
demo: $(BIN)/phalanx
	$(BIN)/phalanx sim examples/paper_static_calibrated.toml

## test: set up and run the whole test suite (multi-process tests included)
test: $(BIN)/phalanx
	$(BIN)/pytest

## test-fast: skip the tests that start real processes, a router, a browser or containers
test-fast: $(BIN)/phalanx
	$(BIN)/pytest -m "not (multiprocess or browser or docker or slow)"

## dev: the test tools plus ruff, mypy and pre-commit
dev: $(BIN)/ruff

## lint: ruff's lint and format checks; format: apply the formatter
lint: dev
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: dev
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

## types: mypy (strict on core, wire, scenario, agents, clock, loop, world, operator, recording, analysis)
types: dev
	$(BIN)/mypy

## bench: print the performance figures
bench: $(BIN)/phalanx
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b; done

clean:
	rm -rf runs .pytest_cache
