# Fortezza: the two commands are `make demo` and `make test`.
VENV := .venv
BIN := $(VENV)/bin
PYTEST_ARGS ?=

.PHONY: demo test test-all bench setup setup-test lint format lock clean

demo: setup  ## Build the sample site, process it, serve the viewer (prints the URL)
	$(BIN)/fortezza demo

test: setup-test  ## Lint, type check + default test suite (no GPU; browser and PostgreSQL tests included)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	@set -e; PG=$$(scripts/test-postgres.sh 2>/dev/null || true); \
	if [ -n "$$PG" ]; then export FORTEZZA_TEST_POSTGRES_URL="$${PG#* }"; fi; \
	status=0; $(BIN)/python -m pytest -m "not slow and not gpu" $(PYTEST_ARGS) || status=$$?; \
	if [ -n "$$PG" ]; then scripts/test-postgres.sh stop "$${PG%% *}"; fi; exit $$status

test-all: setup-test  ## Every test, slow ones included (GPU tests skip without CUDA)
	$(MAKE) test PYTEST_ARGS="-m ''"

bench: setup  ## Every benchmark in bench/, tables printed and written to docs/bench/
	$(BIN)/python -m bench

setup:
	@scripts/setup.sh

setup-test:
	@scripts/setup.sh --test

lint:  ## ruff and mypy (configured in pyproject.toml)
	$(BIN)/ruff check . && $(BIN)/ruff format --check . && $(BIN)/mypy

format:
	$(BIN)/ruff format . && $(BIN)/ruff check --fix .

lock:  ## Refresh constraints.txt from the current environment
	$(BIN)/python -m pip freeze --exclude-editable | grep -v '^-e' > constraints.txt

clean:
	rm -rf $(VENV) demo-site .pytest_cache .mypy_cache
