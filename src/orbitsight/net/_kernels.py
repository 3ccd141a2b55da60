"""Compiled loops of the decoder (Numba): the per-detection work that NumPy spent
in call overhead rather than arithmetic.  Compiled on first use, cached on disk."""

from __future__ import annotations

import numba
import numpy as np

_JIT = {"cache": True, "nogil": True, "boundscheck": False}


@numba.njit(**_JIT)
def keypoint_peaks(maps, gate, img_per_map):
    """(k, 3) (x, y, p) camera pixels of the k keypoint logit maps (k, H, W) of one class:
    each map's maximum over the pixels of the (H, W) bool gate, moved by a parabola
    through its row and column neighbours in the whole map (at most half a cell; none
    at the border or where the three are not a maximum); p is the peak's sigmoid.
    Rows of zeros when the gate is empty."""
    k, h, w = maps.shape
    out = np.zeros((k, 3))
    y0, y1, x0, x1 = h, -1, w, -1
    for y in range(h):
        for x in range(w):
            if gate[y, x]:
                y0, y1, x0, x1 = min(y0, y), max(y1, y), min(x0, x), max(x1, x)
    if y1 < 0:
        return out
    for j in range(k):
        best = -np.inf
        by, bx = 0, 0
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                if gate[y, x] and maps[j, y, x] > best:
                    best = maps[j, y, x]
                    by, bx = y, x
        peak = float(best)
        dx = dy = 0.0
        if 0 < bx < w - 1:
            a, c = float(maps[j, by, bx - 1]), float(maps[j, by, bx + 1])
            curv = a - 2 * peak + c
            if curv < 0:
                dx = min(max(0.5 * (a - c) / curv, -0.5), 0.5)
        if 0 < by < h - 1:
            a, c = float(maps[j, by - 1, bx]), float(maps[j, by + 1, bx])
            curv = a - 2 * peak + c
            if curv < 0:
                dy = min(max(0.5 * (a - c) / curv, -0.5), 0.5)
        out[j, 0] = (bx + dx + 0.5) * img_per_map - 0.5
        out[j, 1] = (by + dy + 0.5) * img_per_map - 0.5
        out[j, 2] = 1.0 / (1.0 + np.exp(-peak))
    return out


@numba.njit(**_JIT)
def instance(roi, u0, v0, thr, logits, box_map, r, maps, img_per_map, mask):
    """One detection's mask and keypoints from its mask logits.

    roi: the logits upsampled over the detection's box (``decode._mask_roi``), written
    thresholded at ``thr`` into the (H, W) bool ``mask`` at column u0, row v0.  The
    keypoint gate is the map-resolution mask (``logits`` (Hp, Wp) > thr) inside the box
    (``box_map``: x0, y0, x1, y1 map cells, inclusive), dilated by ``r`` cells; the
    keypoints are ``keypoint_peaks`` of the class's ``maps`` over that gate.
    Returns (whether the mask has a pixel, (k, 3) keypoints).
    """
    rh, rw = roi.shape
    found = False
    for y in range(rh):
        for x in range(rw):
            if roi[y, x] > thr:
                mask[v0 + y, u0 + x] = True
                found = True
    hp, wp = logits.shape
    if not found:
        return False, np.zeros((maps.shape[0], 3))
    x0, y0 = max(box_map[0], 0), max(box_map[1], 0)
    x1, y1 = min(box_map[2], wp - 1), min(box_map[3], hp - 1)
    # The square dilation as two passes: along rows, then along columns.
    rows = np.zeros((hp, wp), np.bool_)
    for y in range(y0, y1 + 1):
        for x in range(x0, x1 + 1):
            if logits[y, x] > thr:
                for xx in range(max(x - r, 0), min(x + r, wp - 1) + 1):
                    rows[y, xx] = True
    gate = np.zeros((hp, wp), np.bool_)
    for y in range(y0, y1 + 1):
        for x in range(max(x0 - r, 0), min(x1 + r, wp - 1) + 1):
            if rows[y, x]:
                for yy in range(max(y - r, 0), min(y + r, hp - 1) + 1):
                    gate[yy, x] = True
    return True, keypoint_peaks(maps, gate, img_per_map)
