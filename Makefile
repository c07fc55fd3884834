# rlc: the two set-up commands are `make run` and `make test` (README).
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.rlc-installed
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: install run test test-slow bench lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

run: install            ## the default experiment
	$(BIN)/rlc run

test: install           ## the default (fast) suite, on every core (independent tests, grouped by module)
	$(BIN)/python -m pytest -q -n auto --dist loadscope

test-slow: install      ## long reproduction runs
	$(BIN)/python -m pytest -q -m slow -n auto --dist loadscope

bench: install          ## every figure in one table, ratios against a baseline measured in the same run
	$(BIN)/python benchmarks/bench_all.py    # -> benchmarks/results/bench.{json,md}; parts: --only NAME...

lint: install           ## style, and the architecture's import contracts (pyproject.toml)
	$(BIN)/python -m ruff check rlc_cli tests benchmarks
	$(BIN)/lint-imports

clean:
	rm -rf $(VENV) .pytest_cache
