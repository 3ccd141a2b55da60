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

# The geometry stages on recordings never used in development (seed 90001), oracle
# detections degraded like a network's, with stereo and with sensor (RGB-D) depth;
# the tables go into docs/benchmarks.md.
EVAL_SEED ?= 90001
EVAL_FRAMES ?= 40
eval: $(STAMP)
	$(PY) -m orbitsight generate --out $(OUT)/eval/rec --frames $(EVAL_FRAMES) --seed $(EVAL_SEED) --workers 2 --overwrite --quiet
	$(PY) -m orbitsight run $(OUT)/eval/rec --out $(OUT)/eval/res-stereo --detector oracle --degrade --quiet
	$(PY) -m orbitsight eval $(OUT)/eval/rec $(OUT)/eval/res-stereo --md docs/benchmarks.md --label oracle-stereo
	$(PY) -m orbitsight generate --out $(OUT)/eval/rec-rgbd --frames $(EVAL_FRAMES) --seed $(EVAL_SEED) --depth --workers 2 --overwrite --quiet
	$(PY) -m orbitsight run $(OUT)/eval/rec-rgbd --out $(OUT)/eval/res-rgbd --detector oracle --degrade --quiet
	$(PY) -m orbitsight eval $(OUT)/eval/rec-rgbd $(OUT)/eval/res-rgbd --md docs/benchmarks.md --label oracle-rgbd
