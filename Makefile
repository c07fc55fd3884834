# rlc: the two set-up commands are `make run` and `make test` (README).
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.rlc-installed
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: install run test test-quick test-slow bench lint clean mutate

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml setup.py rlc_cli/uncertainty/_kernels_c.pyx rlc_cli/core/_condensed_c.pyx | $(BIN)/python  # the kernels: docs/kernels.md
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

run: install            ## the default experiment
	$(BIN)/rlc run
	@echo ""
	@echo "Next (the run above is the newest directory under runs/):"
	@echo "  $(BIN)/rlc ls runs                       every run, its status and headline numbers"
	@echo "  $(BIN)/rlc plot RUN_DIR -o fig.pdf       a figure (--kind tube | parameters | trajectory ...)"
	@echo "  $(BIN)/rlc view RUN_DIR --web            the Rerun recording in a browser"
	@echo "  $(BIN)/rlc report runs -o report.html    one page: the comparison, the figures, every run"
	@echo "  $(BIN)/rlc run -m controller=lambda_tube,robust_tube,nominal_mpc seed=0,1   a sweep, then rlc compare"

# one xdist worker more than the cores this process may use: some tests wait (subprocess start-up, signals, the web
# viewer's socket), and the extra worker runs another test meanwhile (TEST_WORKERS=N overrides)
TEST_WORKERS ?= $(shell $(PYTHON) -c 'import os; print(len(os.sched_getaffinity(0)) + 1)')

test: install           ## the default (fast) suite, on every core (independent tests, grouped by module)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

QUICK := tests/test_polytope.py tests/test_sme.py tests/test_sme_closed_form.py tests/test_architecture.py \
         tests/test_author_constants.py tests/test_sqp_ilc_core.py

test-quick: install     ## the inner loop (under a minute): set algebra, set membership, the architecture, constants
	$(BIN)/python -m pytest -q -n auto $(QUICK)

test-slow: install      ## long reproduction runs
	$(BIN)/python -m pytest -q -m slow -n auto --dist loadgroup

bench: install          ## every figure in one table, ratios against a baseline measured in the same run
	$(BIN)/python benchmarks/bench_all.py    # -> benchmarks/results/bench.{json,md}; parts: --only NAME...
	$(BIN)/python benchmarks/readme_table.py # the README's performance table is that bench.md

# mutation testing (docs/mutation.md), outside `make test`: MODULES=rlc_cli/core/polytope.py (paths, or folders ending
# in /) runs a subset, MUTATE_CHILDREN mutants at a time, at the lowest priority; resumes where the last run stopped
# (tools/mutate.py --rerun: all again); the table of docs/mutation.md is rewritten from mutants/ at the end
MODULES ?=
MUTATE_CHILDREN ?= 1
mutate: install
	nice -n 19 $(BIN)/python tools/mutate.py --max-children $(MUTATE_CHILDREN) $(MODULES)
	$(BIN)/python tools/mutation_report.py

lint: install           ## style, and the architecture's import contracts (pyproject.toml)
	$(BIN)/python -m ruff check rlc_cli tests benchmarks
	$(BIN)/lint-imports

clean:
	rm -rf $(VENV) .pytest_cache
