# Two commands on a fresh machine with only Python 3.11:
#   make demo   sets up .venv and runs the simulated demo (embedded router, no robot)
#   make test   sets up .venv and runs lint, types, layering contracts and the tests
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: demo test lint bench venv clean

$(BIN)/fremen-nav: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	@touch $@

venv: $(BIN)/fremen-nav

demo: venv
	$(BIN)/fremen-nav demo --out out/demo

lint: venv
	$(BIN)/ruff check .
	$(BIN)/mypy nodes fremen planner drivers
	$(BIN)/lint-imports

test: lint
	$(BIN)/python -m pytest -q

bench: venv
	$(BIN)/fremen-nav bench fremen --json out/bench-fremen.json

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache .hypothesis
