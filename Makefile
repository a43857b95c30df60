# Two entry points: `make reproduce` and `make test`. Both bootstrap .venv on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: reproduce test lint bench clean-cache

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip
	$(BIN)/python -m pip install -e '.[test]'
	touch $(STAMP)

reproduce: $(STAMP)
	$(BIN)/ftoc reproduce --out results/paper

test: $(STAMP)
	$(BIN)/python -m ruff check src tests benchmarks $(wildcard examples)
	$(BIN)/python -m pytest -q -m "not slow"

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_simulate.py

# numba's on-disk cache does not see edits to called kernels in other files; clear it after edits.
clean-cache:
	find src -name '__pycache__' -type d -prune -exec rm -rf {} +
