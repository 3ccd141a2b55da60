"""Per true target: how many frames measured one parameter, how far off, and the fused value.

Reads the outputs of ``orbitsight run`` (``detections.json`` with the oracle's
``gt_instance_id``, ``frames.jsonl``, ``scene.json``) beside the generated recordings
they came from.  Every placed object of the class is matched to its true target through
its detection; an estimate whose ``unmeasured`` names the parameter held the fit's
guess, the others measured it.  For each target with any estimate it prints the counts,
the median signed error of the measured estimates (mm for lengths), and the error of
the map object placed nearest the target's true pose at the last processed frame
(within 0.15 m).  Ground truth is used only to score.

    .venv/bin/python scripts/measured_by_track.py \
        out/f21/eval-map/f2195203:out/f21/eval-map/f2195203_out [REC:OUT ...] \
        [--class antenna_dish --param F]

The twenty-eighth session chose ``FusionConfig.part_min_measured`` with it (docs/map.md,
*Fusion*, *A parameter only one part measures*).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from orbitsight.catalog import get_template
from orbitsight.io.results import placed_with_truth, read_frames_jsonl


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="RECORDING:OUT pairs (OUT from orbitsight run)")
    ap.add_argument("--class", dest="cls", default="antenna_dish")
    ap.add_argument("--param", default="F")
    args = ap.parse_args()
    tpl = get_template(args.cls)
    if args.param not in tpl.param_ranges:
        ap.error(f"{args.cls} has no parameter {args.param!r} ({', '.join(tpl.param_names)})")
    print(f"| run | target | true {args.param} | measured | guessed | measured, median "
          f"error (mm) | fused error (mm) |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for pair in args.runs:
        rec_s, sep, out_s = pair.partition(":")
        if not sep:
            ap.error(f"{pair!r} is not RECORDING:OUT")
        rec, out = Path(rec_s), Path(out_s)
        for f in (out / "detections.json", out / "frames.jsonl", out / "scene.json",
                  rec / "gt" / "frames"):
            if not f.exists():
                ap.error(f"{f} does not exist")
        measured, guessed = defaultdict(list), defaultdict(int)
        for _, o, t in placed_with_truth(rec, out, args.cls):
            if args.param in (o.get("unmeasured") or ()):
                guessed[t["id"]] += 1
            else:
                measured[t["id"]].append(o["params"][args.param] - t["params"][args.param])
        scene = json.loads((out / "scene.json").read_text())
        last = read_frames_jsonl(out / "frames.jsonl")[-1]["frame"]  # the map's truth
        gt = json.loads((rec / "gt" / "frames" / f"{last:06d}.json").read_text())
        last_truth = {t["id"]: t for t in gt["targets"]}
        for tid in sorted(set(measured) | set(guessed)):
            t = last_truth[tid]
            pos = np.asarray(t["T_world_obj"])[:3, 3]
            near = [(np.linalg.norm(np.asarray(m["T_world_obj"])[:3, 3] - pos), m)
                    for m in scene["objects"] if m["class"] == args.cls]
            near = [m for d, m in sorted(near, key=lambda x: x[0]) if d < 0.15]
            fused = (f"{1000 * (near[0]['params'][args.param] - t['params'][args.param]):+.0f}"
                     if near else "none")
            m = measured[tid]
            err = f"{1000 * np.median(m):+.0f}" if m else "–"
            print(f"| {out.name} | {tid} | {t['params'][args.param]:.3f} | {len(m)} | "
                  f"{guessed[tid]} | {err} | {fused} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
