"""Which runs a change to the object fusion (map/fusion.py) can change, without
rerunning them: each run's frames.jsonl holds, frame by frame, the estimates stage 4
gave the fusion, so feeding them to ``ObjectFusion`` again replays the run's fusion.

    PYTHONPATH=OLD/src python scripts/fusion_replay.py OUT ... > old.json
    PYTHONPATH=src     python scripts/fusion_replay.py OUT ... > new.json
    python scripts/fusion_replay.py --compare old.json new.json

Per run (an ``orbitsight run`` output folder) it writes the track each estimate joined
and the map object each ended in, both numbered in order of first appearance.  A run
whose two partitions are the same with either code gives the map the same fused
estimates every frame (``ObjectFusion.current``, which the obstacle layer uses) and at
the end (``objects``), so its scene is the same up to frames.jsonl's rounding; the runs
``--compare`` prints need a full rerun.  The thirtieth session screened its fusion gate
this way: 5 of 110 runs changed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from orbitsight.io.results import read_frames_jsonl
from orbitsight.map.fusion import FusionConfig, ObjectFusion
from orbitsight.structures import ObjectEstimate


def _estimates(frame: dict) -> list[ObjectEstimate]:
    return [ObjectEstimate(o["class"], 0, o["score"], o["params"], np.asarray(o["T_cam_obj"]),
                           np.asarray(o["T_world_obj"]), o["detection"],
                           extra={k: o[k] for k in ("open_sides", "unmeasured", "guessed_sides")
                                  if k in o})
            for o in frame["objects"]]


def replay(out: Path, cfg: FusionConfig | None = None) -> tuple[ObjectFusion, dict]:
    """The fusion after replaying ``out``/frames.jsonl (``cfg`` default: the default
    FusionConfig), and its partitions: 'tracks' and 'objects', one number per estimate
    in file order."""
    fusion = ObjectFusion(cfg or FusionConfig())
    joined = []  # (frame, track id) per estimate
    for frame in read_frames_jsonl(Path(out) / "frames.jsonl"):
        joined += [(frame["frame"], t) for t in fusion.update(frame["frame"],
                                                              _estimates(frame))]
    owner = {id(o): k.id for k in fusion._merged() for o in k.observations}
    ends = {(t.id, o.frame): owner[id(o)] for t in fusion.tracks for o in t.observations}

    def numbered(ids):
        first: dict[int, int] = {}
        return [first.setdefault(i, len(first)) for i in ids]

    return fusion, {"tracks": numbered(t for _, t in joined),
                    "objects": numbered(ends[(t, f)] for f, t in joined)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="+", type=Path,
                    help="run output folders, or with --compare two files this wrote")
    ap.add_argument("--compare", action="store_true",
                    help="print the runs whose partitions differ between two files")
    args = ap.parse_args(argv)
    if args.compare:
        if len(args.paths) != 2:
            ap.error("--compare takes two files")
        try:
            a, b = (json.loads(p.read_text()) for p in args.paths)
        except (OSError, json.JSONDecodeError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        for run in sorted(set(a) | set(b)):
            if run not in a or run not in b:
                print(f"{run}: in one file only")
            elif a[run] != b[run]:
                what = [k for k in ("tracks", "objects") if a[run][k] != b[run][k]]
                print(f"{run}: {' and '.join(what)} differ")
        return 0
    out = {}
    for p in args.paths:
        if not (p / "frames.jsonl").is_file():
            print(f"error: {p / 'frames.jsonl'}: no such file", file=sys.stderr)
            return 1
        out[str(p)] = replay(p)[1]
    json.dump(out, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
