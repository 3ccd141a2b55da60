# `make demo` and `make test` do all set-up themselves (system packages, venv).
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= out

.PHONY: setup demo test lint bench eval clean

$(STAMP): pyproject.toml scripts/setup.sh
	VENV=$(VENV) bash scripts/setup.sh

setup: $(STAMP)

demo: $(STAMP)
	$(PY) -m orbitsight demo --out $(OUT)/demo

lint: $(STAMP)
	$(PY) -m ruff check src tests

test: $(STAMP) lint
	$(PY) -m pytest -q -n 2

bench: $(STAMP)
	$(PY) -m orbitsight bench --out docs/benchmarks.md

clean:
	rm -rf $(OUT) .pytest_cache
