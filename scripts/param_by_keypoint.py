"""How far one parameter of a class is fitted off, split by whether a keypoint was seen.

Reads the outputs of ``orbitsight run`` (``detections.json`` with the oracle's
``gt_instance_id``, ``frames.jsonl``) beside the generated recordings they came from,
matches every placed object of the class to its true target through its detection,
and prints, for estimates whose keypoint was visible in the ground truth (visibility 2)
and for those whose keypoint was not, how many there are, how many have the parameter
off by more than ``--off`` of its true value, and how many sit at the catalog's lower
bound (within 1 % of the range) while the truth is farther than 10 % of the range above
it.  Ground truth is used only to score.

    .venv/bin/python scripts/param_by_keypoint.py out/eval-map/map92003:out/eval-map/map92003_out \
        [REC:OUT ...] [--class grapple_fixture --param S --keypoint knob --off 0.1]

The twenty-sixth session found with it that grapple fixtures seen without their knob
have their shaft length S fitted off far more often (docs/map.md, *A size fitted short*).
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from orbitsight.catalog import get_template
from orbitsight.io.results import placed_with_truth


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="RECORDING:OUT pairs (OUT from orbitsight run)")
    ap.add_argument("--class", dest="cls", default="grapple_fixture")
    ap.add_argument("--param", default="S")
    ap.add_argument("--keypoint", default="knob")
    ap.add_argument("--off", type=float, default=0.1, help="relative error counted as off")
    args = ap.parse_args()
    tpl = get_template(args.cls)
    if args.param not in tpl.param_ranges:
        ap.error(f"{args.cls} has no parameter {args.param!r} ({', '.join(tpl.param_names)})")
    if args.keypoint not in tpl.keypoint_names:
        ap.error(f"{args.cls} has no keypoint {args.keypoint!r} "
                 f"({', '.join(tpl.keypoint_names)})")
    kp = tpl.keypoint_names.index(args.keypoint)
    lo, hi = tpl.param_ranges[args.param]
    counts: Counter = Counter()
    for pair in args.runs:
        rec_s, sep, out_s = pair.partition(":")
        if not sep:
            ap.error(f"{pair!r} is not RECORDING:OUT")
        rec, out = Path(rec_s), Path(out_s)
        for f in (out / "detections.json", out / "frames.jsonl", rec / "gt" / "frames"):
            if not f.exists():
                ap.error(f"{f} does not exist")
        kind = "RGB-D" if (rec / "depth").is_dir() else "stereo"
        for _, o, t in placed_with_truth(rec, out, args.cls):
            est, true = o["params"][args.param], t["params"][args.param]
            key = (kind, "seen" if t["keypoints"][kp][2] == 2 else "hidden")
            counts[key + ("n",)] += 1
            counts[key + ("off",)] += abs(est - true) > args.off * true
            counts[key + ("bound",)] += (est - lo <= 0.01 * (hi - lo)
                                         and true - lo > 0.1 * (hi - lo))
    print(f"| depth | {args.keypoint} | {args.cls} estimates | {args.param} off by > "
          f"{100 * args.off:.0f} % | at the lower bound {lo:g}, truth above |")
    print("| --- | --- | ---: | ---: | ---: |")
    for kind in ("stereo", "RGB-D"):
        for seen in ("seen", "hidden"):
            n = counts[(kind, seen, "n")]
            if n:
                off, bound = counts[(kind, seen, "off")], counts[(kind, seen, "bound")]
                print(f"| {kind} | {seen} | {n} | {off} ({100 * off / n:.0f} %) | {bound} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
