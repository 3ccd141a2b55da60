"""Stages 3-4 time per object by class, from the timings ``orbitsight run`` records.

Reads ``frames.jsonl`` of one or more runs (``detection_timing_ms``: lift + min-cut,
then fit, per detection) and prints, per class of the placed object (and for the
detections the fit skipped), how many there are and the median, mean and 90th
percentile of lift + min-cut + fit in ms.  `make bench` measures the same stages on
a few fresh scenes; this gives their cost over whole map runs, where some classes take
their slow paths (the cloud-only and rim fits) far more often.

    .venv/bin/python scripts/fit_time_by_class.py out/eval-map/*_out

The numbers are the machine's of the run that wrote them.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from orbitsight.io.results import read_frames_jsonl


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="output folders of orbitsight run")
    args = ap.parse_args()
    times = defaultdict(list)
    for run in args.runs:
        path = Path(run) / "frames.jsonl"
        if not path.is_file():
            ap.error(f"{path} does not exist")
        for frame in read_frames_jsonl(path):
            placed = {o["detection"]: o["class"] for o in frame.get("objects", [])}
            for t in frame.get("detection_timing_ms", []):
                times[placed.get(t["detection"], "(skipped)")].append(t["refine"] + t["fit"])
    print(f"({len(args.runs)} runs)")
    print("| class | objects | median ms | mean ms | p90 ms | total s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for cls in sorted(times, key=lambda c: -np.median(times[c])):
        v = np.asarray(times[cls])
        print(f"| {cls} | {len(v)} | {np.median(v):.1f} | {v.mean():.1f} | "
              f"{np.percentile(v, 90):.1f} | {v.sum() / 1000:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
