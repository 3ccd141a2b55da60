"""How much of each obstacle any depth could have shown: the reach of issue 5's obstacle test.

An obstacle counts as found when a map obstacle's box has IoU >= 0.3 with its true box,
or when 70 % of its surface lies within 2 cm of map obstacle points
(``map.evaluate``).  The second test cannot pass for an obstacle whose surface no frame
sees to 70 %: one seen from one side shows about half of a closed surface, a blanket
half hidden behind a target less.  For every true obstacle of a generated recording this
prints the share of its surface that the recording's ground-truth depth shows in any
frame (every third pixel of its instance mask, carried into the obstacle's own frame so
that a moving obstacle's views add up; within 2 cm of 2000 surface samples), an upper
bound on what stereo or a sensor can measure.

    .venv/bin/python scripts/obstacle_visibility.py out/eval-map/f693703d ...
    .venv/bin/python scripts/obstacle_visibility.py REC ... --reports out/eval-map
    .venv/bin/python scripts/obstacle_visibility.py REC ... --blocks docs/benchmarks.md

With ``--reports`` (the ``NAME_eval.txt`` that ``scripts/eval_map.sh`` leaves) or
``--blocks`` (the ``map-NAME`` blocks of a markdown file) each obstacle's row of the
run named like the recording, and of its stereo or RGB-D twin (the name with or without
the trailing ``d``), is joined in, and a summary counts the misses out of the surface
test's reach.  The thirty-second session found with it that 18 of the 19 obstacles the
RGB-D runs miss show under 70 % of their surface in every frame together (docs/map.md,
*Where an obstacle is out of the test's reach*).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from orbitsight.eval.shape import sample_surface
from orbitsight.io.recording import Recording
from orbitsight.stereo.depth import depth_to_points
from orbitsight.stereo.evaluate import _read_gt

ROW = r"^\| {oid} \| (\w+) \| (\d+) \| ([\d.]+) \| (\d+) % \| (yes|no) \|$"


def visible_surface(recording: Path, stride_px: int = 3, samples: int = 2000,
                    within_m: float = 0.02) -> dict[int, tuple[str, int, float]]:
    """{obstacle id: (kind, frames in which it shows, share of its surface the ground-truth
    depth shows in any frame)} for a generated recording."""
    rec = Recording(recording)
    scene = json.loads((rec.root / "gt" / "scene.json").read_text())
    scale = float(scene["gt_depth_scale"])
    kinds = {o["id"]: o for o in scene.get("obstacles", [])}
    seen: dict[int, list[np.ndarray]] = {oid: [] for oid in kinds}
    for f in rec.frames:
        inst = _read_gt(rec.root, "instances", f)
        z = _read_gt(rec.root, "depth", f).astype(np.float64) * scale
        poses = json.loads((rec.root / "gt" / "frames" / f"{f:06d}.json").read_text())
        T_wo = {o["id"]: np.asarray(o["T_world_obj"]) for o in poses["obstacles"]}
        T_wc = rec.T_world_cam(f)
        for oid in kinds:
            v, u = np.nonzero((inst == oid) & (z > 0))
            v, u = v[::stride_px], u[::stride_px]
            if not len(v) or oid not in T_wo:
                continue
            only = np.full(z.shape, np.nan)
            only[v, u] = z[v, u]
            p = depth_to_points(only, rec.rig)[v, u].astype(np.float64)
            p = p @ T_wc[:3, :3].T + T_wc[:3, 3]
            T = T_wo[oid]
            seen[oid].append((p - T[:3, 3]) @ T[:3, :3])  # the obstacle's own frame
    out = {}
    for oid, o in kinds.items():
        mesh = trimesh.load(rec.root / "gt" / o["mesh"], force="mesh", process=False)
        surface = sample_surface(mesh, samples, 0)
        share = 0.0
        if seen[oid]:
            d, _ = cKDTree(np.vstack(seen[oid])).query(surface)
            share = float((d <= within_m).mean())
        out[oid] = (o["kind"], len(seen[oid]), share)
    return out


def _rows(text: str, oid: int) -> tuple[float, int, bool] | None:
    """(best box IoU, surface %, found) of obstacle ``oid`` in a map report or block."""
    m = re.search(ROW.format(oid=oid), text, re.M)
    return None if m is None else (float(m.group(3)), int(m.group(4)), m.group(5) == "yes")


def _report_text(name: str, reports: Path | None, blocks: str | None) -> str | None:
    if reports is not None:
        path = reports / f"{name}_eval.txt"
        return path.read_text() if path.is_file() else None
    if blocks is not None:
        m = re.search(rf"<!-- map-{name}:start -->(.*?)<!-- map-{name}:end -->", blocks, re.S)
        return m.group(1) if m else None
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recordings", nargs="+", type=Path)
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--reports", type=Path, help="folder of NAME_eval.txt map reports")
    src.add_argument("--blocks", type=Path, help="markdown file with map-NAME blocks")
    ap.add_argument("--reach", type=float, default=0.7,
                    help="the surface test's share (map.evaluate's surface_fraction)")
    args = ap.parse_args(argv)
    blocks = args.blocks.read_text() if args.blocks else None
    joined = args.reports is not None or blocks is not None
    print("| run | obstacle | kind | frames shown | surface ever shown | best box IoU | "
          "surface within 2 cm | found |")
    print("| --- | ---: | --- | ---: | ---: | ---: | ---: | --- |")
    tally: dict[str, list[tuple[float, float, bool]]] = {}
    for path in args.recordings:
        if not (path / "gt" / "scene.json").is_file():
            print(f"{path}: no ground truth (a recording made by `orbitsight generate`?)",
                  file=sys.stderr)
            return 1
        vis = visible_surface(path)
        base = path.name[:-1] if path.name.endswith("d") else path.name
        names = [path.name] if not joined else [base, base + "d"]
        for name in names:
            text = _report_text(name, args.reports, blocks) if joined else None
            for oid, (kind, frames, share) in vis.items():
                row = _rows(text, oid) if text else None
                cells = ["–", "–", "–"] if row is None else [
                    f"{row[0]:.2f}", f"{row[1]} %", "yes" if row[2] else "no"]
                print(f"| {name} | {oid} | {kind} | {frames} | {100 * share:.0f} % | "
                      + " | ".join(cells) + " |")
                if row is not None:
                    depth = "RGB-D" if name.endswith("d") else "stereo"
                    tally.setdefault(depth, []).append((share, row[0], row[2]))
    if tally:
        print()
        print(f"| depth | obstacles | found | missed | missed, under {100 * args.reach:.0f} % "
              "shown | of those, box IoU < 0.3 |")
        print("| --- | ---: | ---: | ---: | ---: | ---: |")
        for depth, rows in sorted(tally.items()):
            missed = [r for r in rows if not r[2]]
            out = [r for r in missed if r[0] < args.reach]
            print(f"| {depth} | {len(rows)} | {len(rows) - len(missed)} | {len(missed)} | "
                  f"{len(out)} | {sum(r[1] < 0.3 for r in out)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
