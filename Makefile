# Two entry points: `make reproduce` and `make test`. Both bootstrap .venv on a fresh machine.
# `make reproduce` installs the core only (the paper's arm needs no extra); `make test`
# installs the [dev] extra: every optional dependency, the docs tools, pytest, ruff, mypy and
# hypothesis.  `make docs` builds the documentation site into site/ (mkdocs.yml; strict: a
# warning or a broken link fails it); the test suite builds it too (tests/test_docs_site.py).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
CORE   := $(VENV)/.installed-core
DEV    := $(VENV)/.installed-dev
# the suite runs on every core (pytest-xdist); `make test TEST_WORKERS=0` runs it in one process
TEST_WORKERS ?= auto

.PHONY: reproduce test docs lint bench clean-cache

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip

$(CORE): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -e .
	touch $(CORE)

$(DEV): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -e '.[dev]'
	touch $(DEV) $(CORE)

reproduce: $(CORE)
	$(BIN)/ftoc reproduce --out results/paper

# the loops most tests share compile once (tests/_precompile.py) while ruff and mypy run
test: $(DEV)
	@$(BIN)/python tests/_precompile.py >$(VENV)/precompile.log 2>&1 & pre=$$!; \
	$(BIN)/python -m ruff check src tests benchmarks docs/_griffe $(wildcard examples) \
	  && $(BIN)/python -m mypy; st=$$?; \
	wait $$pre || echo "precompile failed: see $(VENV)/precompile.log"; \
	grep '^precompile' $(VENV)/precompile.log; exit $$st
	$(BIN)/python -m pytest -q -m "not slow" -n $(TEST_WORKERS)

docs: $(DEV)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

bench: $(CORE)
	$(BIN)/python benchmarks/bench_simulate.py

# numba's on-disk cache does not see edits to called kernels in other files; clear it after edits.
clean-cache:
	find src -name '__pycache__' -type d -prune -exec rm -rf {} +
