# Two entry points: `make demo` and `make test`. Both set everything up first (idempotent).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup test test-fast demo lint bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@bash tools/setup_system.sh
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

test: setup
	$(BIN)/python -m pytest

# while iterating: everything but the end-to-end runs marked slow (the demo, minutes)
test-fast: setup
	$(BIN)/python -m pytest -m "not slow"

demo: setup
	$(BIN)/hulltrack demo

lint: setup
	$(BIN)/ruff check recon descriptors motion tracker tools tests bench

bench: setup
	@for b in bench/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) .pytest_cache
