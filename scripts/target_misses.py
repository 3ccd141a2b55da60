"""Why issue 5's one-to-one check misses the targets it misses: for each true target in
a run's workspace that is not mapped to exactly one map object, its class, the frames
that show it, the frames stage 4 placed it in, the cause, and the skip reasons its
detections got (an oracle run's detections.json names each detection's target).

    python scripts/target_misses.py out/eval-map out/f31/eval-map ...

Each folder has `scripts/eval_map.sh`'s layout: a recording NAME beside its run
NAME_out.  Prints a markdown table of the misses, then a count per class and cause.
The causes: 'placed in n frames' (under the map's two observations), 'not in the map'
(placed often enough, but no map object of its class lies within its gate) and
'duplicated' (one map object stands for it and another lies within its gate too).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import Counter, defaultdict
from pathlib import Path

from orbitsight.errors import OrbitsightError
from orbitsight.io.results import read_frames_jsonl
from orbitsight.map.evaluate import MapEvalConfig, workspace_targets

_NUMBER = re.compile(r"-?\d+(\.\d+)?")


def skip_reasons(results: Path) -> dict[int, Counter]:
    """Per true target id, its detections' skip reasons, counted by their wording with
    the numbers left out; each key is the first such reason seen, numbers kept."""
    by_image: dict[int, list[dict]] = defaultdict(list)
    for d in json.loads((results / "detections.json").read_text()):
        by_image[d["image_id"]].append(d)
    out: dict[int, Counter] = defaultdict(Counter)
    first: dict[tuple[int, str], str] = {}
    for frame in read_frames_jsonl(results / "frames.jsonl"):
        dets = by_image.get(frame["frame"], [])
        for s in frame.get("skipped", []):
            if s["detection"] >= len(dets):
                continue
            tid = dets[s["detection"]].get("gt_instance_id")
            if tid is None:
                continue
            shape = _NUMBER.sub("#", s["reason"])
            out[tid][first.setdefault((tid, shape), s["reason"])] += 1
    return out


def cause(row: dict, cfg: MapEvalConfig) -> str:
    n = row["frames_placed"]
    if n < cfg.min_observations:
        return f"placed in {n} frame{'' if n == 1 else 's'}"
    if not row["matched"]:
        return "not in the map"
    return "duplicated"


def misses(folder: Path, cfg: MapEvalConfig | None = None) -> list[dict]:
    """The misses of every run in ``folder`` (NAME beside NAME_out), in name order."""
    cfg = cfg or MapEvalConfig()
    rows = []
    for res in sorted(folder.glob("*_out")):
        rec = folder / res.name[:-len("_out")]
        if not (rec / "gt" / "scene.json").is_file():
            continue
        reasons = skip_reasons(res)
        for t in workspace_targets(rec, res, cfg):
            if not t["one_to_one"]:
                rows.append({"run": rec.name, **t, "cause": cause(t, cfg),
                             "reasons": reasons.get(t["target"], Counter()).most_common(2)})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", type=Path,
                    help="folders of recordings NAME beside their runs NAME_out")
    args = ap.parse_args(argv)
    rows = []
    for folder in args.folders:
        if not folder.is_dir():
            print(f"error: {folder}: no such folder", file=sys.stderr)
            return 1
        try:
            rows += misses(folder)
        except (OSError, OrbitsightError, json.JSONDecodeError, KeyError) as e:
            print(f"error: {folder}: {e}", file=sys.stderr)
            return 1
    print("| run | target | class | frames in view | frames placed | cause | "
          "main skip reasons (count) |")
    print("| --- | ---: | --- | ---: | ---: | --- | --- |")
    for r in rows:
        why = "; ".join(f"{text} ({n})" for text, n in r["reasons"]) or "–"
        print(f"| {r['run']} | {r['target']} | {r['class']} | {r['frames_seen']} | "
              f"{r['frames_placed']} | {r['cause']} | {why} |")
    print()
    few = f"placed in under {MapEvalConfig().min_observations} frames"
    by = Counter((r["class"], few if r["cause"].startswith("placed") else r["cause"])
                 for r in rows)
    print(f"{len(rows)} targets not mapped one-to-one" + (":" if rows else ""))
    for (cls, why), n in sorted(by.items()):
        print(f"- {cls}, {why}: {n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
