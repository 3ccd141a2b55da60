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
