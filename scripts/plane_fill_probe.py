"""A tried and rejected idea, kept so its numbers can be rerun (docs/stereo.md, *The
obstacle layer*): fill stereo's holes in textureless segments with planes.

Segments: connected regions of the rectified left image (grey, smoothed by 1 px) that
are neither Canny edges (8/24, dilated 1 px) nor dark (< 8).  For each segment of at
least 150 pixels with holes, a RANSAC plane d = a u + b v + c through the valid
disparities in it and in a 3-px ring around it (150 draws, 0.5 px inliers, at least 25
and 60 % of them); its holes are filled where inliers lie within 40 px in all four
quadrants and the right image agrees within 6 grey levels.  Printed: density and
bad-1px (disparity, against gt/depth) of the default depth and of the filled one, for
targets, obstacles, structure (hull) and every instance.

    .venv/bin/python scripts/plane_fill_probe.py out/eval-map/map40h 0,10,20,30
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from orbitsight.io.recording import Recording
from orbitsight.stereo.config import StereoConfig
from orbitsight.stereo.depth import disparity_to_points
from orbitsight.stereo.evaluate import GT_DEPTH_SCALE
from orbitsight.stereo.matcher import match, to_grey
from orbitsight.stereo.rectify import rectification


def _quadrants_hold(inliers: np.ndarray, r: int) -> np.ndarray:
    """(H, W) bool: an inlier lies within r px in each of the four quadrants."""
    ii = cv2.integral(inliers.astype(np.uint8))
    h, w = inliers.shape
    yy, xx = np.mgrid[0:h, 0:w]

    def any_in(y0, y1, x0, x1):
        y0, y1, x0, x1 = (np.clip(a, 0, m) for a, m in ((y0, h), (y1, h), (x0, w), (x1, w)))
        return (ii[y1, x1] - ii[y0, x1] - ii[y1, x0] + ii[y0, x0]) > 0

    return (any_in(yy - r, yy + 1, xx - r, xx + 1) & any_in(yy - r, yy + 1, xx, xx + r + 1)
            & any_in(yy, yy + r + 1, xx - r, xx + 1) & any_in(yy, yy + r + 1, xx, xx + r + 1))


def plane_fill(gl: np.ndarray, gr: np.ndarray, disp: np.ndarray, seed: int = 0) -> np.ndarray:
    """``disp`` (rectified, NaN holes) with textureless segments' holes filled by planes."""
    h, w = gl.shape
    g = cv2.GaussianBlur(gl, (0, 0), 1.0)
    g_right = cv2.GaussianBlur(gr, (0, 0), 1.0).astype(np.float32)
    edges = cv2.dilate(cv2.Canny(g, 8, 24), np.ones((3, 3), np.uint8)) > 0
    n, lab, stats, _ = cv2.connectedComponentsWithStats(((~edges) & (g >= 8)).view(np.uint8),
                                                        connectivity=4)
    valid, out = np.isfinite(disp), disp.copy()
    rng = np.random.default_rng(seed)
    ring = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
    for i in range(1, n):
        x0, y0, ww, hh, area = stats[i]
        if area < 150:
            continue
        xa, ya, xb, yb = max(0, x0 - 4), max(0, y0 - 4), min(w, x0 + ww + 4), min(h, y0 + hh + 4)
        seg = lab[ya:yb, xa:xb] == i
        hole = seg & ~valid[ya:yb, xa:xb]
        if hole.sum() < 0.1 * area:
            continue
        vs, us = np.nonzero((cv2.dilate(seg.view(np.uint8), ring) > 0) & valid[ya:yb, xa:xb])
        if len(vs) < 25:
            continue
        d = disp[ya:yb, xa:xb][vs, us]
        A = np.column_stack([us, vs, np.ones(len(us))]).astype(np.float64)
        best, best_n = None, 0
        for _ in range(150):
            s = rng.choice(len(us), 3, replace=False)
            try:
                c = np.linalg.solve(A[s], d[s])
            except np.linalg.LinAlgError:
                continue
            inl = np.abs(A @ c - d) <= 0.5
            if inl.sum() > best_n:
                best, best_n = inl, int(inl.sum())
        if best is None or best_n < max(25, 0.6 * len(us)):
            continue
        c = np.linalg.lstsq(A[best], d[best], rcond=None)[0]
        inliers = np.zeros(seg.shape, bool)
        inliers[vs[best], us[best]] = True
        fv, fu = np.nonzero(hole & _quadrants_hold(inliers, 40))
        dv = c[0] * fu + c[1] * fv + c[2]
        xr = fu + xa - dv
        ok = (xr >= 0) & (xr <= w - 1) & (dv > 0)
        x0i = np.clip(np.floor(xr).astype(int), 0, w - 2)
        t = np.clip(xr - x0i, 0, 1)
        right = (1 - t) * g_right[fv + ya, x0i] + t * g_right[fv + ya, x0i + 1]
        ok &= np.abs(g[fv + ya, fu + xa].astype(np.float32) - right) <= 6
        out[fv[ok] + ya, fu[ok] + xa] = dv[ok]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("frames", help="comma-separated frame numbers")
    a = ap.parse_args()
    rec, rect, cfg = Recording(a.recording), None, StereoConfig()
    rect = rectification(rec.rig)
    fb = rect.f_px * rect.baseline_m
    tot: dict[tuple[str, object], np.ndarray] = {}
    for fr in (int(x) for x in a.frames.split(",")):
        lr, rr = rect.rectify(rec.left(fr), rec.right(fr))
        res = match(lr, rr, cfg, cfg.disparity_range(rect.f_px, rect.baseline_m))
        filled = plane_fill(to_grey(lr), to_grey(rr), res.disparity)
        z_gt = cv2.imread(str(a.recording / "gt" / "depth" / f"{fr:06d}.png"),
                          cv2.IMREAD_UNCHANGED) * GT_DEPTH_SCALE
        inst = cv2.imread(str(a.recording / "gt" / "instances" / f"{fr:06d}.png"),
                          cv2.IMREAD_UNCHANGED)
        has = z_gt > 0
        groups = {"targets": has & (inst >= 1) & (inst <= 99),
                  "obstacles": has & (inst >= 101) & (inst <= 199),
                  "structure": has & (inst >= 201)}
        groups.update({int(i): has & (inst == i) for i in np.unique(inst[has]) if 1 <= i <= 199})
        for name, disp in (("default", res.disparity), ("plane fill", filled)):
            depth, _ = disparity_to_points(disp, rect)
            with np.errstate(divide="ignore", invalid="ignore"):
                err = np.abs(fb / depth - np.where(has, fb / z_gt, np.nan))
            for key, m in groups.items():
                v = m & np.isfinite(depth)
                tot.setdefault((name, key), np.zeros(3))
                tot[(name, key)] += (np.sum(err[v] > 1.0), v.sum(), m.sum())
    keys = list(dict.fromkeys(k for _, k in tot))
    print("| depth | " + " | ".join(str(k) for k in keys) + " |")
    print("| --- |" + " --- |" * len(keys))
    for name in ("default", "plane fill"):
        cells = []
        for k in keys:
            wrong, v, n = tot.get((name, k), np.zeros(3))
            cells.append(f"{v / max(n, 1):.1%} / {wrong / max(v, 1):.1%}")
        print(f"| {name} (density / bad-1px) | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
