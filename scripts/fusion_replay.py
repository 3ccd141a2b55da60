"""Which runs a change to the object fusion (map/fusion.py) can change, without
rerunning them: each run's frames.jsonl holds, frame by frame, the estimates stage 4
gave the fusion, so feeding them to ``ObjectFusion`` again replays the run's fusion.

    PYTHONPATH=OLD/src python scripts/fusion_replay.py OUT ... > old.json
    PYTHONPATH=src     python scripts/fusion_replay.py OUT ... > new.json
    python scripts/fusion_replay.py --compare old.json new.json

Per run (an ``orbitsight run`` output folder) it writes the track each estimate joined
and the map object each ended in, both numbered in order of first appearance.  For a
change to the association alone, a run whose two partitions are the same with either
code gives the map the same fused estimates every frame (``ObjectFusion.current``, which
the obstacle layer uses) and at the end (``objects``), so its scene is the same up to
frames.jsonl's rounding; the runs ``--compare`` prints need a full rerun (a change to
the estimates themselves: ``--differs`` below).  The thirtieth session screened its fusion gate
this way: 5 of 110 runs changed.

    python scripts/fusion_replay.py --score OUT/eval-map/*_out [--set range_power=1]

With ``--score`` each replay (with ``--set`` overrides of ``FusionConfig``) is scored as
``orbitsight eval`` scores a map: the run's scene.json with its map objects replaced by
the replay's (its obstacles as the run wrote them) against the recording beside it
(``NAME`` for ``NAME_out``, the layout ``scripts/eval_map.sh`` leaves), one row per run
and the runs meeting the fusion gain, recording-wide and per map object, as
``scripts/map_totals.py`` counts them.  The thirty-eighth session compared observation
weights this way (docs/map.md, *Fusion*).

    python scripts/fusion_replay.py --differs OUT/eval-map/*_out --set bound_trim_ratio=2

A change that keeps the partitions can still move the fused estimates (a size's trim, a
weight), and the obstacle layer explains each frame's depth with every track's fused
estimate as it stands then.  ``--differs`` replays each run twice, with the default
``FusionConfig`` and with the ``--set`` overrides, and prints the runs whose fused
estimates (``current`` and ``objects``) differ after some frame, with the first such
frame and how many of the final map objects differ: the runs a full rerun must cover.
The thirty-ninth session found its bound-trim limit's six this way, of which one's final
map differed.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from orbitsight.io.results import read_frames_jsonl
from orbitsight.map.evaluate import evaluate_map
from orbitsight.map.export import object_dict
from orbitsight.map.fusion import FusionConfig, ObjectFusion
from orbitsight.overrides import dataclass_overrides
from orbitsight.structures import ObjectEstimate


def _estimates(frame: dict) -> list[ObjectEstimate]:
    """The frame's estimates, then its skipped detections' shells, as the map gets them."""
    shells = [s["shell"] for s in frame.get("skipped", ()) if "shell" in s]
    return [ObjectEstimate(o["class"], 0, o["score"], o["params"], np.asarray(o["T_cam_obj"]),
                           np.asarray(o["T_world_obj"]), o["detection"],
                           extra={k: o[k] for k in ("open_sides", "unmeasured", "guessed_sides",
                                                    "undecided") if k in o})
            for o in [*frame["objects"], *shells]]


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


def score(out: Path, recording: Path, cfg: FusionConfig | None = None) -> dict:
    """``evaluate_map`` of ``out``'s fusion replayed (``cfg``) against ``recording``: the
    run's scene.json with the replay's map objects in place of its own."""
    fusion, _ = replay(out, cfg)
    scene = json.loads((out / "scene.json").read_text())
    scene["objects"] = [object_dict(o, scene.get("lod", 2)) for o in fusion.objects()]
    with tempfile.TemporaryDirectory(prefix="fusion-replay-") as tmp:
        tmp = Path(tmp)
        for name in ("frames.jsonl", "detections.json"):
            (tmp / name).symlink_to((out / name).resolve())
        (tmp / "scene.json").write_text(json.dumps(scene))
        return evaluate_map(recording, tmp)


def _reduction(single: float, fused: float) -> int | None:
    """The reduction in whole percent as the map report prints it, None where it prints
    none (``map.evaluate.format_map_report``)."""
    if not (np.isfinite(single) and np.isfinite(fused) and single > 0):
        return None
    return int(f"{100 * (1 - fused / single):.0f}")


def gains(r: dict) -> tuple[bool, bool]:
    """(recording-wide, per map object): both reductions at least 30 %, as
    ``scripts/map_totals.py`` reads them from the report."""
    s, f, per = r["single"], r["fused"], r["per_target_reduction"]
    rw = [_reduction(s[k], f[k]) for k in ("trans_m", "param_pct")]
    obj = [int(f"{100 * per[k]:.0f}") if np.isfinite(per[k]) else None
           for k in ("trans_m", "param_pct")]
    return (all(v is not None and v >= 30 for v in rw),
            all(v is not None and v >= 30 for v in obj))


def _state_of(o) -> tuple:
    return (o.class_name, tuple(sorted(o.params.items())), o.T_world_obj.tobytes())


def _state(fusion: ObjectFusion) -> list[tuple]:
    return [(o.id, *_state_of(o)) for o in fusion.current() + fusion.objects()]


def first_difference(out: Path, cfg: FusionConfig,
                     base: FusionConfig | None = None) -> tuple[int | None, int]:
    """(first frame after which the fused estimates of ``out``'s replay with ``cfg``
    differ from those with ``base`` (default: the default FusionConfig), or None; the
    number of final map objects that differ)."""
    a, b = ObjectFusion(base or FusionConfig()), ObjectFusion(cfg)
    first = None
    for frame in read_frames_jsonl(Path(out) / "frames.jsonl"):
        a.update(frame["frame"], _estimates(frame))
        b.update(frame["frame"], _estimates(frame))
        if first is None and _state(a) != _state(b):
            first = frame["frame"]
    oa, ob = a.objects(), b.objects()
    changed = abs(len(oa) - len(ob)) + sum(_state_of(x) != _state_of(y)
                                           for x, y in zip(oa, ob, strict=False))
    return first, changed


def _score_runs(paths: list[Path], cfg: FusionConfig) -> int:
    met, fused = [0, 0], []
    print("| run | translation single → fused (mm) | parameters single → fused (%) | "
          "gain recording-wide | per map object |")
    print("| --- | ---: | ---: | --- | --- |")
    for out in paths:
        rec = out.parent / out.name.removesuffix("_out")
        if rec == out or not (rec / "gt").is_dir():
            print(f"error: {out}: no recording {rec} with ground truth beside it",
                  file=sys.stderr)
            return 1
        r = score(out, rec, cfg)
        rw, obj = gains(r)
        met[0] += rw
        met[1] += obj
        fused += [(o["trans_m"], o["param_pct"]) for o in r["targets"]]
        s, f = r["single"], r["fused"]
        print(f"| {rec.name} | {1e3 * s['trans_m']:.1f} → {1e3 * f['trans_m']:.1f} | "
              f"{s['param_pct']:.2f} → {f['param_pct']:.2f} | {'yes' if rw else 'no'} | "
              f"{'yes' if obj else 'no'} |")
    print(f"\nfusion gain met in {met[0]} of {len(paths)} runs recording-wide, "
          f"{met[1]} per map object")
    if fused:
        t_m, p_pct = np.nanmedian(np.array(fused, np.float64), axis=0)
        print(f"median over the {len(fused)} map objects matched to a target: "
              f"{1e3 * t_m:.2f} mm, {p_pct:.3f} %")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="+", type=Path,
                    help="run output folders, or with --compare two files this wrote")
    ap.add_argument("--compare", action="store_true",
                    help="print the runs whose partitions differ between two files")
    ap.add_argument("--score", action="store_true",
                    help="score each replay against the recording beside its run")
    ap.add_argument("--differs", action="store_true",
                    help="print the runs whose fused estimates differ at some frame "
                         "between the default FusionConfig and the --set overrides")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="a FusionConfig override for the replay (repeatable)")
    args = ap.parse_args(argv)
    cfg = replace(FusionConfig(), **dataclass_overrides(FusionConfig, args.set))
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
    for p in args.paths:
        if not (p / "frames.jsonl").is_file():
            print(f"error: {p / 'frames.jsonl'}: no such file", file=sys.stderr)
            return 1
    if args.score:
        return _score_runs(args.paths, cfg)
    if args.differs:
        if not args.set:
            ap.error("--differs compares against --set overrides; give at least one")
        n = 0
        for p in args.paths:
            first, changed = first_difference(p, cfg)
            if first is not None:
                n += 1
                print(f"{p}: differs after frame {first}; {changed} final map objects differ")
        print(f"{n} of {len(args.paths)} runs differ")
        return 0
    out = {str(p): replay(p, cfg)[1] for p in args.paths}
    json.dump(out, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
