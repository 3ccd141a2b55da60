# `make demo` and `make test` do all set-up themselves (system packages, venv).
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= out

.PHONY: setup demo test lint bench eval eval-map eval-map-heldout eval-net train clean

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

# Issue 5: the fused map on ten runs (five recordings, stereo and RGB-D), map tables
# into docs/benchmarks.md; about 15 minutes of the 2-core machine.
eval-map: $(STAMP)
	PY=$(PY) OUT=$(OUT) bash scripts/eval_map.sh

# The same on three recordings held out at the ninth session's start (seeds
# 93101-93103; it then fixed three faults found on them), blocks map-ho93101 ...,
# on three fixed at its end and run once (93201-93203), blocks map-fr93201 ..., and
# on three fixed at the tenth session's start (93301-93303), blocks map-f293301 ...,
# on three fixed at the eleventh's (93401-93403), blocks map-f393401 ..., and on
# three fixed later in it (93501-93503), blocks map-f493501 ..., and on three fixed
# at the twelfth's start (93601-93603), blocks map-f593601 ..., and on three fixed at
# the thirteenth's end and run once on the fourteenth's final code (93701-93703),
# blocks map-f693701 ..., and on three fixed at the fourteenth's end and run once on
# the fifteenth's final code (93801-93803), blocks map-f793801 ..., and on three fixed
# at the fifteenth's end and run once on the sixteenth's final code (93901-93903),
# blocks map-f893901 ..., and on three fixed at the sixteenth's end and run once on
# the seventeenth's final code (94001-94003), blocks map-f994001 ..., and on three
# fixed at the seventeenth's end and run once on the eighteenth's final code
# (94101-94103), blocks map-f1094101 ..., and on three fixed at the eighteenth's end
# and run once on the nineteenth's final code (94201-94203), blocks map-f1194201 ...,
# and on fresh12-fresh47 (94301-97903; each set's comment in scripts/eval_map.sh says
# when it was fixed and run); about 2 minutes each.  SET=fresh48 (98001-98003, fixed in
# the forty-fourth session) is held out: run it once, on a final code, with
# `SET=fresh48 bash scripts/eval_map.sh`.
eval-map-heldout: $(STAMP)
	PY=$(PY) OUT=$(OUT) SET=heldout bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh2 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh3 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh4 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh5 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh6 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh7 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh8 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh9 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh10 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh11 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh12 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh13 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh14 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh15 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh16 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh17 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh18 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh19 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh20 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh21 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh22 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh23 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh24 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh25 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh26 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh27 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh28 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh29 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh30 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh31 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh32 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh33 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh34 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh35 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh36 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh37 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh38 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh39 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh40 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh41 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh42 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh43 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh44 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh45 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh46 bash scripts/eval_map.sh
	PY=$(PY) OUT=$(OUT) SET=fresh47 bash scripts/eval_map.sh

# The shipped network, reproduced: training data (165 scenes x 8 frames, seed 20000),
# validation data (5 x 8, seed 30000), 16 epochs from scratch with seed 0, then export
# into the package (FP32 ONNX, bare PyTorch weights, INT8 calibrated on the validation
# frames).  About 80 minutes of 2 CPU cores; see src/orbitsight/net/weights/MODEL_CARD.md.
TRAIN_DIR ?= $(OUT)/train
WEIGHTS := src/orbitsight/net/weights/orbitsight_yolact_kp
train: $(STAMP)
	$(PY) -m orbitsight generate --out $(TRAIN_DIR)/data --frames 8 --scenes 165 --seed 20000 --workers 2
	$(PY) -m orbitsight generate --out $(TRAIN_DIR)/val --frames 8 --scenes 5 --seed 30000 --workers 2
	$(PY) -m orbitsight train --data $(TRAIN_DIR)/data --val $(TRAIN_DIR)/val --val-frames 40 --out $(TRAIN_DIR)/run --epochs 16 --batch 8 --seed 0 --threads 1
	$(PY) -m orbitsight export $(TRAIN_DIR)/run/best.pt --out $(WEIGHTS).onnx --pt $(WEIGHTS).pt --int8 $(WEIGHTS)_int8.onnx --calib $(TRAIN_DIR)/val

# The network on held-out scenes (10 scenes x 10 frames, seed 95001, never used in
# training), through the whole pipeline with stereo depth; per-class table into
# docs/benchmarks.md.
NET_EVAL_SEED ?= 95001
eval-net: $(STAMP)
	$(PY) -m orbitsight generate --out $(OUT)/eval-net/rec --frames 10 --scenes 10 --seed $(NET_EVAL_SEED) --workers 2 --overwrite --quiet
	$(PY) -m orbitsight run $(OUT)/eval-net/rec --out $(OUT)/eval-net/res --quiet
	$(PY) -m orbitsight eval $(OUT)/eval-net/rec $(OUT)/eval-net/res --md docs/benchmarks.md --label network-stereo
