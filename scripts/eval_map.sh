#!/usr/bin/env bash
# Issue 5's measurement: the fused map on generated recordings with a moving camera
# and obstacles, each with stereo depth and as an RGB-D copy (--depth), degraded
# oracle detections.  Writes each run's map table into docs/benchmarks.md (blocks
# map-NAME); the full `orbitsight eval` output of every run stays in OUT/eval-map.
#   map60     seed 91001, 60 frames (open space, a fuel tank, a handrail, debris)
#   map40h    seed 91005, 40 frames, one moving object (hull, brackets, a cable)
#   map92001  seeds 92001-92003, 60 frames (92003: one moving object), chosen in
#   map92002  the fifth session before any of them was run
#   map92003
set -euo pipefail
PY=${PY:-.venv/bin/python}
OUT=${OUT:-out}/eval-map
MD=${MD:-docs/benchmarks.md}
mkdir -p "$OUT"
rm -f "$OUT/blocks.md"
while read -r name seed frames moving; do
  for kind in stereo rgbd; do
    run=$name; extra=""
    if [ "$kind" = rgbd ]; then run=${name}d; extra="--depth"; fi
    $PY -m orbitsight generate --out "$OUT/$run" --frames "$frames" --seed "$seed" \
      --moving "$moving" $extra --workers 2 --overwrite --quiet
    $PY -m orbitsight run "$OUT/$run" --out "$OUT/${run}_out" --detector oracle --degrade --quiet
    $PY -m orbitsight eval "$OUT/$run" "$OUT/${run}_out" --md "$OUT/blocks.md" --label "$run" \
      > "$OUT/${run}_eval.txt"
  done
done <<'RUNS'
map60 91001 60 0
map40h 91005 40 1
map92001 92001 60 0
map92002 92002 60 0
map92003 92003 60 1
RUNS
$PY - "$OUT/blocks.md" "$MD" <<'PYEOF'
import re
import sys
from pathlib import Path

from orbitsight.bench import replace_block

blocks, md = Path(sys.argv[1]).read_text(), Path(sys.argv[2])
text = md.read_text()
for name, body in re.findall(r"<!-- (map-[\w-]+):start -->\n(.*?)\n<!-- \1:end -->", blocks, re.S):
    text = replace_block(text, body, name)
md.write_text(text)
PYEOF
echo "map tables written into $MD; full reports in $OUT/*_eval.txt"
