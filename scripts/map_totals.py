"""Totals of issue 5's map checks over many runs, from the reports `scripts/eval_map.sh`
leaves in OUT/eval-map/NAME_eval.txt (the full `orbitsight eval` output of each run).

    python scripts/map_totals.py out/eval-map out/f20/eval-map ...

Prints one markdown table: per depth (a run whose name ends in `d` is the RGB-D copy)
the runs meeting the fusion gain (both reductions >= 30 %, recording-wide and per map
object), the true targets mapped one-to-one, the workspace obstacles found, and the
targets reported as obstacles.  A report without a map table is an error: it names the
file.
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

_FUSION_RW = re.compile(
    r"^\| (translation \(mm\)|parameters \(%\)) \|[^|]*\|[^|]*\| (-?\d+) % \|", re.M)
_FUSION_OBJ = re.compile(
    r"median over the matched objects\): translation (-?\d+) %, parameters (-?\d+) %")
_ONE_TO_ONE = re.compile(r"mapped to exactly one map object \| (\d+)/(\d+)")
_OBSTACLES = re.compile(r"workspace obstacles found \| (\d+)/(\d+)")
_AS_OBSTACLE = re.compile(r"^\| targets reported as obstacles \| (\d+) \|", re.M)


@dataclass
class RunChecks:
    name: str
    fusion_rw: bool
    fusion_obj: bool
    one_to_one: tuple[int, int]
    obstacles: tuple[int, int]
    targets_as_obstacles: int

    @property
    def rgbd(self) -> bool:
        return self.name.endswith("d")


def read_report(path: Path) -> RunChecks:
    """The map checks of one `orbitsight eval` report."""
    text = path.read_text()
    one, obs, tao = (_ONE_TO_ONE.search(text), _OBSTACLES.search(text),
                     _AS_OBSTACLE.search(text))
    if not (one and obs and tao):
        raise ValueError(f"{path}: no map table (was the run's scene.json written?)")
    rw = dict(_FUSION_RW.findall(text))
    obj = _FUSION_OBJ.search(text)
    # A run whose map matched no target has no reduction lines: it misses the gain.
    fusion_rw = len(rw) == 2 and all(int(v) >= 30 for v in rw.values())
    fusion_obj = bool(obj) and int(obj[1]) >= 30 and int(obj[2]) >= 30
    return RunChecks(path.name.removesuffix("_eval.txt"), fusion_rw, fusion_obj,
                     (int(one[1]), int(one[2])), (int(obs[1]), int(obs[2])), int(tao[1]))


def totals_table(runs: list[RunChecks]) -> str:
    def pct(a: int, b: int) -> str:
        return f"{a}/{b} ({100 * a / b:.0f} %)" if b else "0/0"

    lines = ["| depth | runs | fusion gain, recording-wide | fusion gain, per map object "
             "| targets one-to-one | obstacles found | targets as obstacles |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    groups = [("stereo", [r for r in runs if not r.rgbd]),
              ("RGB-D", [r for r in runs if r.rgbd]), ("both", runs)]
    for label, rs in groups:
        n = len(rs)
        one = [sum(r.one_to_one[i] for r in rs) for i in (0, 1)]
        obs = [sum(r.obstacles[i] for r in rs) for i in (0, 1)]
        lines.append(f"| {label} | {n} | {pct(sum(r.fusion_rw for r in rs), n)} "
                     f"| {pct(sum(r.fusion_obj for r in rs), n)} | {pct(*one)} "
                     f"| {pct(*obs)} | {sum(r.targets_as_obstacles for r in rs)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dirs", nargs="+", type=Path,
                    help="folders holding NAME_eval.txt reports (OUT/eval-map)")
    args = ap.parse_args(argv)
    reports: dict[str, Path] = {}
    for d in args.dirs:
        if not d.is_dir():
            ap.error(f"{d}: not a folder")
        for f in sorted(d.glob("*_eval.txt")):
            name = f.name.removesuffix("_eval.txt")
            if name in reports:
                ap.error(f"{f}: run {name} is also in {reports[name]}; give each run once")
            reports[name] = f
    if not reports:
        ap.error("no *_eval.txt reports in " + ", ".join(map(str, args.dirs)))
    try:
        runs = [read_report(p) for p in reports.values()]
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(totals_table(runs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
